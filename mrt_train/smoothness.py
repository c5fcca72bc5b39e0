"""Smoothness regularisation of a PPO policy's action (``loss.smooth_temporal``, ``loss.smooth_spatial``).

CAPS (Mysore, Mabsout, Mancuso and Saenko 2021, "Regularizing Action Policies for Smooth Control
with Reinforcement Learning", ICRA, arXiv:2012.06644, eqs. 3-5): beside the policy objective,

* temporal: ``L_T = || pi(s_t) - pi(s_{t+1}) ||``, the action should change little from one state
  of a trajectory to the next (the one-step chatter of a high-gain learned controller);
* spatial: ``L_S = || pi(s) - pi(s~) ||`` with ``s~ ~ N(s, sigma^2)``, similar states get similar
  actions;

with ``pi`` the policy's deterministic action (``deterministic_sample``: the Beta's mean, the tanh
of the Gaussian's loc) in the normalised box, each term weighted (``lambda_T``, ``lambda_S``) and
added to the loss. Unlike a cost on the command change in the reward (``command_change_cost``),
the returns, advantages and critic are untouched: only the actor's gradient is shaped. The pairs
``(s_t, s_{t+1})`` whose ``s_{t+1}`` ended the episode are left out (no action is taken there).
``sigma`` is in the units of the policy's (scaled) observation.

TorchRL's ``ClipPPOLoss`` and ``DDPGLoss`` have no such term, so it is written here; it reads the
actor through the loss module's own parameters (``actor_network_params``), as the loss does, so the
optimiser's parameters get its gradient (DDPG: not during ``optim.actor_burn_in_updates``, where
only the critic's loss is stepped).
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase


def _next_key(key: Any) -> tuple:
    return ("next", *key) if isinstance(key, tuple) else ("next", key)


def smoothness_terms(loss_module: Any, batch: TensorDictBase, obs_key: Any, temporal: float, spatial: float,
                     sigma: float, action_key: Any = "action") -> dict[str, torch.Tensor]:
    """``{"loss_smooth_temporal": lambda_T L_T, "loss_smooth_spatial": lambda_S L_S}`` on ``batch``
    (only the terms with a weight > 0), to add to the loss module's output: ``ClipPPOLoss`` (a
    probabilistic actor: its ``deterministic_sample``) or ``DDPGLoss`` (a deterministic actor: its
    ``action_key``)."""
    out: dict[str, torch.Tensor] = {}
    if temporal <= 0 and spatial <= 0:
        return out
    actor, params = loss_module.actor_network, loss_module.actor_network_params

    def action(obs: torch.Tensor) -> torch.Tensor:
        td = TensorDict(batch_size=batch.batch_size, device=obs.device)
        td.set(obs_key, obs)
        if hasattr(actor, "get_dist"):
            return actor.get_dist(td).deterministic_sample
        return actor(td).get(action_key)

    obs = batch.get(obs_key)
    with params.to_module(actor):
        now = action(obs)
        if temporal > 0:
            step = (now - action(batch.get(_next_key(obs_key)))).norm(dim=-1)  # [B] or [B, n robots]
            live = (~batch.get(("next", "done"))).squeeze(-1)  # [B]: the next state was acted in
            live = live.reshape(*live.shape, *([1] * (step.ndim - live.ndim))).expand_as(step).to(step.dtype)
            out["loss_smooth_temporal"] = temporal * (step * live).sum() / live.sum().clamp_min(1.0)
        if spatial > 0:
            near = action(obs + sigma * torch.randn_like(obs))
            out["loss_smooth_spatial"] = spatial * (now - near).norm(dim=-1).mean()
    return out
