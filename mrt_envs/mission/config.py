"""The mission's parameters (`MissionConfig`), shared by the sequencer, the scenarios and the simulator."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from mrt_envs.core.drive import FORMATION_RADIUS_MM
from mrt_envs.maps import GROUP_CLEARANCE_MM
from mrt_envs.validation import NON_NEGATIVE, POSITIVE, Range, check_fields


@dataclass(frozen=True)
class MissionConfig:
    """Mission parameters; the thesis publishes none of these numbers.

    Attributes:
        formation_radius_mm: the default offsets are an equilateral triangle on this circle
            around the leader, robot_0 straight ahead (`regular_offsets`).
        group_clearance_mm: extra clearance between the formation footprint (offset radius +
            robot radius) and the obstacles and the arena's edges when inflating the group grid
            [mm]; the default is `mrt_envs.maps.GROUP_CLEARANCE_MM`, which the formation env's
            maps use too (for the obstacles only).
        min_group_distance_cells: least straight-line loading-delivery distance [cells].
        min_start_separation_cells: least distance between two robots' start cells [cells].
        avoid_goal_cells: phase 1 plans each robot's path around the other robots' slots
            (cells within this Chebyshev distance of another slot are blocked); 0 disables it.
            When that leaves no path, the plain robot grid is used.
        waypoint_stride: keep every k-th cell of a robot's path as a waypoint (`cells_path_to_waypoints`).
        group_waypoint_stride: the same for the leader's path; a sparser path turns the leader
            less often, which keeps the formation tighter.
        yield_distance_mm: phase 2's keep-apart rule: no robot drives closer than this to
            another robot's centre, moving or holding its slot (a robot closer than this may still
            drive away). Robots decide in turn, the holding ones first, then by index: each checks
            its position `yield_lookahead_s` ahead against where the robots decided before it will
            be and where the others stand, and stops (v = 0; it may turn in place faster than a
            quarter of `RobotConfig.w_max_rad_s`) if it would come closer. So a distance under
            this shrinks only by what the look-ahead mispredicts (the disturbance's delay, slip and
            wheel bias; `tests/test_mission.py` holds it to 10 mm). The default keeps 30 mm above the deploy loop's
            too-close stop, two body radii (`LoopConfig.min_separation_mm`), for the camera's
            noise and the radio's delay [mm]. 0 disables it.
        yield_holding_mm: the same distance to a robot holding its slot: it stands still, so
            only the camera's noise is to be covered (the slots' way in is narrow) [mm].
        yield_lookahead_s: how far ahead that check looks, at the commanded speed: one period
            plus the radio's one-period delay (`DisturbanceConfig.delay_steps`) [s].
        yield_max_s: a robot stopped this long by the rule plans its path again around the robots
            standing in its way; where their slots close its way in, the nearest holding robot
            whose absence opens it steps aside until the robot holds its slot; where two robots
            each stand at the other's slot, both kept waiting, the one standing at the waiting
            robot's slot steps aside [s].
        clear_turn_after_s: a robot held this long by the clearance rule off walls and
            obstacles (`mrt_envs.mission.follow.keep_clear`: stopped, or cut to under a tenth
            of its speed, `mrt_envs.mission.sequencer.HELD_SHARE`), and not turning at
            `clear_turn_rad_s` on its own, turns in place toward the nearer tangent of the edge or
            obstacle in its way until the rule lets it drive (`follow.clear_turn`) [s].
        clear_turn_rad_s: the rate of that turn [rad/s] (at most `RobotConfig.w_max_rad_s`).
        arrive_tolerance_mm: a robot has reached its slot inside this distance [mm].
        hold_tolerance_mm: a holding robot that drifts farther than this re-approaches its slot [mm].
        align_tolerance_rad: a holding robot is aligned within this heading error [rad].
        align_gain: turn-in-place gain toward the formation heading, w = gain * error [1/s].
        align_ki: integral gain of that turn, w = gain * error + ki * (integral of the error) [1/s^2].
            A wheel bias can cancel a small turn command (the disturbance's per-wheel bias and
            gain); the integral grows until the robot turns. It runs only outside the dead band
            (half `align_tolerance_rad`, where the robot stops turning), restarts at 0 inside it
            and whenever the robot leaves its slot. 0 gives the proportional turn alone.
        align_integral_max_rad_s: the most turn the integral term adds [rad/s]: 0.3 is ~3x what a
            wheel-bias difference of 3 std (`DisturbanceConfig.wheel_bias_std_mm_s`) cancels on
            the 90 mm wheel base; more lets the integral of a large first turn overshoot (mrt demo
            with the disturbance, seeds 200-299: median 351 steps with `w_max_rad_s`, 320.5 with 0.3).
        loading_pause_s: wait at the loading point (the object is put on the robots) [s].
        follow_max_s: time limit of phase 2 [s].
        formation_max_s: time limit of phase 4 [s].
        settle_seek_soft_mm: the mission's default point follower is `Kanayama` with this
            `seek_soft_mm` (the trackers' default is 20): phase 4 ends when every robot is within
            `TrackConfig.done_tolerance_mm` (10) of its stopped reference, and with the softer
            seek a wheel bias kept robots orbiting ~10 mm off it until the time limit (SIL with the
            disturbance, seeds 247 and 299 of 200-299; `mrt demo`: 299) [mm].
        max_scenario_tries: random scenarios drawn before `sample_scenario` gives up.
    """

    formation_radius_mm: float = FORMATION_RADIUS_MM
    group_clearance_mm: float = GROUP_CLEARANCE_MM
    min_group_distance_cells: float = 20.0
    min_start_separation_cells: float = 3.0
    avoid_goal_cells: int = 2
    waypoint_stride: int = 1
    group_waypoint_stride: int = 3
    yield_distance_mm: float = 130.0
    yield_holding_mm: float = 115.0
    yield_lookahead_s: float = 0.2
    yield_max_s: float = 3.0
    clear_turn_after_s: float = 1.0
    clear_turn_rad_s: float = 0.5
    arrive_tolerance_mm: float = 10.0
    hold_tolerance_mm: float = 30.0
    align_tolerance_rad: float = 0.05
    align_gain: float = 3.0
    align_ki: float = 2.0
    align_integral_max_rad_s: float = 0.3
    loading_pause_s: float = 0.0
    follow_max_s: float = 150.0
    formation_max_s: float = 200.0
    settle_seek_soft_mm: float = 5.0
    max_scenario_tries: int = 50

    LIMITS: ClassVar[dict[str, Range]] = {
        **{name: POSITIVE for name in (
            "formation_radius_mm", "waypoint_stride", "group_waypoint_stride", "yield_lookahead_s", "yield_max_s",
            "clear_turn_after_s", "clear_turn_rad_s",
            "arrive_tolerance_mm", "hold_tolerance_mm", "align_tolerance_rad", "align_gain", "align_integral_max_rad_s",
            "follow_max_s", "formation_max_s", "settle_seek_soft_mm", "max_scenario_tries")},
        **{name: NON_NEGATIVE for name in (
            "group_clearance_mm", "min_group_distance_cells", "min_start_separation_cells", "avoid_goal_cells",
            "yield_distance_mm", "yield_holding_mm", "align_ki", "loading_pause_s")},
    }

    def __post_init__(self) -> None:
        check_fields(self)
        if self.hold_tolerance_mm < self.arrive_tolerance_mm:
            raise ValueError(
                f"MissionConfig: hold_tolerance_mm ({self.hold_tolerance_mm}) must be >= arrive_tolerance_mm"
                f" ({self.arrive_tolerance_mm}), or an arrived robot would re-approach at once"
            )
