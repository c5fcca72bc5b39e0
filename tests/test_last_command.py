"""The ``last_command`` observation of PointFollow and the formation: the (v, w) sent on the
previous step, which under the disturbance's one-period actuation delay is the command the robot
drives during the coming step."""

from __future__ import annotations

import gymnasium as gym
import pytest
import torch

import mrt_envs  # noqa: F401  (registers the envs)
from mrt_envs.dynamics import step_pose
from mrt_envs.envs.factories import point_follow_core
from mrt_envs.formation_v0 import parallel_env

# the delay alone: no gain, bias, slip or camera noise, so the next pose is a function of the
# pose and the command in flight only
DELAY_ONLY = {"wheel_gain_std": 0.0, "wheel_bias_std_mm_s": 0.0, "slip_std": 0.0, "pose_noise_mm": 0.0,
              "heading_noise_rad": 0.0, "delay_steps": 1}


def _random_actions(core, gen):
    u = torch.rand(core.num_envs, core.n, 2, generator=gen) * 2 - 1
    return u * core.high * 0.5  # inside the box, away from wheel saturation


def test_the_last_command_is_the_one_the_robot_drives_next():
    core = point_follow_core(16, obs_mode="extended", last_command=True, disturbance=DELAY_ONLY)
    core.seed(3)
    core.reset()
    assert core.obs_dim == 9
    torch.testing.assert_close(core.observation()[..., 7:], torch.zeros(16, 1, 2))  # nothing sent yet
    gen = torch.Generator().manual_seed(0)
    for _ in range(5):
        sent = _random_actions(core, gen)
        core.step(sent)
        in_flight = core.observation()[..., 7:]
        torch.testing.assert_close(in_flight, sent)
        before = core.pose.clone()
        core.step(_random_actions(core, gen))  # a new command: the robot drives the one in flight
        expected = step_pose(before, in_flight[..., 0], in_flight[..., 1], core.robot.dt_s)
        torch.testing.assert_close(core.pose, expected)


def test_the_last_command_is_zero_after_a_reset_of_that_world_only():
    core = point_follow_core(4, obs_mode="basic", last_command=True)
    core.seed(0)
    core.reset()
    sent = torch.tensor([[[50.0, 0.5]], [[-20.0, 0.1]], [[10.0, -1.0]], [[0.0, 0.0]]])
    core.step(sent)
    core.reset(torch.tensor([True, False, True, False]))
    obs = core.observation()
    assert obs.shape == (4, 1, 4)
    torch.testing.assert_close(obs[[0, 2], :, 2:], torch.zeros(2, 1, 2))
    torch.testing.assert_close(obs[[1, 3], :, 2:], sent[[1, 3]])


def test_the_last_command_survives_a_state_dict_round_trip():
    core = point_follow_core(3, obs_mode="extended", last_command=True, disturbance=True)
    core.seed(1)
    core.reset()
    core.step(torch.tensor([[[30.0, 0.2]]] * 3))
    state = core.state_dict()
    other = point_follow_core(3, obs_mode="extended", last_command=True, disturbance=True)
    other.load_state_dict(state)
    torch.testing.assert_close(other.observation(), core.observation())


def test_off_by_default_and_in_the_gymnasium_and_pettingzoo_spaces():
    assert gym.make("mrt_envs/PointFollow-v0", obs_mode="extended").observation_space.shape == (7,)
    env = gym.make("mrt_envs/PointFollow-v0", obs_mode="extended", last_command=True, disturbance=True)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (9,) and env.observation_space.contains(obs)
    obs, *_ = env.step([120.0, -0.7])
    assert env.observation_space.contains(obs)
    assert obs[-2:].tolist() == pytest.approx([120.0, -0.7])
    par = parallel_env(obs_mode="basic", neighbours=True, last_command=True)
    obs, _ = par.reset(seed=0)
    agent = par.agents[0]
    assert obs[agent].shape == par.observation_space(agent).shape == (2 + 4 + 2,)
    obs, *_ = par.step({a: [100.0, 1.0] for a in par.agents})
    assert all(par.observation_space(a).contains(obs[a]) for a in par.agents)
    assert obs[agent][-2:].tolist() == pytest.approx([100.0, 1.0])


@pytest.mark.parametrize("value", ["yes", 1, None])
def test_a_bad_last_command_is_refused_by_name(value):
    with pytest.raises((TypeError, ValueError), match="last_command"):
        point_follow_core(1, last_command=value)
