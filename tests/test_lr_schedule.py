"""optim.lr_schedule: the factor's shape, the config's checks, and what a run's optimiser gets."""

from __future__ import annotations

import math

import pytest

from mrt_train.config import ConfigError, lr_factor, load_config, validate

TOY = "standin/toygrid_ddqn_astar"


@pytest.mark.parametrize("schedule", ["linear", "cosine"])
def test_decaying_schedules_fall_from_one_to_the_end_factor(schedule):
    steps = [lr_factor(schedule, p / 20, 0.1) for p in range(21)]
    assert steps[0] == pytest.approx(1.0) and steps[-1] == pytest.approx(0.1)
    assert all(a > b for a, b in zip(steps, steps[1:])), steps  # strictly decreasing
    assert lr_factor(schedule, 0.5, 0.1) == pytest.approx(0.55)  # both pass the midpoint halfway
    assert lr_factor(schedule, 1.7, 0.1) == pytest.approx(0.1) and lr_factor(schedule, -1, 0.1) == 1.0


def test_cosine_is_flatter_than_linear_at_the_ends():
    assert lr_factor("cosine", 0.1) > lr_factor("linear", 0.1) and lr_factor("cosine", 0.9) < lr_factor("linear", 0.9)
    assert lr_factor("cosine", 0.25) == pytest.approx(0.5 * (1 + math.cos(math.pi / 4)))


def test_constant_is_one_and_unknown_schedules_are_refused():
    assert all(lr_factor("constant", p / 4, 0.5) == 1.0 for p in range(5))
    with pytest.raises(ValueError, match="optim.lr_schedule must be one of"):
        lr_factor("step", 0.5)


@pytest.mark.parametrize("override, key", [("optim.lr_schedule=exponential", "optim.lr_schedule"),
                                           ("optim.lr_end_factor=1.5", "optim.lr_end_factor"),
                                           ("optim.lr_end_factor=-0.1", "optim.lr_end_factor")])
def test_config_refuses_bad_schedules_by_name(override, key):
    with pytest.raises(ConfigError, match=key):
        validate(load_config(TOY, [override]))


def _run(tmp_path, *overrides):
    total, per_batch = 512, 64
    cfg = load_config(TOY, ["collector.learning_starts=128", f"collector.total_frames={total}",
                            f"collector.frames_per_batch={per_batch}", "logger.backend=''",
                            "logger.progress_bar=false", "logger.eval_interval_frames=0", "eval.final_episodes=0",
                            f"checkpoint.dir={tmp_path}", "checkpoint.interval_frames=0", *overrides])
    from mrt_train.algorithms.dqn import train_dqn

    result, parts = train_dqn(cfg)
    return cfg, result, parts, (total - per_batch) / total  # the last batch's progress when its lr was set


def test_a_run_trains_its_last_batch_at_the_scheduled_lr(tmp_path):
    cfg, result, parts, last = _run(tmp_path, "optim.lr_schedule=linear", "optim.lr_end_factor=0.2")
    assert result.updates > 0
    for group in parts.optimizer.param_groups:
        assert group["base_lr"] == pytest.approx(cfg.optim.lr)
        assert group["lr"] == pytest.approx(cfg.optim.lr * lr_factor("linear", last, 0.2))
        assert group["lr"] < 0.4 * cfg.optim.lr


def test_constant_leaves_the_optimiser_alone(tmp_path):
    cfg, _, parts, _ = _run(tmp_path)
    assert all(g["lr"] == cfg.optim.lr and "base_lr" not in g for g in parts.optimizer.param_groups)
