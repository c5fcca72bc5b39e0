"""Differential-drive kinematics (thesis eq. 3.1 to 3.5) and the disturbance model.

Batched over any leading shape; units: mm, s, rad. In image coordinates (y down) a positive
angular speed turns from +x toward +y, which is what eq. 3.2 gives when the left wheel is
faster than the right: w = (v_l - v_r) / l.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import ClassVar

import torch

from mrt_envs.geometry import wrap_angle
from mrt_envs.validation import NON_NEGATIVE, POSITIVE, ArgumentTypeError, Range, UnknownArgumentError, check_fields


@dataclass(frozen=True)
class RobotConfig:
    """A Yahboom micro:bit car, as the simulator sees it.

    Attributes:
        wheel_base_mm: distance between the wheels, l in eq. 3.2 [mm]. The car's wheel track
            is about 90 mm; the thesis gives no number.
        dt_s: control period [s]; 0.1 s is a 10 Hz camera-and-radio loop.
        v_max_mm_s: bound of the linear-speed action [mm/s].
        w_max_rad_s: bound of the angular-speed action [rad/s].
        wheel_max_mm_s: wheel speed saturation [mm/s], applied after (v, w) -> wheels.
        radius_mm: body radius for collision checks [mm].
    """

    wheel_base_mm: float = 90.0
    dt_s: float = 0.1
    v_max_mm_s: float = 200.0
    w_max_rad_s: float = 2.0
    wheel_max_mm_s: float = 300.0
    radius_mm: float = 50.0

    LIMITS: ClassVar[dict[str, Range]] = {
        name: POSITIVE for name in ("wheel_base_mm", "dt_s", "v_max_mm_s", "w_max_rad_s", "wheel_max_mm_s", "radius_mm")
    }

    def __post_init__(self) -> None:
        check_fields(self)


def wheels_from_twist(v: torch.Tensor, w: torch.Tensor, wheel_base_mm: float) -> tuple[torch.Tensor, torch.Tensor]:
    """(v [mm/s], w [rad/s]) -> (v_left, v_right) [mm/s]; the inverse of eq. 3.1 and 3.2."""
    half = 0.5 * w * wheel_base_mm
    return v + half, v - half


def twist_from_wheels(v_left: torch.Tensor, v_right: torch.Tensor, wheel_base_mm: float) -> tuple[torch.Tensor, torch.Tensor]:
    """(v_left, v_right) [mm/s] -> (v [mm/s], w [rad/s]); eq. 3.1 and 3.2."""
    return 0.5 * (v_left + v_right), (v_left - v_right) / wheel_base_mm


def saturate_wheels(v_left: torch.Tensor, v_right: torch.Tensor, wheel_max_mm_s: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Scale both wheels down together so neither exceeds the limit (keeps the turn radius)."""
    peak = torch.maximum(v_left.abs(), v_right.abs())
    scale = torch.where(peak > wheel_max_mm_s, wheel_max_mm_s / peak.clamp_min(1e-9), torch.ones_like(peak))
    return v_left * scale, v_right * scale


def step_pose(pose: torch.Tensor, v: torch.Tensor, w: torch.Tensor, dt_s: float) -> torch.Tensor:
    """Eq. 3.5: x' = x + v dt cos(theta + w dt / 2), y' = ..., theta' = theta + w dt."""
    theta = pose[..., 2]
    mid = torch.add(theta, w, alpha=0.5 * dt_s)
    # addcmul(x, v, cos, value=dt) = x + dt v cos(mid): one pass instead of three
    return torch.stack(
        (
            torch.addcmul(pose[..., 0], v, torch.cos(mid), value=dt_s),
            torch.addcmul(pose[..., 1], v, torch.sin(mid), value=dt_s),
            wrap_angle(torch.add(theta, w, alpha=dt_s)),
        ),
        dim=-1,
    )


