"""The tracking error of evaluations: the distance to the reference itself (PathFollow: the
cross-track distance to the path polyline, not the distance to the current waypoint)."""

import pytest
import torch
from omegaconf import OmegaConf

import mrt_envs
from mrt_envs.validation import ArgumentError
from mrt_train.common import evaluate_episodes, make_env, summarize_episodes


def _step(env, v=150.0, w=0.3):
    td = env.reset()
    td.set("action", torch.tensor([[v, w]]).expand(env.num_envs, 2).clone())
    return env.step(td)["next"]


def test_pathfollow_tracking_error_is_the_cross_track_distance():
    env = mrt_envs.make_batched("mrt_envs/PathFollow-v0", 8, tracking_error=True)
    env.set_seed(3)
    nxt = _step(env)
    track = nxt["tracking_error"][:, 0]
    assert torch.allclose(track, env.core.cross_track_errors())
    # the distance to the waypoint is another figure: far larger than the robot's distance to the path
    assert (nxt["distance_error"][:, 0] > track + 1.0).all()


def test_tracking_error_is_opt_in_and_checked():
    env = mrt_envs.make_batched("mrt_envs/PathFollow-v0", 2)
    assert "tracking_error" not in env.observation_spec.keys()
    with pytest.raises(ArgumentError, match="tracking_error"):
        mrt_envs.make_batched("mrt_envs/PointFollow-v0", 2, tracking_error="yes")
    point = mrt_envs.make_batched("mrt_envs/PointFollow-v0", 4, tracking_error=True)
    point.set_seed(0)
    nxt = _step(point)
    assert torch.equal(nxt["tracking_error"], nxt["distance_error"])  # the moving point is the reference


def test_evaluation_env_reports_the_episode_tracking_error():
    cfg = OmegaConf.create({"id": "mrt_envs/PathFollow-v0", "num_envs": 4, "kwargs": {"max_steps": 30}})
    env = make_env(cfg, seed=5, evaluation=True)

    class Straight(torch.nn.Module):  # drives straight at half speed in the scaled [-1, 1] box
        def forward(self, td):
            td.set("action", torch.tensor([[0.5, 0.0]]).expand(td.batch_size[0], 2).clone())
            return td

    episodes = evaluate_episodes(Straight(), env, 4)
    assert len(episodes) == 4
    for e in episodes:
        assert 0.0 <= e["tracking_error_mm"] <= e["tracking_error_max_mm"]
        assert e["tracking_error_mm"] < e["distance_error_mm"]
    figures = summarize_episodes(episodes)
    assert figures["tracking_error_ci_low"] <= figures["tracking_error_mean_mm"] <= figures["tracking_error_ci_high"]
    assert figures["tracking_error_worst_mm"] == max(e["tracking_error_max_mm"] for e in episodes)
    assert "tracking_error" not in make_env(cfg, seed=5).observation_spec.keys()  # training envs: no extra cost
