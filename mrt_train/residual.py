"""Residual policies: a learned correction on top of a classical controller (``env.residual``).

The env's action becomes ``clamp(base(obs) + scale * a, -1, 1)`` in the normalised action box,
where ``a`` in [-1, 1] is the policy's action and ``base`` the classical controller of
``mrt_envs.baselines`` (Kanayama for point following and the formation, pure pursuit for path
following) on the raw "extended" observation. With ``a = 0`` the env is driven by the classical
controller exactly; training learns what to add (residual policy learning: Silver et al. 2018,
"Residual Policy Learning", arXiv:1812.06298; Johannink et al. 2019, ICRA). The policy and its
replay buffer see only ``a``; the critic learns Q(s, a).

TorchRL has no residual-action transform, so ``ResidualAction`` is written here: an inverse-only
``Transform`` that sits after ``ActionScaling`` in the env's ``Compose`` (TorchRL applies the
inverses in reverse order: the residual is added in the normalised box, then ``ActionScaling``
maps the sum to (v mm/s, w rad/s)). Deployment (``mrt_deploy.policies.TrainedPolicy``) applies the
same transforms in the same order.
"""

from __future__ import annotations

from typing import Any, Sequence

import torch
from tensordict import TensorDictBase
from torchrl.envs import Transform

from mrt_envs.baselines import Kanayama, PurePursuit
from mrt_envs.dynamics import RobotConfig

# base controller name -> (constructor, env ids it applies to)
BASES: dict[str, tuple[Any, tuple[str, ...]]] = {
    "kanayama": (Kanayama, ("mrt_envs/PointFollow-v0", "mrt_envs/Formation-v0")),
    "pure_pursuit": (PurePursuit, ("mrt_envs/PathFollow-v0",)),
}


def zero_last_layer(net: torch.nn.Module) -> torch.nn.Module:
    """Zero the weights and bias of ``net``'s last ``Linear``: a residual actor then starts as the
    classical controller alone (its output 0 is the middle of the box: no correction)."""
    last = [m for m in net.modules() if isinstance(m, torch.nn.Linear)][-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.zero_()
    return net


class ResidualAction(Transform):
    """Inverse-only transform: policy action ``a`` (normalised, [-1, 1]) -> ``clamp(base_n + scale * a, -1, 1)``.

    Args:
        base: a key of ``BASES``.
        scale: the largest correction, in units of the normalised box (0 < scale <= 2).
        obs_scale: the env's ``ObservationNorm`` scale (``env.obs_scale``), or None for a raw
            observation: the base controller reads ``observation / obs_scale``.
        robot: the action box is (+-v_max_mm_s, +-w_max_rad_s) of this ``RobotConfig``.
        observation_key / action_key: where the observation and the action live (the formation
            env nests them under "agents").
    """

    def __init__(self, base: str, scale: float, obs_scale: Sequence[float] | None = None,
                 robot: RobotConfig | None = None, observation_key: Any = "observation",
                 action_key: Any = "action") -> None:
        if base not in BASES:
            raise ValueError(f"residual base {base!r}: expected one of {sorted(BASES)}")
        if not (isinstance(scale, (int, float)) and not isinstance(scale, bool) and 0 < scale <= 2):
            raise ValueError(f"residual scale {scale!r}: expected a number in (0, 2]")
        super().__init__(in_keys=[], out_keys=[], in_keys_inv=[action_key], out_keys_inv=[action_key])
        self.robot = robot or RobotConfig()
        self.base_name, self.scale = base, float(scale)
        self.controller = BASES[base][0](robot=self.robot)
        self.observation_key, self.action_key = observation_key, action_key
        self.register_buffer("obs_scale", torch.tensor(list(obs_scale), dtype=torch.float32) if obs_scale else torch.ones(0))
        self.register_buffer("box", torch.tensor([self.robot.v_max_mm_s, self.robot.w_max_rad_s], dtype=torch.float32))

    def base_action(self, observation: torch.Tensor) -> torch.Tensor:
        """The classical controller's action on the (scaled) observation, in the normalised box."""
        raw = observation / self.obs_scale if self.obs_scale.numel() else observation
        return self.controller(raw) / self.box

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        a = tensordict.get(self.action_key)
        total = (self.base_action(tensordict.get(self.observation_key)).to(a.dtype) + self.scale * a).clamp(-1.0, 1.0)
        return tensordict.set(self.action_key, total)

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:  # forward: nothing to do
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return tensordict_reset

    def __repr__(self) -> str:
        return f"{type(self).__name__}(base={self.base_name!r}, scale={self.scale})"
