"""benchmarks/fast_ablation.py: variant parsing, the record two processes share, the table's
time to quality, and one variant end to end on a tiny budget (validation episodes, not the
peers' test episodes)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import fast_ablation as fa  # noqa: E402
import peers  # noqa: E402

from test_peers import TINY_GRID  # noqa: E402


def test_parse_variant_splits_the_name_from_its_overrides_and_rejects_a_bare_name():
    assert fa.parse_variant("lr 2e-3=optim.lr=0.002;demo.ratio=0") == ("lr 2e-3", ["optim.lr=0.002", "demo.ratio=0"])
    assert fa.parse_variant("preset=") == ("preset", [])
    with pytest.raises(argparse.ArgumentTypeError, match="NAME=OVERRIDE"):
        fa.parse_variant("optim.lr")


def test_the_validation_seed_is_not_a_test_seed():
    assert fa.VALIDATION_SEED != peers.GRID_TEST_SEED
    assert not 700_000 <= fa.VALIDATION_SEED <= 740_000  # planner.py's test and validation maps


def _run(variant, seed, curve, success=0.97):
    return {"variant": variant, "overrides": ["optim.lr=0.001"] if variant == "b" else [], "seed": seed,
            "commit": "abc", "load_before": 1.0, "load_after": 1.5, "success_rate": success, "fps_cpu": 1000.0,
            "curve": [{"cpu_s": t, "frames": int(t * 1000), "success_rate": s} for t, s in curve]}


HEAD = {"machine": "m", "preset": "gridpath_fast_margin", "seconds": 100.0, "snapshot": 15.0, "episodes": 50,
        "validation_seed": fa.VALIDATION_SEED, "env_kwargs": {"max_steps": 100}}


def test_store_merges_seeds_from_two_processes_and_replaces_a_rerun(tmp_path):
    out = tmp_path / "a.json"
    fa.store(out, {**HEAD, "commands": ["cmd --seeds 0"]}, _run("a", 0, [(15, 0.5)]))
    fa.store(out, {**HEAD, "commands": ["cmd --seeds 1"]}, _run("a", 1, [(15, 0.6)]))
    fa.store(out, {**HEAD, "commands": ["cmd --seeds 0"]}, _run("a", 0, [(15, 0.7)]))
    record = json.loads(out.read_text())
    assert record["commands"] == ["cmd --seeds 0", "cmd --seeds 1"]
    assert sorted((r["seed"], r["curve"][0]["success_rate"]) for r in record["runs"]) == [(0, 0.7), (1, 0.6)]
    # another budget: the old runs are not comparable and are dropped
    fa.store(out, {**HEAD, "seconds": 50.0, "commands": ["cmd"]}, _run("a", 2, [(15, 0.5)]))
    assert [r["seed"] for r in json.loads(out.read_text())["runs"]] == [2]


def test_the_table_gives_each_seeds_time_to_quality_and_a_median_only_when_all_reached(tmp_path):
    record = {**HEAD, "commands": ["cmd"], "runs": [
        _run("a", 0, [(15, 0.8), (30, 0.91), (45, 0.96)]), _run("a", 1, [(15, 0.92), (30, 0.93), (45, 0.94)]),
        _run("b", 0, [(15, 0.95)]), _run("b", 1, [(15, 0.90), (30, 0.96)])]}
    lines = fa.section_lines(record)
    row_a = next(x for x in lines if x.startswith("| a |"))
    row_b = next(x for x in lines if x.startswith("| b |"))
    assert "| 30, 15 (22) | 45, - |" in row_a  # seed 1 never reached 0.95: no median
    assert "| 15, 15 (15) | 15, 30 (22) |" in row_b and "`optim.lr=0.001`" in row_b
    assert fa.plot(record, tmp_path / "f.png").stat().st_size > 1000


def test_one_variant_trains_and_is_scored_on_the_validation_episodes(monkeypatch):
    seeds = []
    real = peers.held_out

    def spy(policy, env_cfg, seed, episodes):
        seeds.append(seed)
        return real(policy, env_cfg, seed, episodes)

    monkeypatch.setattr(peers, "held_out", spy)
    rec = fa.run_variant("gridpath_fast_margin", TINY_GRID, 0, seconds=3.0, snapshot=1.0, episodes=4)
    assert set(seeds) == {fa.VALIDATION_SEED} and len(seeds) == len(rec["curve"])
    assert rec["episodes"] == 4 and rec["frames"] > 0 and rec["fps_cpu"] > 0
    assert rec["curve"][-1].get("final") and len(rec["curve"]) >= 2
    assert "optimal_returns" not in rec


def test_every_built_in_variant_starts_from_the_settings_before_the_choice():
    assert fa.merged(["a=1", "b=2"], ["a=3"]) == ["a=3", "b=2"]
    first, *rest = fa.VARIANTS.values()
    assert first == fa.BEFORE
    for overrides in rest:
        keys = [o.split("=", 1)[0] for o in overrides]
        assert len(keys) == len(set(keys)) and {o.split("=", 1)[0] for o in fa.BEFORE} <= set(keys)
    # the preset as it stands is the variant the ablation chose
    from mrt_train.config import load_config

    chosen = load_config(fa.PRESET, fa.VARIANTS["lr 1e-3, batch 64 x 6 updates (the preset now)"])
    assert chosen == load_config(fa.PRESET)


def test_a_preset_of_another_task_is_refused_before_training_and_the_right_task_named(capsys):
    with pytest.raises(SystemExit):
        fa.main(["--preset", "pathfollow_best", "--seeds", "0"])
    err = capsys.readouterr().err
    assert "a dqn preset's on mrt_envs/GridPath-v0" in err and "give --task pathfollow" in err
    with pytest.raises(SystemExit):
        fa.main(["--task", "pathfollow", "--preset", "gridpath_fast", "--seeds", "0"])
    assert "give --task gridpath" in capsys.readouterr().err


def test_the_pathfollow_task_validates_on_its_own_seed_and_starts_from_pathfollow_best():
    task = fa.TASKS["pathfollow"]
    assert task.validation_seed not in (peers.PATH_TEST_SEED, 900_000, 10_000)  # peers', trackers.py's test / selection
    assert task.targets == peers.PATH_TARGETS and task.section != fa.TASKS["gridpath"].section
    from mrt_train.config import load_config

    def training(cfg):  # what a run trains: every section but its name, source and clock
        return {k: cfg[k] for k in ("env", "loss", "network", "optim", "buffer")} | {
            "frames_per_batch": cfg.collector.frames_per_batch}

    first, *rest = task.variants.values()
    assert training(load_config(task.preset, first)) == training(load_config("pathfollow_best"))
    for overrides in rest:
        assert {o.split("=", 1)[0] for o in task.before} <= {o.split("=", 1)[0] for o in overrides}
    assert training(load_config(task.preset, task.variants[task.chosen])) == training(load_config(task.preset))


def test_a_pathfollow_variant_is_scored_in_the_tasks_reward_on_its_validation_episodes(monkeypatch, tmp_path):
    seeds, envs = [], []
    real = peers.held_out

    def spy(policy, env_cfg, seed, episodes):
        seeds.append(seed)
        envs.append(env_cfg)
        return real(policy, env_cfg, seed, episodes)

    monkeypatch.setattr(peers, "held_out", spy)
    out = tmp_path / "p.json"
    fa.main(["--task", "pathfollow", "--seeds", "0", "--seconds", "2", "--snapshot", "1", "--episodes", "4",
             "--variant", "tiny=env.num_envs=8;collector.frames_per_batch=256;buffer.capacity=256", "--out", str(out)])
    record = json.loads(out.read_text())
    run = record["runs"][0]
    assert set(seeds) == {fa.PATH_VALIDATION_SEED} and record["validation_seed"] == fa.PATH_VALIDATION_SEED
    # the training-only shaping and reward shift are off in the scored episodes
    assert all("cross_track_weight" not in e["kwargs"] and e["reward_shift"] == 0.0 for e in envs)
    assert run["train_kwargs"]["cross_track_weight"] > 0 and "cross_track_weight" not in run["eval_kwargs"]
    assert record["preset"] == fa.PATH_PRESET and record["seconds"] == 2.0 and run["curve"][-1].get("final")
    lines = fa.section_lines(record, fa.TASKS["pathfollow"])
    assert lines[0].startswith("## Fast PathFollow PPO preset") and "cross-track error <= 3 mm" in "\n".join(lines)
