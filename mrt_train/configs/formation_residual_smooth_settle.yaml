# Trained to settle on a stopped reference, as the mission's delivery asks (issue 10, part 2; the
# bundled point followers and the formation stopped short of their slots, or circled them, when the
# leader stood still: benchmarks/RESULTS.md, "Settling"): formation_residual_smooth with
# env.kwargs.hold_steps 100 (success only after the leader has stood 10 s, the robots within 10 mm
# then) and env.kwargs.settle_fraction 0.25 (a quarter of the episodes start on a stopped
# reference, each robot within 40 mm of it with a uniform heading; mrt_envs.core.drive.TrackConfig).
# The model selection's evaluation episodes are drawn the same way. Figures: benchmarks/RESULTS.md,
# "Trackers" (the thesis task) and "Settling".
# Budget: collector.max_cpu_seconds 570 (CPU seconds of the training process on one torch thread).
#   mrt-train experiment=formation_residual_smooth_settle
experiment: {name: formation_residual_smooth_settle, algorithm: ippo, source: "residual on Kanayama with a reference preview and CAPS temporal smoothness, 2-core CPU (issue 10)", seed: 0}
env:
  id: mrt_envs/Formation-v0
  num_envs: 32
  # extended obs: mm -> dm, rad, mm -> dm, mm -> dm, rad, mm/s -> dm/s, rad/s; the preview: mm -> dm
  obs_scale: [0.01, 1.0, 0.01, 0.01, 1.0, 0.01, 1.0, 0.01, 0.01, 0.01, 0.01, 0.01, 0.01, 0.01, 0.01]
  kwargs: {num_robots: 3, obs_mode: extended, max_steps: 600, error_scale_mm: 10.0, preview_steps: 4, hold_steps: 100, settle_fraction: 0.25}
  residual: kanayama
  residual_scale: 1.0
  reward_shift: -1.0
collector: {frames_per_batch: 4096, total_frames: 8000000, max_cpu_seconds: 570}
buffer: {capacity: 4096, batch_size: 256}
optim: {lr: 0.0005, max_grad_norm: 0.5}
loss: {gamma: 0.99, lmbda: 0.95, clip_epsilon: 0.2, epochs: 4, critic_coeff: 0.5, entropy_coeff: 0.0,
       loss_critic_type: l2, normalize_advantage: true, policy: beta, critic_input: observations,
       smooth_temporal: 0.1}
network: {actor_cells: [64, 64], critic_cells: [64, 64]}
logger: {backend: csv, log_dir: runs, eval_interval_frames: 81920, eval_episodes: 16, eval_num_envs: 8}
checkpoint: {dir: runs/checkpoints/formation_residual_smooth_settle, interval_frames: 409600}
