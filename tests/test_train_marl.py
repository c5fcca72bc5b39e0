"""Formation training (mrt_train.marl): the thesis's one-point-follower-per-robot adapter, and
IPPO / MAPPO with shared parameters. The learning tests assert measured outcomes with margin
(fixed seeds, one torch thread); the numbers they were sized on are in the comments. The
thesis approach on a trained point follower is tested in tests/test_train_learning.py, which
trains that follower anyway."""

from __future__ import annotations

import json

import pytest
import torch
from torchrl.modules import MultiAgentMLP

from mrt_train.config import ConfigError, load_config
from mrt_train.distributions import ScaledBeta
from mrt_train.marl import (PerRobotPolicy, formation_env_for, load_marl_config, main, make_formation_env,
                            make_marl_ppo, train_marl)

QUIET = ["logger.backend=''", "checkpoint.dir=''"]


@pytest.fixture(autouse=True)
def _one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _tiny(preset: str, *overrides: str):
    return load_marl_config(preset, [*QUIET, "env.num_envs=4", "collector.frames_per_batch=128",
                                     "collector.total_frames=256", "buffer.batch_size=64", "loss.epochs=1",
                                     "logger.eval_episodes=2", "logger.eval_num_envs=2",
                                     "env.kwargs.max_steps=50", *overrides])


def test_formation_presets_load_and_validate():
    for name in ("formation_ippo", "formation_mappo", "formation_ippo_fast", "formation_mappo_fast"):
        cfg = load_marl_config(name)
        assert cfg.experiment.algorithm in ("ippo", "mappo") and cfg.env.id == "mrt_envs/Formation-v0"
    with pytest.raises(ConfigError, match="loss.critic_input"):
        load_marl_config("formation_mappo_fast", ["loss.critic_input=leader"])
    with pytest.raises(ConfigError, match="buffer.batch_size"):
        load_marl_config("formation_mappo_fast", ["buffer.batch_size=300"])


def test_shared_actor_and_critics_per_algorithm():
    cfg = _tiny("formation_mappo_fast")
    env = make_formation_env(cfg.env, 0)
    mappo = make_marl_ppo(cfg, env)
    actor_mlp = mappo.policy.module[0].module[0]
    assert isinstance(actor_mlp, MultiAgentMLP) and actor_mlp.share_params and not actor_mlp.centralized
    assert mappo.critic.module.centralized and mappo.critic.module.share_params
    td = mappo.policy(env.reset())
    assert td["agents", "action"].shape == (4, 3, 2) and td["agents", "action"].abs().max() <= 1.0
    assert isinstance(mappo.policy.get_dist(td), ScaledBeta)
    ippo = make_marl_ppo(_tiny("formation_ippo_fast"), env)
    assert not ippo.critic.module.centralized
    state = make_marl_ppo(_tiny("formation_mappo_fast", "loss.critic_input=state"), env)
    assert state.critic.in_keys == ["state"]
    assert state.critic(env.reset())["agents", "state_value"].shape == (4, 3, 1)


@pytest.mark.parametrize("preset,extra", [("formation_ippo_fast", []), ("formation_mappo_fast", ["loss.critic_input=state"]),
                                          ("formation_mappo_fast", ["loss.policy=tanh_normal"])])
def test_marl_smoke(preset, extra):
    result, parts = train_marl(_tiny(preset, *extra))
    assert result.frames == 256 and result.updates == 2 * 2
    assert len(result.eval_returns) == len(result.eval_line_errors) == len(result.eval_success) == 2
    assert all(torch.isfinite(p).all() for p in parts.loss.parameters())


def test_marl_cli_prints_a_summary(capsys):
    assert main(["formation_mappo_fast", *QUIET, "env.num_envs=4", "collector.frames_per_batch=128",
                 "collector.total_frames=128", "buffer.batch_size=64", "loss.epochs=1", "logger.eval_episodes=2",
                 "logger.eval_num_envs=2", "env.kwargs.max_steps=50"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["frames"] == 128 and len(summary["eval_line_error_mm"]) == 2


def test_per_robot_policy_runs_a_single_agent_policy_on_every_robot():
    seen = []

    class Recorder(torch.nn.Module):
        def forward(self, obs):
            seen.append(obs.shape)
            return torch.tanh(obs[..., :2])

    from tensordict.nn import TensorDictModule

    policy = PerRobotPolicy(TensorDictModule(Recorder(), in_keys=["observation"], out_keys=["action"]))
    env = formation_env_for(load_config("pointfollow_fast").env, seed=0, num_envs=3)
    td = policy(env.reset())
    assert seen == [torch.Size([3, 3, 2])] and td["agents", "action"].shape == (3, 3, 2)
    env.step(td)


def test_mappo_learns_the_formation():
    """MAPPO fast preset cut to 61,440 frames (~30 s alone on 2 cores). Measured (seed 0): eval
    return -139 -> -105 (20k frames) -> 402 (41k) -> 422 (61k), success 0 -> 0.375 -> 1.0; train
    return of the first 10 episodes -134, of the last ~450; mean |line error| 10 -> 7.6 mm (the
    untrained robots abort after ~20 steps, so their short episodes show small line errors)."""
    result, _ = train_marl(load_marl_config("formation_mappo_fast", [*QUIET, "collector.total_frames=61440"]))
    (_, before), (_, after) = result.eval_returns[0], result.eval_returns[-1]
    assert after >= before + 300, result.eval_returns
    assert result.eval_success[-1][1] >= 0.4 > result.eval_success[0][1], result.eval_success
    assert result.eval_line_errors[-1][1] < 15.0, result.eval_line_errors
    assert result.mean_return(last=20) >= result.mean_return(first=20) + 200
