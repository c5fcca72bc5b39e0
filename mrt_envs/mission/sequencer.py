"""The object-transport mission of thesis 3.1, 3.5 and 4.4 (fig. 4.41): four phases, one sequencer.

Three robots start anywhere; the group must carry an object from a loading point to a
delivery point:

1. PLAN_TO_LOADING: plan a path for every robot from its cell to its formation slot at the
   loading point (the planner is pluggable: A* by default, a learned GridPath policy later);
2. FOLLOW_TO_LOADING: every robot follows its path with the path follower (pure pursuit by
   default, a learned PathFollow policy later); a robot that has arrived holds its slot and
   turns to the formation heading. The paths keep clear of the other robots' slots, and no
   robot drives closer to another than `MissionConfig.yield_distance_mm` (the thesis has no
   such coordination); a robot kept waiting plans again around the robots in its way, or a
   robot holding its slot steps aside to let it in. A mission whose robots break the deploy
   loop's stop rules (`safety_rules`) fails, as on the hardware;
   (LOAD_OBJECT: an optional pause while the object is put on the robots, 0 s by default;)
3. PLAN_GROUP: plan the virtual leader's path from the loading to the delivery point on a grid
   inflated for the whole formation;
4. FORMATION: the PID leader drives that path, every robot tracks the leader's pose composed
   with its offset (Kanayama by default, a learned PointFollow policy later), until the leader
   is at the delivery point and every robot has settled on its reference.

`MissionSequencer` holds this logic and nothing else: it is fed measured poses and returns
wheel commands, so the simulation (`run_mission`) and the hardware loop run the same phases:

    seq = MissionSequencer(MissionMap.from_obstacles(rects), loading_xy, delivery_xy)
    poses = camera()                        # [3, 3] (x mm, y mm, theta rad), world frame
    rec = MissionRecorder(seq, poses)
    while not seq.done:
        commands = seq.update(poses)        # [3, 2] (v mm/s, w rad/s), within the robot bounds
        send(commands)                      # ... and wait one period, robot.dt_s
        measured, poses = poses, camera()
        rec.record(measured, commands, poses)  # on hardware the "true" pose is the next measurement
    result = rec.result()                   # trajectories, phases, line errors, success

Formation goals: robot i's slot at the loading point is the loading point composed with its
offset (`mrt_envs.geometry.compose`), with the leader's heading at loading equal to the
direction of the group path's first move (what `Leader.reset` gives the leader), so the
references of phase 4 start exactly on the slots. The sequencer asks the planner for the group
path once at construction to fix that heading, and again in phase 3 (a planner that sees a
changed map then may change it; with A* it is the same path).

Units: mm, s, rad; image coordinates (see `mrt_envs.geometry`).
"""

from __future__ import annotations

import enum
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields, replace
from typing import Protocol

import numpy as np
import torch

from mrt_envs.baselines import Kanayama, PurePursuit
from mrt_envs.core.drive import (
    FollowConfig,
    LeaderConfig,
    PathFollowCore,
    TrackConfig,
    TrackCore,
    cells_path_to_waypoints,
    regular_offsets,
    ring_edges,
)
from mrt_envs.dynamics import Actuation, DisturbanceConfig, RobotConfig, step_pose
from mrt_envs.geometry import CELL_MM, compose, wrap_angle
from mrt_envs.maps import MapConfig, astar, cost_to_go, inflate_mask, path_cost, rasterise, sample_maps
from mrt_envs.validation import SEED_LIMIT, check_seed

Cell = tuple[int, int]
Policy = Callable[[torch.Tensor], torch.Tensor]


# ----------------------------------------------------------------------------- planners


class Planner(Protocol):
    """Anything that plans a cell path on a free grid; a learned GridPath policy wraps itself in this.

    A planner may also keep an ``events`` list of messages (a learned planner's fallbacks to A*):
    the sequencer moves them into its own events after each query, as ``"planner: <message>"``
    with the step and phase of the query.
    """

    def plan(self, free: np.ndarray, start: Cell, goal: Cell) -> list[Cell] | None:
        """Cells from `start` to `goal` inclusive on the [R, C] bool grid `free`, or None if unreachable."""
        ...


@dataclass(frozen=True)
class AStarPlanner:
    """The default planner: exact 8-connected A* (`mrt_envs.maps.astar`)."""

    def plan(self, free: np.ndarray, start: Cell, goal: Cell) -> list[Cell] | None:
        return astar(free, start, goal)


# ----------------------------------------------------------------------------- configuration


@dataclass(frozen=True)
class MissionConfig:
    """Mission parameters; the thesis publishes none of these numbers.

    Attributes:
        formation_radius_mm: the default offsets are an equilateral triangle on this circle
            around the leader, robot_0 straight ahead (`regular_offsets`).
        group_clearance_mm: extra clearance between the formation footprint (offset radius +
            robot radius) and obstacles when inflating the group grid [mm].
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
            whose absence opens it steps aside until the robot holds its slot [s].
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
        max_scenario_tries: random scenarios drawn before `sample_scenario` gives up.
    """

    formation_radius_mm: float = 120.0
    group_clearance_mm: float = 0.0
    min_group_distance_cells: float = 20.0
    min_start_separation_cells: float = 3.0
    avoid_goal_cells: int = 2
    waypoint_stride: int = 1
    group_waypoint_stride: int = 3
    yield_distance_mm: float = 130.0
    yield_holding_mm: float = 115.0
    yield_lookahead_s: float = 0.2
    yield_max_s: float = 3.0
    arrive_tolerance_mm: float = 10.0
    hold_tolerance_mm: float = 30.0
    align_tolerance_rad: float = 0.05
    align_gain: float = 3.0
    align_ki: float = 2.0
    align_integral_max_rad_s: float = 0.3
    loading_pause_s: float = 0.0
    follow_max_s: float = 150.0
    formation_max_s: float = 200.0
    max_scenario_tries: int = 50

    def __post_init__(self) -> None:
        nonneg = ("yield_distance_mm", "yield_holding_mm", "group_clearance_mm", "min_group_distance_cells", "min_start_separation_cells", "avoid_goal_cells", "loading_pause_s", "align_ki")
        for f in fields(self):
            value = getattr(self, f.name)
            if not (isinstance(value, (int, float)) and math.isfinite(value)):
                raise ValueError(f"MissionConfig.{f.name}={value!r} must be a finite number")
            if f.name in nonneg:
                if value < 0:
                    raise ValueError(f"MissionConfig.{f.name}={value!r} must be >= 0")
            elif value <= 0:
                raise ValueError(f"MissionConfig.{f.name}={value!r} must be > 0")
        for name in ("avoid_goal_cells", "waypoint_stride", "group_waypoint_stride", "max_scenario_tries"):
            if int(getattr(self, name)) != getattr(self, name):
                raise ValueError(f"MissionConfig.{name}={getattr(self, name)!r} must be an integer")
        if self.hold_tolerance_mm < self.arrive_tolerance_mm:
            raise ValueError(
                f"MissionConfig: hold_tolerance_mm ({self.hold_tolerance_mm}) must be >= arrive_tolerance_mm"
                f" ({self.arrive_tolerance_mm}), or an arrived robot would re-approach at once"
            )


# ----------------------------------------------------------------------------- maps and geometry


