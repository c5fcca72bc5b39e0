# A residual point follower without disturbance (issue 10, part 2): DDPG learns a correction on top
# of the Kanayama tracker (mrt_train.residual: the env's action is Kanayama's + 0.25 x the policy's,
# in the normalised box, i.e. at most +-50 mm/s and +-0.5 rad/s added); the actor starts at zero, so
# the first policy, and the first periodic evaluation model selection can keep, is Kanayama alone.
# pointfollow_residual_dist's settings without the disturbance (and without its last_command: with
# no actuation delay the command sent is applied at once), with pointfollow_best's reward shift
# (env.reward_shift -1: standing still on the point is never a loss of reward to come).
# Tried because pointfollow_best is not robust across seeds (benchmarks/RESULTS.md "Trackers").
# Budget: collector.max_cpu_seconds 570 (CPU seconds of the training process on one torch thread).
#   mrt-train experiment=pointfollow_residual
experiment: {name: pointfollow_residual, algorithm: ddpg, source: "residual on Kanayama, 2-core CPU (issue 10)", seed: 0}
env:
  id: mrt_envs/PointFollow-v0
  num_envs: 4
  obs_scale: [0.01, 1.0, 0.01, 0.01, 1.0, 0.01, 1.0]   # mm -> dm, rad, mm -> dm, mm -> dm, rad, mm/s -> dm/s, rad/s
  kwargs: {max_steps: 400, obs_mode: extended, error_scale_mm: 10.0}
  residual: kanayama
  residual_scale: 0.25
  reward_shift: -1.0
collector: {frames_per_batch: 64, total_frames: 1000000, learning_starts: 1000, max_cpu_seconds: 570}
buffer: {capacity: 200000, batch_size: 256}
optim: {lr: 0.001, actor_lr: 0.0001, updates_per_batch: 16, actor_burn_in_updates: 5000}   # critic burn-in: 20k frames
loss: {gamma: 0.95, tau: 0.005, loss_function: l2}
exploration: {noise: gaussian, sigma_init: 0.2, sigma_end: 0.03, annealing_frames: 120000}
network: {actor_cells: [64, 64], critic_cells: [64, 64]}
logger: {backend: csv, log_dir: runs, eval_interval_frames: 20000, eval_episodes: 32, eval_num_envs: 8}
checkpoint: {dir: runs/checkpoints/pointfollow_residual, interval_frames: 100000}
