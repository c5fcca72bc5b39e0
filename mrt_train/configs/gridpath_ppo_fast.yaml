# Fast preset for PPO on GridPath on a 2-core CPU: the shared actor-critic trunk of fig. 3.13 on
# the compact encoder, 16 batched envs, memory 512, 4 epochs of minibatch 64, GAE(0.95).
# Not a thesis run (table 3.6 is gridpath_ppo). Two changes make PPO learn here at all:
# - critic_coeff 0.01: the trunk is shared, and with returns of -100 and below the value loss
#   (l2, weight 0.5) outweighed the clipped objective by ~1000x, so the trunk learnt the critic
#   only; on the 8 x 12 map of tests/test_train_learning.py, 20k frames, success stayed at
#   0.04 vs 0.11 for random moves with weight 0.5, and rose to 0.21 / 0.14 (seeds 0 / 1) with 0.01;
# - lr 0.001 with grad-norm clip 1 (lr 0.0003 had not left random's level in 61k frames).
# Measured on that map (crop 15 x 23, gamma 0.95): 41k frames, ~50 s on one thread,
# success 0.69 / 0.67 (seeds 0 / 1) over 128 held-out episodes vs 0.11 random.
experiment: {name: gridpath_ppo_fast, algorithm: ppo, source: "fast preset, 2-core CPU", seed: 0}
env:
  id: mrt_envs/GridPath-v0
  num_envs: 16
  kwargs: {max_steps: 100, min_start_goal_cells: 8}
collector: {frames_per_batch: 512, total_frames: 400000}
buffer: {capacity: 512, batch_size: 64}
optim: {lr: 0.001, max_grad_norm: 1.0}
loss: {gamma: 0.99, lmbda: 0.95, clip_epsilon: 0.2, epochs: 4, critic_coeff: 0.01, entropy_coeff: 0.003,
       loss_critic_type: l2, normalize_advantage: true}
network: {encoder: compact, preprocess: onehot, head_cells: [128]}
logger: {backend: csv, log_dir: runs, eval_interval_frames: 51200, eval_episodes: 32, eval_num_envs: 8}
checkpoint: {dir: runs/checkpoints/gridpath_ppo_fast, interval_frames: 102400}