@dataclass(frozen=True)
class DisturbanceConfig:
    """The "with disturbance" variants of thesis 4.2 / 4.3, as a model of the real rig.

    Off by default (`enabled=False`); `DisturbanceConfig.default_on()` gives the documented
    defaults below, chosen as plausible magnitudes for the Yahboom cars, radio and webcam.

    Attributes:
        enabled: master switch.
        wheel_gain_std: per-episode multiplicative gain error of each wheel (open-loop motors),
            gain ~ N(1, std) clipped to [0.5, 1.5].
        wheel_bias_std_mm_s: per-episode additive wheel speed bias [mm/s] (on driven wheels only).
        delay_steps: actuation delay in control periods (radio broadcast); the command
            applied at step t is the one sent at step t - delay_steps.
        pose_noise_mm: std of the measured position noise [mm] (camera).
        heading_noise_rad: std of the measured heading noise [rad] (camera).
        slip_std: per-step multiplicative noise on the travelled distance and turn (slip).
    """

    enabled: bool = False
    wheel_gain_std: float = 0.05
    wheel_bias_std_mm_s: float = 5.0
    delay_steps: int = 1
    pose_noise_mm: float = 2.0
    heading_noise_rad: float = 0.02
    slip_std: float = 0.02

    LIMITS: ClassVar[dict[str, Range]] = {
        name: NON_NEGATIVE
        for name in ("wheel_gain_std", "wheel_bias_std_mm_s", "delay_steps", "pose_noise_mm", "heading_noise_rad", "slip_std")
    }

    def __post_init__(self) -> None:
        check_fields(self)

    @classmethod
    def default_on(cls, **overrides) -> "DisturbanceConfig":
        return cls(enabled=True, **overrides)

    @classmethod
    def coerce(cls, value: "bool | DisturbanceConfig | dict | None") -> "DisturbanceConfig":
        """Accept True/False, None, a dict of fields or a DisturbanceConfig."""
        if value is None or value is False:
            return cls()
        if value is True:
            return cls.default_on()
        if isinstance(value, cls):
            return value
        if isinstance(value, dict):
            unknown = sorted(set(value) - {f.name for f in fields(cls)})
            if unknown:
                valid = ", ".join(f.name for f in fields(cls))
                raise UnknownArgumentError(f"disturbance: unknown field(s) {unknown}; valid ones: {valid}")
            return cls(**{"enabled": True, **value})
        raise ArgumentTypeError(
            f"disturbance={value!r} must be a bool, a dict of DisturbanceConfig fields or a DisturbanceConfig,"
            f" not {type(value).__name__}"
        )


class Actuation:
    """Batched wheels of `shape` robots: (v, w) commands -> applied (v, w) after the disturbance.

    State per robot: wheel gains and biases (drawn per episode), and a delay line of past
    commands. With the disturbance off this is only the wheel saturation.
    """

    def __init__(self, shape: tuple[int, ...], robot: RobotConfig, dist: DisturbanceConfig, device) -> None:
        self.robot, self.dist = robot, dist
        self.shape = shape
        self.gain = torch.ones(*shape, 2, device=device)
        self.bias = torch.zeros(*shape, 2, device=device)
        self.delay = int(dist.delay_steps) if dist.enabled else 0
        self.queue = torch.zeros(self.delay, *shape, 2, device=device)

    def reset(self, mask: torch.Tensor, gen: torch.Generator) -> None:
        """Redraw the per-episode terms where `mask` [shape[0]] is True."""
        if not self.dist.enabled:
            return
        n = int(mask.sum())
        tail = self.shape[1:]
        dev = self.gain.device
        gain = 1.0 + self.dist.wheel_gain_std * torch.randn(n, *tail, 2, generator=gen, device=dev)
        self.gain[mask] = gain.clamp(0.5, 1.5)
        self.bias[mask] = self.dist.wheel_bias_std_mm_s * torch.randn(n, *tail, 2, generator=gen, device=dev)
        if self.delay:
            self.queue[:, mask] = 0.0

    def apply(self, v: torch.Tensor, w: torch.Tensor, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        """Commands within the action bounds -> the (v, w) the robot really drives."""
        if self.delay:
            cmd = torch.stack((v, w), dim=-1)
            out = self.queue[0].clone()
            self.queue = torch.cat((self.queue[1:], cmd.unsqueeze(0)), dim=0)
            v, w = out[..., 0], out[..., 1]
        r = self.robot
        if not self.dist.enabled and r.v_max_mm_s + 0.5 * r.w_max_rad_s * r.wheel_base_mm <= r.wheel_max_mm_s:
            return v, w  # no disturbance and (v, w) within bounds cannot saturate a wheel
        vl, vr = wheels_from_twist(v, w, self.robot.wheel_base_mm)
        if self.dist.enabled:
            # a stopped motor stays stopped: the bias only acts on a wheel that is driven
            vl = vl * self.gain[..., 0] + self.bias[..., 0] * (vl != 0)
            vr = vr * self.gain[..., 1] + self.bias[..., 1] * (vr != 0)
        vl, vr = saturate_wheels(vl, vr, self.robot.wheel_max_mm_s)
        v, w = twist_from_wheels(vl, vr, self.robot.wheel_base_mm)
        if self.dist.enabled and self.dist.slip_std > 0:
            slip = 1.0 + self.dist.slip_std * torch.randn(*v.shape, 2, generator=gen, device=v.device)
            v, w = v * slip[..., 0], w * slip[..., 1]
        return v, w

    def measure(self, pose: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
        """What the camera reports of the true `pose` [..., 3]."""
        if not self.dist.enabled or (self.dist.pose_noise_mm == 0 and self.dist.heading_noise_rad == 0):
            return pose
        noise = torch.randn(pose.shape, generator=gen, device=pose.device)
        scale = torch.tensor(
            (self.dist.pose_noise_mm, self.dist.pose_noise_mm, self.dist.heading_noise_rad), device=pose.device
        )
        out = pose + noise * scale
        return torch.cat((out[..., :2], wrap_angle(out[..., 2:])), dim=-1)
