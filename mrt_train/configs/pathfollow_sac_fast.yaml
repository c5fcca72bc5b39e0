# A fast SAC path follower for this 2-core CPU (issue 10, part 5: SB3's SAC side by side): SAC v2
# (twin Q with soft-updated targets, learned temperature; Haarnoja et al. 2018, "SAC: algorithms and
# applications") instead of the thesis's algorithm 5, small networks, 8 envs collected as one batch
# and 16 gradient steps per 64 frames (a replay ratio of 1/4), on the "extended" observation of
# pathfollow_best with its training-only cross-track term. Not a thesis run (pathfollow_sac is).
#   mrt-train experiment=pathfollow_sac_fast
#   .venv/bin/python benchmarks/peers.py --parts pathfollow --ours-sac pathfollow_sac_fast
experiment: {name: pathfollow_sac_fast, algorithm: sac, source: "tuned preset, 2-core CPU (issue 10)", seed: 0}
env:
  id: mrt_envs/PathFollow-v0
  num_envs: 8
  obs_scale: [0.01, 1.0, 0.01, 0.01, 0.01, 1.0, 1.0]   # mm -> dm, rad, mm -> dm, mm -> dm, mm -> dm, rad, flag
  kwargs: {max_steps: 400, obs_mode: extended, cross_track_weight: 0.3}
collector: {frames_per_batch: 64, total_frames: 1000000, learning_starts: 1024, max_seconds: 570}
buffer: {capacity: 200000, batch_size: 256}
optim: {lr: 0.001, actor_lr: 0.001, critic_lr: 0.001, updates_per_batch: 16}
loss: {gamma: 0.99, tau: 0.005, version: 2, loss_function: l2, alpha_init: 0.2, fixed_alpha: false}
network: {actor_cells: [64, 64], critic_cells: [64, 64]}
logger: {backend: csv, log_dir: runs, eval_interval_frames: 20000, eval_episodes: 32, eval_num_envs: 16}
checkpoint: {dir: runs/checkpoints/pathfollow_sac_fast, interval_frames: 100000}
