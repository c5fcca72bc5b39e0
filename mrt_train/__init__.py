"""mrt_train: TorchRL trainers for the thesis's tasks (GridPath path planning, PathFollow /
PointFollow motion control).

    python -m mrt_train.train PRESET [key=value ...]      # presets: mrt_train/configs/*.yaml

Modules: ``networks`` (figs 3.8-3.13, 3.16-3.18), ``distributions`` (ScaledBeta), ``config``
(presets + validation), ``common`` (envs, buffers, eval, logging), ``algorithms.{dqn, ppo, ddpg,
sac, demos, off_policy}``, ``fakes`` (a tiny GridPath stand-in), ``train`` (CLI).
"""

from mrt_train.config import ConfigError, available_presets, load_config

__all__ = ["ConfigError", "available_presets", "load_config"]