def inflate(occupied: np.ndarray | torch.Tensor, cells: int, border_cells: int = 0) -> np.ndarray:
    """Raw obstacle cells [R, C] -> blocked cells [R, C] bool (`mrt_envs.maps.inflate_mask`)."""
    occ = torch.as_tensor(np.asarray(occupied, dtype=bool))
    return inflate_mask(occ.unsqueeze(0), cells, border_cells)[0].numpy()


def footprint_cells(offsets_mm: torch.Tensor, robot: RobotConfig, clearance_mm: float, cell_mm: float = CELL_MM) -> tuple[int, int]:
    """(obstacle inflation, wall border) [cells] for the virtual leader's grid; with one zero
    offset, for one robot's grid (`MissionMap.free_robot`): 1 and 1 for the 50 mm body radius.

    A leader on a free cell centre is at least (k + 1/2) cells from a cell blocked before an
    inflation of k, so every robot (offset + radius from the leader) clears the obstacles when
    (k + 1/2) * cell >= footprint + clearance, and the wall when the same holds for the border.
    A robot anywhere inside a free cell of its own grid is at least k cells from an obstacle
    and `border` cells from the wall, so its body (k = border = 1 >= 50 mm) at most touches them.
    """
    reach = float(torch.linalg.vector_norm(offsets_mm, dim=-1).max()) + robot.radius_mm
    inflate_k = max(0, math.ceil((reach + clearance_mm) / cell_mm - 0.5))
    border = max(0, math.ceil(reach / cell_mm - 0.5))
    return inflate_k, border


@dataclass
class MissionMap:
    """The arena as the planners see it.

    free_robot: [R, C] bool, where one robot may stand: obstacles inflated and the wall kept
        clear by its body radius (`footprint_cells` of one robot), so its body stays in the arena.
    free_group: [R, C] bool, where the virtual leader may stand with the whole formation clear.
    obstacles: [K, 4] int64 rectangles (row, col, height, width) for drawing; may be [0, 4].
    """

    free_robot: np.ndarray
    free_group: np.ndarray
    obstacles: torch.Tensor = field(default_factory=lambda: torch.zeros(0, 4, dtype=torch.long))

    @classmethod
    def from_occupancy(
        cls,
        occupied: np.ndarray | torch.Tensor,
        offsets_mm: torch.Tensor | None = None,
        robot: RobotConfig | None = None,
        robot_inflate_cells: int | None = None,
        clearance_mm: float = 0.0,
        obstacles: torch.Tensor | None = None,
    ) -> "MissionMap":
        """From raw obstacle cells [R, C] bool (e.g. the camera's mask on the planning grid).

        `robot_inflate_cells` overrides the robot grid's obstacle inflation (None: the body
        radius's, `footprint_cells` of one robot); its wall border is always the body radius's.
        """
        robot = robot or RobotConfig()
        offsets = default_offsets(offsets_mm)
        k, border = footprint_cells(offsets, robot, clearance_mm)
        k_robot, border_robot = footprint_cells(torch.zeros(1, 2), robot, 0.0)
        if robot_inflate_cells is not None:
            k_robot = robot_inflate_cells
        occ = np.asarray(occupied, dtype=bool)
        rects = torch.zeros(0, 4, dtype=torch.long) if obstacles is None else torch.as_tensor(obstacles).long().reshape(-1, 4)
        return cls(free_robot=~inflate(occ, k_robot, border_robot), free_group=~inflate(occ, k, border), obstacles=rects)

    @classmethod
    def from_obstacles(
        cls,
        rects: torch.Tensor,
        map_cfg: MapConfig | None = None,
        offsets_mm: torch.Tensor | None = None,
        robot: RobotConfig | None = None,
        clearance_mm: float = 0.0,
    ) -> "MissionMap":
        """From rectangles [K, 4] (row, col, height, width) in cells, as `sample_maps` draws them
        (the grid size from `map_cfg`; both inflations from the footprints, as `from_occupancy`)."""
        cfg = map_cfg or MapConfig()
        rects = torch.as_tensor(rects).long().reshape(-1, 4)
        occ = rasterise(replace(cfg, inflate_cells=0), rects.unsqueeze(0))[0].numpy()
        return cls.from_occupancy(occ, offsets_mm, robot, None, clearance_mm, obstacles=rects)

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.free_robot.shape)


def default_offsets(offsets_mm: torch.Tensor | None, radius_mm: float = 120.0) -> torch.Tensor:
    """The formation offsets [n, 2] (leader frame, mm); the default is a triangle of three robots."""
    if offsets_mm is None:
        return regular_offsets(3, radius_mm)
    off = torch.as_tensor(offsets_mm, dtype=torch.float32)
    if off.ndim != 2 or off.shape[1] != 2 or off.shape[0] < 2 or not bool(torch.isfinite(off).all()):
        raise ValueError(f"offsets_mm must be a finite [n, 2] tensor with n >= 2 robots, got shape {tuple(off.shape)}")
    return off


def cell_of(xy: Sequence[float] | torch.Tensor, cell_mm: float = CELL_MM) -> Cell:
    """The (row, col) cell holding the point (x, y) [mm]."""
    x, y = float(xy[0]), float(xy[1])
    return int(math.floor(y / cell_mm)), int(math.floor(x / cell_mm))


def cell_centre(cell: Cell, cell_mm: float = CELL_MM) -> tuple[float, float]:
    return (cell[1] + 0.5) * cell_mm, (cell[0] + 0.5) * cell_mm


def nearest_free(free: np.ndarray, cell: Cell) -> Cell:
    """`cell` if it is free, else the nearest free cell (a robot seen just inside an inflated obstacle)."""
    rows, cols = free.shape
    r, c = cell
    if 0 <= r < rows and 0 <= c < cols and free[r, c]:
        return r, c
    fr, fc = np.nonzero(free)
    if fr.size == 0:
        raise ValueError("the robot grid has no free cell")
    k = int(np.argmin((fr - r) ** 2 + (fc - c) ** 2))
    return int(fr[k]), int(fc[k])


def path_heading(path: Sequence[Cell]) -> float:
    """Heading [rad] of a cell path's first move (0 for a one-cell path), as `Leader.reset` sets it."""
    if len(path) < 2:
        return 0.0
    (r0, c0), (r1, c1) = path[0], path[1]
    return math.atan2(r1 - r0, c1 - c0)


def formation_slots(centre_xy: Sequence[float], heading_rad: float, offsets_mm: torch.Tensor) -> torch.Tensor:
    """Every robot's slot [n, 3] (x, y mm, theta rad): the leader pose composed with each offset."""
    pose = torch.tensor((float(centre_xy[0]), float(centre_xy[1]), float(heading_rad)))
    xy = compose(pose.unsqueeze(0), offsets_mm)
    return torch.cat((xy, torch.full((offsets_mm.shape[0], 1), float(heading_rad))), dim=1)


def cells_to_waypoints(path: Sequence[Cell], goal_xy: Sequence[float] | None, stride: int) -> tuple[torch.Tensor, int]:
    """One cell path -> waypoints [P, 2] mm (start cell dropped, every `stride`-th cell kept) and
    their count; the last waypoint is moved onto `goal_xy`, the exact slot inside the goal cell."""
    cells = list(path) if len(path) >= 2 else [path[0], path[0]]
    t = torch.tensor(cells, dtype=torch.long).unsqueeze(0)
    wp, count, _ = cells_path_to_waypoints(t, torch.tensor([len(cells)]), stride)
    wp, n = wp[0, : int(count[0])].clone(), int(count[0])
    if goal_xy is not None:
        wp[n - 1] = torch.tensor((float(goal_xy[0]), float(goal_xy[1])))
    return wp, n


