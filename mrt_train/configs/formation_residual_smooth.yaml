# formation_residual_preview (the residual IPPO correction on Kanayama, with a 4-step preview of the
# references) plus CAPS's temporal smoothness term on the actor (mrt_train.smoothness; Mysore et al.
# 2021): loss.smooth_temporal 0.1 x || pi(s_t) - pi(s_t+1) || beside the PPO objective, so the
# correction changes less from one step to the next (issue 10, part 2: the preview preset's commands
# chatter, about 2 mm of one-step oscillation in the line errors). The reward, the returns and the
# critic are those of formation_residual_preview.
# Chosen on 100 validation episodes (seed 10000; seed 0, 570 CPU-s each; RMS line error, command
# change a step |dv| / |dw|): formation_residual_preview 4.52 mm, 21.9 mm/s / 0.383 rad/s; with
# loss.smooth_temporal 0.05: 4.66, 15.1 / 0.171; 0.1 (this preset): 4.61, 12.0 / 0.166; 0.2: 5.10,
# 9.7 / 0.126; 1.0: 8.35, 6.4 / 0.107 (Kanayama's own 8.17, 6.3 / 0.107: no correction left). Seeds
# and the other smoothing tried (a low-pass filter on the correction, env.residual_smoothing; a cost
# on the command change in the reward): benchmarks/RESULTS.md, "Trackers", the formation's variants.
# The CAPS terms cost two more actor passes per minibatch: ~1.1M frames in the budget against ~1.3M.
# Budget: collector.max_cpu_seconds 570 (CPU seconds of the training process, one torch thread).
#   mrt-train experiment=formation_residual_smooth
experiment: {name: formation_residual_smooth, algorithm: ippo, source: "residual on Kanayama with a reference preview and CAPS temporal smoothness, 2-core CPU (issue 10)", seed: 0}
env:
  id: mrt_envs/Formation-v0
  num_envs: 32
  # extended obs: mm -> dm, rad, mm -> dm, mm -> dm, rad, mm/s -> dm/s, rad/s; the preview: mm -> dm
  obs_scale: [0.01, 1.0, 0.01, 0.01, 1.0, 0.01, 1.0, 0.01, 0.01, 0.01, 0.01, 0.01, 0.01, 0.01, 0.01]
  kwargs: {num_robots: 3, obs_mode: extended, max_steps: 600, error_scale_mm: 10.0, preview_steps: 4}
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
checkpoint: {dir: runs/checkpoints/formation_residual_smooth, interval_frames: 409600}
