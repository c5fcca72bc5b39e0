"""Runs users can trust: checkpoints and an exact resume after SIGKILL, safe loading with named
mismatches, the best model, thesis evaluation figures, mrt-eval / mrt-train-plot, seeding, and the
Hydra app (mrt-train)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from torchrl.collectors import Collector

from mrt_train.algorithms.dqn import make_dqn, train_dqn
from mrt_train.checkpointing import CheckpointCorrupt, CheckpointMismatch, RunCheckpointer, TrainState, read_metadata
from mrt_train.common import evaluate_episodes, make_env, setup, summarize_episodes
from mrt_train.config import load_config
from mrt_train.evaluate import main as eval_main, plot_run

REPO = Path(__file__).resolve().parents[1]
PY = sys.executable
TOY = "standin/toygrid_ddqn_astar"


def _toy(tmp_path: Path, *overrides: str):
    return load_config(TOY, [f"checkpoint.dir={tmp_path / 'ckpt'}", "checkpoint.interval_frames=320",
                             "logger.progress_bar=false", "logger.eval_episodes=4", *overrides])


def _restore(cfg, path):
    """A fresh DQN of ``cfg`` with ``path`` loaded: (state, epsilon, policy state dict)."""
    setup(cfg)
    env = make_env(cfg.env, 0)
    parts = make_dqn(cfg, env)
    state = TrainState()
    comps = {"policy": parts.policy, "loss": parts.loss, "optimizer": parts.optimizer,
             "target_updater": parts.target_updater, "state": state, "exploration0": parts.extras["egreedy"]}
    RunCheckpointer(cfg, env, comps, parts.policy).load(path)
    return state, float(parts.extras["egreedy"].eps), parts.policy.state_dict()


def _ckpt(directory: Path, frames: int) -> Path:
    return directory / f"checkpoint-{frames:012d}.torchrl"


def test_resume_after_sigkill_continues_from_the_saved_frames(tmp_path):
    killed_dir = tmp_path / "killed"
    args = [PY, "-m", "mrt_train.train", TOY, "collector.total_frames=100000", f"checkpoint.dir={killed_dir}",
            "checkpoint.interval_frames=320", "checkpoint.save_buffer=true", "logger.progress_bar=false"]
    proc = subprocess.Popen(args, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 45
        while time.monotonic() < deadline and not list(killed_dir.glob("checkpoint-*.torchrl")):
            assert proc.poll() is None, "training exited before its first checkpoint"
            time.sleep(0.2)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=10)
    saved = sorted(killed_dir.glob("checkpoint-*.torchrl"))
    assert saved, "no checkpoint within 45 s"
    frames = read_metadata(saved[-1])["frames"]
    assert frames % 320 == 0 and frames >= 320

    # resume: continues from the saved frame count up to the new budget
    common = ["checkpoint.interval_frames=320", "checkpoint.save_buffer=true", "logger.progress_bar=false"]
    total = frames + 640
    cfg = load_config(TOY, common + [f"checkpoint.dir={killed_dir}", "checkpoint.resume=auto",
                                     f"collector.total_frames={total}"])
    result, _ = train_dqn(cfg)
    assert result.resumed_from == str(saved[-1]) and result.start_frames == frames and result.frames == total

    # the uninterrupted run of the same seed: identical checkpoint at the kill, same counters and
    # epsilon one checkpoint later (the envs restart at a resume, so the episodes differ)
    ref_dir = tmp_path / "ref"
    ref_cfg = load_config(TOY, common + [f"checkpoint.dir={ref_dir}", f"collector.total_frames={total}"])
    train_dqn(ref_cfg)
    s_kill, eps_kill, pol_kill = _restore(cfg, _ckpt(killed_dir, frames))
    s_ref, eps_ref, pol_ref = _restore(ref_cfg, _ckpt(ref_dir, frames))
    assert s_kill.frames == s_ref.frames and s_kill.updates == s_ref.updates and eps_kill == eps_ref
    assert s_kill.episode_returns == s_ref.episode_returns
    assert all(torch.equal(pol_kill[k], pol_ref[k]) for k in pol_ref)
    s_res, eps_res, _ = _restore(cfg, _ckpt(killed_dir, frames + 320))
    s_ref, eps_ref, _ = _restore(ref_cfg, _ckpt(ref_dir, frames + 320))
    assert (s_res.frames, s_res.updates, eps_res) == (s_ref.frames, s_ref.updates, eps_ref)
    assert eps_res < eps_kill


def test_a_checkpoint_of_another_network_or_env_or_a_corrupt_file_is_refused(tmp_path):
    cfg = _toy(tmp_path, "collector.total_frames=320")
    train_dqn(cfg)
    path = _ckpt(tmp_path / "ckpt", 320)
    with pytest.raises(CheckpointMismatch, match="network mismatch"):
        _restore(_toy(tmp_path, "network.head_cells=[64]"), path)
    with pytest.raises(CheckpointMismatch, match="observation_shape mismatch"):
        _restore(_toy(tmp_path, "env.kwargs.width=10"), path)
    bad = tmp_path / "bad.torchrl"
    bad.write_bytes(path.read_bytes()[:2000])  # truncated archive
    with pytest.raises(CheckpointCorrupt, match="bad.torchrl"):
        _restore(cfg, bad)
    assert eval_main([str(bad)]) == 2


def test_no_pickle_in_checkpoints(tmp_path):
    """torchrl.checkpoint's archive holds TensorDict payloads + JSON, never a torch.save pickle."""
    import zipfile

    train_dqn(_toy(tmp_path, "collector.total_frames=320"))
    names = zipfile.ZipFile(_ckpt(tmp_path / "ckpt", 320)).namelist()
    assert names and not any(n.endswith((".pt", ".pkl", ".pickle")) for n in names)
    src = "".join(p.read_text() for p in (REPO / "mrt_train").rglob("*.py"))
    assert "weights_only=False" not in src and "pickle.load" not in src


