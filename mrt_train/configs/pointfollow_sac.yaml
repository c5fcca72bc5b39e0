# Thesis table 3.9, "The Hyperparameters of SAC Approach for Motion Control Task" (verbatim):
#   Hyperparameter                              Setting Value  -> key
#   Episode number                              500            -> collector.total_episodes
#   Max step                                    400            -> env.kwargs.max_steps
#   Learning rate of policy network (α)         0.001          -> optim.actor_lr
#   Learning rate of Q-function network (β)     0.001          -> optim.critic_lr
#   Discount factor (γ)                         0.99           -> loss.gamma
#   Tau (τ)                                     0.001          -> loss.tau
#   Memory capacity (K)                         10000          -> buffer.capacity
#   Minibatch (N)                               128            -> buffer.batch_size
# Not in the table: SAC v1 with V and target V (algorithm 5), fixed temperature 1 (algorithm 5
# has no temperature), one gradient step per env step; fig. 3.18: policy of five FC layers
# (four hidden + mean/std heads), Q and V of six FC layers (five hidden + output).
experiment:
  name: pointfollow_sac
  algorithm: sac
  source: "thesis table 3.9, algorithm 5, fig 3.18"
  seed: 0
env:
  id: mrt_envs/PointFollow-v0
  num_envs: 1
  kwargs:
    max_steps: 400
collector:
  frames_per_batch: 1
  total_frames: -1
  total_episodes: 500
  learning_starts: 128
buffer:
  capacity: 10000
  batch_size: 128
optim:
  lr: 0.001
  actor_lr: 0.001
  critic_lr: 0.001
  updates_per_batch: 1
  max_grad_norm: null
loss:
  gamma: 0.99
  tau: 0.001
  version: 1
  loss_function: l2
  alpha_init: 1.0
  fixed_alpha: true
network:
  actor_cells: [256, 256, 256, 256]
  critic_cells: [256, 256, 256, 256, 256]
logger:
  backend: csv              # "" switches logging off
  log_dir: runs
  eval_interval_frames: 50000
  eval_episodes: 100   # thesis: models were evaluated over 100 episodes
  eval_num_envs: 1
checkpoint:
  dir: runs/checkpoints/pointfollow_sac
  interval_frames: 50000
