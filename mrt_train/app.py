"""``mrt-train``: the Hydra app of the trainers.

    mrt-train experiment=gridpath_ddqn_astar25 seed=3 optim.lr=3e-4
    mrt-train -m experiment=gridpath_fast,pointfollow_fast seed=0,1,2           # a local sweep
    mrt-train -m hydra/launcher=mrt_slurm hydra.launcher.partition=gpu seed=0,1  # a SLURM sweep
    mrt-train experiment=pointfollow_fast collector.backend=ray ray.address=auto # Ray collectors
    mrt-train --help                                                              # lists the experiments

How the config is composed (TorchRL's Hydra config system, ``torchrl.trainers.algorithms.configs``):

* group ``experiment``: the YAML presets of ``mrt_train/configs`` (``gridpath_fast``,
  ``formation_mappo_fast``, ``standin/cartpole_dqn``, ...), stored at the config root (package ``_global_``), so the keys are
  the preset's (``optim.lr``, ``collector.total_frames``, ...);
* group ``env`` (TorchRL's env group): the project's envs as custom ``EnvConfig`` entries
  (``mrt``, ``mrt_gridpath``, ``mrt_pathfollow``, ``mrt_pointfollow``, ``mrt_formation``) whose
  ``_target_`` is :func:`make_training_env`; the app composes ``env@training_env: mrt`` with fields interpolated
  from the experiment (``env.id``, ``env.num_envs``, ``env.kwargs``, ``env.obs_scale``, ``seed``)
  and builds the training env with ``hydra.utils.instantiate(cfg.training_env)``;
* ``seed`` (default 0) is ``experiment.seed``.

Before anything is built, the experiment part is checked by :func:`mrt_train.config.from_dict`
(schema + ranges): a bad value exits with status 2 and ``config error: <key>: <rule>``.
Relative ``logger.log_dir`` and ``checkpoint.dir`` resolve inside the job's Hydra output folder
(``runs/<experiment>/<time>_s<seed>``, or ``runs/multirun/<time>/<job>`` for sweeps), so the jobs
of a sweep never share a folder. Each job prints one JSON summary line and writes ``summary.json``
into its output folder.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass, field, make_dataclass
from pathlib import Path
from typing import Any

import hydra
from hydra.core.config_store import ConfigStore
from hydra.core.hydra_config import HydraConfig
from hydra.errors import InstantiationException
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

import torchrl.trainers.algorithms.configs  # noqa: F401  (registers TorchRL's config groups, "env" among them)
from torchrl.envs import EnvBase
from torchrl.trainers.algorithms.configs.envs import EnvConfig

from mrt_train.checkpointing import CheckpointCorrupt, CheckpointDirBusy, CheckpointMismatch
from mrt_train.config import CONFIG_DIR, Config, ConfigError, available_presets, from_dict

APP_ONLY_KEYS = ("training_env", "seed")  # keys of the Hydra config that are not part of the run config


def make_training_env(env_id: str, num_envs: int = 1, kwargs: dict[str, Any] | None = None,
                      obs_scale: list[float] | None = None, seed: int = 0, device: str = "cpu",
                      residual: str | None = None, residual_scale: float = 0.5, reward_shift: float = 0.0,
                      residual_smoothing: float = 1.0) -> EnvBase:
    """``_target_`` of the env configs: ``mrt_train.common.make_env`` (base env + the trainers'
    transforms), or for ``mrt_envs/Formation-*`` its multi-agent form ``mrt_train.marl.make_formation_env``."""
    env_cfg = OmegaConf.create({"id": env_id, "num_envs": int(num_envs), "kwargs": dict(kwargs or {}),
                                "obs_scale": list(obs_scale) if obs_scale else None,
                                "residual": residual, "residual_scale": float(residual_scale),
                                "residual_smoothing": float(residual_smoothing),
                                "reward_shift": float(reward_shift)})
    if env_id.startswith("mrt_envs/Formation"):
        from mrt_train.formation import make_formation_env

        return make_formation_env(env_cfg, int(seed), device=device)
    from mrt_train.common import make_env

    return make_env(env_cfg, int(seed), device=device)


@dataclass
class MRTEnvConfig(EnvConfig):
    """A project env (``mrt_envs/...``, a gymnasium stand-in id or ``fake/ToyGridPath``) with the trainers' transforms."""

    env_id: str = "mrt_envs/GridPath-v0"  # env id, as env.id of the presets
    num_envs: int = 1  # batched worlds
    kwargs: dict[str, Any] | None = None  # env constructor keywords (max_steps, obs_mode, ...)
    obs_scale: list[float] | None = None  # per-entry observation scale (None: raw)
    residual: str | None = None  # a classical controller the policy corrects (mrt_train.residual)
    residual_scale: float = 0.5  # the largest correction in the normalised action box
    residual_smoothing: float = 1.0  # the correction's low-pass coefficient (1: no filter)
    reward_shift: float = 0.0  # added to every step's reward (RewardScaling)
    seed: int = 0  # env seed
    device: str = "cpu"
    _target_: str = "mrt_train.app.make_training_env"


