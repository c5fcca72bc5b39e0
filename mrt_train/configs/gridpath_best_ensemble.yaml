# The GridPath planner of issue 10 as a Q-ensemble: gridpath_best (every setting below is its own)
# trained twice, with seeds 2 * experiment.seed and 2 * experiment.seed + 1, in two processes side
# by side (one per core of a 2-core machine), each member with its own model selection; the policy
# is the argmax of the two chosen nets' mean Q (mrt_train/ensemble.py), a greedy policy of the state
# alone. Why: gridpath_best's greedy failures are rare loops where the net misses A*'s move by a
# small margin, on different maps for different seeds. Not a thesis run.
#   mrt-train experiment=gridpath_best_ensemble
#   .venv/bin/python benchmarks/planner.py --no-ablation --ensemble-run 0=<the job's folder>
# Measured: benchmarks/RESULTS.md, section "Planner" (the ensemble's tables).
# Chosen on the 1,000 validation maps (seed 600000; `benchmarks/planner.py --no-ablation
# --validate-ensemble A,B`) from gridpath_best runs of training seeds 0, 1, 2, failures / gap to A*:
# alone, greedy 3 / 7.01, 5 / 6.90, 5 / 8.85, mirrored 1 / 1.04, 1 / 1.05, 1 / 3.02; pairs (0, 1),
# (0, 2), (1, 2) greedy 2 / 4.00, 0 / 0.07, 1 / 1.04, mirrored 0 / 0.07, 0 / 0.07, 0 / 0.07.
# Two members: the most a 2-core machine trains side by side in the time of one.
# Test maps (seed 700000; the members are bit-identical to gridpath_best's seed 0 and 1 runs): greedy
# 8 failures in 1,000 (the members alone 5 and 6), mirrored 3 (3 and 3): the validation's gain does
# not hold there, so the shipped planner stays gridpath_best (one net, half the cost). 31.6
# wall-minutes for the command on 2 cores (target 30).
experiment: {name: gridpath_best_ensemble, algorithm: dqn, source: "issue 10 planner, 2-core CPU", seed: 0}
env:
  id: mrt_envs/GridPath-v0
  num_envs: 128
  # crop 47 x 79 = (2 * 24 - 1, 2 * 40 - 1): the goal is inside the crop from every cell; the
  # thesis's 43 x 75 misses it in ~4 of 64 episodes' starts (the ablation has a row for it)
  kwargs: {max_steps: 1000, min_start_goal_cells: 32, crop: [47, 79]}
# 983,040 frames: 26.9 wall-minutes (seed 0) beside one other training on 2 cores (RESULTS.md, "Planner")
collector: {frames_per_batch: 1024, total_frames: 983040, learning_starts: 4096}
# batch 64: an update of the one-frame net at batch 64 costs about what one of the 4-frame net at
# batch 32 did (benchmarks/encoders.py --update: 0.9x)
# mirror: each sampled transition reflected by one of the arena's 4 symmetries (left-right, up-down),
# its moves and A* labels relabelled (mrt_train/symmetry.py): the buffer stands for 4x the maps
buffer: {capacity: 100000, batch_size: 64, mirror: true}
# cosine from 5e-4 to 1e-5 over the 983,040 frames: the late policies stop swinging between
# evaluations (constant lr: held-out mean return -12 to -69 from one 65k-frame point to the next).
# Constant against cosine on training seeds 0-2, 1,000 validation maps each (benchmarks/planner.py
# --validate-variant; RESULTS.md, "Planner"): greedy failures 14 against 13, mirrored 2 against 3,
# as good as A* 94.7 % against 93.6 % (seed 1 constant: no failure at all; seed 2: 9): no difference
# beyond the seeds' spread, so the preset keeps the cosine
optim: {lr: 0.0005, updates_per_batch: 20, max_grad_norm: 10.0, lr_schedule: cosine, lr_end_factor: 0.02}
# DDQN (table 3.5's algorithm) with a hard target copy every 250 gradient steps (the ablation's
# plain-DQN-target row, full budget, one seed: 98.7 % against 99.1 %, within the intervals: kept as
# the thesis's choice; so is the dueling head, 99.1 % / 92.7 % as good as A* without it)
loss: {gamma: 0.99, loss_function: smooth_l1, double_dqn: true, delay_value: true, target_update_period: 250}
# ~200k frames to eps_min. exploration.greedy_envs=16 (16 of the 128 worlds always greedy, so the
# greedy policy's own loops reach the buffer with their A* labels: DAgger at the loops), training
# seeds 0-1, 1,000 validation maps: greedy failures 10 / 6 against the preset's 3 / 5, mirrored
# 1 / 2 against 1 / 1 (benchmarks/planner.py --validate-variant): no better, so the preset has none
exploration: {eps_start: 1.0, eps_min: 0.05, eps_decay: 0.999985}
# frames: 1, the newest frame only: the map is static and the robot at the crop's centre, so the
# newest frame is the whole state; the first conv reads 4 one-hot channels instead of 16
# ensemble: 2 members, each this preset trained with seed 2 * experiment.seed + k, one process each
network: {encoder: compact, preprocess: onehot, head_cells: [256], dueling: true, frames: 1, ensemble: 2}
# A*'s moves are known in every state (the env's optimal_actions, stored beside each transition):
# the DQfD margin J_E = max_a [Q(s, a) + l(a)] - max_{a_E optimal} Q(s, a_E), l = 0 on A*'s moves,
# on every sampled transition (not only on A*-driven ones) makes one of A*'s moves the greedy one
# wherever the agent has been, including the states its own mistakes lead to (a DAgger-like
# relabelling, with the TD loss kept); demo.margin_ties=true takes every tied shortest-path move
# (91 % of start states have several), not one tie-broken label. 25 % of the episodes are still
# driven by A* (table 4.3's best ratio; the ablation measures what they add).
# A margin of 1.6 instead of 0.8 (training seeds 0-1, 1,000 validation maps, --validate-variant):
# greedy failures 4 / 4 against 3 / 5, mirrored 2 / 0 against 1 / 1: no difference, 0.8 kept.
demo: {ratio: 0.25, margin_loss: true, margin_states: all, margin: 0.8, margin_weight: 1.0}
# model selection: best.torchrl is the policy of the periodic held-out evaluation (seed + 10000)
# with the highest mean return (checkpoint.best_by: eval), over 1,000 episodes, one 1,000-step
# failure costing ~3 in the mean: 200 episodes could not tell 98.3 % from 99.4 % (above)
logger: {backend: csv, log_dir: runs, eval_interval_frames: 131072, eval_episodes: 1000, eval_num_envs: 100}
checkpoint: {dir: runs/checkpoints/gridpath_best_ensemble, interval_frames: 131072, best_by: eval}
