"""`mrt_envs/PathFollow-v0` and `mrt_envs/PointFollow-v0`: motion control (thesis 3.4, 3.5)."""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from mrt_envs.envs.factories import path_follow_core, point_follow_core
from mrt_envs.envs.spaces import box, preview_bounds, wheel_action_box
from mrt_envs.render import draw_scene
from mrt_envs.validation import check_real_array, check_seed

# Observation bound for distances and offsets [mm]: beyond the arena diagonal (2332 mm) with margin.
DIST_BOUND_MM = 3000.0
REF_SPEED_BOUND_MM_S = 500.0  # the reference speed entry's bound in the PointFollow observation


def _to_action(action, name: str) -> torch.Tensor:
    """One (v mm/s, w rad/s) action -> a float32 tensor [1, 2]; its values (NaN, inf, bounds)
    are the core's to check (`mrt_envs.core.drive.check_action`)."""
    with np.errstate(over="ignore"):  # beyond float32: inf, refused by the core
        a = check_real_array(action, f"{name}: action (v mm/s, w rad/s)", (2,)).astype(np.float32)
    return torch.from_numpy(a).unsqueeze(0)


class _MotionEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}
    name = "motion"

    def __init__(self, core, render_mode: str | None) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode={render_mode!r}: {self.name} supports None or 'rgb_array'")
        self.core, self.render_mode = core, render_mode
        self.action_space = wheel_action_box(core.robot)
        self._started = False
        self.trail: list[tuple[float, float]] = []

    def _seed_core(self, seed: int | None) -> None:
        if seed is not None:
            self.core.seed(seed)
        elif not self._started:
            self.core.seed(int(self.np_random.integers(2**62)))

    def _check_started(self) -> None:
        if not self._started:
            raise RuntimeError(f"{self.name}: step() called before reset(); call env.reset() first")


class PathFollowEnv(_MotionEnv):
    """
    ## Description
    A differential-drive robot (thesis eq. 3.1 to 3.5) follows the waypoints of an A* path
    on a random map. It aims at the current waypoint and moves on to the next one inside
    50 mm; it succeeds within 2 mm of the last one and fails when farther than 170 mm from
    the current one (thesis 3.5). The thesis gives these three thresholds in pixels of its
    top-view camera image (50, 2 and 170 px) and states no pixel-to-mm scale (a 1920 x 1080 px
    camera over the 2000 x 1200 mm arena; the size of its homography's top view is not given);
    this project reads them as mm, the unit of everything else here. That is exact for the
    project's own top view (`mrt_deploy` vision config: `top_view.px_per_mm` = 1.0); had the
    thesis's top view filled its camera frame, 1 px would be 1.04-1.11 mm there (an inference,
    not a figure of the thesis), so converting would change them by about 10 %. Paths come from a
    seeded bank of 1024 random maps (`bank_size`, 0 plans a fresh map per reset). A view over
    `mrt_envs.core.drive.PathFollowCore` with a batch of one.

    ## Action Space
    `Box([-200, -2], [200, 2], (2,), float32)`: linear speed v [mm/s] and angular speed w
    [rad/s] (positive turns from +x toward +y, clockwise on screen). Bounds follow
    `v_max_mm_s`, `w_max_rad_s`; wheel speeds saturate at `wheel_max_mm_s`.

    ## Observation Space
    `Box(float32)`, from the pose the camera measures (noisy under disturbance):

    | Index | Meaning ("basic" = 0-1, "extended" = 0-6)        | Min   | Max  | Unit |
    |-------|--------------------------------------------------|-------|------|------|
    | 0     | distance to the current waypoint                 | 0     | 3000 | mm   |
    | 1     | heading error to it (robot frame, fig. 3.15)     | -pi   | pi   | rad  |
    | 2     | waypoint x in the robot frame (ahead +)          | -3000 | 3000 | mm   |
    | 3     | waypoint y in the robot frame (right +)          | -3000 | 3000 | mm   |
    | 4     | distance to the waypoint after it                | 0     | 3000 | mm   |
    | 5     | heading error to that one                        | -pi   | pi   | rad  |
    | 6     | 1 when the current waypoint is the last          | 0     | 1    | -    |

    ## Rewards
    The thesis publishes none; per step: 0.1 x (mm of approach to the current waypoint)
    - 0.05 x |heading error| + 1 per waypoint passed, +100 on success, -100 on abort
    (`mrt_envs.core.drive.FollowConfig`); `cross_track_weight` (default 0, opt-in) also
    subtracts that much per mm of cross-track error each step.

    ## Starting State
    On the path's start cell, heading at the first waypoint +- U(pi/4).

    ## Episode End
    Terminated on success or abort; truncated after 400 steps (registration).

    ## Info
    `is_success`, `waypoint` (index), `num_waypoints`, `distance_error_mm` (to the current
    waypoint: what the robot aims at), `cross_track_error_mm` (the tracking error: the robot's
    distance to the reference path, the polyline from the start through every waypoint,
    `PathFollowCore.cross_track_errors`); when the episode ends `episode_cross_track_error_mm`
    with its `mean` and `max` over the episode's steps.

    ## Arguments
    `obs_mode` ("basic" | "extended"), `disturbance` (bool, dict or
    `DisturbanceConfig`), fields of `MapConfig`, `PathSourceConfig` (`bank_size`,
    `waypoint_stride`), `RobotConfig` (`dt_s`, `wheel_base_mm`, `v_max_mm_s`, ...),
    `FollowConfig` (`waypoint_radius_mm`, `goal_tolerance_mm`, `abort_error_mm`, reward
    weights); `render_mode="rgb_array"`; `device`.

    ## Version History
    - v0: initial release. `cross_track_weight` and the `cross_track_error_mm` infos were added
      later, opt-in and informational: the default reward and dynamics are unchanged.
    """

    name = "PathFollow"

    def __init__(self, render_mode: str | None = None, device: str = "cpu", **kwargs: Any) -> None:
        super().__init__(path_follow_core(1, device=device, **kwargs), render_mode)
        self._xte: list[float] = []  # cross-track error after each step of the episode [mm]
        low = [0, -math.pi, -DIST_BOUND_MM, -DIST_BOUND_MM, 0, -math.pi, 0]
        high = [DIST_BOUND_MM, math.pi, DIST_BOUND_MM, DIST_BOUND_MM, DIST_BOUND_MM, math.pi, 1]
        d = self.core.obs_dim
        self.observation_space = box(low[:d], high[:d])

    def _obs(self) -> np.ndarray:
        return self.core.observation()[0].cpu().numpy().astype(np.float32)

    def _info(self) -> dict[str, Any]:
        c = self.core
        target = c.paths.point(c.k)[0]
        return {
            "waypoint": int(c.k[0]),
            "num_waypoints": int(c.paths.count[0]),
            "distance_error_mm": float(torch.linalg.vector_norm(target - c.pose[0, :2])),
            "cross_track_error_mm": float(c.cross_track_errors()[0]),
        }

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=check_seed(seed, self.name))
        self._seed_core(seed)
        self.core.reset()
        self._started = True
        self.trail = [tuple(self.core.pose[0, :2].tolist())]
        self._xte = []
        return self._obs(), {**self._info(), "is_success": False}

    def step(self, action):
        self._check_started()
        reward, terminated, truncated, success = self.core.step(_to_action(action, self.name))
        self.trail.append(tuple(self.core.pose[0, :2].tolist()))
        info = {**self._info(), "is_success": bool(success[0])}
        self._xte.append(info["cross_track_error_mm"])
        if bool(terminated[0] | truncated[0]):
            info["episode_cross_track_error_mm"] = {"mean": float(np.mean(self._xte)), "max": float(np.max(self._xte))}
        return self._obs(), float(reward[0]), bool(terminated[0]), bool(truncated[0]), info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        c = self.core
        path = torch.cat((c.start[:1], c.paths.wp[0, : int(c.paths.count[0])]), dim=0)
        return draw_scene(
            c.obstacles[0], paths=[path], robots=c.pose[:1], goals=[c.paths.goal()[0]], trails=[self.trail],
            references=c.paths.point(c.k)[:1], robot_radius_mm=c.robot.radius_mm,
        )