def stack_waypoints(items: Sequence[tuple[torch.Tensor, int]]) -> tuple[torch.Tensor, torch.Tensor]:
    """[(wp [P_i, 2], count_i)] -> padded waypoints [n, P, 2] (rows padded by their goal), counts [n]."""
    p = max(w.shape[0] for w, _ in items)
    rows = [torch.cat((w, w[-1:].expand(p - w.shape[0], 2))) for w, _ in items]
    return torch.stack(rows), torch.tensor([c for _, c in items], dtype=torch.long)


def line_errors(poses: torch.Tensor, offsets_mm: torch.Tensor) -> torch.Tensor:
    """Formation line errors [..., E] [mm] (fig. 4.42): distance between the robots of each ring edge
    (line1 = robot_0-robot_1, line2 = robot_1-robot_2, line3 = robot_2-robot_0) minus the ideal."""
    edges = ring_edges(offsets_mm.shape[0])
    i, j = [e[0] for e in edges], [e[1] for e in edges]
    ideal = torch.linalg.vector_norm(offsets_mm[i] - offsets_mm[j], dim=-1)
    return torch.linalg.vector_norm(poses[..., i, :2] - poses[..., j, :2], dim=-1) - ideal


def collisions(poses: torch.Tensor, radius_mm: float) -> torch.Tensor:
    """[..., n] bool: the robot overlaps another one (centres closer than two radii)."""
    d = torch.cdist(poses[..., :2], poses[..., :2])
    d = d + torch.eye(poses.shape[-2]) * 1e9
    return (d < 2.0 * radius_mm).any(dim=-1)


def safety_rules(poses: torch.Tensor, radius_mm: float, arena_mm: tuple[float, float]) -> dict:
    """The deploy loop's stop rules held to poses [T, n, 3] in an arena (width, height) [mm]: a
    run it would have stopped is one in which two robot centres came closer than two body radii
    (its too_close, `LoopConfig.min_separation_mm`) or a centre left the arena (its out_of_arena).

    Returns {min_robot_distance_mm, too_close_steps, min_wall_distance_mm (centre to the
    nearest edge, < 0 outside), outside_steps, wall_contact_steps (a body over the edge: centre
    closer than one radius, not a stop), broken: the first rule broken (a sentence) or None}.
    """
    xy = poses[..., :2]
    n = xy.shape[-2]
    d = torch.cdist(xy, xy) + torch.eye(n) * 1e9
    close = (d < 2.0 * radius_mm).any(dim=-1).any(dim=-1)
    w, h = arena_mm
    edge = torch.minimum(torch.minimum(xy[..., 0], w - xy[..., 0]), torch.minimum(xy[..., 1], h - xy[..., 1]))
    outside = (edge < 0).any(dim=-1)
    broken = None
    if bool(close.any()):
        k = int(torch.nonzero(close)[0])
        i, j = divmod(int(d[k].argmin()), n)
        broken = f"robots {i} and {j} came {float(d[k].min()):.0f} mm apart at step {k} (the deploy loop stops the cars below {2.0 * radius_mm:g} mm)"
    elif bool(outside.any()):
        k = int(torch.nonzero(outside)[0])
        i = int(edge[k].argmin())
        broken = f"robot {i}'s centre left the arena at step {k} (the deploy loop stops the cars there)"
    return {
        "min_robot_distance_mm": round(float(d.min()), 1),
        "too_close_steps": int(close.sum()),
        "min_wall_distance_mm": round(float(edge.min()), 1),
        "outside_steps": int(outside.sum()),
        "wall_contact_steps": int((edge < radius_mm).any(dim=-1).sum()),
        "broken": broken,
    }


# ----------------------------------------------------------------------------- the sequencer


class Phase(enum.IntEnum):
    """Mission phases in order (fig. 4.41); DONE and FAILED are terminal."""

    PLAN_TO_LOADING = 0
    FOLLOW_TO_LOADING = 1
    LOAD_OBJECT = 2
    PLAN_GROUP = 3
    FORMATION = 4
    DONE = 5
    FAILED = 6


@dataclass
class PhaseRecord:
    """When a phase ran, in sequencer updates (one update = one control period dt_s)."""

    start_step: int
    end_step: int | None = None
    dt_s: float = 0.1
    compute_s: float = 0.0  # wall-clock time spent planning inside this phase [s]

    @property
    def duration_s(self) -> float:
        """Simulated (or real) time the phase took [s]; 0 for the planning phases."""
        return 0.0 if self.end_step is None else (self.end_step - self.start_step) * self.dt_s


@dataclass(frozen=True)
class MissionEvent:
    step: int
    phase: str
    message: str


class _Motion(enum.Enum):
    MOVING = "moving"
    HOLDING = "holding"
    ASIDE = "aside"  # left its slot to let another robot by; back once that one holds its slot


