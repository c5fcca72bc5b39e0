# Fast preset for GridPath on a 2-core CPU: DDQN (table 3.5's algorithm) with 25% A* episodes
# (table 4.3's best test score) on the compact 4x43x75 observation and the compact encoder,
# 8 batched envs and a shorter task (max_steps 100, start-goal >= 8 cells). Not a thesis run.
experiment: {name: gridpath_fast, algorithm: dqn, source: "fast preset, 2-core CPU", seed: 0}
env:
  id: mrt_envs/GridPath-v0
  num_envs: 8
  kwargs: {max_steps: 100, min_start_goal_cells: 8}
collector: {frames_per_batch: 64, total_frames: 200000, learning_starts: 1000}
buffer: {capacity: 50000, batch_size: 64}
optim: {lr: 0.0005, updates_per_batch: 8, max_grad_norm: 10.0}
loss: {gamma: 0.99, loss_function: smooth_l1, double_dqn: true, delay_value: true, target_update_period: 500}
exploration: {eps_start: 1.0, eps_min: 0.05, eps_decay: 0.99997}   # ~100k frames to eps_min
network: {encoder: compact, preprocess: onehot, head_cells: [256]}
demo: {ratio: 0.25, margin_loss: false}
logger: {backend: csv, log_dir: runs, eval_interval_frames: 20000, eval_episodes: 32, eval_num_envs: 8}
checkpoint: {dir: runs/checkpoints/gridpath_fast, interval_frames: 50000}
