# Stand-in task (gymnasium Pendulum-v1) for SAC (fig. 3.18 networks); loss.version=1 gives the
# thesis's algorithm 5 (with V and target V).
experiment: {name: pendulum_sac, algorithm: sac, source: "stand-in, tuned for a 2-core CPU", seed: 0}
env: {id: Pendulum-v1, num_envs: 1}
collector: {frames_per_batch: 50, total_frames: 4000, learning_starts: 500}
buffer: {capacity: 20000, batch_size: 128}
optim: {lr: 0.001, actor_lr: 0.001, critic_lr: 0.001, updates_per_batch: 30}
loss: {gamma: 0.99, tau: 0.005, version: 2}
network: {actor_cells: [64, 64], critic_cells: [64, 64]}
logger: {backend: "", eval_episodes: 4}
eval: {final_episodes: 0}   # stand-in: the end-of-run eval uses logger.eval_episodes
