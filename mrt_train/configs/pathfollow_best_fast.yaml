# pathfollow_best on a short clock (issue 10, part 5: time to quality against SB3's PPO at 90 s):
# the same task, observation, reward shaping and shift, PPO-Beta losses, network and batch, with 64
# batched envs instead of 16 (4096 frames per batch: 64 steps of each env, not 256). Chosen by
# benchmarks/fast_ablation.py --task pathfollow on validation episodes (seed 765000; not the peers'
# test seed 760000, not trackers.py's 900000 or 10000; RESULTS.md "Fast PathFollow PPO preset"),
# where it reached success 0.95 in 15 / 15 / 11 CPU-s (seeds 0-2) against 16 envs' 61 / 21 / 66,
# at 1.8x their frames per CPU-second. Over 570 CPU-s it is no more accurate than pathfollow_best.
# Not a thesis run, not the bundled path follower (that is pathfollow_best's 570-s run).
# benchmarks/peers.py sets it beside SB3's PPO (its default --ours-ppo).
experiment: {name: pathfollow_best_fast, algorithm: ppo, source: "tuned preset, 2-core CPU (issue 10, part 5)", seed: 0}
env:
  id: mrt_envs/PathFollow-v0
  num_envs: 64
  obs_scale: [0.01, 1.0, 0.01, 0.01, 0.01, 1.0, 1.0]   # mm -> dm, rad, mm -> dm, mm -> dm, mm -> dm, rad, flag
  kwargs: {max_steps: 400, obs_mode: extended, cross_track_weight: 0.3}
  reward_shift: -1.0   # as pathfollow_best: standing still costs
collector: {frames_per_batch: 4096, total_frames: 4000000, max_seconds: 90}
buffer: {capacity: 4096, batch_size: 256}
optim: {lr: 0.001, max_grad_norm: 0.5}
loss: {gamma: 0.99, lmbda: 0.95, clip_epsilon: 0.2, epochs: 5, critic_coeff: 0.5, entropy_coeff: 0.0, loss_critic_type: l2, normalize_advantage: true}
network: {actor_cells: [64, 64], critic_cells: [64, 64], shared_critic: false}
logger: {backend: csv, log_dir: runs, eval_interval_frames: 81920, eval_episodes: 32, eval_num_envs: 16}
checkpoint: {dir: runs/checkpoints/pathfollow_best_fast, interval_frames: 409600}
