# Best path follower for this 2-core CPU (issue 10, part 2): PPO with the Beta policy (fig. 3.16;
# the thesis's best path follower without disturbance, table 4.4) on the "extended" observation
# (the current waypoint in the robot frame, the one after it, the last-waypoint flag: what pure
# pursuit uses), 16 batched envs, GAE(0.95), normalised advantages, and a cross-track term in the
# reward (cross_track_weight 0.3 per mm of distance to the reference path: the env's default
# reward only pulls toward the next waypoint, so corners get cut). Not a thesis run. Tuned on the
# periodic held-out evaluation (seed 10_000) and on benchmarks/trackers.py --seed 10000, never on
# its test seed 900_000. Budget: collector.max_seconds 570 (<= 10 minutes on one torch thread; CPU
# seconds in runs/best/path_follower/provenance.json).
experiment: {name: pathfollow_best, algorithm: ppo, source: "tuned preset, 2-core CPU (issue 10)", seed: 0}
env:
  id: mrt_envs/PathFollow-v0
  num_envs: 16
  obs_scale: [0.01, 1.0, 0.01, 0.01, 0.01, 1.0, 1.0]   # mm -> dm, rad, mm -> dm, mm -> dm, mm -> dm, rad, flag
  kwargs: {max_steps: 400, obs_mode: extended, cross_track_weight: 0.3}
  # -1 per step (env.reward_shift), as pointfollow_best: standing still costs. Unshifted, seed 1 learned
  # to stop 94 mm before the goal in every episode (success 0 on all its periodic evaluations); shifted,
  # seed 1 succeeded from 82k frames on, and seed 0's model-selection evaluation (seed 10000, 32
  # episodes) went from 1.12 mm cross-track to 0.86 mm, success 1.0 both (570 CPU-s each)
  reward_shift: -1.0
collector: {frames_per_batch: 4096, total_frames: 4000000, max_seconds: 570}
buffer: {capacity: 4096, batch_size: 256}
optim: {lr: 0.001, max_grad_norm: 0.5}
loss: {gamma: 0.99, lmbda: 0.95, clip_epsilon: 0.2, epochs: 5, critic_coeff: 0.5, entropy_coeff: 0.0, loss_critic_type: l2, normalize_advantage: true}
network: {actor_cells: [64, 64], critic_cells: [64, 64], shared_critic: false}
logger: {backend: csv, log_dir: runs, eval_interval_frames: 81920, eval_episodes: 32, eval_num_envs: 16}
checkpoint: {dir: runs/checkpoints/pathfollow_best, interval_frames: 409600}
