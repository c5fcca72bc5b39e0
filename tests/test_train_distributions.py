"""ScaledBeta: the Beta policy distribution of the thesis's PPO (fig. 3.16)."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.data import Bounded
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import ProbabilisticActor, ValueOperator
from torchrl.objectives import ClipPPOLoss

from mrt_train.distributions import ScaledBeta
from mrt_train.networks import BetaHead, ppo_beta_actor_net

LOW = torch.tensor([0.0, -2.0])  # e.g. v in [0, 300] mm/s would also do; two different boxes
HIGH = torch.tensor([300.0, 2.0])


def _dist(batch: int = 6, seed: int = 0) -> ScaledBeta:
    g = torch.Generator().manual_seed(seed)
    c1 = 1.0 + 3.0 * torch.rand(batch, 2, generator=g)
    c0 = 1.0 + 3.0 * torch.rand(batch, 2, generator=g)
    return ScaledBeta(c1, c0, LOW, HIGH)


def test_log_prob_matches_manual_formula():
    d = _dist()
    y = d.sample()
    x = (y - LOW) / (HIGH - LOW)
    c1, c0 = d.concentration1, d.concentration0
    log_beta_fn = torch.lgamma(c1) + torch.lgamma(c0) - torch.lgamma(c1 + c0)
    manual = ((c1 - 1) * torch.log(x) + (c0 - 1) * torch.log1p(-x) - log_beta_fn - torch.log(HIGH - LOW)).sum(-1)
    torch.testing.assert_close(d.log_prob(y), manual, rtol=1e-4, atol=1e-4)


def test_samples_within_bounds_and_shapes():
    d = _dist(batch=1000)
    y = d.sample()
    assert y.shape == (1000, 2)
    assert d.batch_shape == (1000,) and d.event_shape == (2,)
    assert bool(((y >= LOW) & (y <= HIGH)).all())
    r = d.rsample()
    assert r.shape == (1000, 2)


def test_mean_mode_and_deterministic_sample():
    c1 = torch.tensor([[2.0, 3.0]])
    c0 = torch.tensor([[2.0, 1.5]])
    d = ScaledBeta(c1, c0, LOW, HIGH)
    torch.testing.assert_close(d.mean, LOW + (HIGH - LOW) * c1 / (c1 + c0))
    torch.testing.assert_close(d.mode, LOW + (HIGH - LOW) * (c1 - 1) / (c1 + c0 - 2))
    torch.testing.assert_close(d.deterministic_sample, d.mean)
    # the empirical mean of many samples agrees with the analytic mean
    many = ScaledBeta(c1.expand(20000, 2), c0.expand(20000, 2), LOW, HIGH).sample()
    torch.testing.assert_close(many.mean(0, keepdim=True), d.mean, rtol=0.02, atol=0.02 * 300)


def test_entropy_finite_and_matches_monte_carlo():
    d = _dist(batch=3)
    h = d.entropy()
    assert h.shape == (3,) and bool(torch.isfinite(h).all())
    samples = d.sample((20000,))
    mc = -d.log_prob(samples).mean(0)
    torch.testing.assert_close(h, mc, rtol=0.03, atol=0.03)


def test_log_prob_is_finite_on_the_bounds():
    d = _dist(batch=2)
    edge = torch.stack([LOW, HIGH])
    assert bool(torch.isfinite(d.log_prob(edge)).all())


def test_beta_head_concentrations_exceed_one():
    a, b = BetaHead()(torch.randn(100, 4) * 3)
    assert a.shape == (100, 2) and bool((a > 1).all()) and bool((b > 1).all())
    a, b = BetaHead()(torch.full((1, 4), -100.0))  # softplus underflows: the bound 1 itself
    assert bool((a >= 1).all()) and bool((b >= 1).all())


def _beta_actor_and_critic():
    spec = Bounded(LOW, HIGH, shape=(2,))
    actor = ProbabilisticActor(
        TensorDictModule(ppo_beta_actor_net(3, 2, (16,)), in_keys=["observation"],
                         out_keys=["concentration1", "concentration0"]),
        in_keys=["concentration1", "concentration0"], spec=spec, distribution_class=ScaledBeta,
        distribution_kwargs={"low": LOW, "high": HIGH}, return_log_prob=True)
    critic = ValueOperator(torch.nn.Linear(3, 1), in_keys=["observation"])
    return actor, critic


def test_probabilistic_actor_deterministic_mode_plays_the_mean():
    actor, _ = _beta_actor_and_critic()
    td = TensorDict({"observation": torch.randn(5, 3)}, [5])
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        out = actor(td.clone())
    dist = actor.get_dist(td.clone())
    torch.testing.assert_close(out["action"], dist.mean)


def test_works_in_clip_ppo_loss():
    torch.manual_seed(0)
    actor, critic = _beta_actor_and_critic()
    n = 32
    td = TensorDict({"observation": torch.randn(n, 3)}, [n])
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        actor(td)
    assert "action_log_prob" in td.keys()
    td["advantage"] = torch.randn(n, 1)
    td["value_target"] = torch.randn(n, 1)
    td["next"] = TensorDict({"reward": torch.randn(n, 1), "done": torch.zeros(n, 1, dtype=torch.bool),
                             "terminated": torch.zeros(n, 1, dtype=torch.bool),
                             "observation": torch.randn(n, 3)}, [n])
    loss = ClipPPOLoss(actor, critic, clip_epsilon=0.1, entropy_coeff=0.01)
    out = loss(td)
    total = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
    assert math.isfinite(float(total.detach()))
    total.backward()
    grads = [p.grad for p in actor.parameters()]
    assert all(g is not None and bool(torch.isfinite(g).all()) for g in grads)
    assert any(float(g.abs().sum()) > 0 for g in grads)


@pytest.mark.parametrize("eps", [1e-6, 1e-3])
def test_clamp_margin_is_relative_to_the_box(eps):
    d = ScaledBeta(torch.tensor([[2.0, 2.0]]), torch.tensor([[2.0, 2.0]]), LOW, HIGH, eps=eps)
    inside = LOW + eps * (HIGH - LOW)
    torch.testing.assert_close(d.log_prob(LOW.unsqueeze(0)), d.log_prob(inside.unsqueeze(0)))