class MissionSequencer:
    """The four mission phases as a state machine fed with measured poses (see the module docstring).

    Args:
        arena: the planning grids (`MissionMap.from_obstacles` / `from_occupancy`).
        loading_xy, delivery_xy: (x, y) [mm]; both must lie on free cells of `arena.free_group`
            (built for the same offsets), and are snapped to those cells' centres.
        offsets_mm: [n, 2] formation offsets in the leader frame (default: triangle, radius
            `config.formation_radius_mm`).
        planner: `Planner` for phases 1 and 3 (default `AStarPlanner`).
        path_follower: PathFollow policy, "extended" obs [n, 7] -> (v, w) [n, 2] (default `PurePursuit`).
        point_follower: PointFollow / formation policy, "extended" obs [1, n, 7] -> [1, n, 2]
            (default `Kanayama`).
        robot, leader, follow, track: the core's configs (`RobotConfig`, `LeaderConfig`,
            `FollowConfig`, `TrackConfig`); `robot.dt_s` is the update period.
        config: `MissionConfig`.

    After each `update`: `phase`, `done`, `success`, `failure` (a reason, or None), `events`,
    `phases` (a `PhaseRecord` per phase reached), `paths` / `group_path` (cells), `goals`,
    `leader_pose` and `references` (phase 4, else None).
    """

    def __init__(
        self,
        arena: MissionMap,
        loading_xy: Sequence[float],
        delivery_xy: Sequence[float],
        *,
        offsets_mm: torch.Tensor | None = None,
        planner: Planner | None = None,
        path_follower: Policy | None = None,
        point_follower: Policy | None = None,
        robot: RobotConfig | None = None,
        leader: LeaderConfig | None = None,
        follow: FollowConfig | None = None,
        track: TrackConfig | None = None,
        config: MissionConfig | None = None,
    ) -> None:
        self.cfg = config or MissionConfig()
        self.robot = robot or RobotConfig()
        self.arena = arena
        self.offsets = default_offsets(offsets_mm, self.cfg.formation_radius_mm)
        self.n = self.offsets.shape[0]
        self.planner = planner or AStarPlanner()
        self.path_follower = path_follower or PurePursuit(robot=self.robot)
        self.point_follower = point_follower or Kanayama(robot=self.robot)
        self.leader_cfg, self.follow_cfg, self.track_cfg = leader or LeaderConfig(), follow or FollowConfig(), track or TrackConfig()
        self.dt = self.robot.dt_s
        self.loading = (float(loading_xy[0]), float(loading_xy[1]))
        self.delivery = (float(delivery_xy[0]), float(delivery_xy[1]))
        self.loading_cell, self.delivery_cell = cell_of(self.loading), cell_of(self.delivery)
        for name, cell, xy in (("loading", self.loading_cell, self.loading), ("delivery", self.delivery_cell, self.delivery)):
            r, c = cell
            rows, cols = arena.shape
            if not (0 <= r < rows and 0 <= c < cols):
                raise ValueError(f"{name} point {xy} mm lies outside the {rows} x {cols}-cell arena")
            if not arena.free_group[r, c]:
                raise ValueError(
                    f"{name} point {xy} mm (cell {cell}) leaves no room for the formation: pick a cell of"
                    " arena.free_group (away from obstacles and walls by the formation's footprint)"
                )
        # the leader starts and ends on cell centres: snap both points to theirs
        self.loading, self.delivery = cell_centre(self.loading_cell), cell_centre(self.delivery_cell)
        if self.loading_cell == self.delivery_cell:
            raise ValueError(f"loading and delivery points share the cell {self.loading_cell}; move them apart")
        self.phase = Phase.PLAN_TO_LOADING
        self.step = 0  # updates so far
        self.events: list[MissionEvent] = []
        # Fix the formation heading at loading from the group path's first move.
        probe = self._plan(arena.free_group, self.loading_cell, self.delivery_cell)
        if probe is None:
            raise ValueError(f"no group path from loading {self.loading} to delivery {self.delivery} mm for the formation")
        self.formation_heading = path_heading(probe)
        self.goals = formation_slots(cell_centre(self.loading_cell), self.formation_heading, self.offsets)
        for i, g in enumerate(self.goals):
            r, c = cell_of(g)
            if not (0 <= r < arena.shape[0] and 0 <= c < arena.shape[1] and arena.free_robot[r, c]):
                raise ValueError(f"robot {i}'s slot {tuple(g[:2].tolist())} mm at the loading point is blocked")
        r = self.robot
        self.low = torch.tensor((-r.v_max_mm_s, -r.w_max_rad_s))
        self.high = torch.tensor((r.v_max_mm_s, r.w_max_rad_s))
        self.failure: str | None = None
        self.phases: dict[Phase, PhaseRecord] = {Phase.PLAN_TO_LOADING: PhaseRecord(0, dt_s=self.dt)}
        self.paths: list[list[Cell]] = []
        self.group_path: list[Cell] = []
        self.motion = [_Motion.MOVING] * self.n
        self._waited = torch.zeros(self.n, dtype=torch.long)  # consecutive updates spent yielding
        self._align_integral = torch.zeros(self.n)  # the alignment turn's integral of the heading error [rad s]
        self._aside: dict[int, tuple[int, torch.Tensor]] = {}  # robot aside -> (the robot it lets by, where it waits [2] mm)
        self.follow_core: PathFollowCore | None = None
        self.track_core: TrackCore | None = None
        self._phase_step = 0

    # -- public state

    @property
    def done(self) -> bool:
        return self.phase in (Phase.DONE, Phase.FAILED)

    @property
    def success(self) -> bool:
        return self.phase == Phase.DONE

    @property
    def leader_pose(self) -> torch.Tensor | None:
        """The virtual leader's pose (x, y, theta) [3] during phase 4, else None."""
        return self.track_core.leader.pose[0].clone() if self.track_core is not None else None

    @property
    def references(self) -> torch.Tensor | None:
        """Every robot's reference point [n, 2] mm during phase 4, else None."""
        return self.track_core.references()[0] if self.track_core is not None else None

    def waypoints(self) -> list[torch.Tensor]:
        """Each robot's phase-2 waypoints [P_i, 2] mm (empty before planning)."""
        return [cells_to_waypoints(p, g[:2], self.cfg.waypoint_stride)[0] for p, g in zip(self.paths, self.goals)]

    # -- the loop

    def update(self, measured_poses: torch.Tensor | np.ndarray) -> torch.Tensor:
        """One control period: measured poses [n, 3] (x mm, y mm, theta rad) -> commands [n, 2]
        (v mm/s, w rad/s), float32, within the robot's bounds. Zeros once `done`."""
        poses = torch.as_tensor(np.asarray(measured_poses, dtype=np.float32)).reshape(-1, 3)
        if poses.shape[0] != self.n:
            raise ValueError(f"update: expected poses of {self.n} robots [{self.n}, 3], got {tuple(np.shape(measured_poses))}")
        if not bool(torch.isfinite(poses).all()):
            raise ValueError("update: poses contain NaN or inf; hold the last good measurement of a robot the camera lost")
        commands = None
        while commands is None and not self.done:
            handler = {
                Phase.PLAN_TO_LOADING: self._plan_to_loading,
                Phase.FOLLOW_TO_LOADING: self._follow,
                Phase.LOAD_OBJECT: self._load_object,
                Phase.PLAN_GROUP: self._plan_group,
                Phase.FORMATION: self._formation,
            }[self.phase]
            commands = handler(poses)
        self.step += 1
        self._phase_step += 1
        if commands is None:
            return torch.zeros(self.n, 2)
        return torch.maximum(torch.minimum(commands.detach().float().reshape(self.n, 2), self.high), self.low)

    # -- internals

    def _event(self, message: str) -> None:
        self.events.append(MissionEvent(self.step, self.phase.name, message))

    def _plan(self, free: np.ndarray, start: Cell, goal: Cell) -> list[Cell] | None:
        """`planner.plan`, then the messages it left in its `events` (see `Planner`) into ours."""
        path = self.planner.plan(free, start, goal)
        messages = getattr(self.planner, "events", None)
        if messages:
            for message in messages:
                self._event(f"planner: {message}")
            messages.clear()
        return path

    def _enter(self, phase: Phase) -> None:
        self.phases[self.phase].end_step = self.step
        self.phase = phase
        self._phase_step = 0
        if phase not in (Phase.DONE, Phase.FAILED):
            self.phases[phase] = PhaseRecord(self.step, dt_s=self.dt)

    def _fail(self, reason: str) -> None:
        self.failure = f"{self.phase.name}: {reason}"
        self._event(f"failed: {reason}")
        self._enter(Phase.FAILED)

    def _plan_to_loading(self, poses: torch.Tensor) -> None:
        t0 = time.perf_counter()
        free = self.arena.free_robot
        self.paths = []
        for i in range(self.n):
            start = nearest_free(free, cell_of(poses[i]))
            path = self._plan_path(i, start)
            if path is None:
                self.phases[self.phase].compute_s = time.perf_counter() - t0
                return self._fail(f"no path for robot {i} from cell {start} to its slot {cell_of(self.goals[i])}")
            self.paths.append(path)
        self.phases[self.phase].compute_s = time.perf_counter() - t0
        self._event("planned " + ", ".join(f"robot {i}: {len(p)} cells" for i, p in enumerate(self.paths)))
        self._enter(Phase.FOLLOW_TO_LOADING)
        return None

    def _plan_path(self, i: int, start: Cell, blocked: np.ndarray | None = None) -> list[Cell] | None:
        """Robot i's cell path from `start` to its slot on the robot grid, less the `blocked`
        cells [R, C] bool: around the other robots' slots (`MissionConfig.avoid_goal_cells`) when
        that leaves a path, else without them."""
        free = self.arena.free_robot if blocked is None else self.arena.free_robot & ~blocked
        goal, k = cell_of(self.goals[i]), int(self.cfg.avoid_goal_cells)
        if not (free[start] and free[goal]):
            return None
        path = None
        if k > 0:  # keep clear of the slots the others will hold
            grid = free.copy()
            for j, g in enumerate(self.goals):
                if j != i:
                    r, c = cell_of(g)
                    grid[max(0, r - k) : r + k + 1, max(0, c - k) : c + k + 1] = False
            if grid[start] and grid[goal]:
                path = self._plan(grid, start, goal)
        if path is None:
            path = self._plan(free, start, goal)
        return None if path is None else [tuple(map(int, c)) for c in path]

    def _load_follow(self, idx: list[int], poses: torch.Tensor, paths: list[list[Cell]]) -> None:
        wp, count = stack_waypoints([cells_to_waypoints(p, self.goals[i, :2], self.cfg.waypoint_stride) for i, p in zip(idx, paths)])
        sel = torch.tensor(idx, dtype=torch.long)
        self.follow_core.load(sel, wp, count, poses[sel, :2], heading=poses[sel, 2])

    def _follow(self, poses: torch.Tensor) -> torch.Tensor | None:
        if self.follow_core is None:
            self.follow_core = PathFollowCore(self.n, robot=self.robot, follow=self.follow_cfg, obs_mode="extended")
            self._load_follow(list(range(self.n)), poses, self.paths)
            terminated = success = torch.zeros(self.n, dtype=torch.bool)
        else:
            _, terminated, _, success = self.follow_core.set_pose(poses)
        c = self.cfg
        dist = torch.linalg.vector_norm(poses[:, :2] - self.goals[:, :2], dim=1)
        herr = wrap_angle(self.goals[:, 2] - poses[:, 2])
        for i in range(self.n):
            lost = bool(terminated[i]) and not bool(success[i])
            if self.motion[i] is _Motion.MOVING:
                if dist[i] < c.arrive_tolerance_mm or bool(success[i]):
                    self.motion[i] = _Motion.HOLDING
                    self._event(f"robot {i} arrived at its slot ({dist[i]:.1f} mm)")
                elif lost:
                    return self._fail(f"robot {i} lost its path (more than {self.follow_cfg.abort_error_mm:g} mm from its waypoint)")
            elif self.motion[i] is _Motion.ASIDE:
                if lost:
                    return self._fail(f"robot {i} lost its way aside (more than {self.follow_cfg.abort_error_mm:g} mm from its waypoint)")
                if self.motion[self._aside[i][0]] is _Motion.HOLDING:  # the other one is in: back to the slot
                    del self._aside[i]
                    self.motion[i] = _Motion.MOVING
                    path = self._plan_path(i, nearest_free(self.arena.free_robot, cell_of(poses[i])))
                    self._load_follow([i], poses, [path or [self.paths[i][-1]]])
                    self._event(f"robot {i} returns to its slot")
            elif dist[i] > c.hold_tolerance_mm:  # drifted off the slot: approach it again
                self.motion[i] = _Motion.MOVING
                self._load_follow([i], poses, [[self.paths[i][-1]]])
                self._event(f"robot {i} drifted {dist[i]:.1f} mm off its slot; re-approaching")
        holding = torch.tensor([m is _Motion.HOLDING for m in self.motion])
        if bool(holding.all()) and bool((herr.abs() < c.align_tolerance_rad).all()):
            self._event("all robots at the loading point, aligned")
            self._enter(Phase.LOAD_OBJECT)
            return None
        if self._phase_step * self.dt >= c.follow_max_s:
            late = [f"robot {i} ({dist[i]:.0f} mm, {math.degrees(herr[i]):.0f} deg)" for i in range(self.n) if not (holding[i] and herr[i].abs() < c.align_tolerance_rad)]
            return self._fail(f"not at the loading point within {c.follow_max_s:g} s: " + ", ".join(late))
        action = self.path_follower(self.follow_core.observation()).detach().float().reshape(self.n, 2)
        # aligned within half the tolerance: no more turning, whose every twitch moves the centre
        # on the real cars (wheel bias, slip) and let a holding robot drift into a waiting one
        turn = self._align_turn(herr, holding)
        hold = torch.stack((torch.zeros(self.n), turn), dim=1)
        commands = torch.where(holding.unsqueeze(1), hold, action)
        for i, (_, wait_xy) in self._aside.items():  # aside and there: wait
            if float(torch.linalg.vector_norm(poses[i, :2] - wait_xy)) < c.arrive_tolerance_mm:
                commands[i] = 0.0
        commands, stopped = self._keep_apart(poses, commands, holding)
        self._waited = torch.where(stopped, self._waited + 1, torch.zeros_like(self._waited))
        for i in torch.nonzero(self._waited * self.dt >= c.yield_max_s).flatten().tolist():
            self._waited[i] = 0
            self._replan_around_robots(i, poses)
        return commands

    def _align_turn(self, herr: torch.Tensor, holding: torch.Tensor) -> torch.Tensor:
        """The holding robots' turn in place [n] rad/s toward the formation heading (a PI on the
        heading error `herr` [n], `MissionConfig.align_gain` / `align_ki`)."""
        c, w_max = self.cfg, self.robot.w_max_rad_s
        outside = herr.abs() >= 0.5 * c.align_tolerance_rad
        integral = torch.where(outside, self._align_integral + herr * self.dt, torch.zeros_like(herr))
        if c.align_ki > 0:  # anti-windup: the integral term adds at most align_integral_max_rad_s
            integral = integral.clamp(-c.align_integral_max_rad_s / c.align_ki, c.align_integral_max_rad_s / c.align_ki)
        self._align_integral = torch.where(holding, integral, torch.zeros_like(integral))
        turn = c.align_gain * herr + c.align_ki * self._align_integral
        return torch.where(outside, turn, torch.zeros_like(turn)).clamp(-w_max, w_max)

    def _keep_apart(self, poses: torch.Tensor, commands: torch.Tensor, holding: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Phase 2's keep-apart rule (`MissionConfig.yield_distance_mm`) on the commands [n, 2]:
        (commands with the robots that must wait stopped, [n] bool which ones)."""
        c = self.cfg
        stopped = torch.zeros(self.n, dtype=torch.bool)
        if c.yield_distance_mm <= 0:
            return commands, stopped
        commands = commands.clone()
        v = commands[:, 0].clamp(-self.robot.v_max_mm_s, self.robot.v_max_mm_s)
        xy = poses[:, :2]
        ahead = xy + (v * c.yield_lookahead_s).unsqueeze(1) * torch.stack((torch.cos(poses[:, 2]), torch.sin(poses[:, 2])), dim=1)
        will_be = xy.clone()  # where each robot will be: its look-ahead once it may drive, else where it stands
        keep = self._keep_mm(holding)
        for i in sorted(range(self.n), key=lambda k: (not bool(holding[k]), k)):
            others = torch.arange(self.n) != i
            d_now = torch.linalg.vector_norm(will_be[others] - xy[i], dim=1)
            d_next = torch.linalg.vector_norm(will_be[others] - ahead[i], dim=1)
            if float(v[i]) != 0.0 and bool(((d_next < keep[others]) & (d_next < d_now)).any()):
                commands[i, 0] = 0.0
                stopped[i] = True
                # it may turn toward its way, but not twitch on the follower's noise: every small
                # turn moves the centre on the real cars (wheel bias, slip), into the one it waits for
                if abs(float(commands[i, 1])) < 0.25 * self.robot.w_max_rad_s:
                    commands[i, 1] = 0.0
            elif float(v[i]) != 0.0:
                will_be[i] = ahead[i]
        return commands, stopped

    def _keep_mm(self, holding: torch.Tensor) -> torch.Tensor:
        """[n] the keep-apart distance to each robot [mm]: `yield_holding_mm` if it holds its slot."""
        return torch.where(holding, self.cfg.yield_holding_mm, self.cfg.yield_distance_mm)

    def _near(self, xy: torch.Tensor, radius_mm: float | torch.Tensor) -> np.ndarray:
        """[R, C] bool: the cells whose centres lie within `radius_mm` (one, or one per point) of one of the points [m, 2] mm."""
        rows, cols = self.arena.shape
        cy, cx = torch.meshgrid((torch.arange(rows) + 0.5) * CELL_MM, (torch.arange(cols) + 0.5) * CELL_MM, indexing="ij")
        centres = torch.stack((cx, cy), dim=-1)
        if xy.shape[0] == 0:
            return np.zeros((rows, cols), dtype=bool)
        radius = torch.as_tensor(radius_mm, dtype=torch.float32).reshape(-1, 1, 1)
        return (torch.linalg.vector_norm(centres[None] - xy.reshape(-1, 1, 1, 2), dim=-1) < radius).any(0).numpy()

    def _replan_around_robots(self, i: int, poses: torch.Tensor) -> None:
        """Robot i's path again, from where it stands, around the other robots (cells within
        `yield_distance_mm` plus half a cell of their centres blocked). No such path (the others'
        slots close the way in): a robot holding its slot steps aside (`_make_room`), else i waits on."""
        keep_mm = self._keep_mm(torch.tensor([m is _Motion.HOLDING for m in self.motion])) + 0.5 * CELL_MM
        others = torch.arange(self.n) != i
        blocked = self._near(poses[others, :2], keep_mm[others])
        start, goal = nearest_free(self.arena.free_robot, cell_of(poses[i])), cell_of(self.goals[i])
        blocked[start] = False
        if blocked[goal]:
            return  # a robot stands at the slot: wait until it has gone
        path = self._plan_path(i, start, blocked)
        if path is None:
            self._make_room(i, poses, start)
            return
        self.paths[i] = path
        self._load_follow([i], poses, [path])
        self._event(f"robot {i} waited {self.cfg.yield_max_s:g} s for the others; planned again around them ({len(path)} cells)")

    def _make_room(self, i: int, poses: torch.Tensor, start: Cell) -> None:
        """The holding robot nearest to robot i whose absence opens i's way in moves to the nearest
        cell it can reach that is clear of that way and of the others; back once i holds its slot."""
        holding = torch.tensor([m is _Motion.HOLDING for m in self.motion])
        keep_mm = self._keep_mm(holding) + 0.5 * CELL_MM
        holders = torch.nonzero(holding).flatten().tolist()
        for j in sorted(holders, key=lambda k: float(torch.linalg.vector_norm(poses[k, :2] - poses[i, :2]))):
            rest = torch.tensor([k for k in range(self.n) if k not in (i, j)], dtype=torch.long)
            blocked = self._near(poses[rest, :2], keep_mm[rest])
            blocked[start] = False
            path = self._plan_path(i, start, blocked)
            if path is None:
                continue
            way = torch.tensor([cell_centre(cell) for cell in path])
            not_j = torch.arange(self.n) != j
            reach = self.arena.free_robot & ~self._near(poses[not_j, :2], keep_mm[not_j])
            j_cell = nearest_free(self.arena.free_robot, cell_of(poses[j]))
            reach[j_cell] = True
            cost = cost_to_go(torch.as_tensor(reach)[None], torch.tensor([j_cell]))[0].numpy()
            wait = reach & ~self._near(way, self.cfg.yield_distance_mm + CELL_MM) & np.isfinite(cost)
            if not wait.any():
                continue
            target = np.unravel_index(int(np.where(wait, cost, np.inf).argmin()), cost.shape)
            aside = self._plan(reach, j_cell, (int(target[0]), int(target[1])))
            if aside is None:
                continue
            wait_xy = torch.tensor(cell_centre(aside[-1]))
            wp, count = stack_waypoints([cells_to_waypoints(aside, wait_xy, self.cfg.waypoint_stride)])
            self.follow_core.load(torch.tensor([j]), wp, count, poses[[j], :2], heading=poses[[j], 2])
            self.motion[j], self._aside[j] = _Motion.ASIDE, (i, wait_xy)
            self.paths[i] = path
            self._load_follow([i], poses, [path])
            self._event(f"robot {j} steps aside from its slot to {tuple(wait_xy.tolist())} mm to let robot {i} in")
            return

    def _load_object(self, poses: torch.Tensor) -> torch.Tensor | None:
        if self._phase_step * self.dt >= self.cfg.loading_pause_s:
            self._enter(Phase.PLAN_GROUP)
            return None
        return torch.zeros(self.n, 2)

    def _plan_group(self, poses: torch.Tensor) -> None:
        t0 = time.perf_counter()
        path = self._plan(self.arena.free_group, self.loading_cell, self.delivery_cell)
        self.phases[self.phase].compute_s = time.perf_counter() - t0
        if path is None or len(path) < 2:
            return self._fail(f"no group path from cell {self.loading_cell} to {self.delivery_cell}")
        self.group_path = [tuple(map(int, c)) for c in path]
        self._event(f"group path planned: {len(path)} cells")
        self._enter(Phase.FORMATION)
        return None

    def _formation(self, poses: torch.Tensor) -> torch.Tensor | None:
        if self.track_core is None:
            self.track_core = TrackCore(
                1, self.n, self.offsets, robot=self.robot, leader=self.leader_cfg, track=self.track_cfg, obs_mode="extended"
            )
            wp, count = cells_to_waypoints(self.group_path, None, self.cfg.group_waypoint_stride)
            start = torch.tensor(cell_centre(self.group_path[0])).unsqueeze(0)
            self.track_core.load(torch.tensor([0]), wp.unsqueeze(0), torch.tensor([count]), start, robot_poses=poses.unsqueeze(0))
        else:
            _, terminated, _, success = self.track_core.set_poses(poses.unsqueeze(0))
            if bool(success[0]):
                self._event("leader at the delivery point, formation settled")
                self._enter(Phase.DONE)
                return None
            if bool(terminated[0]):
                err = torch.linalg.vector_norm(self.track_core.references()[0] - poses[:, :2], dim=1)
                i = int(err.argmax())
                return self._fail(f"robot {i} fell {err[i]:.0f} mm behind its reference (limit {self.track_cfg.abort_error_mm:g} mm)")
            if self._phase_step * self.dt >= self.cfg.formation_max_s:
                return self._fail(f"formation not at the delivery point within {self.cfg.formation_max_s:g} s")
        return self.point_follower(self.track_core.observation()).detach().float().reshape(self.n, 2)


# ----------------------------------------------------------------------------- recording


@dataclass
class MissionResult:
    """Everything one mission produced. T = number of control steps.

    poses: [T + 1, n, 3] true poses (x, y mm, theta rad); poses[k + 1] follows commands[k].
    measured: [T, n, 3] what the sequencer was fed at step k.
    commands: [T, n, 2] (v mm/s, w rad/s) the sequencer returned at step k.
    phase: [T] int, the `Phase` that issued commands[k] (`FAILED` / `DONE` on the last step).
    leader: [T, 3] the virtual leader after step k (NaN outside phase 4).
    references: [T, n, 2] the references after step k (NaN outside phase 4).
    line_errors: [T + 1, E] formation line errors of the true poses [mm] (`line_errors`).
    collisions: [T + 1, n] bool, robot overlaps another (true poses).

    `success` from `MissionRecorder` also asks that the true poses keep the deploy loop's stop
    rules (`safety_rules`): a mission the hardware loop would have stopped is a failure here too.
    """

    success: bool
    failure: str | None
    dt_s: float
    arena: MissionMap
    loading_xy: tuple[float, float]
    delivery_xy: tuple[float, float]
    offsets_mm: torch.Tensor
    goals: torch.Tensor
    formation_heading: float
    paths: list[list[Cell]]
    group_path: list[Cell]
    phases: dict[str, PhaseRecord]
    events: list[MissionEvent]
    poses: torch.Tensor
    measured: torch.Tensor
    commands: torch.Tensor
    phase: torch.Tensor
    leader: torch.Tensor
    references: torch.Tensor
    line_errors: torch.Tensor
    collisions: torch.Tensor
    robot_radius_mm: float = 50.0
    seed: int | None = None
    disturbance: bool = False

    @property
    def steps(self) -> int:
        return int(self.commands.shape[0])

    @property
    def duration_s(self) -> float:
        return self.steps * self.dt_s

    def phase_steps(self, phase: Phase) -> torch.Tensor:
        """Indices k of the steps whose commands `phase` issued."""
        return torch.nonzero(self.phase == int(phase)).flatten()

    def formation_line_errors(self) -> torch.Tensor:
        """[T4, E] line errors [mm] over phase 4, measured after each formation command."""
        k = self.phase_steps(Phase.FORMATION)
        return self.line_errors[k + 1] if k.numel() else torch.zeros(0, self.line_errors.shape[1])

    def safety(self) -> dict:
        """`safety_rules` of the true poses: distances between robots and to the wall [mm]."""
        rows, cols = self.arena.shape
        return safety_rules(self.poses, self.robot_radius_mm, (cols * CELL_MM, rows * CELL_MM))

    def metrics(self) -> dict:
        """JSON-ready summary: success, phase durations, formation errors, collisions, path lengths."""
        err = self.formation_line_errors().abs()
        coll_any = self.collisions.any(dim=1)
        onsets = int((coll_any[1:] & ~coll_any[:-1]).sum()) + int(coll_any[0])
        travelled = torch.linalg.vector_norm(self.poses[1:, :, :2] - self.poses[:-1, :, :2], dim=-1).sum(0)
        by_phase = {}
        for ph in (Phase.FOLLOW_TO_LOADING, Phase.FORMATION):
            k = self.phase_steps(ph)
            by_phase[ph.name] = int(coll_any[k + 1].sum()) if k.numel() else 0
        return {
            "seed": self.seed,
            "disturbance": self.disturbance,
            "success": self.success,
            "failure": self.failure,
            "steps": self.steps,
            "dt_s": self.dt_s,
            "duration_s": round(self.duration_s, 3),
            "phases": {
                name: {"start_step": r.start_step, "end_step": r.end_step, "duration_s": round(r.duration_s, 3), "compute_s": round(r.compute_s, 4)}
                for name, r in self.phases.items()
            },
            "formation_line_error_mm": {
                "max_abs": float(err.max()) if err.numel() else None,
                "mean_abs": float(err.mean()) if err.numel() else None,
                "per_line_max_abs": [float(v) for v in err.max(0).values] if err.numel() else None,
                "per_line_mean_abs": [float(v) for v in err.mean(0)] if err.numel() else None,
            },
            "collisions": {"steps": int(coll_any.sum()), "events": onsets, "steps_by_phase": by_phase},
            "safety": self.safety(),
            "path_length_mm": {
                "robots": [round(path_cost(p) * CELL_MM, 1) for p in self.paths],
                "group": round(path_cost(self.group_path) * CELL_MM, 1) if self.group_path else None,
            },
            "travelled_mm": [round(float(v), 1) for v in travelled],
            "loading_xy_mm": list(self.loading_xy),
            "delivery_xy_mm": list(self.delivery_xy),
            "events": [f"step {e.step} [{e.phase}] {e.message}" for e in self.events],
        }


class MissionRecorder:
    """Records a sequencer's run step by step; the hardware loop uses it as `run_mission` does."""

    def __init__(self, seq: MissionSequencer, initial_poses: torch.Tensor | np.ndarray, seed: int | None = None, disturbance: bool = False) -> None:
        self.seq, self.seed, self.disturbance = seq, seed, disturbance
        self.poses = [torch.as_tensor(np.asarray(initial_poses, dtype=np.float32)).reshape(seq.n, 3)]
        self.measured: list[torch.Tensor] = []
        self.commands: list[torch.Tensor] = []
        self.phase: list[int] = []
        self.leader: list[torch.Tensor] = []
        self.references: list[torch.Tensor] = []

    def record(self, measured: torch.Tensor | np.ndarray, commands: torch.Tensor, true_after: torch.Tensor | np.ndarray) -> None:
        """After `commands = seq.update(measured)` and the move: the true poses after it (on hardware: the next measurement)."""
        s = self.seq
        self.measured.append(torch.as_tensor(np.asarray(measured, dtype=np.float32)).reshape(s.n, 3))
        self.commands.append(torch.as_tensor(commands).float().reshape(s.n, 2))
        self.poses.append(torch.as_tensor(np.asarray(true_after, dtype=np.float32)).reshape(s.n, 3))
        # transitions fall through inside `update`, so the phase after it issued the commands
        self.phase.append(int(s.phase))
        lp, ref = s.leader_pose, s.references
        self.leader.append(lp if lp is not None else torch.full((3,), math.nan))
        self.references.append(ref if ref is not None else torch.full((s.n, 2), math.nan))

    def result(self) -> MissionResult:
        s = self.seq
        poses = torch.stack(self.poses)
        t = len(self.commands)
        rows, cols = s.arena.shape
        broken = safety_rules(poses, s.robot.radius_mm, (cols * CELL_MM, rows * CELL_MM))["broken"]
        success, failure = s.success, s.failure
        if success and broken is not None:  # the hardware loop would have stopped it
            success, failure = False, f"SAFETY: {broken}"
        return MissionResult(
            success=success,
            failure=failure,
            dt_s=s.dt,
            arena=s.arena,
            loading_xy=s.loading,
            delivery_xy=s.delivery,
            offsets_mm=s.offsets.clone(),
            goals=s.goals.clone(),
            formation_heading=s.formation_heading,
            paths=[list(p) for p in s.paths],
            group_path=list(s.group_path),
            phases={p.name: r for p, r in s.phases.items()},
            events=list(s.events),
            poses=poses,
            measured=torch.stack(self.measured) if t else torch.zeros(0, s.n, 3),
            commands=torch.stack(self.commands) if t else torch.zeros(0, s.n, 2),
            phase=torch.tensor(self.phase, dtype=torch.long),
            leader=torch.stack(self.leader) if t else torch.zeros(0, 3),
            references=torch.stack(self.references) if t else torch.zeros(0, s.n, 2),
            line_errors=line_errors(poses, s.offsets),
            collisions=collisions(poses, s.robot.radius_mm),
            robot_radius_mm=s.robot.radius_mm,
            seed=self.seed,
            disturbance=self.disturbance,
        )


