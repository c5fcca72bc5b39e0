"""A* demonstration injection for off-policy GridPath training (thesis sec. 3.3, "semi-supervised
with A*", table 4.3).

A fraction ``p`` of the training *episodes* is driven by the expert: :class:`ExpertMixer` sits
at the end of the exploration policy and, for the envs whose current episode is a demo episode,
replaces the agent's action by the env's ``expert_action`` (A*'s optimal move). Every transition
carries a boolean ``demo`` key ``[B, 1]``, so demo and agent transitions share one replay buffer
and a loss can tell them apart (DQfD-style margin loss, :func:`large_margin_loss`).

Which episodes are demos is deterministic and read from the data alone: the env numbers its
episodes (the ``episode`` key [B, 1] int64 of ``mrt_envs/GridPath-v0``: the k-th episode it
started has id k, ``GridPathCore.episode``) and episode k is a demo iff
``floor(k * p) > floor((k - 1) * p)``, so after ``n`` episodes exactly ``floor(n * p)`` were demos.
The mixer keeps no count that its calls drive: how often, and on what, a collector runs its
policy does not matter (TorchRL's ``Collector`` also runs it once on a copy of its first reset to
learn the output keys).
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase


class ExpertMixer(TensorDictModuleBase):
    """Overwrites ``action`` with ``expert_action`` during demo episodes and writes ``demo``.

    Needs the env's episode ids (``episode_key``) to tell which episode each transition is in.

    Args:
        ratio: fraction p in [0, 1] of episodes driven by the expert.
        action_key, expert_key, episode_key, demo_key: TensorDict keys.
    """

    def __init__(self, ratio: float, action_key: str = "action", expert_key: str = "expert_action",
                 episode_key: str = "episode", demo_key: str = "demo") -> None:
        super().__init__()
        if not 0.0 <= ratio <= 1.0:
            raise ValueError(f"demo ratio must be in [0, 1], got {ratio}")
        self.ratio = ratio
        self.action_key, self.expert_key, self.episode_key, self.demo_key = action_key, expert_key, episode_key, demo_key
        self.in_keys = [action_key, expert_key, episode_key]
        self.out_keys = [action_key, demo_key]
        self.episodes_started = 0  # the highest episode id seen: episodes started, for reports
        self._active = torch.zeros(0, dtype=torch.bool)  # demo flags of the episodes seen last

    def _is_demo_episode(self, k: int) -> bool:
        return math.floor(k * self.ratio) > math.floor((k - 1) * self.ratio)

    def is_demo(self, episode: torch.Tensor) -> torch.Tensor:
        """``_is_demo_episode`` over a tensor of episode ids (float64: the same rounding as Python's)."""
        k = episode.to(torch.float64)
        return torch.floor(k * self.ratio) > torch.floor((k - 1) * self.ratio)

    def get_extra_state(self) -> dict[str, int | torch.Tensor]:
        """The episodes seen so far and the demo flags of the running ones (reports only: the
        pattern itself comes from the env's episode ids, which the env's state carries)."""
        return {"episodes_started": self.episodes_started, "active": self._active.clone()}

    def set_extra_state(self, state: dict[str, int | torch.Tensor]) -> None:
        self.episodes_started = int(state["episodes_started"])
        if "active" in state:
            self._active = state["active"].to(torch.bool).clone()

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        episode = tensordict.get(self.episode_key).reshape(tensordict.batch_size)
        if episode.numel():
            self.episodes_started = max(self.episodes_started, int(episode.max()))
        self._active = self.is_demo(episode)
        action = tensordict.get(self.action_key)
        expert = tensordict.get(self.expert_key).to(action.dtype).reshape(action.shape)
        mask = self._active.reshape(*self._active.shape, *([1] * (action.dim() - self._active.dim())))
        tensordict.set(self.action_key, torch.where(mask, expert, action))
        tensordict.set(self.demo_key, self._active.clone().unsqueeze(-1))
        return tensordict


class ExpertPolicy(TensorDictModuleBase):
    """Plays the env's ``expert_action`` (A*); a baseline and a demo generator."""

    def __init__(self, action_key: str = "action", expert_key: str = "expert_action") -> None:
        super().__init__()
        self.in_keys, self.out_keys = [expert_key], [action_key]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict.set(self.out_keys[0], tensordict.get(self.in_keys[0]).clone())
        return tensordict


def large_margin_loss(action_value: torch.Tensor, expert_action: torch.Tensor, is_demo: torch.Tensor,
                      margin: float) -> torch.Tensor:
    """DQfD supervised loss (Hester et al., 2018, eq. 2) averaged over demo transitions:

        J_E(Q) = max_a [Q(s, a) + l(a_E, a)] - Q(s, a_E),   l = margin if a != a_E else 0

    TorchRL has no such loss. ``action_value`` [N, A], ``expert_action`` int [N] or a bool
    [N, A] set of expert moves (then ``l = 0`` on the whole set and ``Q(s, a_E)`` is the set's
    best: any optimal move may be the greedy one, none is pushed below another), ``is_demo``
    bool [N]; returns 0 when the batch holds no demo transition.
    """
    is_demo = is_demo.reshape(-1)
    if not bool(is_demo.any()):
        return action_value.sum() * 0.0
    q = action_value[is_demo]
    if expert_action.dtype == torch.bool:
        expert = expert_action.reshape(-1, q.shape[-1])[is_demo]
    else:
        a_e = expert_action.reshape(-1)[is_demo].long()
        expert = torch.zeros_like(q, dtype=torch.bool).scatter(-1, a_e.unsqueeze(-1), True)
    l = torch.where(expert, 0.0, margin)
    q_e = q.masked_fill(~expert, -torch.inf).max(-1).values
    return ((q + l).max(-1).values - q_e).mean()
