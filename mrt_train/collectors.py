"""The collector of a run, by ``collector.backend``: ``local`` (one in-process TorchRL
``Collector``), ``multiprocess`` (worker processes on this machine) or ``ray`` (remote
collectors on a Ray cluster). Every trainer builds its collector here, through
:meth:`mrt_train.runner.RunTracker.run`.
"""

from __future__ import annotations

import datetime
import functools
from collections.abc import Callable
from typing import Any

from omegaconf import DictConfig
from tensordict.nn import TensorDictModuleBase

from torchrl.collectors import Collector
from torchrl.envs import EnvBase

from mrt_train.common import make_env

EnvFactory = Callable[..., EnvBase]  # (env_cfg, seed, num_envs=None) -> env, as common.make_env


def make_collector(cfg: DictConfig, env: EnvBase, policy: TensorDictModuleBase, total_frames: int,
                   env_factory: EnvFactory = make_env) -> Any:
    """``collector.backend=local``: one in-process ``Collector`` over ``env``. ``multiprocess``:
    ``collector.num_collectors`` worker processes on this machine (TorchRL's ``MultiSyncCollector``),
    each building its env as the Ray collectors do (below). ``ray``: TorchRL's
    Ray backend (``Collector(..., backend="ray")`` -> ``RayCollector``) with
    ``collector.num_collectors`` remote collectors, each building its own env with
    ``env_factory(cfg.env, experiment.seed + 1000 * (i + 1))``, on the cluster at ``ray.address``
    (or a local instance)."""
    c = cfg.collector
    if c.backend == "local":
        # no trajectory ids: nothing here reads them, and TorchRL's Collector.load_state_dict
        # draws fresh ones, which a bit-exact resume (CollectorState) would have to undo
        return Collector(env, policy, frames_per_batch=c.frames_per_batch, total_frames=total_frames,
                         track_traj_ids=False, auto_register_policy_transforms=False)
    env_fns = [functools.partial(env_factory, cfg.env, cfg.experiment.seed + 1000 * (i + 1))
               for i in range(c.num_collectors)]
    if c.backend == "multiprocess":
        # TorchRL's MultiSyncCollector: one worker process per collector, each with its own env
        # batch; one batch of frames_per_batch frames gathered from all of them per iteration
        collector = Collector(env_fns, policy, frames_per_batch=c.frames_per_batch, total_frames=total_frames,
                              num_collectors=c.num_collectors, sync=True, auto_register_policy_transforms=False)
        collector.update_policy_weights_(policy)
        return collector
    import ray

    if not ray.is_initialized():
        init: dict[str, Any] = {"include_dashboard": False}
        if cfg.ray.address:
            init["address"] = cfg.ray.address
        elif cfg.ray.num_cpus is not None:
            init["num_cpus"] = cfg.ray.num_cpus
        ray.init(**init)
    remote = {"num_cpus": cfg.ray.collector_cpus, "memory": cfg.ray.collector_memory_mb * 1024**2}
    # TorchRL 0.14 reads the weight-sync timeout from a module constant and takes no argument for it
    # (RayWeightSyncScheme has none): the sender's wait for the actors to join is set here
    import torchrl.weight_update._ray as ray_weight_sync

    ray_weight_sync._DIST_TIMEOUT = datetime.timedelta(seconds=cfg.ray.connect_timeout_s)
    # frames_per_batch is per remote batch; sync=True gathers one batch from every collector
    per_collector = max(1, c.frames_per_batch // c.num_collectors)
    collector = Collector(env_fns, policy, frames_per_batch=per_collector, total_frames=total_frames,
                          backend="ray", num_collectors=c.num_collectors, sync=True,
                          backend_options={"remote_configs": remote,
                                           "collector_kwargs": {"auto_register_policy_transforms": False}})
    collector.update_policy_weights_(policy)
    return collector
