# Best formation controller for this 2-core CPU (issue 10, part 2): IPPO with shared parameters
# (one actor for all robots, MultiAgentMLP share_params=True, centralized=False), each robot's
# critic on its own observation, Beta policy (fig. 3.16), on the 3-robot triangle with the
# "extended" observation, 32 batched worlds, GAE(0.95), normalised advantages and a sharper reward
# than the env default (error_scale_mm 10: the step reward 1 - e / 10 mm crosses zero at 10 mm).
# Not a thesis run (the thesis copies one point follower to every robot; on these episodes the
# PointFollow policy lags the offset references, whose motion differs from the leader's).
# Tuned on the periodic held-out evaluation (seed 10_000) and benchmarks/trackers.py --seed 10000,
# never on its test seed 900_000. Budget: collector.max_seconds 570 (<= 10 minutes on one torch
# thread; CPU seconds in runs/best/formation/provenance.json).
experiment: {name: formation_best, algorithm: ippo, source: "tuned preset, 2-core CPU (issue 10)", seed: 0}
env:
  id: mrt_envs/Formation-v0
  num_envs: 32
  obs_scale: [0.01, 1.0, 0.01, 0.01, 1.0, 0.01, 1.0]   # extended obs: mm -> dm, rad, mm -> dm, mm -> dm, rad, mm/s -> dm/s, rad/s
  kwargs: {num_robots: 3, obs_mode: extended, max_steps: 600, error_scale_mm: 10.0}
collector: {frames_per_batch: 4096, total_frames: 8000000, max_seconds: 570}
buffer: {capacity: 4096, batch_size: 256}
optim: {lr: 0.0005, max_grad_norm: 0.5}
loss: {gamma: 0.99, lmbda: 0.95, clip_epsilon: 0.2, epochs: 4, critic_coeff: 0.5, entropy_coeff: 0.0,
       loss_critic_type: l2, normalize_advantage: true, policy: beta, critic_input: observations}
network: {actor_cells: [64, 64], critic_cells: [64, 64]}
logger: {backend: csv, log_dir: runs, eval_interval_frames: 81920, eval_episodes: 16, eval_num_envs: 8}
checkpoint: {dir: runs/checkpoints/formation_best, interval_frames: 409600}
