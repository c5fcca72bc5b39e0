"""SAC v1 is thesis algorithm 5: V's target from the current Q1, Q2 and pi, Q's target from the
target V, and V the only network with a target copy (each Q is fitted on one half of the
minibatch, TorchRL's v1, a deviation documented in mrt_train/algorithms/sac.py)."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import SACLoss

from mrt_train.algorithms.sac import make_sac
from mrt_train.common import make_env, setup
from mrt_train.config import load_config

GAMMA = 0.9


def _parts(version: int = 1, alpha: float = 1.0):
    cfg = load_config("pointfollow_sac", [f"loss.version={version}", f"loss.gamma={GAMMA}", f"loss.alpha_init={alpha}",
                                          "network.actor_cells=[16,16]", "network.critic_cells=[16,16]",
                                          "logger.backend=''", "logger.progress_bar=false"])
    setup(cfg)
    env = make_env(cfg.env, 0)
    parts = make_sac(cfg, env)
    return env, parts


def _batch(env, n: int = 12) -> TensorDict:
    """``n`` random transitions of the env's keys, some of them terminal."""
    g = torch.Generator().manual_seed(1)
    obs = torch.randn(n, env.observation_spec["observation"].shape[-1], generator=g)
    terminated = torch.zeros(n, 1, dtype=torch.bool)
    terminated[::4] = True
    return TensorDict({
        "observation": obs, "action": torch.rand(n, 2, generator=g) * 2 - 1,
        "done": torch.zeros(n, 1, dtype=torch.bool), "terminated": torch.zeros(n, 1, dtype=torch.bool),
        "next": {"observation": obs + 0.1 * torch.randn(obs.shape, generator=g),
                 "reward": torch.randn(n, 1, generator=g), "done": terminated.clone(),
                 "terminated": terminated, "truncated": torch.zeros(n, 1, dtype=torch.bool)},
    }, batch_size=[n])


def _perturb(params) -> None:
    """Moves every tensor of ``params`` so that a copy taken earlier (a target net) differs."""
    with torch.no_grad():
        for p in params.values(include_nested=True, leaves_only=True):
            p.add_(0.3 * torch.randn_like(p))


def _flat(params) -> torch.Tensor:
    return torch.cat([t.detach().flatten() for t in params.values(include_nested=True, leaves_only=True)])


def _q(loss, i: int, td: TensorDict) -> torch.Tensor:
    with loss.qvalue_network_params[i].to_module(loss.qvalue_network):
        return loss.qvalue_network(td.clone()).get("state_action_value").squeeze(-1)


def _v(loss, params, obs: torch.Tensor) -> torch.Tensor:
    with params.to_module(loss.value_network):
        return loss.value_network(TensorDict({"observation": obs}, [obs.shape[0]])).get("state_value").squeeze(-1)


def test_v1_has_a_target_network_for_v_only():
    _, parts = _parts(1)
    loss = parts.loss
    assert type(loss) is SACLoss and loss._version == 1 and loss.delay_value and not loss.delay_qvalue
    targets = {k.split(".")[0] for k in loss.state_dict() if k.startswith("target_")}
    assert targets == {"target_value_network_params"}, targets
    # the soft update moves V' toward V and touches nothing else
    _perturb(loss.value_network_params)
    q_before = _flat(loss.qvalue_network_params)
    v, v_target = _flat(loss.value_network_params), _flat(loss.target_value_network_params)
    parts.target_updater.step()
    moved = _flat(loss.target_value_network_params)
    torch.testing.assert_close(moved, v_target + 0.001 * (v - v_target))  # tau of table 3.9
    assert torch.equal(_flat(loss.qvalue_network_params), q_before)


def test_v2_keeps_twin_target_qs():
    _, parts = _parts(2)
    assert type(parts.loss) is SACLoss
    assert {k.split(".")[0] for k in parts.loss.state_dict() if k.startswith("target_")} == {"target_qvalue_network_params"}


@pytest.mark.parametrize("alpha", [1.0, 0.3])
def test_v_target_is_min_of_the_current_qs_minus_alpha_log_pi(alpha):
    """V* = min(Q1, Q2)(s, a~) - alpha log pi(a~|s), a~ ~ pi(.|s), from the current Q1, Q2: a
    Q changed after the loss was built (its target copy, had it one, would lag) changes V*."""
    env, parts = _parts(1, alpha)
    loss, batch = parts.loss, _batch(env)
    _perturb(loss.qvalue_network_params)
    torch.manual_seed(5)
    value_loss, _ = loss.value_loss(batch.clone())
    torch.manual_seed(5)  # the same a~ as value_loss draws
    with set_exploration_type(ExplorationType.RANDOM), torch.no_grad():
        td = batch.select("observation").clone()
        with loss.actor_network_params.to_module(loss.actor_network):
            dist = loss.actor_network.get_dist(td)
        a = dist.rsample()
        log_pi = dist.log_prob(a)
        td.set("action", a)
        v_star = torch.min(_q(loss, 0, td), _q(loss, 1, td)) - alpha * log_pi
        expected = ((_v(loss, loss.value_network_params, batch["observation"]) - v_star) ** 2).mean()
    torch.testing.assert_close(value_loss.detach(), expected, rtol=1e-4, atol=1e-4)


def test_q_target_is_r_plus_gamma_target_v():
    """Q* = r + gamma V'(s') (1 - terminal) with the target V'; L_Q = (L_Q1 + L_Q2) / 2, Q1 fitted
    on the first half of the minibatch and Q2 on the second (TorchRL's v1 split)."""
    env, parts = _parts(1)
    loss, batch = parts.loss, _batch(env)
    _perturb(loss.value_network_params)  # V' (the copy at construction) now differs from V

    def expected(v_params) -> torch.Tensor:
        with torch.no_grad():
            nxt = batch["next"]
            q_star = (nxt["reward"].squeeze(-1) + GAMMA * _v(loss, v_params, nxt["observation"])
                      * (~nxt["terminated"]).squeeze(-1).float())
            td, h = batch.select("observation", "action"), batch.shape[0] // 2
            return (((_q(loss, 0, td[:h]) - q_star[:h]) ** 2).mean() + ((_q(loss, 1, td[h:]) - q_star[h:]) ** 2).mean()) / 2

    q_loss, _ = loss.qvalue_v1_loss(batch.clone())
    torch.testing.assert_close(q_loss.detach(), expected(loss.target_value_network_params), rtol=1e-5, atol=1e-5)
    # the current V instead of V' gives another figure: the target really is V'
    assert not torch.allclose(expected(loss.value_network_params), expected(loss.target_value_network_params))


def test_one_update_step_gives_each_network_only_its_own_loss_gradient():
    """The sum of the three losses, one optimiser step: the V loss reaches V only, the policy
    loss pi only, the Q loss Q only (algorithm 5's three sequential updates)."""
    env, parts = _parts(1)
    loss, batch = parts.loss, _batch(env)
    for name, owner in (("loss_value", "value_network_params"), ("loss_actor", "actor_network_params"),
                        ("loss_qvalue", "qvalue_network_params")):
        loss.zero_grad(set_to_none=True)
        loss(batch.clone())[name].backward()
        reached = {group for group in ("value_network_params", "actor_network_params", "qvalue_network_params")
                   if any(p.grad is not None and p.grad.abs().sum() > 0
                          for p in getattr(loss, group).values(True, True))}
        assert reached == {owner}, (name, reached)
