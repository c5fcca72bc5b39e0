# Best point follower under disturbance for this 2-core CPU (issue 10, part 2): DDPG (fig. 3.17;
# the thesis's best point follower, section 4.3) on the "extended" observation (the reference in
# the robot frame and its own motion: what a Kanayama tracker uses), a sharper reward than the env default
# (error_scale_mm 10: the step reward 1 - e / 10 mm crosses zero at 10 mm instead of 50 mm) and a
# shorter horizon (gamma 0.95: a tracking error is corrected within a few steps). Not a thesis run.
# Tuned on the periodic held-out evaluation (seed 10_000, 32 episodes), never on the test seeds of
# benchmarks/trackers.py (900_000). Budget: collector.max_seconds 570 (wall clock of the training
# loop; <= 10 minutes on one torch thread, CPU seconds in runs/best/point_follower_dist/provenance.json).
# Trained and selected in the environment with disturbance (chapter 4). Two changes measured on the
# model-selection evaluation (seed 10000; seed 0, 570 CPU-s): the reward shifted by -1 as
# pointfollow_best's (env.reward_shift), and the observation's last_command (the (v, w) sent on the
# previous step, still in flight under the one-period actuation delay): 11.3 mm with the shift alone,
# 4.17 mm with both (Kanayama: 3.57 mm on the same episodes). The residual on Kanayama
# (pointfollow_residual_dist) is the better point follower under disturbance.
experiment: {name: pointfollow_best_dist, algorithm: ddpg, source: "tuned preset, 2-core CPU (issue 10)", seed: 0}
env:
  id: mrt_envs/PointFollow-v0
  num_envs: 4
  # mm -> dm, rad, mm -> dm, mm -> dm, rad, mm/s -> dm/s, rad/s; the last command: mm/s -> dm/s, rad/s
  obs_scale: [0.01, 1.0, 0.01, 0.01, 1.0, 0.01, 1.0, 0.01, 1.0]
  kwargs: {max_steps: 400, obs_mode: extended, error_scale_mm: 10.0, disturbance: true, last_command: true}
  reward_shift: -1.0
collector: {frames_per_batch: 64, total_frames: 1000000, learning_starts: 1000, max_seconds: 570}
buffer: {capacity: 200000, batch_size: 256}
optim: {lr: 0.001, updates_per_batch: 16}
loss: {gamma: 0.95, tau: 0.005, loss_function: l2}
exploration: {noise: gaussian, sigma_init: 0.2, sigma_end: 0.03, annealing_frames: 120000}
network: {actor_cells: [64, 64], critic_cells: [64, 64]}
logger: {backend: csv, log_dir: runs, eval_interval_frames: 20000, eval_episodes: 32, eval_num_envs: 8}
checkpoint: {dir: runs/checkpoints/pointfollow_best_dist, interval_frames: 100000}