# one registered env config per project env: the same fields, their own default env_id
# (Hydra's ConfigStore wants one dataclass per entry: env=mrt_gridpath, env=mrt_pathfollow, ...)
FAMILY_ENV_CONFIGS: dict[str, type[MRTEnvConfig]] = {
    f"mrt_{family.lower()}": make_dataclass(f"{family}EnvConfig", [("env_id", str, field(default=f"mrt_envs/{family}-v0"))],
                                            bases=(MRTEnvConfig,))
    for family in ("GridPath", "PathFollow", "PointFollow", "Formation")
}


HELP_TEMPLATE = """mrt-train: train a thesis experiment (TorchRL + Hydra).

Usage:
  mrt-train experiment=NAME [seed=N] [key=value ...]
  mrt-train -m experiment=A,B seed=0,1,2 [hydra/launcher=submitit_local|submitit_slurm|mrt_slurm]

Experiments (experiment=...; the YAML presets of mrt_train/configs):
{experiments}

Keys (the experiment's config; see mrt_train/config.py for each key's help):
  experiment.*, env.*, collector.* (backend=local|ray, num_collectors), buffer.*, optim.*, loss.*,
  exploration.*, network.*, demo.*, logger.* (backend=csv|tensorboard|wandb|''), checkpoint.*
  (interval_frames, keep_last, resume=auto|PATH, best_window), ray.* (address, num_cpus), eval.*
  (final_episodes)

Hydra: --cfg job shows the composed config, -m runs a sweep, --hydra-help shows Hydra's own help.
"""


def experiments() -> list[str]:
    """The presets the app trains: every YAML preset (single-agent and the formation's ippo / mappo)."""
    return available_presets()


def _help_text() -> str:
    names = experiments()
    return HELP_TEMPLATE.format(experiments="\n".join(f"  {n}" for n in names))


def register_configs() -> None:
    """Stores the experiments, env configs, SLURM launcher preset and the app's primary config."""
    cs = ConfigStore.instance()
    for name in experiments():  # "standin/cartpole_dqn" -> group experiment/standin, name cartpole_dqn
        group, _, leaf = f"experiment/{name}".rpartition("/")
        cs.store(group=group, name=leaf, node=OmegaConf.load(CONFIG_DIR / f"{name}.yaml"), package="_global_")
    cs.store(group="env", name="mrt", node=MRTEnvConfig)
    for name, node in FAMILY_ENV_CONFIGS.items():
        cs.store(group="env", name=name, node=node)
    try:  # the SLURM preset needs hydra-submitit-launcher (the "cluster" extra)
        from hydra_plugins.hydra_submitit_launcher.config import SlurmQueueConf

        @dataclass
        class MRTSlurmConf(SlurmQueueConf):
            """One job per sweep point: 1 task, 4 CPUs, 8 GB, 4 h; override partition/account per cluster."""

            timeout_min: int = 240
            cpus_per_task: int | None = 4
            gpus_per_node: int | None = 0
            tasks_per_node: int = 1
            mem_gb: int | None = 8
            nodes: int = 1
            array_parallelism: int = 32
            submitit_folder: str = "${hydra.sweep.dir}/.submitit/%j"

        cs.store(group="hydra/launcher", name="mrt_slurm", node=MRTSlurmConf,
                 provider="submitit_launcher")
    except ImportError:
        pass
    # every schema key exists before the experiment is merged, so any key can be overridden (loss.* keys
    # depend on the algorithm: a key the experiment does not set takes a "+": +loss.tau=0.01)
    schema = OmegaConf.to_container(OmegaConf.structured(Config), resolve=True)
    schema.pop("loss")
    cs.store(group="schema", name="run", node=schema, package="_global_")
    primary = OmegaConf.create({
        "defaults": [{"schema": "run"}, {"experiment": "gridpath_fast"}, {"env@training_env": "mrt"},
                     "_self_"],
        "seed": 0,
        "experiment": {"seed": "${seed}"},
        "training_env": {"env_id": "${env.id}", "num_envs": "${oc.select:env.num_envs,1}",
                         "kwargs": "${oc.select:env.kwargs,null}", "obs_scale": "${oc.select:env.obs_scale,null}",
                         "residual": "${oc.select:env.residual,null}",
                         "residual_scale": "${oc.select:env.residual_scale,0.5}",
                         "residual_smoothing": "${oc.select:env.residual_smoothing,1.0}",
                         "reward_shift": "${oc.select:env.reward_shift,0.0}",
                         "seed": "${experiment.seed}"},
        "hydra": {
            "run": {"dir": "runs/${experiment.name}/${now:%Y%m%d-%H%M%S}_s${experiment.seed}"},
            "sweep": {"dir": "runs/multirun/${now:%Y%m%d-%H%M%S}",
                      "subdir": "${hydra.job.num}_${experiment.name}_s${experiment.seed}"},
            "job": {"chdir": False},
        },
    })
    cs.store(name="mrt_train", node=primary)


