"""Command line entry point: ``python -m mrt_train.train PRESET [key=value ...]`` (the plain
argparse front end; ``mrt-train experiment=PRESET key=value`` is the Hydra app, ``mrt_train.app``,
with sweeps and launchers; both run :func:`train`).

PRESET is a name from ``mrt_train/configs`` (``gridpath_ddqn``, ``pathfollow_ppo_dist``,
``standin/cartpole_dqn``, ...) or a YAML path; ``key=value`` pairs override it
(``optim.lr=3e-4 experiment.seed=1``). Prints the training and evaluation returns.
"""

from __future__ import annotations

import argparse
import importlib
import json
from collections.abc import Callable
from typing import Any

from omegaconf import DictConfig
from torchrl.envs import EnvBase

from mrt_train.common import TrainResult
from mrt_train.config import ConfigError, available_presets, load_config


# experiment.algorithm -> "module:function" of its trainer, imported on first use (the Hydra app's
# dispatch too); every name of `mrt_train.config.ALGORITHMS` has one (tests/test_train_config.py).
TRAINERS = {
    "dqn": "mrt_train.algorithms.dqn:train_dqn",
    "ppo": "mrt_train.algorithms.ppo:train_ppo",
    "ddpg": "mrt_train.algorithms.ddpg:train_ddpg",
    "sac": "mrt_train.algorithms.sac:train_sac",
    "ippo": "mrt_train.marl:train_marl",  # the formation (config.MARL_ALGORITHMS)
    "mappo": "mrt_train.marl:train_marl",
}


def trainer(algorithm: str) -> Callable[..., tuple[TrainResult, Any]]:
    """The ``train_*`` function of ``algorithm`` (a key of :data:`TRAINERS`)."""
    if algorithm not in TRAINERS:
        raise ConfigError(f"experiment.algorithm: must be one of {tuple(TRAINERS)}, got {algorithm!r}")
    module, name = TRAINERS[algorithm].split(":")
    return getattr(importlib.import_module(module), name)


def train(cfg: DictConfig, progress: bool = False, env: EnvBase | None = None) -> TrainResult:
    """Dispatches on ``experiment.algorithm`` to the algorithm's ``train_*`` (:data:`TRAINERS`)."""
    if int(cfg.network.get("ensemble", 1)) > 1:  # K nets trained apart (mrt_train.ensemble)
        from mrt_train.ensemble import train_ensemble

        return train_ensemble(cfg, progress=progress, env=env)
    result, _ = trainer(cfg.experiment.algorithm)(cfg, progress=progress, env=env)
    return result


def summary(preset: str, result: TrainResult) -> dict:
    """The JSON line both entry points print at the end of a run."""
    out = {
        "preset": preset, "frames": result.frames, "updates": result.updates, "seconds": round(result.seconds, 1),
        "cpu_seconds": round(result.cpu_seconds, 1),
        "episodes": len(result.episode_returns), "first10_return": result.mean_return(first=10),
        "last10_return": result.mean_return(last=10), "eval": result.eval_returns, "counts": result.counts,
        "final_eval": result.final_eval, "run_dir": result.run_dir, "resumed_from": result.resumed_from,
    }
    for key in ("eval_line_errors", "eval_success"):  # the formation's (marl.MARLResult)
        if hasattr(result, key):
            out[key] = getattr(result, key)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("preset", help=f"one of: {', '.join(available_presets())}, or a YAML path")
    parser.add_argument("overrides", nargs="*", help="key=value config overrides")
    parser.add_argument("--progress", action="store_true", help="print the return of every collector batch")
    args = parser.parse_args(argv)
    try:
        cfg = load_config(args.preset, args.overrides)
        result = train(cfg, progress=args.progress)
    except ConfigError as err:
        parser.exit(2, f"config error: {err}\n")
    out = summary(args.preset, result)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
