"""Classical controllers beside the envs (thesis 2.4): the heuristics that solve each task.

Each controller maps an observation batch to an action batch, like a learned policy, so the
mission runner and the hardware loop can swap one for the other:

- GridPath has no controller here: its heuristic is the env's own expert, `info["expert_action"]`
  (`GridPathCore.expert_action`, the exact A* move); the mission plans with `mrt_envs.maps.astar`.
- `PurePursuit`: PathFollow, from the "extended" observation.
- `Kanayama`: PointFollow and the formation, from the "extended" observation (Kanayama et
  al., "A stable tracking control method for an autonomous mobile robot", ICRA 1990).
- `HeadingPID`: the virtual leader's PID law (`mrt_envs.core.drive.Leader`) as a tracker, for
  PathFollow (toward the current waypoint) and PointFollow / the formation (toward the reference,
  at the reference's speed plus a distance term).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch

from mrt_envs.dynamics import RobotConfig


@dataclass(frozen=True)
class PurePursuit:
    """Pure pursuit toward the current waypoint with a stop-and-turn rule and a final approach.

    Uses the PathFollow "extended" observation: (dist, heading_err, dx, dy, dist_next,
    heading_err_next, is_last). The curvature of the arc through the waypoint is
    2 sin(alpha) / max(dist, lookahead) (Coulter 1992); the speed falls to half the remaining
    distance per period on the last waypoint so the robot stops on the goal.

    Turning in place, the turn `turn_gain * heading_err` (clamped to the bound) flips from +bound
    to -bound where the waypoint lies straight behind (heading error +-pi). Behind a one-period
    actuation delay (the disturbance's radio) a robot there can turn back and forth for good: each
    period it applies the turn chosen a period before, which crossed +-pi since (mission seed 386
    with the disturbance: 0.24 rad each way, the whole phase). `behind_taper_rad` > 0 makes the
    turn continuous there: within that angle of straight behind it falls linearly to
    `behind_turn_rad_s` (turning toward +w) at +-pi, so the robot leaves the unstable balance
    instead of cycling about it. 0 (the default) keeps the plain rule, the PathFollow baseline of
    benchmarks/RESULTS.md; the mission's (`mrt_envs.mission.mission_pure_pursuit`) tapers.

    On the last waypoint the plain rule stops and turns in place whenever the goal lies more than
    `turn_in_place_rad` off its heading. A few mm from the goal under the disturbance (slip, wheel
    biases, camera noise) the goal's bearing swings round with every mm the centre moves, so the
    robot spins at the bound there and never comes within PathFollow's 2 mm success tolerance: 15
    of the 100 test episodes of PathFollow + disturbance ran out of time (benchmarks/RESULTS.md).
    `final_approach_mm` > 0 drops the turn in place within that distance of the last waypoint:
    v = `final_speed_share` x dist / dt x cos(heading error), backing up to a goal behind, and
    w = `turn_gain` x the angle between the goal and the robot's axis, ahead or behind (the
    point-stabilising law of a car that may reverse). 0 (the default) is the plain rule.
    """

    robot: RobotConfig = RobotConfig()
    cruise_mm_s: float = 150.0
    lookahead_mm: float = 50.0
    turn_in_place_rad: float = math.pi / 3
    turn_gain: float = 3.0
    behind_taper_rad: float = 0.0  # [rad] 0: the plain rule (see the docstring)
    behind_turn_rad_s: float = 0.0  # [rad/s] the turn at +-pi when tapered
    final_approach_mm: float = 0.0  # [mm] 0: the plain rule to the goal (see the docstring)
    final_speed_share: float = 0.3  # share of the distance left driven per period in the final approach
    obs_mode: str = "extended"

    def __post_init__(self) -> None:
        if not 0.0 <= self.behind_taper_rad < math.pi - self.turn_in_place_rad:
            raise ValueError(f"PurePursuit: behind_taper_rad={self.behind_taper_rad} must lie in "
                             f"[0, pi - turn_in_place_rad) = [0, {math.pi - self.turn_in_place_rad:.3f})")
        if not (math.isfinite(self.final_approach_mm) and self.final_approach_mm >= 0.0):
            raise ValueError(f"PurePursuit: final_approach_mm={self.final_approach_mm} must be a finite distance >= 0 [mm]")
        if not 0.0 < self.final_speed_share <= 1.0:
            raise ValueError(f"PurePursuit: final_speed_share={self.final_speed_share} must lie in (0, 1]: the share of "
                             "the distance left that the robot drives in one period")

    def __call__(self, obs: torch.Tensor) -> torch.Tensor:
        r = self.robot
        dist, herr, is_last = obs[..., 0], obs[..., 1], obs[..., 6] > 0.5
        v = torch.full_like(dist, self.cruise_mm_s) * torch.cos(herr).clamp_min(0.0)
        v = torch.where(is_last, torch.minimum(v, 0.5 * dist / r.dt_s), v)
        w = v * 2.0 * torch.sin(herr) / dist.clamp_min(self.lookahead_mm)
        spin = herr.abs() > self.turn_in_place_rad
        v = torch.where(spin, 0.0, v)
        turn = (self.turn_gain * herr).clamp(-r.w_max_rad_s, r.w_max_rad_s)
        if self.behind_taper_rad > 0.0:
            behind = math.pi - herr.abs()  # [0, pi]
            taper = torch.sign(herr) * r.w_max_rad_s * behind / self.behind_taper_rad + self.behind_turn_rad_s
            turn = torch.where(behind < self.behind_taper_rad, taper, turn)
        w = torch.where(spin, turn, w)
        if self.final_approach_mm > 0.0:
            final = is_last & (dist < self.final_approach_mm)
            cos, sin = torch.cos(herr), torch.sin(herr)
            ahead = torch.where(cos >= 0.0, 1.0, -1.0)  # drive toward the goal forward or backing up
            v = torch.where(final, (self.final_speed_share * dist / r.dt_s * cos).clamp(-self.cruise_mm_s, self.cruise_mm_s), v)
            w = torch.where(final, self.turn_gain * torch.atan2(sin * ahead, cos.abs()), w)
        return torch.stack((v.clamp(-r.v_max_mm_s, r.v_max_mm_s), w.clamp(-r.w_max_rad_s, r.w_max_rad_s)), dim=-1)


@dataclass(frozen=True)
class Kanayama:
    """Kanayama tracking of a moving reference (x_r, y_r, theta_r, v_r, w_r).

    v = v_r cos(e_theta) + k_x e_x,  w = w_r + v_r (k_y e_y + k_theta sin(e_theta)),
    with (e_x, e_y) the reference in the robot frame and e_theta the heading difference;
    from the PointFollow / formation "extended" observation (dist, heading_err, dx, dy,
    e_theta, v_ref, w_ref): the reference point's own motion, see `TrackCore.reference_motion`. A point-seeking term keeps the error shrinking while the
    leader stands still (v_r = 0), where the classic law has no lateral feedback.
    """

    robot: RobotConfig = RobotConfig()
    k_x: float = 2.0  # [1/s]
    k_y: float = 4e-4  # [1/mm^2]
    k_theta: float = 0.02  # [1/mm]
    k_seek: float = 1.5  # [1/s] turn toward the reference when it is off to the side
    seek_soft_mm: float = 20.0  # the seek turn is k_seek sin(heading error) dist / (dist + this) [mm]
    obs_mode: str = "extended"

    def __call__(self, obs: torch.Tensor) -> torch.Tensor:
        r = self.robot
        dist, herr, ex, ey, eth, vr, wr = obs[..., :7].unbind(-1)
        v = vr * torch.cos(eth) + self.k_x * ex
        w = wr + vr * (self.k_y * ey + self.k_theta * torch.sin(eth))
        seek = (dist > 5.0) & (ex.abs() < dist)  # reference not dead ahead: also steer to it
        w = w + torch.where(seek, self.k_seek * torch.sin(herr) * (dist / (dist + self.seek_soft_mm)), torch.zeros_like(w))
        return torch.stack((v.clamp(-r.v_max_mm_s, r.v_max_mm_s), w.clamp(-r.w_max_rad_s, r.w_max_rad_s)), dim=-1)


@dataclass
class HeadingPID:
    """The leader's PID on the heading error (thesis 3.1: "controlled by PID control") as a tracker.

    w = kp e + ki I + kd (e - e_prev) / dt with e the heading error to the target (observation
    index 1), I its integral clamped to [-1, 1] rad s, as `mrt_envs.core.drive.Leader` steers;
    v = cos+(e) x (cruise_mm_s, slowing to half the remaining distance per period on the last
    waypoint) for `task="path"` (PathFollow "extended" observation), or
    v = cos+(e) x (v_ref + k_dist x distance) for `task="point"` (PointFollow / formation
    "extended": index 5 is the reference speed). Stateful: call `reset()` before a new batch of
    episodes; the state follows the observation's batch shape.
    """

    robot: RobotConfig = RobotConfig()
    task: str = "path"  # "path" or "point"
    cruise_mm_s: float = 150.0  # path: speed away from the goal [mm/s]
    kp: float = 3.0  # [1/s]
    ki: float = 0.05  # [1/s^2]
    kd: float = 0.1  # [1]
    k_dist: float = 2.0  # point: speed per mm of distance to the reference [1/s]
    obs_mode: str = "extended"
    _integral: torch.Tensor | None = field(default=None, repr=False)
    _prev: torch.Tensor | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if self.task not in ("path", "point"):
            raise ValueError(f"HeadingPID: task={self.task!r}; choose 'path' or 'point'")

    def reset(self) -> None:
        self._integral = self._prev = None

    def __call__(self, obs: torch.Tensor) -> torch.Tensor:
        r = self.robot
        dt = r.dt_s
        dist, herr = obs[..., 0], obs[..., 1]
        if self._integral is None or self._integral.shape != herr.shape:
            self._integral, self._prev = torch.zeros_like(herr), herr.clone()
        self._integral = (self._integral + herr * dt).clamp(-1.0, 1.0)
        w = self.kp * herr + self.ki * self._integral + self.kd * (herr - self._prev) / dt
        self._prev = herr.clone()
        ahead = torch.cos(herr).clamp_min(0.0)
        if self.task == "path":
            v = torch.where(obs[..., 6] > 0.5, torch.minimum(torch.full_like(dist, self.cruise_mm_s), 0.5 * dist / dt),
                            torch.full_like(dist, self.cruise_mm_s)) * ahead
        else:
            v = (obs[..., 5] + self.k_dist * dist) * ahead
        return torch.stack((v.clamp(-r.v_max_mm_s, r.v_max_mm_s), w.clamp(-r.w_max_rad_s, r.w_max_rad_s)), dim=-1)
