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

``smoothing`` (``env.residual_smoothing``, alpha in (0, 1]; 1: off) low-pass filters the
correction: the env applies ``c_t = c_{t-1} + alpha * (a_t - c_{t-1})`` (an exponential moving
average, zero after a reset) in place of ``a_t``, so a policy whose output jitters from one step to
the next sends a smoother command (the action filter of Peng et al. 2020, "Learning Agile Robotic
Locomotion Skills by Imitating Animals", RSS, sec. V-B: a low-pass filter on the policy's targets).
The filter's state ``c_{t-1}`` is appended to the observation (after ``ObservationNorm``: it is
already in [-1, 1]), so the policy still sees a Markov state. The state travels in the data, not in
the transform: ``_inv_call`` writes ``c_t`` under ``CORRECTION_KEY`` of the tensordict it sends to
the base env and ``_step`` appends it to the next observation, so one transform serves any batch
and partial resets need no bookkeeping. TorchRL has no such filter, hence this code.
"""

from __future__ import annotations

from typing import Any, Sequence

import torch
from tensordict import TensorDictBase
from torchrl.data import Unbounded
from torchrl.envs import Transform

from mrt_envs.baselines import Kanayama, PurePursuit
from mrt_envs.dynamics import RobotConfig

# base controller name -> (constructor, env ids it applies to)
BASES: dict[str, tuple[Any, tuple[str, ...]]] = {
    "kanayama": (Kanayama, ("mrt_envs/PointFollow-v0", "mrt_envs/Formation-v0")),
    "pure_pursuit": (PurePursuit, ("mrt_envs/PathFollow-v0",)),
}
# where ResidualAction.inv leaves the filtered correction c_t [*B, (n,) 2] for ``_step`` (and the
# deployed policy) to read; a root key, so a nested observation's sub-tensordict is never written
CORRECTION_KEY = "_residual_correction"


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
        smoothing: the correction's low-pass coefficient alpha in (0, 1] (see the module
            docstring); 1 applies ``a`` as it is and leaves the observation unchanged.
    """

    def __init__(self, base: str, scale: float, obs_scale: Sequence[float] | None = None,
                 robot: RobotConfig | None = None, observation_key: Any = "observation",
                 action_key: Any = "action", smoothing: float = 1.0) -> None:
        if base not in BASES:
            raise ValueError(f"residual base {base!r}: expected one of {sorted(BASES)}")
        if not (isinstance(scale, (int, float)) and not isinstance(scale, bool) and 0 < scale <= 2):
            raise ValueError(f"residual scale {scale!r}: expected a number in (0, 2]")
        if not (isinstance(smoothing, (int, float)) and not isinstance(smoothing, bool) and 0 < smoothing <= 1):
            raise ValueError(f"residual smoothing {smoothing!r}: expected a number in (0, 1] (1: no filter)")
        super().__init__(in_keys=[], out_keys=[], in_keys_inv=[action_key], out_keys_inv=[action_key])
        self.robot = robot or RobotConfig()
        self.base_name, self.scale, self.smoothing = base, float(scale), float(smoothing)
        self.filtered = self.smoothing < 1.0
        self.controller = BASES[base][0](robot=self.robot)
        self.observation_key, self.action_key = observation_key, action_key
        self.register_buffer("obs_scale", torch.tensor(list(obs_scale), dtype=torch.float32) if obs_scale else torch.ones(0))
        self.register_buffer("box", torch.tensor([self.robot.v_max_mm_s, self.robot.w_max_rad_s], dtype=torch.float32))

    def base_action(self, observation: torch.Tensor) -> torch.Tensor:
        """The classical controller's action on the (scaled) observation, in the normalised box
        (a filtered residual's observation carries the filter state last: it is left out)."""
        if self.filtered:
            observation = observation[..., :-2]
        raw = observation / self.obs_scale if self.obs_scale.numel() else observation
        return self.controller(raw) / self.box

    def correction(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """The correction the env applies for the policy's ``action``: ``action`` itself, or with
        ``smoothing`` < 1 the filter's next state from the previous one (the observation's last 2)."""
        if not self.filtered:
            return action
        previous = observation[..., -2:].to(action.dtype)
        return previous + self.smoothing * (action - previous)

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        a, obs = tensordict.get(self.action_key), tensordict.get(self.observation_key)
        c = self.correction(obs, a)
        if self.filtered:
            tensordict.set(CORRECTION_KEY, c)
        total = (self.base_action(obs).to(a.dtype) + self.scale * c).clamp(-1.0, 1.0)
        return tensordict.set(self.action_key, total)

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:  # forward: nothing to do
        return next_tensordict

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        # tensordict is what the inverses sent to the base env: it holds this step's c_t
        if self.filtered:
            obs = next_tensordict.get(self.observation_key)
            c = tensordict.get(CORRECTION_KEY).to(obs.dtype)
            next_tensordict.set(self.observation_key, torch.cat((obs, c), dim=-1))
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        if self.filtered:  # a new episode: no correction yet
            obs = tensordict_reset.get(self.observation_key)
            tensordict_reset.set(self.observation_key, torch.cat((obs, obs.new_zeros(*obs.shape[:-1], 2)), dim=-1))
        return tensordict_reset

    def transform_observation_spec(self, observation_spec: Any) -> Any:
        if self.filtered:
            spec = observation_spec[self.observation_key]
            observation_spec[self.observation_key] = Unbounded(
                shape=(*spec.shape[:-1], spec.shape[-1] + 2), dtype=spec.dtype, device=spec.device)
        return observation_spec

    def __repr__(self) -> str:
        extra = f", smoothing={self.smoothing}" if self.filtered else ""
        return f"{type(self).__name__}(base={self.base_name!r}, scale={self.scale}{extra})"


def residual_transform(env_cfg: Any, observation_key: Any = "observation", action_key: Any = "action") -> ResidualAction:
    """``ResidualAction`` from an env config's ``residual``, ``residual_scale``, ``residual_smoothing``
    and ``obs_scale`` (the single-robot envs and the formation build it alike)."""
    scale = list(env_cfg.obs_scale) if env_cfg.get("obs_scale") else None
    return ResidualAction(str(env_cfg.residual), float(env_cfg.get("residual_scale", 0.5)), scale,
                          observation_key=observation_key, action_key=action_key,
                          smoothing=float(env_cfg.get("residual_smoothing", 1.0)))
