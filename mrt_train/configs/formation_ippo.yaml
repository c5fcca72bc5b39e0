# IPPO on the formation (3 robots, the thesis's triangle; thesis sec. 3.5 trains one point
# follower and copies it to every robot instead, see mrt_train.marl.PerRobotPolicy). Not a thesis
# table: the thesis gives no multi-agent hyperparameters. PPO values follow table 3.7 where they
# apply (lr 0.001 -> 0.0005 for the larger batch, gamma 0.99) and TorchRL's multi-agent PPO
# tutorial otherwise (GAE 0.9 -> 0.95, clip 0.2, normalised advantages).
#   shared actor: MultiAgentMLP(share_params=True, centralized=False) -> Beta head (fig. 3.16)
#   decentralised critic: MultiAgentMLP(centralized=False), each robot values its own observation
experiment:
  name: formation_ippo
  algorithm: ippo
  source: "TorchRL multi-agent PPO tutorial; thesis table 3.7 for gamma, fig 3.16 for the Beta policy"
  seed: 0
env:
  id: mrt_envs/Formation-v0
  num_envs: 32
  obs_scale: [0.01, 1.0, 0.01, 0.01, 1.0, 0.01, 1.0]   # extended obs: mm -> dm, rad, mm -> dm, mm -> dm, rad, mm/s -> dm/s, rad/s
  kwargs:
    num_robots: 3
    obs_mode: extended      # what a Kanayama tracker needs: reference pose and motion in the robot frame
    max_steps: 600          # 60 s at 10 Hz, the env's default truncation
collector:
  frames_per_batch: 6144    # formation steps (worlds x steps) per PPO iteration
  total_frames: 3072000
  total_episodes: -1
buffer:
  capacity: 6144
  batch_size: 512
optim:
  lr: 0.0005
  max_grad_norm: 0.5
loss:
  gamma: 0.99
  lmbda: 0.95
  clip_epsilon: 0.2
  epochs: 8
  critic_coeff: 0.5
  entropy_coeff: 0.0
  loss_critic_type: l2
  normalize_advantage: true
  policy: beta              # beta (ScaledBeta) or tanh_normal
  critic_input: observations  # ignored by ippo (its critic always sees one robot)
network:
  actor_cells: [128, 128]
  critic_cells: [128, 128]
logger:
  backend: csv              # "" switches logging off
  log_dir: runs
  eval_interval_frames: 153600
  eval_episodes: 100
  eval_num_envs: 10
checkpoint:
  dir: runs/checkpoints/formation_ippo
  interval_frames: 614400