def test_best_model_by_moving_average_and_mrt_eval_and_plot(tmp_path, capsys):
    cfg = _toy(tmp_path, "collector.total_frames=960", "checkpoint.best_window=10", "logger.backend=csv",
               f"logger.log_dir={tmp_path / 'runs'}", "eval.final_episodes=8")
    result, _ = train_dqn(cfg)
    best = tmp_path / "ckpt" / "best.torchrl"
    meta = read_metadata(best)
    returns = result.episode_returns
    # the best is checked after each collector batch: the max of the logged moving averages
    scalars = Path(result.run_dir) / "scalars" / "train"
    rows = lambda name: dict(tuple(map(float, line.split(","))) for line in (scalars / name).read_text().splitlines())
    episodes, mas = rows("episodes.csv"), rows("reward_ma.csv")
    best_ma = max(v for step, v in mas.items() if episodes[step] >= 10)
    assert meta["eval"]["train_reward_ma"] == pytest.approx(best_ma)
    assert best_ma == pytest.approx(max(sum(returns[i - 10:i]) / 10 for i in range(10, len(returns) + 1)), abs=50)
    assert result.final_eval["episodes"] == 8
    last = read_metadata(_ckpt(tmp_path / "ckpt", 960))
    assert last["eval"]["final"]["episodes"] == 8 and last["eval"]["episodes"] == 4  # final and periodic eval
    assert last["signature"]["env_id"] == "fake/ToyGridPath"

    assert eval_main([str(best), "--episodes", "6", "--json"]) == 0
    figures = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert figures["episodes"] == 6 and figures["reward_min"] <= figures["reward_mean"] <= figures["reward_max"]
    png = plot_run(result.run_dir)
    assert png.exists() and png.stat().st_size > 10_000
    csv = next(Path(result.run_dir).rglob("scalars/train/episode_reward.csv"))
    assert len(csv.read_text().splitlines()) == len(returns)
    for ns in ("train", "eval", "loss", "time"):
        assert (Path(result.run_dir) / "scalars" / ns).is_dir()


