"""Tiny real training runs, shared by test_deploy_policies.py and test_bundled.py: a few hundred
frames each, real checkpoints, not trained to solve anything."""

from __future__ import annotations

from pathlib import Path

from mrt_train.checkpointing import BEST_NAME
from mrt_train.config import load_config
from mrt_train.train import train

QUICK = ["logger.backend=''", "logger.eval_episodes=1", "logger.eval_num_envs=1", "eval.final_episodes=0",
         "logger.progress_bar=false", "checkpoint.interval_frames=0", "env.num_envs=2"]
_RUNS = {  # role: (preset, overrides)
    "planner": ("gridpath_fast", ["collector.total_frames=128"]),
    "path_follower": ("pathfollow_fast", ["collector.total_frames=256", "collector.frames_per_batch=256",
                                          "buffer.batch_size=64", "loss.epochs=1"]),
    "point_follower": ("pointfollow_fast", ["collector.total_frames=256", "collector.learning_starts=128",
                                            "optim.updates_per_batch=1", "buffer.batch_size=32"]),
}


def tiny_run(role: str, *extra: str) -> tuple[str, list[str]]:
    """(preset, overrides) of the tiny run for `role` ("planner", "path_follower" or
    "point_follower"), with the `extra` overrides after its own."""
    preset, overrides = _RUNS[role]
    return preset, [*overrides, *extra]


def train_tiny(runs: dict[str, tuple[str, list[str]]], root: Path) -> dict[str, Path]:
    """Train each run, name: (preset, overrides), with `QUICK` into root/name; name -> its best checkpoint."""
    out = {}
    for name, (preset, extra) in runs.items():
        train(load_config(preset, QUICK + extra + [f"checkpoint.dir={root / name}"]))
        out[name] = root / name / BEST_NAME
        assert out[name].is_file()
    return out