class PointFollowEnv(_MotionEnv):
    """
    ## Description
    A virtual leader, driven by a PID along an A* path on a random map, carries a reference
    point; a differential-drive robot must stay on it (thesis 3.4, 3.5: the point-following
    task of the formation phase, with one robot and a zero offset). A view over
    `mrt_envs.core.drive.TrackCore` with one robot and a batch of one; the formation env is
    the same core with n robots.

    ## Action Space
    `Box([-200, -2], [200, 2], (2,), float32)`: v [mm/s], w [rad/s], as PathFollow.

    ## Observation Space
    `Box(float32)`, from the measured pose:

    | Index | Meaning ("basic" = 0-1, "extended" = 0-6)   | Min   | Max  | Unit  |
    |-------|---------------------------------------------|-------|------|-------|
    | 0     | distance to the reference point             | 0     | 3000 | mm    |
    | 1     | heading error to it (robot frame)           | -pi   | pi   | rad   |
    | 2     | reference x in the robot frame              | -3000 | 3000 | mm    |
    | 3     | reference y in the robot frame              | -3000 | 3000 | mm    |
    | 4     | reference's direction of motion minus       | -pi   | pi   | rad   |
    |       | the robot heading                           |       |      |       |
    | 5     | reference speed                             | 0     | 500  | mm/s  |
    | 6     | reference turn rate (the leader's)          | -10   | 10   | rad/s |
    | D+2j-2, D+2j-1 | `preview_steps=k`, j = 1..k: the reference after j steps, (dx, dy) in the robot frame | -(3000 + 50 j) | 3000 + 50 j | mm |
    | last 2 | `last_command=True`: the (v, w) sent on the  | -v_max, -w_max | v_max, w_max | mm/s, rad/s |
    |       | previous step, 0 after a reset (the command |       |      |       |
    |       | in flight under the disturbance's delay)    |       |      |       |

    ## Rewards
    Per step 1 - e / 50 mm (floored at -3), e the distance to the reference; -100 on abort;
    optionally a cost on the change of the command (`command_change_cost`, default 0)
    (`mrt_envs.core.drive.TrackConfig`). The thesis states no threshold for point following:
    the 50 mm reward scale and the 170 mm abort reuse its path-following thresholds (thesis
    3.5, given there as 50 and 170 pixels, read here as mm; see `PathFollowEnv`).

    ## Starting State
    The leader on the path's start, heading at its first waypoint; the robot within
    N(0, 10 mm) of the reference and N(0, 0.1 rad) of the leader's heading.

    ## Episode End
    Terminated on success (the leader has stopped at the goal and the robot is within 10 mm)
    or abort (error > 170 mm); truncated after 400 steps (registration; "Max step" of thesis
    tables 3.7-3.9). Opt-in, for training what the mission's delivery asks (`TrackConfig`):
    `hold_steps=H` makes success wait until the leader has stood H steps (the robot within
    10 mm then), and `settle_fraction=p` starts that share of episodes on a stopped reference,
    the robot within `settle_radius_mm` (40) of it with a uniform heading.

    ## Info
    Every step `distance_error_mm` (the tracking error: the distance to the moving reference
    point itself), `leader_progress`, `is_success`; when the episode ends
    `episode_error_mm` with its `mean`, `max` and `min` (the metric of tables 4.6 and 4.7).

    ## Arguments
    `obs_mode` ("basic" | "extended"), `last_command` (bool, default False: D = 2 or 7 entries,
    True appends 2), `preview_steps` (int, default 0: appends 2 per step of preview, before the
    last command), `disturbance`, fields of `MapConfig`,
    `PathSourceConfig`, `RobotConfig`, `LeaderConfig` (`speed_mm_s`, `kp`, `ki`, `kd`, ...),
    `TrackConfig`; `render_mode="rgb_array"`; `device`.

    ## Version History
    - v0: initial release. `last_command` and `preview_steps` were added later, opt-in (the default observation is
      unchanged). The registration's time limit was 600 steps until it was corrected
      to the thesis's 400 (tables 3.7-3.9) without a version bump: a bug fix of a default that
      contradicted the spec, before any published result used it (the training presets
      already passed `max_steps: 400`); `max_episode_steps=600` gives the old limit.
    """

    name = "PointFollow"

    def __init__(self, render_mode: str | None = None, device: str = "cpu", **kwargs: Any) -> None:
        super().__init__(point_follow_core(1, device=device, **kwargs), render_mode)
        c = self.core
        low = [0, -math.pi, -DIST_BOUND_MM, -DIST_BOUND_MM, -math.pi, 0, -10]
        high = [DIST_BOUND_MM, math.pi, DIST_BOUND_MM, DIST_BOUND_MM, math.pi, REF_SPEED_BOUND_MM_S, 10]
        d = 2 if c.obs_mode == "basic" else 7
        low, high = low[:d], high[:d]
        ahead = preview_bounds(DIST_BOUND_MM, c.preview_steps, c.robot.dt_s, REF_SPEED_BOUND_MM_S)
        low, high = low + [-b for b in ahead], high + ahead
        if c.last_command:  # the (v, w) sent on the previous step: within the action box
            low += [-c.robot.v_max_mm_s, -c.robot.w_max_rad_s]
            high += [c.robot.v_max_mm_s, c.robot.w_max_rad_s]
        self.observation_space = box(low, high)

    def _obs(self) -> np.ndarray:
        return self.core.observation()[0, 0].cpu().numpy().astype(np.float32)

    def _info(self) -> dict[str, Any]:
        c = self.core
        err = torch.linalg.vector_norm(c.references()[0, 0] - c.pose[0, 0, :2])
        return {"distance_error_mm": float(err), "leader_progress": float(c.leader.progress()[0])}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=check_seed(seed, self.name))
        self._seed_core(seed)
        self.core.reset()
        self._started = True
        self.trail = [tuple(self.core.pose[0, 0, :2].tolist())]
        return self._obs(), {**self._info(), "is_success": False}

    def step(self, action):
        self._check_started()
        a = _to_action(action, self.name).unsqueeze(1)
        reward, terminated, truncated, success = self.core.step(a)
        self.trail.append(tuple(self.core.pose[0, 0, :2].tolist()))
        info = {**self._info(), "is_success": bool(success[0])}
        if bool(terminated[0] | truncated[0]):
            info["episode_error_mm"] = {k: float(v[0, 0]) for k, v in self.core.episode_errors().items()}
        return self._obs(), float(reward[0, 0]), bool(terminated[0]), bool(truncated[0]), info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        c = self.core
        lp = c.leader.paths
        return draw_scene(
            c.obstacles[0], paths=[lp.wp[0, : int(lp.count[0])]], robots=c.pose[0], leader=c.leader.pose[0],
            references=c.references()[0], goals=[lp.goal()[0]], trails=[self.trail], robot_radius_mm=c.robot.radius_mm,
        )


__all__ = ["PathFollowEnv", "PointFollowEnv"]
