# A residual point follower under disturbance (issue 10, part 2): DDPG learns a correction on top of
# the Kanayama tracker (mrt_train.residual: the env's action is Kanayama's + 0.25 x the policy's, in
# the normalised box, i.e. at most +-50 mm/s and +-0.5 rad/s added); the actor starts at zero, so
# the first policy is Kanayama alone. Otherwise pointfollow_best_dist's settings. Not a thesis run.
# last_command: the observation ends with the (v, w) sent on the previous step, which the disturbance's
# one-period actuation delay has not applied yet (mrt_envs TrackCore): without it the task is not
# Markov for a memoryless policy, and the correction got worse than Kanayama as it learned (model
# selection, seed 10000: 3.57 mm with zero correction, then 4.15-4.40 mm); with it, 3.43 mm at 80k
# frames (seed 0, 570 CPU-s). Test figures in benchmarks/RESULTS.md "Trackers".
# Budget: collector.max_cpu_seconds 570 (CPU seconds of the training process on one torch thread:
# <= 10 minutes whatever else runs on the machine).
#   mrt-train experiment=pointfollow_residual_dist
experiment: {name: pointfollow_residual_dist, algorithm: ddpg, source: "residual on Kanayama, 2-core CPU (issue 10)", seed: 0}
env:
  id: mrt_envs/PointFollow-v0
  num_envs: 4
  # mm -> dm, rad, mm -> dm, mm -> dm, rad, mm/s -> dm/s, rad/s; the last command: mm/s -> dm/s, rad/s
  obs_scale: [0.01, 1.0, 0.01, 0.01, 1.0, 0.01, 1.0, 0.01, 1.0]
  kwargs: {max_steps: 400, obs_mode: extended, error_scale_mm: 10.0, disturbance: true, last_command: true}
  residual: kanayama
  residual_scale: 0.25
collector: {frames_per_batch: 64, total_frames: 1000000, learning_starts: 1000, max_cpu_seconds: 570}
buffer: {capacity: 200000, batch_size: 256}
optim: {lr: 0.001, actor_lr: 0.0001, updates_per_batch: 16, actor_burn_in_updates: 5000}   # critic burn-in: 20k frames
loss: {gamma: 0.95, tau: 0.005, loss_function: l2}
exploration: {noise: gaussian, sigma_init: 0.2, sigma_end: 0.03, annealing_frames: 120000}
network: {actor_cells: [64, 64], critic_cells: [64, 64]}
logger: {backend: csv, log_dir: runs, eval_interval_frames: 20000, eval_episodes: 32, eval_num_envs: 8}
checkpoint: {dir: runs/checkpoints/pointfollow_residual_dist, interval_frames: 100000}
