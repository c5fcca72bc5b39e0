# Fast preset for PathFollow on a 2-core CPU: PPO with the Beta policy (fig. 3.16; the thesis's
# best path follower without disturbance, table 4.4), 8 batched envs, GAE(0.95), normalised
# advantages, observation scaled mm -> dm. Not a thesis run. Measured: deterministic eval return
# about -74 -> 307 after 61k frames (~20 s).
experiment: {name: pathfollow_fast, algorithm: ppo, source: "fast preset, 2-core CPU", seed: 0}
env:
  id: mrt_envs/PathFollow-v0
  num_envs: 8
  obs_scale: [0.01, 1.0]     # [distance mm -> dm, heading rad]
  kwargs: {max_steps: 400}
collector: {frames_per_batch: 2048, total_frames: 204800}
buffer: {capacity: 2048, batch_size: 256}
optim: {lr: 0.001, max_grad_norm: 0.5}
loss: {gamma: 0.99, lmbda: 0.95, clip_epsilon: 0.2, epochs: 5, critic_coeff: 0.5, entropy_coeff: 0.0, loss_critic_type: l2, normalize_advantage: true}
network: {actor_cells: [64, 64], critic_cells: [64, 64], shared_critic: false}
logger: {backend: csv, log_dir: runs, eval_interval_frames: 20480, eval_episodes: 16, eval_num_envs: 8}
checkpoint: {dir: runs/checkpoints/pathfollow_fast, interval_frames: 102400}
