# Fast preset for GridPath on a 2-core CPU: DDQN (table 3.5's algorithm) with 25% A* episodes
# (table 4.3's best test score) on the compact 4x43x75 observation and the compact encoder,
# and a shorter task (max_steps 100, start-goal >= 8 cells). Not a thesis run.
# Sized for >= 1,000 env frames/s including the updates on one CPU thread
# (benchmarks/train_throughput.py): 128 batched envs, one gradient step of 32 per ~85 frames
# (12 per 1,024-frame batch, 0.375 sampled transitions per frame); at this replay ratio DDQN
# learns the small GridPath of tests/test_train_learning.py (success 0.47 vs 0.08 random in
# 40k frames). The earlier 8 updates of 64 per 64 frames ran at ~45 frames/s.
experiment: {name: gridpath_fast, algorithm: dqn, source: "fast preset, 2-core CPU", seed: 0}
env:
  id: mrt_envs/GridPath-v0
  num_envs: 128
  kwargs: {max_steps: 100, min_start_goal_cells: 8}
collector: {frames_per_batch: 1024, total_frames: 400000, learning_starts: 4096}
buffer: {capacity: 50000, batch_size: 32}
optim: {lr: 0.0005, updates_per_batch: 12, max_grad_norm: 10.0}
loss: {gamma: 0.99, loss_function: smooth_l1, double_dqn: true, delay_value: true, target_update_period: 250}
exploration: {eps_start: 1.0, eps_min: 0.05, eps_decay: 0.999985}   # ~200k frames to eps_min
network: {encoder: compact, preprocess: onehot, head_cells: [256]}
demo: {ratio: 0.25, margin_loss: false}
logger: {backend: csv, log_dir: runs, eval_interval_frames: 50000, eval_episodes: 32, eval_num_envs: 8}
checkpoint: {dir: runs/checkpoints/gridpath_fast, interval_frames: 100000}
