"""Stopped references: TrackConfig.hold_steps / settle_fraction and benchmarks/settling.py."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from mrt_envs.baselines import HeadingPID
from mrt_envs.dynamics import RobotConfig
from mrt_envs.envs.factories import point_follow_core

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from settling import TOLERANCE_MM, settle_rollout, summarize  # noqa: E402


def _on_reference(core) -> None:
    """Every robot exactly on its reference, heading as the leader (a zero action stays there)."""
    pose = core.pose.clone()
    pose[..., :2] = core.references()
    pose[..., 2] = core.leader.pose[:, None, 2]
    core.pose = pose
    core.measured = pose.clone()


def test_hold_steps_delays_success_by_exactly_that_many_steps():
    for hold in (0, 7):
        core = point_follow_core(4, obs_mode="extended", max_steps=None, settle_fraction=1.0, settle_radius_mm=0.0,
                                 hold_steps=hold)
        core.seed(3)
        core.reset()
        _on_reference(core)
        zero = torch.zeros(4, 1, 2)
        ends = []
        for t in range(1, 20):
            _, terminated, _, success = core.step(zero)
            if bool(terminated.any()):
                ends.append((t, bool(success.all()), bool(terminated.all())))
                break
        # the leader stops on its first step; success then waits `hold` more steps
        assert ends == [(hold + 1, True, True)]


def test_a_robot_off_its_reference_at_the_end_of_the_hold_is_no_success():
    core = point_follow_core(1, obs_mode="extended", max_steps=None, settle_fraction=1.0, hold_steps=3)
    core.seed(0)
    core.reset()
    pose = core.pose.clone()
    pose[0, 0, :2] = core.references()[0, 0] + torch.tensor([30.0, 0.0])  # 30 mm > the 10 mm tolerance
    core.pose = pose
    for _ in range(10):
        _, terminated, _, success = core.step(torch.zeros(1, 1, 2))
        assert not bool(success[0]) and not bool(terminated[0])


def test_settle_episodes_start_on_a_stopped_reference_with_any_heading():
    core = point_follow_core(400, obs_mode="extended", max_steps=None, settle_fraction=1.0, settle_radius_mm=40.0)
    core.seed(1)
    core.reset()
    assert bool((core.leader.paths.count == 1).all())
    err = core.errors()[:, 0]
    assert float(err.max()) <= 40.0 + 1e-3 and float(err.min()) < 5.0
    assert float(err.median()) > 20.0  # uniform over the disc: the median radius is 40 / sqrt(2)
    rel = torch.remainder(core.pose[:, 0, 2] - core.leader.pose[:, 2], 2 * math.pi)
    counts = torch.histc(rel, bins=4, min=0.0, max=2 * math.pi)
    assert bool((counts > 60).all()), counts  # every quadrant of headings, not only along the leader
    core.step(torch.zeros(400, 1, 2))
    assert bool(core.leader.finished.all())


def test_settle_fraction_mixes_and_defaults_keep_the_thesis_episodes():
    mixed = point_follow_core(400, obs_mode="extended", settle_fraction=0.25)
    mixed.seed(2)
    mixed.reset()
    share = float((mixed.leader.paths.count == 1).float().mean())
    assert 0.18 < share < 0.32
    plain = point_follow_core(8, obs_mode="extended")
    plain.seed(2)
    plain.reset()
    assert bool((plain.leader.paths.count > 1).all())


@pytest.mark.parametrize("kwargs, fragment", [({"settle_fraction": 1.5}, "settle_fraction=1.5 must be in [0, 1]"),
                                              ({"settle_fraction": -0.1}, "settle_fraction"),
                                              ({"hold_steps": -1}, "hold_steps"),
                                              ({"hold_steps": 2.5}, "hold_steps")])
def test_bad_hold_and_settle_settings_are_refused(kwargs, fragment):
    with pytest.raises((ValueError, TypeError), match=fragment.replace("[", r"\[").replace("]", r"\]")):
        point_follow_core(1, **kwargs)


def test_the_hold_counter_survives_a_state_round_trip_and_old_states_load():
    core = point_follow_core(2, obs_mode="extended", settle_fraction=1.0, hold_steps=50)
    core.seed(4)
    core.reset()
    for _ in range(5):
        core.step(torch.zeros(2, 1, 2))
    state = core.state_dict()
    other = point_follow_core(2, obs_mode="extended", settle_fraction=1.0, hold_steps=50)
    other.load_state_dict(state)
    assert other.stopped.tolist() == [5, 5]
    old = {k: v for k, v in state.items() if k != "stopped"}  # saved before the counter existed
    other.load_state_dict(old)
    assert other.stopped.tolist() == [0, 0]


def test_settle_rollout_tells_a_settling_controller_from_one_that_stands_still():
    robot = RobotConfig()
    pid = summarize(settle_rollout("point", False, HeadingPID(robot=robot, task="point"), 32, 0, seconds=20.0))
    assert pid["settled"] == 1.0 and pid["final_mean_mm"] < 1.0

    def stand(obs: torch.Tensor) -> torch.Tensor:
        return torch.zeros(*obs.shape[:-1], 2)

    r = settle_rollout("point", False, stand, 64, 0, seconds=20.0)
    # standing still keeps the start error: settled only where the robot started within 10 mm
    assert np.allclose(r["final"], r["last_max"]) and np.allclose(r["final"], r["trace"][0])
    assert np.array_equal(r["settled"], r["final"] < TOLERANCE_MM)
    assert 0 < int(r["settled"].sum()) < 16


def test_missions_with_each_shipped_point_follower_and_their_table(monkeypatch):
    import settling

    data = settling.run_missions([0], [])
    rows = {(r["follower"], r["disturbance"]): r for r in data["rows"]}
    assert set(rows) == {(spec, dist) for dist, specs in settling.MISSION_FOLLOWERS.items() for spec in specs}
    # mission seed 0 is one of every bundle's own mission check (python -m mrt_deploy.bundle)
    assert all(r["succeeded"] == 1 and r["failures"] == {} for r in rows.values()), rows
    lines = settling.mission_lines(data)
    assert "| bundled:point_follower_dist | yes | 1/1 [" in "\n".join(lines)


def test_settling_cli_refuses_bad_ranges():
    import settling

    with pytest.raises(SystemExit):
        settling.main(["--missions", "9-3"])
    with pytest.raises(SystemExit):
        settling.main(["--seconds", "5"])
