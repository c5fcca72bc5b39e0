# Thesis table 3.6, "The Hyperparameters of PPO Approach for Path Planning" (verbatim):
#   hyperparameter          Setting Value  -> key
#   Episode number          10,000         -> collector.total_episodes
#   Max step                1,000          -> env.kwargs.max_steps
#   Learning rate (α)       0.001          -> optim.lr
#   Discount factor (γ)     0.99           -> loss.gamma
#   ϵ-clipped               0.1            -> loss.clip_epsilon
#   Number of Epoch (P)     30             -> loss.epochs
#   Memory capacity (K)     256            -> collector.frames_per_batch
#   Minibatch (N)           32             -> buffer.batch_size
# Not in the table: lmbda 0 (algorithm 3's one-step advantage r + γV(s') - V(s)), value-loss
# weight 2 (algorithm 3: L_tot = L_clip + 2 L(φ)), no entropy bonus, shared trunk (fig. 3.13)
# on ResNet50 (chapter 4: "PPO with Resnet50").
experiment:
  name: gridpath_ppo
  algorithm: ppo
  source: "thesis table 3.6, algorithm 3, fig 3.13"
  seed: 0
env:
  id: mrt_envs/GridPath-v0
  num_envs: 1
  kwargs:
    obs_mode: thesis
    max_steps: 1000
collector:
  frames_per_batch: 256
  total_frames: -1
  total_episodes: 10000
buffer:
  capacity: 256
  batch_size: 32
optim:
  lr: 0.001
  max_grad_norm: null
loss:
  gamma: 0.99
  lmbda: 0.0
  clip_epsilon: 0.1
  epochs: 30
  critic_coeff: 2.0
  entropy_coeff: 0.0
  loss_critic_type: l2
  normalize_advantage: false
network:
  encoder: resnet50
  preprocess: scale
  head_cells: [512, 256, 128, 64]
logger:
  backend: csv              # "" switches logging off
  log_dir: runs
  eval_interval_frames: 100000
  eval_episodes: 100   # thesis: models were evaluated over 100 episodes
  eval_num_envs: 1
checkpoint:
  dir: runs/checkpoints/gridpath_ppo
  interval_frames: 100000
