# Fast preset for PointFollow on a 2-core CPU: DDPG (fig. 3.17; the thesis's best point follower,
# section 4.3), 4 batched envs, 16 gradient steps per 64 frames, tau 0.005, Gaussian noise
# annealed over the run, observation scaled mm -> dm. Not a thesis run. Measured: deterministic
# eval return about -114 -> 193 with total_frames=annealing_frames=10000 (~17 s).
experiment: {name: pointfollow_fast, algorithm: ddpg, source: "fast preset, 2-core CPU", seed: 0}
env:
  id: mrt_envs/PointFollow-v0
  num_envs: 4
  obs_scale: [0.01, 1.0]     # [distance mm -> dm, heading rad]
  kwargs: {max_steps: 400}
collector: {frames_per_batch: 64, total_frames: 50048, learning_starts: 1000}
buffer: {capacity: 100000, batch_size: 256}
optim: {lr: 0.001, updates_per_batch: 16}
loss: {gamma: 0.99, tau: 0.005, loss_function: l2}
exploration: {noise: gaussian, sigma_init: 0.3, sigma_end: 0.05, annealing_frames: 50000}
network: {actor_cells: [64, 64], critic_cells: [64, 64]}
logger: {backend: csv, log_dir: runs, eval_interval_frames: 10000, eval_episodes: 16, eval_num_envs: 8}
checkpoint: {dir: runs/checkpoints/pointfollow_fast, interval_frames: 25024}
