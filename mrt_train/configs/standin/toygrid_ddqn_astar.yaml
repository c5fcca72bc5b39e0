# Stand-in task (mrt_train.fakes.ToyGridPath, the GridPath key layout on an open 8x12 grid) for
# DDQN with A* demonstration episodes (demo.ratio) and the compact encoder.
experiment: {name: toygrid_ddqn_astar50, algorithm: dqn, source: "stand-in, tuned for a 2-core CPU", seed: 0}
env: {id: fake/ToyGridPath, num_envs: 4, kwargs: {height: 8, width: 12, max_steps: 40, min_start_goal_cells: 4}}
collector: {frames_per_batch: 32, total_frames: 6016, learning_starts: 256}
buffer: {capacity: 10000, batch_size: 64}
optim: {lr: 0.001, updates_per_batch: 8}
loss: {gamma: 0.99, double_dqn: true, delay_value: true, target_update_period: 200}
exploration: {eps_start: 1.0, eps_min: 0.05, eps_decay: 0.999}
network: {encoder: compact, preprocess: onehot, head_cells: [128]}
demo: {ratio: 0.5, margin_loss: false}
logger: {backend: "", eval_episodes: 8, eval_num_envs: 4}
eval: {final_episodes: 0}   # stand-in: the end-of-run eval uses logger.eval_episodes
