# Stand-in task (gymnasium Pendulum-v1) for PPO with the Beta policy of fig. 3.16.
experiment: {name: pendulum_ppo_beta, algorithm: ppo, source: "stand-in, tuned for a 2-core CPU", seed: 0}
env: {id: Pendulum-v1, num_envs: 4}
collector: {frames_per_batch: 1024, total_frames: 20480}
buffer: {capacity: 1024, batch_size: 64}
optim: {lr: 0.001, max_grad_norm: 0.5}
loss: {gamma: 0.9, lmbda: 0.95, clip_epsilon: 0.2, epochs: 10, critic_coeff: 0.5, entropy_coeff: 0.0, normalize_advantage: true}
network: {actor_cells: [64, 64], critic_cells: [64, 64]}
logger: {backend: "", eval_episodes: 4, eval_num_envs: 4}
eval: {final_episodes: 0}   # stand-in: the end-of-run eval uses logger.eval_episodes
