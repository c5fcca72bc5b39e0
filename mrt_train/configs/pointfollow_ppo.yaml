# Thesis table 3.7, "The Hyperparameters of PPO Approach for Motion Control Task" (verbatim):
#   hyperparameter          Setting Value  -> key
#   Episode number          500            -> collector.total_episodes
#   Max step                400            -> env.kwargs.max_steps
#   Learning rate (α)       0.001          -> optim.lr
#   Discount factor (γ)     0.99           -> loss.gamma
#   ϵ-clipped               0.1            -> loss.clip_epsilon
#   Number of Epoch (P)     20             -> loss.epochs
#   Memory capacity (K)     1024           -> collector.frames_per_batch
#   Minibatch (N)           128            -> buffer.batch_size
# Not in the table: lmbda 0 and value-loss weight 2 (algorithm 3), no entropy bonus; Beta
# policy on the action box with a separate value branch (fig. 3.16). MLP widths are this
# project's choice (fig. 3.16 gives the structure).
experiment:
  name: pointfollow_ppo
  algorithm: ppo
  source: "thesis table 3.7, algorithm 3, fig 3.16"
  seed: 0
env:
  id: mrt_envs/PointFollow-v0
  num_envs: 1
  kwargs:
    max_steps: 400
collector:
  frames_per_batch: 1024
  total_frames: -1
  total_episodes: 500
buffer:
  capacity: 1024
  batch_size: 128
optim:
  lr: 0.001
  max_grad_norm: null
loss:
  gamma: 0.99
  lmbda: 0.0
  clip_epsilon: 0.1
  epochs: 20
  critic_coeff: 2.0
  entropy_coeff: 0.0
  loss_critic_type: l2
  normalize_advantage: false
network:
  actor_cells: [128, 128]
  critic_cells: [128, 128]
  shared_critic: false
logger:
  backend: csv              # "" switches logging off
  log_dir: runs
  eval_interval_frames: 50000
  eval_episodes: 100   # thesis: models were evaluated over 100 episodes
  eval_num_envs: 1
checkpoint:
  dir: runs/checkpoints/pointfollow_ppo
  interval_frames: 50000
