# Thesis table 3.8, "The Hyperparameters of DDGP Approach for Motion Control Task" (verbatim):
#   Hyperparameter                              Setting Value  -> key
#   Episode number                              500            -> collector.total_episodes
#   Max step                                    400            -> env.kwargs.max_steps
#   Learning rate of policy network (α)         0.0005         -> optim.actor_lr
#   Learning rate of Q-function network (β)     0.001          -> optim.critic_lr
#   Discount factor (γ)                         0.99           -> loss.gamma
#   Tau (τ)                                     0.001          -> loss.tau
#   Memory capacity (K)                         10000          -> buffer.capacity
#   Minibatch (N)                               128            -> buffer.batch_size
# Not in the table: one gradient step per env step (algorithm 4), learning starts after one
# minibatch, Gaussian exploration noise (the thesis does not name its noise), widths of fig. 3.17
# chosen here.
experiment:
  name: pathfollow_ddpg_dist
  algorithm: ddpg
  source: "thesis table 3.8, algorithm 4, fig 3.17"
  seed: 0
env:
  id: mrt_envs/PathFollow-v0
  num_envs: 1
  kwargs:
    max_steps: 400
    disturbance: true          # chapter 4: trained in the environment with disturbance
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
  actor_lr: 0.0005
  critic_lr: 0.001
  updates_per_batch: 1
  max_grad_norm: null
loss:
  gamma: 0.99
  tau: 0.001
  loss_function: l2
exploration:
  noise: gaussian
  sigma_init: 0.2
  sigma_end: 0.05
  annealing_frames: 100000
network:
  actor_cells: [256, 256]
  critic_cells: [256, 256]
logger:
  backend: csv              # "" switches logging off
  log_dir: runs
  eval_interval_frames: 50000
  eval_episodes: 100   # thesis: models were evaluated over 100 episodes
  eval_num_envs: 1
checkpoint:
  dir: runs/checkpoints/pathfollow_ddpg_dist
  interval_frames: 50000
