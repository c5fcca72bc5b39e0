# Trained to settle on a stopped reference, as the mission's delivery asks (issue 10, part 2; the
# bundled point followers and the formation stopped short of their slots, or circled them, when the
# leader stood still: benchmarks/RESULTS.md, "Settling"): pointfollow_residual with
# env.kwargs.hold_steps 100 (success only after the leader has stood 10 s, the robots within 10 mm
# then) and env.kwargs.settle_fraction 0.25 (a quarter of the episodes start on a stopped
# reference, each robot within 40 mm of it with a uniform heading; mrt_envs.core.drive.TrackConfig).
# The model selection's evaluation episodes are drawn the same way. Figures: benchmarks/RESULTS.md,
# "Trackers" (the thesis task) and "Settling".
# Budget: collector.max_cpu_seconds 570 (CPU seconds of the training process on one torch thread).
#   mrt-train experiment=pointfollow_residual_settle
experiment: {name: pointfollow_residual_settle, algorithm: ddpg, source: "residual on Kanayama, 2-core CPU (issue 10)", seed: 0}
env:
  id: mrt_envs/PointFollow-v0
  num_envs: 4
  obs_scale: [0.01, 1.0, 0.01, 0.01, 1.0, 0.01, 1.0]   # mm -> dm, rad, mm -> dm, mm -> dm, rad, mm/s -> dm/s, rad/s
  kwargs: {max_steps: 400, obs_mode: extended, error_scale_mm: 10.0, hold_steps: 100, settle_fraction: 0.25}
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
checkpoint: {dir: runs/checkpoints/pointfollow_residual_settle, interval_frames: 100000}
