"""Residual policies (mrt_train.residual): a zero correction is the classical controller exactly,
in training envs and in the deployed policy; bad settings are refused by name."""

import pytest
import torch
from omegaconf import OmegaConf

from mrt_envs.baselines import Kanayama, PurePursuit
from mrt_train.common import make_env
from mrt_train.config import ConfigError, load_config

SCALE = [0.01, 1.0, 0.01, 0.01, 1.0, 0.01, 1.0]
BOX = torch.tensor([200.0, 2.0])


def _env(env_id, residual, disturbance=True, seed=5):
    cfg = {"id": env_id, "num_envs": 4, "obs_scale": SCALE,
           "kwargs": {"max_steps": 400, "obs_mode": "extended", "disturbance": disturbance}}
    if residual:
        cfg.update(residual=residual, residual_scale=0.5)
    return make_env(OmegaConf.create(cfg), seed)


@pytest.mark.parametrize("env_id, residual, controller", [("mrt_envs/PointFollow-v0", "kanayama", Kanayama()),
                                                          ("mrt_envs/PathFollow-v0", "pure_pursuit", PurePursuit())])
def test_a_zero_correction_drives_exactly_as_the_classical_controller(env_id, residual, controller):
    res, ref = _env(env_id, residual), _env(env_id, None)
    td_r, td_c = res.reset(), ref.reset()
    scale = torch.tensor(SCALE)
    for _ in range(150):
        td_r["action"] = torch.zeros(4, 2)
        td_c["action"] = controller(td_c["observation"] / scale) / BOX
        out_r, td_r = res.step_and_maybe_reset(td_r)
        out_c, td_c = ref.step_and_maybe_reset(td_c)
        assert torch.equal(out_r["next", "observation"], out_c["next", "observation"])
        assert torch.equal(out_r["next", "reward"], out_c["next", "reward"])
        assert torch.equal(out_r["action"], torch.zeros(4, 2))  # the buffer stores the correction


def test_the_correction_is_added_in_the_normalised_box_and_clamped():
    env = _env("mrt_envs/PointFollow-v0", "kanayama")
    residual = env.transform[-1]
    td = env.reset()
    base = residual.base_action(td["observation"])
    td["action"] = torch.tensor([[1.0, -1.0], [0.2, 0.0], [-1.0, 1.0], [0.0, 0.0]])
    out = residual.inv(td.clone())["action"]
    assert torch.allclose(out, (base + 0.5 * td["action"]).clamp(-1, 1))


def test_the_deployed_policy_applies_the_residual_as_the_env_does():
    """mrt-deploy's wrapper of a trained policy (the transforms of the checkpoint's env) on a
    residual DDPG actor as built for training, whose last layer starts at zero: Kanayama."""
    from pathlib import Path

    from mrt_deploy.policies import TrainedPolicy
    from mrt_train.evaluate import build_policy

    cfg = load_config("pointfollow_residual_dist")
    env = make_env(cfg.env, 0, num_envs=1)
    raw = env.base_env.reset()["observation"]  # the preset's observation: + the last command (zeros now)
    assert raw.shape == (1, 9) and cfg.env.kwargs.last_command
    meta = {"signature": {"env_id": cfg.env.id, "observation_shape": [9]}}
    policy = TrainedPolicy(build_policy(cfg, env), env, Path("residual.torchrl"), meta)
    assert torch.allclose(policy(raw), Kanayama()(raw), atol=1e-4)


@pytest.mark.parametrize("overrides, key", [
    (["env.residual=pid"], "env.residual"),
    (["env.residual_scale=0"], "env.residual_scale"),
    (["env.residual_scale=3"], "env.residual_scale"),
    (["env.kwargs.obs_mode=basic"], "env.kwargs.obs_mode"),
    (["env.id=mrt_envs/PathFollow-v0"], "env.id"),
])
def test_bad_residual_settings_are_refused_by_name(overrides, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        load_config("pointfollow_residual_dist", overrides)


def test_a_zero_correction_drives_the_formation_as_kanayama_on_every_robot():
    from mrt_train.marl import ACTION_KEY, OBS_KEY, make_formation_env

    def env(residual):
        cfg = {"id": "mrt_envs/Formation-v0", "num_envs": 3, "obs_scale": SCALE,
               "kwargs": {"num_robots": 3, "obs_mode": "extended", "max_steps": 600, "disturbance": True}}
        if residual:
            cfg.update(residual="kanayama", residual_scale=0.25)
        return make_formation_env(OmegaConf.create(cfg), 7)

    res, ref = env(True), env(False)
    td_r, td_c = res.reset(), ref.reset()
    scale, k = torch.tensor(SCALE), Kanayama()
    for _ in range(100):
        td_r[ACTION_KEY] = torch.zeros(3, 3, 2)
        td_c[ACTION_KEY] = k(td_c[OBS_KEY] / scale) / BOX
        out_r, td_r = res.step_and_maybe_reset(td_r)
        out_c, td_c = ref.step_and_maybe_reset(td_c)
        assert torch.equal(out_r["next", *OBS_KEY], out_c["next", *OBS_KEY])


def test_the_critic_burn_in_leaves_the_actor_untouched():
    """optim.actor_burn_in_updates: DDPG's first gradient steps train the critic only (counted by
    the critic's Adam steps, which a checkpoint restores)."""
    from mrt_train.algorithms.ddpg import make_ddpg

    cfg = load_config("pointfollow_residual_dist", ["optim.actor_burn_in_updates=3"])
    env = make_env(cfg.env, 0, num_envs=4)
    parts = make_ddpg(cfg, env)
    actor = [p.detach().clone() for p in parts.loss.actor_network_params.flatten_keys().values()]
    critic = [p.detach().clone() for p in parts.loss.value_network_params.flatten_keys().values()]
    with torch.no_grad():
        batch = env.rollout(16, parts.exploration_policy).reshape(-1)

    def moved(before, params):
        return any(not torch.equal(a, b) for a, b in zip(before, params.flatten_keys().values()))

    for _ in range(3):
        parts.update(batch)
    assert moved(critic, parts.loss.value_network_params) and not moved(actor, parts.loss.actor_network_params)
    parts.update(batch)
    assert moved(actor, parts.loss.actor_network_params)
