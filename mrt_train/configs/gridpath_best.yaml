# The GridPath planner of issue 10: the thesis task (24 x 40, 3 obstacles of 2-4 cells, start-goal
# >= 32 cells, 1,000 steps), DDQN + dueling head + a large-margin loss against A*'s move in *every*
# sampled state, on a 47 x 79 crop that shows the whole map from every cell. Not a thesis run.
#   mrt-train experiment=gridpath_best
#   .venv/bin/python benchmarks/planner.py --checkpoint runs/checkpoints/gridpath_best/best.torchrl
# Measured figures, the ablation (each ingredient removed in turn) and the CPU seconds:
# benchmarks/RESULTS.md, section "Planner". Measured so far only at a fifth of this budget (65,536
# frames, 732 updates, ~285 CPU-s on one thread with the evaluations, on a 2-core machine at load
# 7-14): success 0.68 [0.62, 0.73] on 300 held-out maps, far from issue 10's 99.5 % target; the
# held-out success was still rising (0.01 -> 0.48 -> 0.67 at 33k / 49k / 66k frames). This full
# budget (327,680 frames, ~3,700 updates, an estimated 20-25 CPU-minutes) is not yet measured:
# run it on a quiet machine and check it against the 30-minute wall-clock target.
experiment: {name: gridpath_best, algorithm: dqn, source: "issue 10 planner, 2-core CPU", seed: 0}
env:
  id: mrt_envs/GridPath-v0
  num_envs: 128
  # crop 47 x 79 = (2 * 24 - 1, 2 * 40 - 1): the goal is inside the crop from every cell; the
  # thesis's 43 x 75 misses it in ~4 of 64 episodes' starts (the ablation has a row for it)
  kwargs: {max_steps: 1000, min_start_goal_cells: 32, crop: [47, 79]}
collector: {frames_per_batch: 1024, total_frames: 655360, learning_starts: 4096}
buffer: {capacity: 100000, batch_size: 32}
optim: {lr: 0.0005, updates_per_batch: 20, max_grad_norm: 10.0}
# DDQN (table 3.5's algorithm) with a hard target copy every 250 gradient steps (plain DQN target,
# 65k frames: success 0.71 against 0.68, within the noise of one seed: kept as the thesis's choice)
loss: {gamma: 0.99, loss_function: smooth_l1, double_dqn: true, delay_value: true, target_update_period: 250}
exploration: {eps_start: 1.0, eps_min: 0.05, eps_decay: 0.999985}   # ~200k frames to eps_min
network: {encoder: compact, preprocess: onehot, head_cells: [256], dueling: true}
# The A* move is known in every state (the env's expert_action, stored beside each transition):
# the DQfD margin J_E = max_a [Q(s, a) + l(a_E, a)] - Q(s, a_E) on every sampled transition (not
# only on A*-driven ones) makes A*'s move the greedy one wherever the agent has been, including the
# states its own mistakes lead to (a DAgger-like relabelling, with the TD loss kept). 25 % of the
# episodes are still driven by A* (table 4.3's best ratio): they put goal-reaching returns in the buffer
# (without them, 65k frames: success 0.59 against 0.68 with them, 300 maps, single seed).
demo: {ratio: 0.25, margin_loss: true, margin_states: all, margin: 0.8, margin_weight: 1.0}
# model selection: best.torchrl is the policy of the periodic held-out evaluation (seed + 10000)
# with the highest mean return (checkpoint.best_by: eval), over 200 episodes, one 1,000-step
# failure costing ~15 in the mean
logger: {backend: csv, log_dir: runs, eval_interval_frames: 65536, eval_episodes: 200, eval_num_envs: 100}
checkpoint: {dir: runs/checkpoints/gridpath_best, interval_frames: 131072, best_by: eval}
