# pointfollow_residual_dist (DDPG's correction on top of Kanayama under the disturbance, the last
# command in the observation) plus CAPS's temporal smoothness term on the actor (mrt_train.smoothness;
# Mysore et al. 2021, arXiv:2012.06644): loss.smooth_temporal 0.1 x || mu(s_t) - mu(s_t+1) || beside
# DDPG's actor loss, so the correction changes less from one step to the next (issue 10, part 2: the
# preset's commands changed 28 mm/s a step against Kanayama's 5). Reward, critic and targets unchanged.
# Chosen on 100 validation episodes (seed 10000; 570 CPU-s each; mean distance to the reference,
# command change a step |dv| / |dw|): pointfollow_residual_dist seed 0 3.47 mm, 28.4 mm/s / 0.286
# rad/s; with loss.smooth_temporal 0.1 (this preset) seeds 0 / 1 / 2: 3.03 / 3.05 / 3.11 mm, mean
# 12.7 mm/s / 0.210; 0.3 (seed 0): 3.48 mm, 7.5 / 0.218 (Kanayama 3.88 mm, 5.3 / 0.203).
# Test figures: benchmarks/RESULTS.md, "Trackers", PointFollow + disturbance.
# Budget: collector.max_cpu_seconds 570 (CPU seconds of the training process on one torch thread).
#   mrt-train experiment=pointfollow_residual_dist_smooth
experiment: {name: pointfollow_residual_dist_smooth, algorithm: ddpg, source: "residual on Kanayama with CAPS temporal smoothness, 2-core CPU (issue 10)", seed: 0}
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
# CAPS's temporal term on the deterministic actor (nothing during optim.actor_burn_in_updates)
loss: {gamma: 0.95, tau: 0.005, loss_function: l2, smooth_temporal: 0.1}
exploration: {noise: gaussian, sigma_init: 0.2, sigma_end: 0.03, annealing_frames: 120000}
network: {actor_cells: [64, 64], critic_cells: [64, 64]}
logger: {backend: csv, log_dir: runs, eval_interval_frames: 20000, eval_episodes: 32, eval_num_envs: 8}
checkpoint: {dir: runs/checkpoints/pointfollow_residual_dist_smooth, interval_frames: 100000}