def run_config(cfg: DictConfig, output_dir: str | Path | None = None) -> DictConfig:
    """The validated run config (``mrt_train.config`` schema) of a composed Hydra config."""
    try:
        raw = OmegaConf.to_container(cfg, resolve=True)
    except OmegaConfBaseException as err:  # e.g. seed=abc, interpolated into experiment.seed
        first = str(getattr(err, "msg", err)).splitlines()[0]
        raise ConfigError(f"{getattr(err, 'full_key', None) or '?'}: {first}") from err
    for key in APP_ONLY_KEYS:
        raw.pop(key, None)
    run = from_dict(raw)
    if output_dir is not None:  # relative folders live inside the job's output folder
        for key in ("logger.log_dir", "checkpoint.dir"):
            value = OmegaConf.select(run, key)
            if value and not Path(value).is_absolute():
                OmegaConf.update(run, key, str(Path(output_dir) / value))
    return run


def train_job(cfg: DictConfig) -> dict[str, Any]:
    """One Hydra job: validate, build the env through ``cfg.training_env``, train, summarise."""
    from mrt_train.common import setup
    from mrt_train.train import summary, train

    output_dir = HydraConfig.get().runtime.output_dir if HydraConfig.initialized() else None
    run = run_config(cfg, output_dir)
    setup(run)
    try:
        env = hydra.utils.instantiate(cfg.training_env)
    except InstantiationException as err:  # the env refused its keyword arguments (mrt_envs.validation)
        cause = err.__cause__
        if isinstance(cause, (ValueError, TypeError)):
            raise ConfigError(f"env.kwargs: {cause}") from err
        raise
    result = train(run, env=env)
    out = summary(run.experiment.name, result)
    if output_dir is not None:
        (Path(output_dir) / "summary.json").write_text(json.dumps(out, indent=2))
    print(json.dumps(out), flush=True)
    return out


@hydra.main(version_base=None, config_name="mrt_train")
def _hydra_main(cfg: DictConfig) -> Any:
    try:
        return train_job(cfg)
    except ConfigError as err:
        print(f"config error: {err}", file=sys.stderr, flush=True)
        sys.exit(2)
    except (CheckpointCorrupt, CheckpointMismatch, CheckpointDirBusy) as err:  # a bad resume file, a busy folder
        print(f"checkpoint error: {err}", file=sys.stderr, flush=True)
        sys.exit(2)


def main() -> None:
    if any(arg in ("--help", "-h") for arg in sys.argv[1:]):
        # printed here, not through hydra/help: Hydra's help lists every config group TorchRL
        # registers, which takes about a minute on a 2-core machine (--hydra-help still works)
        print(_help_text())
        return
    register_configs()
    _hydra_main()


if __name__ == "__main__":
    main()
