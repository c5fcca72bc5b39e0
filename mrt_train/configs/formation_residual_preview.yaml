# A residual formation controller with a preview of the references (issue 10, part 2): IPPO (shared
# Beta actor) learns each robot's correction on top of the Kanayama tracker (mrt_train.residual: the
# env's action is Kanayama's + 1.0 x the policy's in the normalised box, clamped to it), and each
# robot sees where its reference will be after each of the next 4 steps (env kwarg preview_steps:
# the virtual leader is the mission's own PID, so its coming motion is known; in the mission the
# sequencer builds the same preview for the deployed policy). Without the preview the observation's
# reference motion is the leader's last twist, one step late at the start of every turn, where
# the formation's line errors peak (benchmarks/results/formation_errors.png).
# Chosen on 100 validation episodes (seed 10000; seed 0, 570 CPU-s each; RMS line error, mean of
# the per-episode max |line error|): Kanayama 8.17 / 37.3 mm; formation_residual (no preview,
# correction 0.25) 7.74 / 39.8; + preview 4: 7.38 / 36.7; + correction 0.5: 6.52 / 34.3; this
# preset (correction 1.0) 4.52 / 25.8. Each variant retrained by mrt-train experiment=PRESET [OVERRIDE]
# and scored by `benchmarks/trackers.py --variant formation=CKPT --seed 10000`: benchmarks/RESULTS.md,
# "Trackers", the formation's variants table (with command_change_cost 0.2 / 0.5: smoother, less accurate).
# Its commands chatter (23.1 mm/s of command change a step over seeds 0-2, Kanayama's 6.3): the formation
# role's preset is now formation_residual_smooth, this one plus CAPS's smoothness term on the actor.
# Budget: collector.max_cpu_seconds 570 (CPU seconds of the training process, one torch thread).
#   mrt-train experiment=formation_residual_preview
experiment: {name: formation_residual_preview, algorithm: ippo, source: "residual on Kanayama with a reference preview, 2-core CPU (issue 10)", seed: 0}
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
       loss_critic_type: l2, normalize_advantage: true, policy: beta, critic_input: observations}
network: {actor_cells: [64, 64], critic_cells: [64, 64]}
logger: {backend: csv, log_dir: runs, eval_interval_frames: 81920, eval_episodes: 16, eval_num_envs: 8}
checkpoint: {dir: runs/checkpoints/formation_residual_preview, interval_frames: 409600}
