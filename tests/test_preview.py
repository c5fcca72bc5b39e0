"""The ``preview_steps`` observation of PointFollow and the formation: where each robot's
reference will be after each of the next k steps, from the virtual leader's own PID."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

import mrt_envs  # noqa: F401  (registers the envs)
from mrt_envs.envs.factories import point_follow_core
from mrt_envs.formation_v0 import build_formation_core, parallel_env
from mrt_envs.geometry import compose


def _world(core, local):
    """Robot-frame (dx, dy) [B, n, k, 2] -> world points, from the measured poses."""
    p = core.measured[..., None, :]
    c, s = torch.cos(p[..., 2]), torch.sin(p[..., 2])
    x = p[..., 0] + c * local[..., 0] - s * local[..., 1]
    y = p[..., 1] + s * local[..., 0] + c * local[..., 1]
    return torch.stack((x, y), dim=-1)


@pytest.mark.parametrize("disturbance", [False, True])
def test_the_preview_is_where_the_references_go_whatever_the_robots_do(disturbance):
    k = 3
    core = build_formation_core(8, 3, None, None, 600, "cpu",
                                {"obs_mode": "extended", "preview_steps": k, "last_command": True,
                                 "disturbance": disturbance})[0]
    core.seed(5)
    core.reset()
    assert core.obs_dim == 7 + 2 * k + 2
    gen = torch.Generator().manual_seed(0)
    for t in range(40):  # the leader turns in these steps on most of the 8 maps
        obs = core.observation()
        ahead = _world(core, obs[..., 7:7 + 2 * k].reshape(8, 3, k, 2))
        leader_before = core.leader.state_dict()
        core.observation()  # previewing changes nothing of the leader's state (pose, waypoint, PID memory)
        after = core.leader.state_dict()
        for key in core.leader.STATE:
            torch.testing.assert_close(after[key], leader_before[key], rtol=0, atol=0)
        futures = []
        for _ in range(k):
            u = (torch.rand(8, 3, 2, generator=gen) * 2 - 1) * core.high
            core.step(u)
            futures.append(core.references().clone())
            torch.testing.assert_close(core.references(), compose(core.leader.pose[:, None], core.offsets[None]))
        # under the disturbance the camera noise moves the measured pose, not the world points
        torch.testing.assert_close(ahead, torch.stack(futures, dim=2), atol=1e-2, rtol=0)
        core.reset()  # a fresh start each round: the previews start at the same leader state
        for _ in range(t % 7):
            core.step(torch.zeros(8, 3, 2))


def test_the_first_preview_is_the_reference_the_step_is_scored_on():
    core = point_follow_core(16, obs_mode="basic", preview_steps=1)
    core.seed(2)
    core.reset()
    for _ in range(30):
        obs = core.observation()
        target = _world(core, obs[..., 2:4].reshape(16, 1, 1, 2))[..., 0, :]
        core.step(torch.zeros(16, 1, 2))
        torch.testing.assert_close(core.references(), target, atol=1e-3, rtol=0)


def test_off_by_default_and_in_the_gymnasium_and_pettingzoo_spaces():
    assert gym.make("mrt_envs/PointFollow-v0", obs_mode="extended").observation_space.shape == (7,)
    env = gym.make("mrt_envs/PointFollow-v0", obs_mode="extended", preview_steps=2, last_command=True)
    obs, _ = env.reset(seed=0)
    assert obs.shape == env.observation_space.shape == (13,)
    for _ in range(20):
        obs, *_ = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs)
    assert obs[-2:].tolist() != [0.0, 0.0]  # the last command stays last
    par = parallel_env(obs_mode="extended", neighbours=True, preview_steps=3)
    obs, _ = par.reset(seed=0)
    for _ in range(20):
        obs, *_ = par.step({a: np.zeros(2, np.float32) for a in par.agents})
        for a in par.agents:
            assert obs[a].shape == par.observation_space(a).shape == (7 + 4 + 6,)
            assert par.observation_space(a).contains(obs[a])


@pytest.mark.parametrize("value", [-1, 1.5, "2", None])
def test_a_bad_preview_length_is_refused_with_its_name(value):
    with pytest.raises((TypeError, ValueError), match="preview_steps"):
        point_follow_core(2, preview_steps=value)
