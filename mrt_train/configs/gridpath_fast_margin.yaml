# gridpath_fast (the short task, 128 envs, 384 sampled transitions per 1,024 frames, 25 % A* episodes)
# with gridpath_best's learning ingredients that its ablation (benchmarks/RESULTS.md, "Planner",
# chosen on the thesis task's validation maps, not on the peers' test episodes) found to count or
# to cost nothing: the large-margin loss against A*'s moves in every sampled state, every tied
# shortest-path move counted (margin_ties, the default); the dueling head; the newest frame only
# (the map is static, so the newest frame is the whole state: the first conv reads 4 channels, not
# 16). Learning rate 1e-3 and 6 updates of 64 per batch (gridpath_fast: 5e-4, 12 of 32; the same
# samples per frame): chosen by benchmarks/fast_ablation.py on validation episodes (seed 745000,
# not the peers' test seed), where they reached success 0.90 in 45 / 45 / 60 CPU-s (seeds 0-2)
# against the 5e-4 / 12 x 32 setting's 75 / 76 / 75 (60 / 60 in a second round; RESULTS.md "Fast
# GridPath preset"). Not gridpath_best's mirror, cosine lr or longer task. Not a thesis run.
# benchmarks/peers.py --gridpath-preset gridpath_fast_margin sets it beside SB3's DQN.
experiment: {name: gridpath_fast_margin, algorithm: dqn, source: "fast preset + gridpath_best's margin, 2-core CPU", seed: 0}
env:
  id: mrt_envs/GridPath-v0
  num_envs: 128
  kwargs: {max_steps: 100, min_start_goal_cells: 8}
collector: {frames_per_batch: 1024, total_frames: 400000, learning_starts: 4096}
buffer: {capacity: 50000, batch_size: 64}
optim: {lr: 0.001, updates_per_batch: 6, max_grad_norm: 10.0}
loss: {gamma: 0.99, loss_function: smooth_l1, double_dqn: true, delay_value: true, target_update_period: 250}
exploration: {eps_start: 1.0, eps_min: 0.05, eps_decay: 0.999985}   # ~200k frames to eps_min
network: {encoder: compact, preprocess: onehot, head_cells: [256], dueling: true, frames: 1}
demo: {ratio: 0.25, margin_loss: true, margin_states: all, margin: 0.8, margin_weight: 1.0}
logger: {backend: csv, log_dir: runs, eval_interval_frames: 50000, eval_episodes: 32, eval_num_envs: 8}
checkpoint: {dir: runs/checkpoints/gridpath_fast_margin, interval_frames: 100000}