def test_thesis_eval_figures_on_gridpath_and_pointfollow():
    pytest.importorskip("mrt_envs.torchrl_envs")
    from mrt_train.algorithms.demos import ExpertPolicy

    cfg = load_config("gridpath_fast")
    env = make_env(cfg.env, 10_000, num_envs=4)
    fig = summarize_episodes(evaluate_episodes(ExpertPolicy(), env, 8))
    assert fig["episodes"] == 8 and fig["success_rate"] == 1.0
    assert abs(fig["optimality_gap"]) < 1e-3 and fig["optimal_rate"] == 1.0  # A* itself reaches A*'s return
    cfg = load_config("pointfollow_fast", ["env.kwargs.max_steps=50"])
    env = make_env(cfg.env, 10_000, num_envs=2)
    setup(cfg)
    from mrt_train.algorithms.ddpg import make_ddpg

    fig = summarize_episodes(evaluate_episodes(make_ddpg(cfg, env).policy, env, 4))
    assert fig["distance_error_min_mm"] <= fig["distance_error_mean_mm"] <= fig["distance_error_max_mm"]
    assert 0.0 <= fig["success_rate"] <= 1.0


def _first_batches(seed: int, n: int = 2):
    cfg = load_config(TOY, [f"experiment.seed={seed}"])
    setup(cfg)
    env = make_env(cfg.env, seed)
    parts = make_dqn(cfg, env)
    collector = Collector(env, parts.exploration_policy, frames_per_batch=64, total_frames=64 * n,
                          auto_register_policy_transforms=False)
    batches = [b.clone() for b in collector]
    collector.shutdown()
    return batches, parts.policy.state_dict()


def test_same_seed_gives_the_same_first_batches():
    (a, wa), (b, wb), (c, _) = _first_batches(0), _first_batches(0), _first_batches(1)
    for x, y in zip(a, b):
        for key in (("observation",), ("action",), ("next", "reward"), ("next", "observation"), ("demo",)):
            assert torch.equal(x[key], y[key]), key
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    assert not torch.equal(a[0]["observation"], c[0]["observation"])


def _app(tmp_path: Path, *args: str, timeout: int = 120) -> subprocess.CompletedProcess:
    return subprocess.run([PY, "-m", "mrt_train.app", *args], cwd=tmp_path, capture_output=True, text=True,
                          timeout=timeout)


def test_app_help_lists_the_experiments(tmp_path):
    out = _app(tmp_path, "--help")
    assert out.returncode == 0, out.stderr
    for name in ("gridpath_ddqn_astar25", "pointfollow_sac_dist", "standin/cartpole_dqn"):
        assert f"  {name}\n" in out.stdout


def test_app_bad_value_fails_before_training_naming_the_key(tmp_path):
    out = _app(tmp_path, "experiment=gridpath_ddqn_astar25", "optim.lr=-1")
    assert out.returncode == 2 and "config error: optim.lr: must be > 0" in out.stderr
    assert not list(tmp_path.rglob("*.torchrl")) and not list(tmp_path.rglob("summary.json"))
    out = _app(tmp_path, "experiment=gridpath_fast", "collector.backend=spark")
    assert out.returncode == 2 and "collector.backend" in out.stderr


def test_app_trains_with_overrides_and_a_multirun_sweep(tmp_path):
    tiny = ["collector.total_frames=128", "collector.learning_starts=64", "logger.eval_episodes=2",
            "logger.progress_bar=false", "checkpoint.interval_frames=64"]
    out = _app(tmp_path, "experiment=standin/toygrid_ddqn_astar", "seed=3", "optim.lr=3e-4", *tiny, "checkpoint.dir=ck")
    assert out.returncode == 0, out.stderr[-2000:]
    summary = json.loads(out.stdout.strip().splitlines()[-1])
    assert summary["frames"] == 128
    job = next((tmp_path / "runs").glob("toygrid_ddqn_astar50/*_s3"))
    composed = (job / ".hydra" / "config.yaml").read_text()
    assert "lr: 0.0003" in composed and "seed: 3" in composed
    assert len(list((job / "ck").glob("checkpoint-*.torchrl"))) == 2

    out = _app(tmp_path, "-m", "experiment=standin/toygrid_ddqn_astar", "seed=0,1", *tiny,
               "checkpoint.dir=ck", timeout=180)
    assert out.returncode == 0, out.stderr[-2000:]
    jobs = sorted((tmp_path / "runs" / "multirun").glob("*/*_s[01]"))
    assert [j.name[-2:] for j in jobs] == ["s0", "s1"]
    assert all(json.loads((j / "summary.json").read_text())["frames"] == 128 for j in jobs)
    assert all(list((j / "ck").glob("checkpoint-*.torchrl")) for j in jobs)  # no shared checkpoint folder
