"""Path following (thesis 3.5): B robots, each following the waypoints of an A* path on its
own random map (`PathFollowCore`), with its thresholds and reward weights (`FollowConfig`).

Units: mm, s, rad; image coordinates (see `mrt_envs.geometry`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import torch

from mrt_envs.core.drive.common import ACTUATION_STATE, check_action, copy_tensors, set_tensors, target_features
from mrt_envs.core.drive.paths import PathSource, PathSourceConfig, Paths, advance_waypoints, polyline_distance
from mrt_envs.dynamics import Actuation, DisturbanceConfig, RobotConfig, step_pose
from mrt_envs.geometry import wrap_angle
from mrt_envs.validation import NON_NEGATIVE, POSITIVE, Range, at_least, check_choice, check_device, check_fields, check_int, check_seed, check_time_limit

@dataclass(frozen=True)
class FollowConfig:
    """Path-following thresholds (thesis 3.5) and reward weights (the thesis publishes none).

    The thesis gives the three thresholds in pixels of its camera's top view (50, 2, 170 px)
    and no pixel-to-mm scale; they are read here as mm (see `mrt_envs.envs.motion.PathFollowEnv`).

    Attributes:
        waypoint_radius_mm: move on to the next waypoint inside this distance (thesis: 50 px).
        goal_tolerance_mm: success within this distance of the last waypoint (thesis: 2 px).
        abort_error_mm: fail when the distance to the current waypoint exceeds this (thesis: 170 px).
        init_heading_noise_rad: start heading = direction of the first waypoint +- this (uniform).
        progress_per_mm: reward per mm of approach to the current waypoint.
        heading_weight: reward per step per rad of |heading error|, subtracted.
        waypoint_bonus: reward per waypoint passed.
        success_bonus / abort_penalty: terminal rewards.
        cross_track_weight: reward per step per mm of cross-track error (the distance to the
            reference path, `PathFollowCore.cross_track_errors`), subtracted; 0 (the default)
            leaves the reward as it was and skips the computation.
    """

    waypoint_radius_mm: float = 50.0
    goal_tolerance_mm: float = 2.0
    abort_error_mm: float = 170.0
    init_heading_noise_rad: float = math.pi / 4
    progress_per_mm: float = 0.1
    heading_weight: float = 0.05
    waypoint_bonus: float = 1.0
    success_bonus: float = 100.0
    abort_penalty: float = 100.0
    cross_track_weight: float = 0.0

    LIMITS: ClassVar[dict[str, Range]] = {
        "waypoint_radius_mm": POSITIVE,
        "goal_tolerance_mm": POSITIVE,
        "abort_error_mm": POSITIVE,
        **{name: NON_NEGATIVE for name in ("init_heading_noise_rad", "progress_per_mm", "heading_weight", "waypoint_bonus",
                                            "success_bonus", "abort_penalty", "cross_track_weight")},
    }

    def __post_init__(self) -> None:
        check_fields(self)


class PathFollowCore:
    """B robots, each following the waypoints of an A* path on its own random map.

    Observation ("basic", D = 2): distance [mm] and heading error [rad] to the current
    waypoint in the robot frame (fig. 3.15). "extended" (D = 7) adds the waypoint in the robot
    frame (dx, dy [mm]), distance [mm] and heading error [rad] to the waypoint after it, and
    1.0 when the current waypoint is the last one.

    Reward per step: progress_per_mm x (approach to the current waypoint [mm])
    - heading_weight x |heading error| + waypoint_bonus per waypoint passed
    [- cross_track_weight x cross-track error [mm], opt-in]; on success + success_bonus, on
    abort - abort_penalty.
    """

    OBS_MODES = ("basic", "extended")

    def __init__(
        self,
        num_envs: int,
        source: PathSourceConfig | None = None,
        robot: RobotConfig | None = None,
        follow: FollowConfig | None = None,
        disturbance: DisturbanceConfig | None = None,
        obs_mode: str = "basic",
        max_steps: int | None = None,
        device: torch.device | str = "cpu",
    ) -> None:
        check_choice(obs_mode, "PathFollow: obs_mode", self.OBS_MODES)
        num_envs = check_int(num_envs, "PathFollow: num_envs", at_least(1))
        max_steps = check_time_limit(max_steps, "PathFollow: max_steps")
        self.device = check_device(device, "PathFollow")
        dev = self.device
        self.num_envs, self.obs_mode, self.max_steps = num_envs, obs_mode, max_steps
        self.robot = robot or RobotConfig()
        self.follow = follow or FollowConfig()
        self.dist_cfg = disturbance or DisturbanceConfig()
        self.source = PathSource(source or PathSourceConfig(), dev)
        self.paths = Paths(num_envs, dev)
        self.act = Actuation((num_envs,), self.robot, self.dist_cfg, dev)
        self.gen = torch.Generator(device=dev)
        self.gen.manual_seed(0)
        self.pose = torch.zeros(num_envs, 3, device=dev)
        self.measured = torch.zeros_like(self.pose)
        self.start = torch.zeros(num_envs, 2, device=dev)
        self.k = torch.zeros(num_envs, dtype=torch.long, device=dev)
        self.target = torch.zeros(num_envs, 2, device=dev)  # waypoint k of each path
        self.steps = torch.zeros(num_envs, dtype=torch.long, device=dev)
        self.obstacles = torch.zeros(num_envs, self.source.cfg.map.num_obstacles, 4, dtype=torch.long, device=dev)
        r = self.robot
        self.low = torch.tensor((-r.v_max_mm_s, -r.w_max_rad_s), device=dev)
        self.high = torch.tensor((r.v_max_mm_s, r.w_max_rad_s), device=dev)
        self.env_idx = torch.arange(num_envs, device=dev)
        self.initialised = False

    @property
    def obs_dim(self) -> int:
        return 2 if self.obs_mode == "basic" else 7

    def seed(self, seed: int) -> None:
        self.gen.manual_seed(check_seed(seed, "PathFollow", allow_none=False))
        self.source.reseed()

    STATE = ("pose", "measured", "start", "k", "target", "steps", "obstacles")

    def state_dict(self) -> dict:
        """The whole simulation state as plain tensors (copies) plus a bool (see `TrackCore.state_dict`)."""
        return {**copy_tensors(self, self.STATE), "paths": self.paths.state_dict(), "source": self.source.state_dict(),
                "actuation": copy_tensors(self.act, ACTUATION_STATE), "generator": self.gen.get_state(),
                "initialised": bool(self.initialised)}

    def load_state_dict(self, state: dict) -> None:
        set_tensors(self, state, self.STATE)
        self.paths.load_state_dict(state["paths"])
        self.source.load_state_dict(state["source"])
        set_tensors(self.act, state["actuation"], ACTUATION_STATE)
        self.gen.set_state(state["generator"])
        self.initialised = bool(state["initialised"])

    def reset(self, mask: torch.Tensor | None = None) -> None:
        idx = self.env_idx if mask is None else mask.to(self.device).nonzero().squeeze(1)
        if idx.numel() == 0:
            return
        obstacles, _, wp, count, start = self.source.draw(idx.numel(), self.gen)
        self.load(idx, wp, count, start, obstacles=obstacles, goal_padded=True)

    def load(self, idx, wp, count, start, obstacles=None, heading: torch.Tensor | None = None,
             goal_padded: bool = False) -> None:
        """Start envs `idx` at `start` [n, 2] mm on waypoints `wp` [n, P, 2] (counts [n]);
        `goal_padded`: see `Paths.load`."""
        m = idx.numel()
        self.paths.load(idx, wp, count, goal_padded)
        if obstacles is not None:
            self.obstacles[idx] = obstacles
        if heading is None:
            first = wp[:, 0]
            heading = torch.atan2(first[:, 1] - start[:, 1], first[:, 0] - start[:, 0])
            u = torch.rand(m, generator=self.gen, device=self.device) * 2.0 - 1.0
            heading = wrap_angle(heading + u * self.follow.init_heading_noise_rad)
        self.start[idx] = start
        self.pose[idx] = torch.cat((start, heading.unsqueeze(1)), dim=1).to(self.pose)
        self.k[idx] = 0
        self.target[idx] = wp[:, 0].to(self.target)
        self.steps[idx] = 0
        mask = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
        mask[idx] = True
        self.act.reset(mask, self.gen)
        self.measured = self.act.measure(self.pose, self.gen)
        self.initialised = True

    def step(self, action: torch.Tensor):
        """action [B, 2] (v, w). Returns reward [B], terminated [B], truncated [B], success [B]."""
        if not self.initialised:
            raise RuntimeError("step() called before reset(); call reset() first")
        check_action(action, self.low, self.high, (self.num_envs, 2), "PathFollow")
        action = action.to(self.device, torch.float32)
        v, w = self.act.apply(action[:, 0], action[:, 1], self.gen)
        prev_xy = self.pose[:, :2]
        self.pose = step_pose(self.pose, v, w, self.robot.dt_s)
        self.measured = self.act.measure(self.pose, self.gen)
        return self._advance(prev_xy)

    def set_pose(self, pose: torch.Tensor):
        """Hardware / external simulation: the robots are where the camera says [B, 3]; score
        and move along the waypoints exactly as `step` does after its dynamics."""
        if not self.initialised:
            raise RuntimeError("set_pose() called before reset(); call reset() or load() first")
        prev_xy = self.pose[:, :2]
        self.pose = pose.to(self.pose)
        self.measured = self.pose
        return self._advance(prev_xy)

    def _advance(self, prev_xy: torch.Tensor):
        f = self.follow
        last = self.paths.count - 1
        k0 = self.k
        # waypoints are 50-70 mm apart: a step passes at most a few
        self.k, self.target, d = advance_waypoints(self.paths, self.k, self.target, self.pose[:, :2], f.waypoint_radius_mm, 4)
        target = self.target
        d_prev = torch.linalg.vector_norm(target - prev_xy, dim=1)
        herr = target_features(self.pose, target)[1]
        success = (self.k == last) & (d < f.goal_tolerance_mm)
        abort = d > f.abort_error_mm
        reward = f.progress_per_mm * (d_prev - d) - f.heading_weight * herr.abs() + f.waypoint_bonus * (self.k - k0).float()
        reward = reward + f.success_bonus * success.float() - f.abort_penalty * abort.float()
        if f.cross_track_weight > 0.0:
            reward = reward - f.cross_track_weight * self.cross_track_errors()
        self.steps += 1
        terminated = success | abort
        if self.max_steps is None:
            truncated = torch.zeros_like(terminated)
        else:
            truncated = (self.steps >= self.max_steps) & ~terminated
        return reward, terminated, truncated, success

    def reference_path(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The polyline each robot should follow: its start point then its waypoints
        ([B, 1 + P, 2] mm, goal-padded) and the vertex counts [B]."""
        return torch.cat((self.start.unsqueeze(1), self.paths.wp), dim=1), self.paths.count + 1

    def cross_track_errors(self) -> torch.Tensor:
        """[B] true distance [mm] of each robot to its reference path polyline (start, waypoints),
        not to the current waypoint (`polyline_distance`)."""
        path, counts = self.reference_path()
        return polyline_distance(self.pose[:, :2], path, counts)

    def observation(self) -> torch.Tensor:
        """[B, D] float32 from the measured pose."""
        target = self.target
        dist, herr, lx, ly = target_features(self.measured, target)
        if self.obs_mode == "basic":
            return torch.stack((dist, herr), dim=1)
        last = self.paths.count - 1
        nxt = self.paths.point(torch.minimum(self.k + 1, last))
        dist2, herr2, _, _ = target_features(self.measured, nxt)
        return torch.stack((dist, herr, lx, ly, dist2, herr2, (self.k == last).float()), dim=1)
