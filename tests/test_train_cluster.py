"""Cluster paths (the ``cluster`` extra: ray, hydra-submitit-launcher): training with two remote
Ray collectors on a local loopback Ray instance, and Hydra sweeps through the submitit launcher
(its local executor; the SLURM preset is checked as a composed config)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from mrt_train import runner
from mrt_train.algorithms.dqn import train_dqn
from mrt_train.algorithms.ppo import train_ppo
from mrt_train.config import load_config

PY = sys.executable
TINY = ["collector.total_frames=128", "collector.learning_starts=64", "logger.eval_episodes=2",
        "logger.progress_bar=false"]


@pytest.fixture
def local_ray():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, _node_ip_address="127.0.0.1", log_to_driver=False)
    yield ray
    ray.shutdown()


@pytest.fixture
def made(monkeypatch):
    """The collectors the trainers build, in order (runner.make_collector, wrapped where each trainer imports it)."""
    built, real = [], runner.make_collector

    def spy(*args, **kwargs):
        built.append(real(*args, **kwargs))
        return built[-1]

    for module in ("mrt_train.algorithms.off_policy", "mrt_train.algorithms.ppo", "mrt_train.marl"):
        monkeypatch.setattr(f"{module}.make_collector", spy)
    return built


def test_dqn_trains_with_two_remote_ray_collectors(local_ray, made):
    from torchrl.collectors.distributed import RayCollector

    cfg = load_config("standin/toygrid_ddqn_astar", ["collector.backend=ray", "collector.num_collectors=2",
                                                     "collector.total_frames=384", "ray.collector_memory_mb=512",
                                                     *TINY[1:]])
    result, _ = train_dqn(cfg)
    assert isinstance(made[0], RayCollector) and made[0].num_collectors == 2
    assert result.frames == 384 and result.updates > 0 and len(result.episode_returns) > 0
    assert result.counts["demo_transitions"] > 0  # the A* mixer ran inside the remote policy copies
    import datetime

    import torchrl.weight_update._ray as ray_weight_sync

    assert ray_weight_sync._DIST_TIMEOUT == datetime.timedelta(seconds=cfg.ray.connect_timeout_s)  # not TorchRL's 60 s


def test_ray_connect_timeout_is_validated():
    from mrt_train.config import ConfigError

    with pytest.raises(ConfigError, match="ray.connect_timeout_s"):
        load_config("standin/toygrid_ddqn_astar", ["ray.connect_timeout_s=0"])


def _app(tmp_path: Path, *args: str, timeout: int = 240) -> subprocess.CompletedProcess:
    return subprocess.run([PY, "-m", "mrt_train.app", *args], cwd=tmp_path, capture_output=True, text=True,
                          timeout=timeout)


def test_submitit_local_sweep_of_two_points(tmp_path):
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher")
    out = _app(tmp_path, "-m", "hydra/launcher=submitit_local", "hydra.launcher.timeout_min=5",
               "experiment=standin/toygrid_ddqn_astar", "seed=0,1", *TINY)
    assert out.returncode == 0, out.stderr[-3000:]
    jobs = sorted((tmp_path / "runs" / "multirun").glob("*/*_s[01]"))
    assert [j.name[-2:] for j in jobs] == ["s0", "s1"]
    for job in jobs:
        assert json.loads((job / "summary.json").read_text())["frames"] == 128
    assert list((tmp_path / "runs" / "multirun").glob("*/.submitit/*"))  # submitit ran the jobs


def test_slurm_launcher_preset_composes(tmp_path):
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher")
    out = _app(tmp_path, "hydra/launcher=mrt_slurm", "hydra.launcher.partition=cpu",
               "experiment=gridpath_fast", "--cfg", "hydra")
    assert out.returncode == 0, out.stderr[-3000:]
    assert "SlurmLauncher" in out.stdout and "cpus_per_task: 4" in out.stdout and "partition: cpu" in out.stdout


def test_ppo_trains_with_two_remote_ray_collectors(local_ray, made):
    """On-policy PPO-Beta (pathfollow_fast) on the Ray backend: each iteration gathers one batch
    from both remote collectors (sync), GAE and the epochs run on the learner, the new weights
    go back to the collectors."""
    from torchrl.collectors.distributed import RayCollector

    cfg = load_config("pathfollow_fast", ["collector.backend=ray", "collector.num_collectors=2",
                                          "collector.frames_per_batch=512", "collector.total_frames=1024",
                                          "loss.epochs=1", "ray.collector_memory_mb=512", "logger.backend=''",
                                          "checkpoint.dir=''", "eval.final_episodes=0", "env.kwargs.max_steps=40",
                                          *TINY[2:]])
    result, parts = train_ppo(cfg)
    assert isinstance(made[0], RayCollector) and made[0].num_collectors == 2
    assert result.frames == 1024 and result.updates == 2 * 512 // cfg.buffer.batch_size
    assert len(result.episode_returns) > 0 and all(torch.isfinite(p).all() for p in parts.loss.parameters())


@pytest.mark.parametrize("case", ["ddqn_demos", "ppo_beta", "mappo"])
def test_training_with_two_worker_process_collectors(case, made):
    """collector.backend=multiprocess: TorchRL's MultiSyncCollector with two worker processes, each
    stepping its own envs (seed + 1000 (i + 1)); one batch of frames_per_batch from both per
    iteration, the learner's weights (and epsilon) shared back after each update. With A* demos
    the mixer runs in each worker (its running-episode mask is per process, not a synced weight:
    as a buffer it broke the shared-memory weight sync, and the run hung)."""
    from torchrl.collectors import MultiSyncCollector

    from mrt_train.marl import load_marl_config, train_marl

    mp = ["collector.backend=multiprocess", "collector.num_collectors=2", "logger.backend=''", "checkpoint.dir=''",
          "eval.final_episodes=0", "logger.eval_episodes=2", "logger.progress_bar=false"]
    if case == "ddqn_demos":
        cfg = load_config("standin/toygrid_ddqn_astar", [*mp, "collector.total_frames=384",
                                                         "collector.learning_starts=64"])
        result, _ = train_dqn(cfg)
        assert result.frames == 384 and result.updates > 0
        assert result.counts["demo_transitions"] > 0 and result.counts["agent_transitions"] > 0
    elif case == "ppo_beta":
        # 8 envs per worker, 32 steps each per batch: a 40-step limit ends an episode in every env by the
        # second batch (at 100 steps, only an abort did: a CI run on another CPU finished none)
        cfg = load_config("pathfollow_fast", [*mp, "collector.frames_per_batch=512", "collector.total_frames=1024",
                                              "loss.epochs=1", "env.kwargs.max_steps=40"])
        result, parts = train_ppo(cfg)
        assert result.frames == 1024 and result.updates == 2 * 512 // cfg.buffer.batch_size
        assert all(torch.isfinite(p).all() for p in parts.loss.parameters())
    else:
        cfg = load_marl_config("formation_mappo_fast", [*mp, "env.num_envs=4", "collector.frames_per_batch=256",
                                                        "collector.total_frames=512", "buffer.batch_size=128",
                                                        "loss.epochs=1", "logger.eval_num_envs=2",
                                                        "env.kwargs.max_steps=50"])
        result, _ = train_marl(cfg)
        assert result.frames == 512 and result.updates == 2 * 2
    assert isinstance(made[0], MultiSyncCollector) and made[0].num_workers == 2
    assert len(result.episode_returns) > 0