# ----------------------------------------------------------------------------- simulation


@dataclass
class MissionScenario:
    """A random mission: the arena, the loading and delivery points, the robots' start poses [n, 3]."""

    arena: MissionMap
    loading_xy: tuple[float, float]
    delivery_xy: tuple[float, float]
    starts: torch.Tensor


def sample_scenario(
    seed: int,
    map_cfg: MapConfig | None = None,
    offsets_mm: torch.Tensor | None = None,
    robot: RobotConfig | None = None,
    config: MissionConfig | None = None,
) -> MissionScenario:
    """Draw a random mission from `seed` (a torch Generator; no global RNG).

    Obstacles as `sample_maps` draws them; loading and delivery on free cells of the group grid,
    reachable from each other and `config.min_group_distance_cells` apart; every robot on a free
    cell of the robot grid, apart from the others and from the formation at the loading point,
    with a path to its slot and a uniform random heading.
    """
    map_cfg, robot, cfg = map_cfg or MapConfig(), robot or RobotConfig(), config or MissionConfig()
    offsets = default_offsets(offsets_mm, cfg.formation_radius_mm)
    n = offsets.shape[0]
    k, border = footprint_cells(offsets, robot, cfg.group_clearance_mm)
    k_robot = footprint_cells(torch.zeros(1, 2), robot, 0.0)[0]
    group_cfg = replace(map_cfg, inflate_cells=k, min_start_goal_cells=cfg.min_group_distance_cells, max_tries=20)
    gen = torch.Generator().manual_seed(check_seed(seed, "sample_scenario", allow_none=False))
    reach_cells = (float(torch.linalg.vector_norm(offsets, dim=1).max()) + 2.0 * robot.radius_mm) / CELL_MM
    for _ in range(cfg.max_scenario_tries):
        try:
            maps = sample_maps(group_cfg, 1, gen, border_cells=border)
        except RuntimeError:
            continue  # this obstacle layout leaves no loading/delivery pair: draw another
        arena = MissionMap.from_obstacles(maps.obstacles[0], map_cfg, offsets, robot, cfg.group_clearance_mm)
        loading, delivery = tuple(maps.start[0].tolist()), tuple(maps.goal[0].tolist())
        group = astar(arena.free_group, loading, delivery)
        goals = formation_slots(cell_centre(loading), path_heading(group), offsets)
        goal_cells = [cell_of(g) for g in goals]
        free = arena.free_robot
        # Candidates on the robot grid without its wall border, whose cells are then refused: the
        # draws of the grid before it had a border, so a seed none of whose robots drew an edge
        # cell keeps its scenario (issue 13); the others draw again from there.
        cand = ~rasterise(replace(map_cfg, inflate_cells=k_robot), maps.obstacles[:1])[0].numpy()
        cand_r, cand_c = np.nonzero(cand)
        cells: list[Cell] = []
        for _ in range(200):
            if len(cells) == n:
                break
            j = int(torch.randint(0, cand_r.size, (1,), generator=gen))
            cell = (int(cand_r[j]), int(cand_c[j]))
            if not free[cell]:
                continue
            if math.dist(cell, loading) < reach_cells + cfg.min_start_separation_cells:
                continue
            if any(math.dist(cell, o) < cfg.min_start_separation_cells for o in cells):
                continue
            if astar(free, cell, goal_cells[len(cells)]) is None:
                continue
            cells.append(cell)
        if len(cells) < n:
            continue
        heading = (torch.rand(n, generator=gen) * 2.0 - 1.0) * math.pi
        xy = torch.tensor([cell_centre(c) for c in cells])
        return MissionScenario(arena, cell_centre(loading), cell_centre(delivery), torch.cat((xy, heading.unsqueeze(1)), dim=1))
    raise RuntimeError(
        f"no mission scenario after {cfg.max_scenario_tries} random maps: lower min_group_distance_cells"
        f" ({cfg.min_group_distance_cells}), formation_radius_mm ({cfg.formation_radius_mm}) or the obstacle count/size"
    )


