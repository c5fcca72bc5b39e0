"""CAPS smoothness terms (mrt_train.smoothness, ``loss.smooth_temporal`` / ``loss.smooth_spatial``):
the figures against a hand computation, the episode ends left out, the gradient on the actor
only, and the refusals."""

from __future__ import annotations

import pytest
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from mrt_train.algorithms.ppo import make_ppo
from mrt_train.common import make_env
from mrt_train.config import ConfigError, load_config
from mrt_train.formation import OBS_KEY, make_formation_env
from mrt_train.marl import add_agent_done, make_marl_ppo
from mrt_train.smoothness import smoothness_terms

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py


def _formation(*overrides: str):
    cfg = load_config("formation_residual_preview", ["env.num_envs=4", "env.kwargs.max_steps=12", *overrides])
    env = make_formation_env(cfg.env, 0, num_envs=4)
    parts = make_marl_ppo(cfg, env)
    for p in parts.policy.parameters():  # a policy whose action depends on the state (the preset starts at 0)
        p.data.normal_(0.0, 0.3, generator=torch.Generator().manual_seed(p.numel()))
    with torch.no_grad():
        data = add_agent_done(env.rollout(30, parts.policy, break_when_any_done=False))
    return parts, data.reshape(-1)


def _actions(policy, obs):
    from tensordict import TensorDict

    td = TensorDict({OBS_KEY: obs}, batch_size=obs.shape[:1])
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        return policy(td).get(("agents", "action"))


def test_the_temporal_term_is_the_mean_action_change_over_the_steps_acted_after():
    parts, batch = _formation()
    now, after = _actions(parts.policy, batch[OBS_KEY]), _actions(parts.policy, batch["next", *OBS_KEY])
    live = ~batch["next", "done"].squeeze(-1)
    assert 0 < int(live.sum()) < len(live)  # the rollout holds episode ends (max_steps 12, 30 steps)
    step = (now - after).norm(dim=-1)  # [B, 3 robots]
    expected = 0.7 * step[live].mean()
    got = smoothness_terms(parts.loss, batch, OBS_KEY, 0.7, 0.0, 0.01)
    assert set(got) == {"loss_smooth_temporal"}
    torch.testing.assert_close(got["loss_smooth_temporal"], expected)
    # a wild next state after an episode's end changes nothing: those pairs are left out
    wild = batch.clone()
    wild["next", *OBS_KEY][~live] = 1e3
    torch.testing.assert_close(smoothness_terms(parts.loss, wild, OBS_KEY, 0.7, 0.0, 0.01)["loss_smooth_temporal"],
                               expected)
    assert not torch.isclose(expected, 0.7 * step.mean())  # ... which counting them would not


def test_the_spatial_term_grows_with_sigma_and_is_zero_at_no_noise():
    parts, batch = _formation()
    torch.manual_seed(0)
    small = smoothness_terms(parts.loss, batch, OBS_KEY, 0.0, 1.0, 1e-4)["loss_smooth_spatial"]
    large = smoothness_terms(parts.loss, batch, OBS_KEY, 0.0, 1.0, 0.1)["loss_smooth_spatial"]
    assert 0 < float(small) < 0.1 * float(large)
    assert smoothness_terms(parts.loss, batch, OBS_KEY, 0.0, 0.0, 0.1) == {}  # both off: nothing added


def test_the_terms_train_the_actor_only_and_minimising_them_smooths_the_policy():
    parts, batch = _formation()
    actor = [p for p in parts.loss.actor_network_params.values(True, True)]
    critic = [p for p in parts.loss.critic_network_params.values(True, True)]
    opt = torch.optim.Adam(actor, lr=1e-2)
    first = smoothness_terms(parts.loss, batch, OBS_KEY, 1.0, 0.0, 0.01)["loss_smooth_temporal"]
    first.backward()
    assert any(p.grad is not None and bool(p.grad.abs().sum() > 0) for p in actor)
    assert all(p.grad is None or bool(p.grad.abs().sum() == 0) for p in critic)
    opt.step()
    for _ in range(30):
        opt.zero_grad()
        smoothness_terms(parts.loss, batch, OBS_KEY, 1.0, 0.0, 0.01)["loss_smooth_temporal"].backward()
        opt.step()
    last = smoothness_terms(parts.loss, batch, OBS_KEY, 1.0, 0.0, 0.01)["loss_smooth_temporal"]
    assert float(last) < 0.5 * float(first)
    # the policy the collector runs is the one that got smoother (the loss shares its parameters)
    now, after = _actions(parts.policy, batch[OBS_KEY]), _actions(parts.policy, batch["next", *OBS_KEY])
    live = ~batch["next", "done"].squeeze(-1)
    torch.testing.assert_close((now - after).norm(dim=-1)[live].mean(), last.detach())


def test_the_update_reports_the_terms_and_single_agent_ppo_has_them_too():
    parts, batch = _formation("loss.smooth_temporal=0.5", "loss.smooth_spatial=0.2")
    out = parts.update(batch)
    assert out["loss/smooth_temporal"] > 0 and out["loss/smooth_spatial"] > 0
    cfg = load_config("pathfollow_ppo", ["env.num_envs=4", "loss.smooth_temporal=0.5"])
    env = make_env(cfg.env, 0, num_envs=4)
    single = make_ppo(cfg, env)
    with torch.no_grad():
        data = single.advantage(env.rollout(16, single.policy, break_when_any_done=False))
    assert single.update(data.reshape(-1))["loss/smooth_temporal"] > 0


@pytest.mark.parametrize("overrides, key", [
    (["loss.smooth_temporal=-0.1"], "loss.smooth_temporal"),
    (["loss.smooth_spatial=-1"], "loss.smooth_spatial"),
    (["loss.smooth_sigma=0"], "loss.smooth_sigma"),
])
def test_bad_smoothness_settings_are_refused_by_name(overrides, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        load_config("formation_residual_preview", overrides)


def test_smoothness_on_a_discrete_action_is_refused():
    cfg = load_config("gridpath_ppo_fast", ["loss.smooth_temporal=0.5", "env.num_envs=2"])
    with pytest.raises(ConfigError, match="continuous action"):
        make_ppo(cfg, make_env(cfg.env, 0, num_envs=2))


def test_ddpg_has_the_terms_after_its_critic_burn_in():
    """DDPG's deterministic actor (its "action"), and nothing during optim.actor_burn_in_updates,
    where only the critic is stepped."""
    from mrt_train.algorithms.ddpg import make_ddpg

    cfg = load_config("pointfollow_residual_dist", ["loss.smooth_temporal=0.5", "optim.actor_burn_in_updates=1"])
    env = make_env(cfg.env, 0, num_envs=4)
    parts = make_ddpg(cfg, env)
    for p in parts.policy.parameters():  # an actor whose action depends on the state (the preset starts at 0)
        p.data.normal_(0.0, 0.05, generator=torch.Generator().manual_seed(p.numel()))
    with torch.no_grad():
        batch = env.rollout(16, parts.exploration_policy).reshape(-1)
    assert "loss/smooth_temporal" not in parts.update(batch)  # the burn-in step
    expected = smoothness_terms(parts.loss, batch, "observation", 0.5, 0.0, 0.01)["loss_smooth_temporal"]
    out = parts.update(batch)
    assert out["loss/smooth_temporal"] == pytest.approx(float(expected), rel=1e-5) and float(expected) > 0
