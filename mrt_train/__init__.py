"""mrt_train: TorchRL trainers for the thesis's tasks (GridPath path planning, PathFollow /
PointFollow motion control, the formation).

    mrt-train experiment=PRESET [seed=N] [key=value ...]  # the Hydra app (sweeps: -m), mrt_train.app
    python -m mrt_train.train PRESET [key=value ...]      # the plain CLI; presets: mrt_train/configs/*.yaml
    mrt-eval CHECKPOINT [--episodes 100]                  # thesis figures of a saved policy
    mrt-train-plot RUN_DIR                                # moving-average reward curve PNG

Modules: ``networks`` (figs 3.8-3.13, 3.16-3.18), ``distributions`` (ScaledBeta), ``config``
(presets + validation), ``common`` (envs, buffers, eval, logging), ``algorithms.{dqn, ppo, ddpg,
sac, demos, off_policy}``, ``formation`` (the formation env, per-robot follower, formation metrics),
``marl`` (IPPO / MAPPO), ``runner`` (the one training loop: evaluation schedule, best model,
checkpoint schedule, progress), ``collectors`` (collector backends), ``resume_state`` (env and
collector state of a bit-exact resume), ``checkpointing`` (torchrl.checkpoint save / safe load / resume),
``evaluate`` (mrt-eval, mrt-train-plot), ``fakes`` (a tiny GridPath stand-in), ``train`` (CLI),
``app`` (Hydra app; cluster use: docs/cluster.md).
"""

from mrt_train.config import ConfigError, available_presets, load_config

__all__ = ["ConfigError", "available_presets", "load_config"]
