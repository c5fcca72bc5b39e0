# Best point follower for this 2-core CPU (issue 10, part 2): DDPG (fig. 3.17; the thesis's best
# point follower, section 4.3) on the "extended" observation (the reference in the robot frame and
# its own motion: what a Kanayama tracker uses), a sharper reward than the env default
# (error_scale_mm 10: the step reward 1 - e / 10 mm crosses zero at 10 mm instead of 50 mm) and a
# shorter horizon (gamma 0.95: a tracking error is corrected within a few steps), and that reward
# shifted by -1 (env.reward_shift: -e / 10 mm per step, a cost). Unshifted, every step near the
# point earns up to +1, and the success that ends the episode (leader stopped, robot within 10 mm)
# forgoes the rest: the policy learned to hover 5-10 mm off the point once the leader slows down
# (seed 0, 570 CPU-s: mean error 1.23 mm on the model-selection evaluation, 7.07 mm at the last
# step); shifted, 0.35 mm and 0.44 mm (seed 0, the same budget; test figures in benchmarks/RESULTS.md
# "Trackers"). Not a thesis run.
# Tuned on the periodic held-out evaluation (seed 10_000, 32 episodes), never on the test seeds of
# benchmarks/trackers.py (900_000). Budget: collector.max_seconds 570 (wall clock of the training
# loop; <= 10 minutes on one torch thread, CPU seconds in runs/best/point_follower/provenance.json).
# The formation role is this policy on every robot (thesis 3.5).
experiment: {name: pointfollow_best, algorithm: ddpg, source: "tuned preset, 2-core CPU (issue 10)", seed: 0}
env:
  id: mrt_envs/PointFollow-v0
  num_envs: 4
  obs_scale: [0.01, 1.0, 0.01, 0.01, 1.0, 0.01, 1.0]   # mm -> dm, rad, mm -> dm, mm -> dm, rad, mm/s -> dm/s, rad/s
  kwargs: {max_steps: 400, obs_mode: extended, error_scale_mm: 10.0}
  reward_shift: -1.0
collector: {frames_per_batch: 64, total_frames: 1000000, learning_starts: 1000, max_seconds: 570}
buffer: {capacity: 200000, batch_size: 256}
optim: {lr: 0.001, updates_per_batch: 16}
loss: {gamma: 0.95, tau: 0.005, loss_function: l2}
exploration: {noise: gaussian, sigma_init: 0.2, sigma_end: 0.03, annealing_frames: 120000}
network: {actor_cells: [64, 64], critic_cells: [64, 64]}
logger: {backend: csv, log_dir: runs, eval_interval_frames: 20000, eval_episodes: 32, eval_num_envs: 8}
checkpoint: {dir: runs/checkpoints/pointfollow_best, interval_frames: 100000}
