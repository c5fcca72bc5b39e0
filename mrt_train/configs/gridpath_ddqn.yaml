# Thesis table 3.5, "The Hyperparameters of DDQN Approach for Path Planning" (verbatim):
#   hyperparameter                  Setting Value  -> key
#   Episode number                  10,000         -> collector.total_episodes
#   Max step                        1,000          -> env.kwargs.max_steps
#   Learning rate (α)               0.001          -> optim.lr
#   Discount factor (γ)             0.99           -> loss.gamma
#   ϵ-start                         1.0            -> exploration.eps_start
#   ϵ-min                           0.01           -> exploration.eps_min
#   ϵ-decay                         0.99999        -> exploration.eps_decay
#   Memory capacity (K)             5000           -> buffer.capacity
#   Minibatch (N)                   16             -> buffer.batch_size
#   Target Q_θ' update period       2,000          -> loss.target_update_period
# Not in the table (this project's reading of the thesis text): one gradient step per env step
# (algorithms 1, 2), learning starts after one minibatch, MSE loss, no gradient clipping.
# The multiplicative epsilon decay is reproduced as a linear anneal over the same number of
# steps (config.eps_annealing_steps: 460,515 steps from 1.0 to 0.01).
experiment:
  name: gridpath_ddqn
  algorithm: dqn
  source: "thesis table 3.5, algorithm 2, fig 3.12"
  seed: 0
env:
  id: mrt_envs/GridPath-v0
  num_envs: 1
  kwargs:
    obs_mode: thesis          # 4x172x300 input of figs 3.8-3.12
    max_steps: 1000
collector:
  frames_per_batch: 1
  total_frames: -1
  total_episodes: 10000
  learning_starts: 16
buffer:
  capacity: 5000
  batch_size: 16
optim:
  lr: 0.001
  updates_per_batch: 1
  max_grad_norm: null
loss:
  gamma: 0.99
  loss_function: l2
  double_dqn: true
  delay_value: true
  target_update_period: 2000   # table 3.5 "Target Q_θ' update period" (gradient steps)
exploration:
  eps_start: 1.0
  eps_min: 0.01
  eps_decay: 0.99999
network:
  encoder: resnet50
  preprocess: scale         # the thesis feeds the label map itself
  head_cells: [512, 256, 128, 64]   # four FC+ReLU layers before the linear Q layer
demo:
  ratio: 0.0
  margin_loss: false
logger:
  backend: csv              # "" switches logging off
  log_dir: runs
  eval_interval_frames: 100000
  eval_episodes: 100   # thesis: models were evaluated over 100 episodes
  eval_num_envs: 1
checkpoint:
  dir: runs/checkpoints/gridpath_ddqn
  interval_frames: 100000
