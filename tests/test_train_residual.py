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


def _filtered(env_id="mrt_envs/PointFollow-v0", alpha=0.5, num_envs=4):
    cfg = {"id": env_id, "num_envs": num_envs, "obs_scale": SCALE, "residual": "kanayama", "residual_scale": 0.5,
           "residual_smoothing": alpha, "kwargs": {"max_steps": 400, "obs_mode": "extended", "disturbance": False}}
    return make_env(OmegaConf.create(cfg), 3)


def test_the_smoothed_correction_is_an_exponential_moving_average_of_the_actions():
    """env.residual_smoothing=alpha: the env applies c_t = c_{t-1} + alpha (a_t - c_{t-1}), c_0 = 0,
    and the observation carries c_{t-1} after the scaled observation."""
    from torchrl.envs.utils import check_env_specs

    env = _filtered(alpha=0.25)
    check_env_specs(env)
    residual = env.transform[-1]
    td = env.reset()
    assert td["observation"].shape == (4, 9) and torch.equal(td["observation"][:, 7:], torch.zeros(4, 2))
    a = torch.tensor([[1.0, -1.0], [0.4, 0.2], [-0.6, 0.8], [0.0, 0.0]])
    expected = torch.zeros(4, 2)
    for _ in range(6):
        expected = expected + 0.25 * (a - expected)
        td["action"] = a
        applied = residual.inv(td.clone())["action"]  # what this step sends, before ActionScaling
        base = residual.base_action(td["observation"])
        assert torch.allclose(applied, (base + 0.5 * expected).clamp(-1, 1), atol=1e-6)
        out, td = env.step_and_maybe_reset(td)
        assert torch.allclose(out["next", "observation"][:, 7:], expected, atol=1e-6)
    assert torch.equal(out["action"], a)  # the buffer stores the policy's action, not the filtered one


def test_a_reset_world_starts_its_filter_from_zero_and_the_others_keep_theirs():
    env = _filtered(num_envs=3)
    td = env.reset()
    td["action"] = torch.full((3, 2), 0.8)
    td = env.step_and_maybe_reset(td)[1]
    td["_reset"] = torch.tensor([[True], [False], [False]])
    td = env.reset(td)
    assert torch.equal(td["observation"][0, 7:], torch.zeros(2))
    assert torch.allclose(td["observation"][1:, 7:], torch.full((2, 2), 0.4))


def test_the_formation_filters_every_robots_correction():
    from torchrl.envs.utils import check_env_specs

    from mrt_train.marl import ACTION_KEY, OBS_KEY, make_formation_env

    cfg = {"id": "mrt_envs/Formation-v0", "num_envs": 2, "obs_scale": SCALE, "residual": "kanayama",
           "residual_scale": 1.0, "residual_smoothing": 0.5,
           "kwargs": {"num_robots": 3, "obs_mode": "extended", "max_steps": 600}}
    env = make_formation_env(OmegaConf.create(cfg), 7)
    check_env_specs(env)
    td = env.reset()
    a = torch.linspace(-1, 1, 12).reshape(2, 3, 2)
    for c in (0.5 * a, 0.75 * a):
        td[ACTION_KEY] = a
        td = env.step_and_maybe_reset(td)[1]
        assert torch.allclose(td[OBS_KEY][..., 7:], c, atol=1e-6)


@pytest.mark.parametrize("overrides", [["env.residual_smoothing=0"], ["env.residual_smoothing=1.5"],
                                       ["env.residual_smoothing=true"]])
def test_bad_smoothing_is_refused_by_name(overrides):
    with pytest.raises(ConfigError, match=r"env\.residual_smoothing"):
        load_config("pointfollow_residual_dist", overrides)


def test_smoothing_without_a_residual_is_refused():
    with pytest.raises(ConfigError, match=r"env\.residual_smoothing.*needs env\.residual"):
        load_config("pointfollow_best", ["env.residual_smoothing=0.5"])