class SimRobots:
    """n simulated cars: the core's actuation (wheel saturation, and the disturbance when on) and
    eq. 3.5 kinematics, with the camera's measurement noise."""

    def __init__(self, poses: torch.Tensor, robot: RobotConfig, disturbance: DisturbanceConfig, gen: torch.Generator) -> None:
        self.robot, self.gen = robot, gen
        self.pose = poses.clone().float()
        self.act = Actuation((poses.shape[0],), robot, disturbance, "cpu")
        self.act.reset(torch.ones(poses.shape[0], dtype=torch.bool), gen)

    def measure(self) -> torch.Tensor:
        return self.act.measure(self.pose, self.gen)

    def apply(self, commands: torch.Tensor) -> torch.Tensor:
        v, w = self.act.apply(commands[:, 0], commands[:, 1], self.gen)
        self.pose = step_pose(self.pose, v, w, self.robot.dt_s)
        return self.pose.clone()


def run_mission(
    seed: int,
    *,
    disturbance: bool | DisturbanceConfig | dict | None = False,
    map_cfg: MapConfig | None = None,
    offsets_mm: torch.Tensor | None = None,
    planner: Planner | None = None,
    path_follower: Policy | None = None,
    point_follower: Policy | None = None,
    robot: RobotConfig | None = None,
    leader: LeaderConfig | None = None,
    follow: FollowConfig | None = None,
    track: TrackConfig | None = None,
    config: MissionConfig | None = None,
    scenario: MissionScenario | None = None,
    on_step: Callable[[MissionSequencer], None] | None = None,
) -> MissionResult:
    """Simulate one mission: draw a scenario from `seed` (unless given), then step the robots and
    feed their measured poses to a `MissionSequencer` until it is done.

    The run ends by itself: every phase has a time limit (`MissionConfig`), and the result says
    why it failed. `on_step(seq)` is called after every update (a progress bar).
    """
    robot, cfg = robot or RobotConfig(), config or MissionConfig()
    dist = DisturbanceConfig.coerce(disturbance)
    offsets = default_offsets(offsets_mm, cfg.formation_radius_mm)
    scen = scenario or sample_scenario(seed, map_cfg, offsets, robot, cfg)
    seq = MissionSequencer(
        scen.arena, scen.loading_xy, scen.delivery_xy, offsets_mm=offsets, planner=planner, path_follower=path_follower,
        point_follower=point_follower, robot=robot, leader=leader, follow=follow, track=track, config=cfg,
    )
    seed = check_seed(seed, "run_mission", allow_none=False)
    gen = torch.Generator().manual_seed((seed + 1) % SEED_LIMIT)  # the disturbance's own stream
    sim = SimRobots(scen.starts, robot, dist, gen)
    rec = MissionRecorder(seq, sim.pose, seed=int(seed), disturbance=dist.enabled)
    while not seq.done:
        measured = sim.measure()
        commands = seq.update(measured)
        rec.record(measured, commands, sim.apply(commands))
        if on_step is not None:
            on_step(seq)
    return rec.result()
