"""The benchmark runner (benchmarks/bench.py) and what it relies on in mrt_train: the wall-clock
budget ``collector.max_seconds``, the best model chosen by the held-out evaluations
(``checkpoint.best_by=eval``) with the evaluations' 95 % intervals, and mrt-eval on another task
variant and on explicit seeds."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mrt_train.algorithms.dqn import train_dqn
from mrt_train.checkpointing import read_metadata
from mrt_train.common import bootstrap_ci, summarize_episodes, wilson_interval
from mrt_train.config import ConfigError, load_config
from mrt_train.evaluate import main as eval_main

REPO = Path(__file__).resolve().parents[1]
TOY = "standin/toygrid_ddqn_astar"


def _toy(tmp_path: Path, *overrides: str):
    return load_config(TOY, [f"checkpoint.dir={tmp_path / 'ckpt'}", "logger.progress_bar=false",
                             "logger.eval_episodes=4", *overrides])


# -- intervals -----------------------------------------------------------------------------------
def test_intervals_cover_the_mean_and_touch_no_global_rng():
    state = np.random.get_state()
    low, high = bootstrap_ci([1.0, 2.0, 3.0, 4.0, 10.0])
    assert low < 4.0 < high and 1.0 <= low and high <= 10.0
    assert bootstrap_ci([1.0, 2.0, 3.0, 4.0, 10.0]) == (low, high)  # its own seeded generator
    assert bootstrap_ci([5.0]) == (5.0, 5.0) and all(np.isnan(bootstrap_ci([])))
    assert np.array_equal(np.random.get_state()[1], state[1])  # a bit-exact resume restores these
    # Wilson: inside [0, 1], not empty at 0/n and n/n; the textbook value for 5 of 10
    assert wilson_interval(0, 10)[0] == 0.0 and wilson_interval(0, 10)[1] > 0.2
    assert wilson_interval(10, 10)[1] == 1.0 and wilson_interval(10, 10)[0] < 0.8
    assert wilson_interval(5, 10) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    figures = summarize_episodes([{"return": r, "length": 5.0, "success": float(r > 0)} for r in (-1.0, 2.0, 3.0)])
    assert figures["reward_ci_low"] <= figures["reward_mean"] <= figures["reward_ci_high"]
    assert figures["success_rate"] == pytest.approx(2 / 3)
    assert figures["success_ci_low"] <= figures["success_rate"] <= figures["success_ci_high"]


# -- the runner ----------------------------------------------------------------------------------
def test_best_model_is_the_best_held_out_evaluation(tmp_path):
    cfg = _toy(tmp_path, "collector.total_frames=960", "logger.eval_interval_frames=160", "logger.backend=csv",
               f"logger.log_dir={tmp_path / 'runs'}", "checkpoint.best_window=5")
    assert cfg.checkpoint.best_by == "eval"  # the default
    result = train_dqn(cfg)[0]
    evals = result.eval_returns
    assert len(evals) == 1 + 960 // 160  # the untrained baseline, then every 160 frames
    frames, best = max(evals, key=lambda fr: (fr[1], -fr[0]))  # the first of the highest
    meta = read_metadata(tmp_path / "ckpt" / "best.torchrl")
    assert meta["eval"]["best_by"] == "eval" and meta["frames"] == frames
    assert meta["eval"]["reward_mean"] == pytest.approx(best)
    # the evaluations' intervals are logged beside their mean
    scalars = Path(result.run_dir) / "scalars" / "eval"
    col = lambda name: [float(line.split(",")[1]) for line in (scalars / f"{name}.csv").read_text().splitlines()]
    assert len(col("reward_ci_low")) == len(evals) == len(col("reward_ci_high"))
    assert all(lo <= m <= hi for lo, m, hi in zip(col("reward_ci_low"), col("reward_mean"), col("reward_ci_high")))
    # elapsed training seconds per evaluation, for the wall-clock curves: 0 for the baseline, then rising
    elapsed = [e["elapsed_s"] for e in result.evaluations]
    assert elapsed[0] == 0.0 and all(b >= a for a, b in zip(elapsed, elapsed[1:]))


def test_best_by_train_ma_keeps_the_thesis_rule(tmp_path):
    cfg = _toy(tmp_path, "collector.total_frames=640", "logger.eval_interval_frames=160", "checkpoint.best_window=5",
               "checkpoint.best_by=train_ma")
    result = train_dqn(cfg)[0]
    meta = read_metadata(tmp_path / "ckpt" / "best.torchrl")
    r = result.episode_returns
    assert meta["eval"]["best_by"] == "train_ma"
    assert meta["eval"]["train_reward_ma"] <= max(np.mean(r[i - 5:i]) for i in range(5, len(r) + 1)) + 1e-9
    with pytest.raises(ConfigError, match="checkpoint.best_by"):
        load_config(TOY, ["checkpoint.best_by=latest"])


def test_max_seconds_stops_the_run_with_the_final_eval_and_checkpoint(tmp_path):
    cfg = _toy(tmp_path, "collector.total_frames=10000000", "collector.max_seconds=2", "eval.final_episodes=4",
               "eval.final_num_envs=2", "logger.eval_interval_frames=0")
    result = train_dqn(cfg)[0]
    assert result.stop_reason == "max_seconds" and 0 < result.frames < 10_000_000
    assert result.seconds >= 2.0
    assert result.final_eval["episodes"] == 4
    last = read_metadata(tmp_path / "ckpt" / f"checkpoint-{result.frames:012d}.torchrl")
    assert last["frames"] == result.frames and last["eval"]["final"]["episodes"] == 4
    # a run that spends its frames says so
    assert train_dqn(_toy(tmp_path / "b", "collector.total_frames=320", "eval.final_episodes=0"))[0].stop_reason == "frames"
    with pytest.raises(ConfigError, match="collector.max_seconds"):
        load_config(TOY, ["collector.max_seconds=-1"])


def test_max_cpu_seconds_stops_the_run_after_that_much_cpu_time(tmp_path):
    import time

    cpu = time.process_time()
    result = train_dqn(_toy(tmp_path, "collector.total_frames=10000000", "collector.max_cpu_seconds=2",
                            "eval.final_episodes=0", "logger.eval_interval_frames=0"))[0]
    assert result.stop_reason == "max_cpu_seconds" and 0 < result.frames < 10_000_000
    assert time.process_time() - cpu >= 2.0 and result.cpu_seconds >= 2.0
    with pytest.raises(ConfigError, match="collector.max_cpu_seconds"):
        load_config(TOY, ["collector.max_cpu_seconds=nan"])


# -- mrt-eval on another variant and explicit seeds ----------------------------------------------
def test_mrt_eval_other_variant_and_explicit_seeds(tmp_path, capsys):
    cfg = load_config("pointfollow_fast", [f"checkpoint.dir={tmp_path / 'ck'}", "logger.backend=''",
                                           "logger.progress_bar=false", "collector.total_frames=128",
                                           "collector.learning_starts=64", "env.kwargs.max_steps=30",
                                           "logger.eval_episodes=2", "logger.eval_num_envs=2", "eval.final_episodes=0"])
    from mrt_train.algorithms.ddpg import train_ddpg

    train_ddpg(cfg)
    best = str(tmp_path / "ck" / "best.torchrl")
    assert eval_main([best, "--episodes", "3", "--num-envs", "3", "--seeds", "5,6", "--env", "disturbance=true",
                      "--env", "max_steps=20", "--json"]) == 0
    out = capsys.readouterr()
    figures = json.loads(out.out.strip().splitlines()[-1])
    assert figures["episodes"] == 6 and figures["seed"] == [5, 6] and set(figures["per_seed"]) == {"5", "6"}
    assert figures["env_kwargs"]["disturbance"] is True and figures["length_mean"] <= 20  # the variant ran
    assert figures["reward_ci_low"] <= figures["reward_mean"] <= figures["reward_ci_high"]
    assert figures["success_ci_low"] <= figures["success_rate"] <= figures["success_ci_high"]  # Wilson
    assert "episode" in out.err  # the progress bar, on stderr
    # the same seed twice gives the same figures; another variant other ones
    assert eval_main([best, "--episodes", "2", "--num-envs", "2", "--seeds", "5", "--json", "--no-progress"]) == 0
    plain = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert eval_main([best, "--episodes", "2", "--num-envs", "2", "--seeds", "5", "--json", "--no-progress"]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["reward_mean"] == plain["reward_mean"]
    assert plain["env_kwargs"]["max_steps"] == 30
    assert eval_main([best, "--env", "obs_mode=extended", "--episodes", "1"]) == 2  # another observation shape
    assert "obs" in capsys.readouterr().err
    assert eval_main([best, "--env", "novalue"]) == 2 and "KEY=VALUE" in capsys.readouterr().err


# -- benchmarks/bench.py -------------------------------------------------------------------------
def _bench(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "benchmarks.bench", *args], cwd=REPO, capture_output=True,
                          text=True, timeout=600)


def test_bench_runs_aggregates_and_regenerates_from_logs(tmp_path):
    out, md = tmp_path / "bench", tmp_path / "RESULTS.md"
    md.write_text("# Benchmark results\n\n<!-- other:start -->\nkept\n<!-- other:end -->\n")
    proc = _bench("--algorithms", "ddpg", "--tasks", "pointfollow", "--seeds", "0,1", "--max-seconds", "2",
                  "--eval-every", "100", "--eval-episodes", "2", "--final-episodes", "2",
                  "--set", "env.kwargs.max_steps=40", "--out", str(out), "--results-md", str(md))
    assert proc.returncode == 0, proc.stderr[-3000:]
    logs = sorted((out / "logs").glob("*.json"))
    assert [p.name for p in logs] == ["pointfollow_ddpg_s0.json", "pointfollow_ddpg_s1.json"]
    for p in logs:
        log = json.loads(p.read_text())
        assert log["stop_reason"] == "max_seconds" and log["seconds"] >= 2.0, log
        assert "collector.max_seconds=2.0" in log["overrides"] and "env.kwargs.max_steps=40" in log["overrides"]
        assert log["evaluations"][0]["frames"] == 0 and log["final_eval"]["episodes"] == 2
        assert (out / "checkpoints" / p.stem / "best.torchrl").exists()
    summary = json.loads((out / "summary.json").read_text())
    row = summary["pointfollow"]["ddpg"]
    finals = [json.loads(p.read_text())["final_eval"]["reward_mean"] for p in logs]
    assert row["seeds"] == [0, 1] and row["final_reward"][0] == pytest.approx(np.mean(finals))
    assert row["final_reward"][1] <= row["final_reward"][0] <= row["final_reward"][2]
    text = md.read_text()
    assert "kept" in text and "## Benchmark runner" in text and "| ddpg | 2 |" in text and "load average" in text
    png = out / "pointfollow.png"
    assert png.stat().st_size > 10_000

    # regenerate everything from the logs alone: the same tables, a new PNG, no training
    table = (out / "tables.md").read_text()
    png.unlink()
    (out / "summary.json").unlink()
    (out / "checkpoints").rename(tmp_path / "moved")  # nothing but the logs is read
    proc = _bench("--from-logs", "--out", str(out), "--results-md", str(md))
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (out / "tables.md").read_text() == table and png.exists()
    assert json.loads((out / "summary.json").read_text()) == summary
    assert md.read_text() == text


def test_bench_refuses_bad_arguments(tmp_path):
    proc = _bench("--algorithms", "a2c", "--tasks", "pointfollow", "--out", str(tmp_path), "--no-record")
    assert proc.returncode == 2 and "no preset pointfollow_a2c" in proc.stderr
    proc = _bench("--algorithms", "ddpg", "--tasks", "pointfollow", "--set", "optim.lr=-1", "--out", str(tmp_path),
                  "--no-record")
    assert proc.returncode == 2 and "optim.lr" in proc.stderr
    proc = _bench("--from-logs", "--out", str(tmp_path / "empty"), "--no-record")
    assert proc.returncode != 0 and "no run logs" in proc.stderr
