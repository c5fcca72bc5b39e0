# pointfollow_residual (DDPG's correction on top of Kanayama, no disturbance) plus CAPS's temporal
# smoothness term on the actor (mrt_train.smoothness; Mysore et al. 2021, arXiv:2012.06644):
# loss.smooth_temporal 0.1 x || mu(s_t) - mu(s_t+1) || beside DDPG's actor loss, so the correction
# changes less from one step to the next (issue 10, part 2: the preset turned 0.32 rad/s a step
# against Kanayama's 0.06). Reward, critic and targets unchanged. Not a thesis run.
# Chosen on 100 validation episodes (benchmarks/trackers.py --seed 10000 --variant; 570 CPU-s each;
# distance to the reference, command change a step |dv| / |dw|): benchmarks/RESULTS.md, "Trackers",
# PointFollow, the variants table (seeds 0-2 of this preset beside pointfollow_residual's seed 0).
# Not the bundled point follower: its seed 0 failed mission seed 0's formation phase (one robot
# stood 11 mm beside its stopped slot, crept away and came back, until the limit; the bundle's
# 3-mission check). Like every point follower trained before TrackConfig.hold_steps existed, it does
# not settle on a stopped reference (benchmarks/RESULTS.md, "Settling": 37 of 100 test episodes);
# the role's preset is pointfollow_residual_settle.
# Budget: collector.max_cpu_seconds 570 (CPU seconds of the training process on one torch thread).
#   mrt-train experiment=pointfollow_residual_smooth
experiment: {name: pointfollow_residual_smooth, algorithm: ddpg, source: "residual on Kanayama with CAPS temporal smoothness, 2-core CPU (issue 10)", seed: 0}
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
# CAPS's temporal term on the deterministic actor (nothing during optim.actor_burn_in_updates)
loss: {gamma: 0.95, tau: 0.005, loss_function: l2, smooth_temporal: 0.1}
exploration: {noise: gaussian, sigma_init: 0.2, sigma_end: 0.03, annealing_frames: 120000}
network: {actor_cells: [64, 64], critic_cells: [64, 64]}
logger: {backend: csv, log_dir: runs, eval_interval_frames: 20000, eval_episodes: 32, eval_num_envs: 8}
checkpoint: {dir: runs/checkpoints/pointfollow_residual_smooth, interval_frames: 100000}
