# Stand-in task (gymnasium CartPole-v1) for the DQN/DDQN pipeline: the learning test and
# the smoke test of tests/test_train_dqn.py run it. Not a thesis experiment.
experiment: {name: cartpole_ddqn, algorithm: dqn, source: "stand-in, tuned for a 2-core CPU", seed: 0}
env: {id: CartPole-v1, num_envs: 1}
collector: {frames_per_batch: 10, total_frames: 12000, learning_starts: 500}
buffer: {capacity: 10000, batch_size: 64}
optim: {lr: 0.001, updates_per_batch: 5}
loss: {gamma: 0.99, double_dqn: true, delay_value: true, target_update_period: 200}
exploration: {eps_start: 1.0, eps_min: 0.05, eps_decay: 0.9995}
network: {head_cells: [64, 64]}
logger: {backend: "", eval_episodes: 5}
eval: {final_episodes: 0}   # stand-in: the end-of-run eval uses logger.eval_episodes
