# Fast preset for the formation (3 robots, triangle) on a 2-core CPU: IPPO with shared
# parameters (one actor for all robots, MultiAgentMLP share_params=True, centralized=False), a
# decentralised critic (each robot its own observation), Beta policy (fig. 3.16), 16 batched worlds,
# GAE(0.95), normalised advantages, observation scaled mm -> dm. Not a thesis run (the thesis
# trains one point follower and copies it to every robot: mrt_train.marl.PerRobotPolicy).
experiment: {name: formation_ippo_fast, algorithm: ippo, source: "fast preset, 2-core CPU", seed: 0}
env:
  id: mrt_envs/Formation-v0
  num_envs: 16
  obs_scale: [0.01, 1.0, 0.01, 0.01, 1.0, 0.01, 1.0]   # extended obs: mm -> dm, rad, mm/s -> dm/s, rad/s
  kwargs: {num_robots: 3, obs_mode: extended, max_steps: 300}
collector: {frames_per_batch: 2048, total_frames: 81920}
buffer: {capacity: 2048, batch_size: 256}
optim: {lr: 0.0005, max_grad_norm: 0.5}
loss: {gamma: 0.99, lmbda: 0.95, clip_epsilon: 0.2, epochs: 4, critic_coeff: 0.5, entropy_coeff: 0.0,
       loss_critic_type: l2, normalize_advantage: true, policy: beta, critic_input: observations}
network: {actor_cells: [64, 64], critic_cells: [64, 64]}
logger: {backend: csv, log_dir: runs, eval_interval_frames: 20480, eval_episodes: 16, eval_num_envs: 8}
checkpoint: {dir: runs/checkpoints/formation_ippo_fast, interval_frames: 40960}
