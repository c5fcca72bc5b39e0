# A residual formation controller (issue 10, part 2): IPPO (shared Beta actor) learns each robot's
# correction on top of the Kanayama tracker (mrt_train.residual: the env's action is Kanayama's +
# 0.25 x the policy's in the normalised box, at most +-50 mm/s and +-0.5 rad/s); the actor starts
# at zero (the Beta's mean in the middle: Kanayama alone). Otherwise formation_best's settings.
# Budget: collector.max_cpu_seconds 570 (CPU seconds of the training process, one torch thread).
#   mrt-train experiment=formation_residual
experiment: {name: formation_residual, algorithm: ippo, source: "residual on Kanayama, 2-core CPU (issue 10)", seed: 0}
env:
  id: mrt_envs/Formation-v0
  num_envs: 32
  obs_scale: [0.01, 1.0, 0.01, 0.01, 1.0, 0.01, 1.0]   # extended obs: mm -> dm, rad, mm -> dm, mm -> dm, rad, mm/s -> dm/s, rad/s
  kwargs: {num_robots: 3, obs_mode: extended, max_steps: 600, error_scale_mm: 10.0}
  residual: kanayama
  residual_scale: 0.25
  # the step reward 1 - e / 10 mm made a cost, as pointfollow_best's (the success ending is never a
  # loss of reward to come): model-selection line error 3.16 mm against 3.31 mm unshifted (seed 0,
  # 570 CPU-s each; seed 10000, 16 episodes)
  reward_shift: -1.0
collector: {frames_per_batch: 4096, total_frames: 8000000, max_cpu_seconds: 570}
buffer: {capacity: 4096, batch_size: 256}
optim: {lr: 0.0005, max_grad_norm: 0.5}
loss: {gamma: 0.99, lmbda: 0.95, clip_epsilon: 0.2, epochs: 4, critic_coeff: 0.5, entropy_coeff: 0.0,
       loss_critic_type: l2, normalize_advantage: true, policy: beta, critic_input: observations}
network: {actor_cells: [64, 64], critic_cells: [64, 64]}
logger: {backend: csv, log_dir: runs, eval_interval_frames: 81920, eval_episodes: 16, eval_num_envs: 8}
checkpoint: {dir: runs/checkpoints/formation_residual, interval_frames: 409600}
