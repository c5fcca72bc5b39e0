"""The Gymnasium spaces the envs share: float32 boxes and the robots' (v, w) action box."""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from mrt_envs.dynamics import RobotConfig


def box(low: list[float], high: list[float]) -> spaces.Box:
    """A float32 Box from its bounds."""
    return spaces.Box(np.array(low, dtype=np.float32), np.array(high, dtype=np.float32), dtype=np.float32)


def wheel_action_box(robot: RobotConfig) -> spaces.Box:
    """One robot's action (v mm/s, w rad/s) within its bounds (`RobotConfig.v_max_mm_s`, `w_max_rad_s`)."""
    return box([-robot.v_max_mm_s, -robot.w_max_rad_s], [robot.v_max_mm_s, robot.w_max_rad_s])


def preview_bounds(reach_mm: float, steps: int, dt_s: float, speed_mm_s: float) -> list[float]:
    """Upper bounds of the `preview_steps` entries ((dx, dy) per step ahead; the lower bounds are
    their negatives): the reference j steps ahead is at most j periods of its top speed further
    than the `reach_mm` bound of the reference itself."""
    return [reach_mm + j * dt_s * speed_mm_s for j in range(1, steps + 1) for _ in (0, 1)]
