"""The virtual leader (thesis 3.1, 3.5): a unicycle that a PID steers along its path, batched;
and the formation's shape around it (offsets, formation lines).

Units: mm, s, rad; image coordinates (see `mrt_envs.geometry`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import torch

from mrt_envs.core.drive.common import copy_tensors, set_tensors
from mrt_envs.core.drive.paths import Paths, advance_waypoints
from mrt_envs.dynamics import step_pose
from mrt_envs.geometry import wrap_angle
from mrt_envs.validation import NON_NEGATIVE, POSITIVE, Range, check_fields

FORMATION_RADIUS_MM = 120.0  # the default formation: robots on this circle around the leader [mm] (the thesis-sized triangle)

@dataclass(frozen=True)
class LeaderConfig:
    """The virtual leader's PID (thesis 3.1: "The virtual leader is controlled by PID control").

    Attributes:
        speed_mm_s: cruise speed [mm/s]; below the robots' top speed so followers can catch up.
        kp, ki, kd: PID gains on the heading error to the current waypoint [1/s, 1/s^2, 1].
        turn_max_rad_s: turn-rate limit [rad/s].
        waypoint_radius_mm: switch to the next waypoint inside this radius [mm].
        goal_tolerance_mm: the leader stops within this distance of its last waypoint [mm].
        slow_radius_mm: it slows down linearly inside this distance of the last waypoint [mm].
    """

    speed_mm_s: float = 80.0
    kp: float = 3.0
    ki: float = 0.05
    kd: float = 0.1
    turn_max_rad_s: float = 1.5
    waypoint_radius_mm: float = 40.0
    goal_tolerance_mm: float = 3.0
    slow_radius_mm: float = 100.0

    LIMITS: ClassVar[dict[str, Range]] = {
        **{name: POSITIVE for name in ("speed_mm_s", "kp", "turn_max_rad_s", "waypoint_radius_mm", "goal_tolerance_mm",
                                        "slow_radius_mm")},
        "ki": NON_NEGATIVE,
        "kd": NON_NEGATIVE,
    }

    def __post_init__(self) -> None:
        check_fields(self)


class Leader:
    """B virtual leaders driven by a PID along their paths (batched; no disturbance)."""

    def __init__(self, b: int, cfg: LeaderConfig, dt_s: float, device) -> None:
        self.cfg, self.dt = cfg, dt_s
        self.paths = Paths(b, device)
        self.pose = torch.zeros(b, 3, device=device)
        self.k = torch.zeros(b, dtype=torch.long, device=device)
        self.target = torch.zeros(b, 2, device=device)  # waypoint k of each path
        self.integral = torch.zeros(b, device=device)
        self.prev_err = torch.zeros(b, device=device)
        self.finished = torch.zeros(b, dtype=torch.bool, device=device)
        self.twist = torch.zeros(b, 2, device=device)  # last (v, w)

    STATE = ("pose", "k", "target", "integral", "prev_err", "finished", "twist")

    def state_dict(self) -> dict:
        return {**copy_tensors(self, self.STATE), "paths": self.paths.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        set_tensors(self, state, self.STATE)
        self.paths.load_state_dict(state["paths"])

    def reset(self, idx: torch.Tensor, start: torch.Tensor, wp: torch.Tensor, count: torch.Tensor,
              goal_padded: bool = False) -> None:
        self.paths.load(idx, wp, count, goal_padded)
        first = wp[:, 0].to(self.target)
        heading = torch.atan2(first[:, 1] - start[:, 1], first[:, 0] - start[:, 0])
        self.pose.index_copy_(0, idx, torch.cat((start.to(first), heading.unsqueeze(1)), dim=1))
        self.k.index_fill_(0, idx, 0)
        self.target.index_copy_(0, idx, first)
        for t in (self.integral, self.prev_err, self.twist):
            t.index_fill_(0, idx, 0.0)
        self.finished.index_fill_(0, idx, False)

    def progress(self) -> torch.Tensor:
        """Fraction of waypoints passed [B] in [0, 1]."""
        return torch.where(self.finished, 1.0, self.k.float() / self.paths.count.float())

    def step(self) -> None:
        c, dt = self.cfg, self.dt
        self.k, self.target, dist = advance_waypoints(self.paths, self.k, self.target, self.pose[:, :2], c.waypoint_radius_mm, 3)
        at_last = self.k == self.paths.count - 1
        self.finished = self.finished | (at_last & (dist < c.goal_tolerance_mm))
        heading = torch.atan2(self.target[:, 1] - self.pose[:, 1], self.target[:, 0] - self.pose[:, 0])
        err = wrap_angle(heading - self.pose[:, 2])
        self.integral = torch.add(self.integral, err, alpha=dt).clamp(-1.0, 1.0)
        # kp e + ki I + kd (e - e_prev) / dt
        w = torch.add(err * (c.kp + c.kd / dt), self.integral, alpha=c.ki)
        w = w.sub_(self.prev_err, alpha=c.kd / dt).clamp_(-c.turn_max_rad_s, c.turn_max_rad_s)
        self.prev_err = err
        # on the last segment: slow down inside slow_radius_mm and never overshoot the goal
        remaining = torch.where(at_last, dist, math.inf)
        slow = (remaining / c.slow_radius_mm).clamp_(max=1.0)
        v = torch.cos(err).clamp_(min=0.0).mul_(slow).mul_(c.speed_mm_s)
        v = torch.minimum(v, remaining / dt)
        v, w = v.masked_fill_(self.finished, 0.0), w.masked_fill_(self.finished, 0.0)
        self.twist = torch.stack((v, w), dim=1)
        self.pose = step_pose(self.pose, v, w, dt)


def regular_offsets(n: int, radius_mm: float) -> torch.Tensor:
    """n points on a circle around the leader, robot_0 straight ahead [n, 2] (leader frame, mm).

    n = 3 gives the default equilateral triangle.
    """
    if n == 1:
        return torch.zeros(1, 2)
    ang = torch.arange(n, dtype=torch.float32) * (2.0 * math.pi / n)
    return torch.stack((radius_mm * torch.cos(ang), radius_mm * torch.sin(ang)), dim=1)


def ring_edges(n: int) -> list[tuple[int, int]]:
    """Formation lines: robot_i to robot_(i+1) mod n (line1 = 0-1, line2 = 1-2, line3 = 2-0 for n = 3)."""
    if n < 2:
        return []
    if n == 2:
        return [(0, 1)]
    return [(i, (i + 1) % n) for i in range(n)]
