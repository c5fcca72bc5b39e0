"""The trainers on the project's own envs (mrt_envs): every preset builds and takes a gradient
step (the learning tests are in test_train_learning.py and test_train_marl.py)."""

from __future__ import annotations

import pytest
import torch

pytest.importorskip("mrt_envs.torchrl_envs")

from mrt_train.config import available_presets, load_config  # noqa: E402
from mrt_train.train import train  # noqa: E402

# every preset on the project's envs, the multi-agent formation_* ones (ippo / mappo) included:
# train() dispatches them like the others (their learning test is in test_train_marl.py)
MRT_PRESETS = [p for p in available_presets() if not p.startswith("standin/")]


def _tiny(name: str) -> list[str]:
    cfg = load_config(name)
    over = ["logger.backend=''", "checkpoint.dir=''", "logger.eval_episodes=1", "logger.eval_interval_frames=0",
            "collector.total_episodes=-1", "env.num_envs=2", "eval.final_episodes=0"]
    if cfg.experiment.algorithm in ("ppo", "ippo", "mappo"):
        over += ["collector.frames_per_batch=64", "collector.total_frames=64", "buffer.batch_size=32", "loss.epochs=1"]
    else:
        over += ["collector.frames_per_batch=32", "collector.total_frames=64", "collector.learning_starts=32",
                 "buffer.batch_size=16"]
    if cfg.env.id.endswith("GridPath-v0"):
        # the thesis nets at 4x172x300 cost seconds per step on 2 cores; their shapes are tested
        # in test_train_networks (and test_gridpath_thesis_obs_with_the_fig_3_8_net below).
        over += ["env.kwargs.obs_mode=compact", "env.kwargs.max_steps=30"]
        over += ["network.encoder=compact"]
    else:
        over += ["env.kwargs.max_steps=30"]
    return over


@pytest.mark.parametrize("name", MRT_PRESETS)
def test_every_preset_builds_and_updates_on_its_env(name):
    cfg = load_config(name, _tiny(name))
    result = train(cfg)
    assert result.frames >= 64 and result.updates >= 1
    assert len(result.eval_returns) >= 1


def test_gridpath_thesis_obs_with_the_fig_3_8_net():
    over = _tiny("gridpath_dqn_conv")
    over = [o for o in over if not o.startswith(("env.kwargs.obs_mode", "network.encoder"))]
    cfg = load_config("gridpath_dqn_conv", over + ["env.num_envs=1", "collector.frames_per_batch=16",
                                                   "collector.total_frames=32", "collector.learning_starts=16"])
    assert cfg.env.kwargs.obs_mode == "thesis" and cfg.network.encoder == "conv"
    result = train(cfg)
    assert result.updates >= 1


def test_reward_shift_adds_to_every_reward_and_to_the_return():
    from mrt_train.common import make_env
    from mrt_train.config import load_config

    out = {}
    for shift in (0.0, -1.0):
        env = make_env(load_config("pointfollow_best", [f"env.reward_shift={shift}"]).env, 3, num_envs=2)
        td = env.reset()
        rewards, returns = [], []
        for _ in range(6):
            td.set("action", torch.full((2, 2), 0.3))
            stepped, td = env.step_and_maybe_reset(td)
            rewards.append(stepped.get(("next", "reward")).clone())
            returns.append(stepped.get(("next", "episode_reward")).clone())
        out[shift] = torch.stack(rewards), torch.stack(returns)
    torch.testing.assert_close(out[-1.0][0], out[0.0][0] - 1.0)
    torch.testing.assert_close(out[-1.0][1], out[0.0][1] - torch.arange(1, 7).view(6, 1, 1).float())


def test_the_hydra_training_env_gets_the_reward_shift(tmp_path):
    """mrt-train builds its training env through the Hydra target (mrt_train.app.make_training_env):
    the shift must reach it, not only the evaluation envs."""
    from mrt_train.app import make_training_env

    envs = {shift: make_training_env("mrt_envs/PointFollow-v0", 2, {"max_steps": 400}, seed=3, reward_shift=shift)
            for shift in (0.0, -1.0)}
    rewards = {}
    for shift, env in envs.items():
        td = env.reset()
        td.set("action", torch.full((2, 2), 0.3))
        rewards[shift] = env.step(td).get(("next", "reward"))
    torch.testing.assert_close(rewards[-1.0], rewards[0.0] - 1.0)
