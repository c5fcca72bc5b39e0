"""PPO (Beta policy, and the discrete shared-trunk variant), DDPG and SAC on stand-ins."""

from __future__ import annotations

from torchrl.collectors import Collector

from mrt_train.algorithms.ddpg import train_ddpg
from mrt_train.algorithms.ppo import train_ppo
from mrt_train.algorithms.sac import train_sac
from mrt_train.common import make_env, setup
from mrt_train.config import from_dict, load_config
from mrt_train.distributions import ScaledBeta


def _gain(result) -> tuple[float, float]:
    return result.eval_returns[0][1], result.eval_returns[-1][1]


def test_ppo_beta_learns_pendulum():
    result, parts = train_ppo(load_config("standin/pendulum_ppo"))
    before, after = _gain(result)
    assert after >= before + 400, result.eval_returns  # measured: about -1200 -> -135
    assert result.mean_return(last=8) >= result.mean_return(first=8) + 300
    assert isinstance(parts.policy.get_dist(make_env(load_config("standin/pendulum_ppo").env, 0).reset()), ScaledBeta)


def test_ppo_discrete_shared_trunk_on_the_toy_grid():
    cfg = from_dict({
        "experiment": {"name": "toygrid_ppo", "algorithm": "ppo"},
        "env": {"id": "fake/ToyGridPath", "num_envs": 4, "kwargs": {"max_steps": 20}},
        "collector": {"frames_per_batch": 128, "total_frames": 256}, "buffer": {"batch_size": 32},
        "loss": {"epochs": 2}, "network": {"encoder": "compact", "head_cells": [64]},
        "logger": {"eval_episodes": 2, "eval_num_envs": 2}})
    result, parts = train_ppo(cfg)
    assert result.updates == 2 * 2 * 4
    # one trunk feeds both heads (fig. 3.13): the actor's and the critic's first module are the same
    assert parts.policy.module[0] is parts.critic.module[0]


def test_ddpg_learns_pendulum():
    result, parts = train_ddpg(load_config("standin/pendulum_ddpg"))
    before, after = _gain(result)
    assert after >= before + 400, result.eval_returns


def test_sac_v2_learns_pendulum():
    result, parts = train_sac(load_config("standin/pendulum_sac"))
    before, after = _gain(result)
    assert after >= before + 400, result.eval_returns


def test_sac_v1_has_a_value_network_and_runs():
    cfg = load_config("standin/pendulum_sac", ["loss.version=1", "collector.total_frames=700",
                                               "logger.eval_episodes=1"])
    result, parts = train_sac(cfg)
    assert parts.loss._version == 1 and parts.loss.value_network_params is not None  # algorithm 5: V + target V
    assert result.updates > 0
    metrics = parts.update(_sample(cfg, parts))
    assert "loss/value" in metrics


def _sample(cfg, parts):
    setup(cfg)
    env = make_env(cfg.env, 1)
    col = Collector(env, parts.exploration_policy, frames_per_batch=64, total_frames=64,
                    auto_register_policy_transforms=False)
    data = next(iter(col)).reshape(-1)
    col.shutdown()
    return data
