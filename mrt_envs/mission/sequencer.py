"""The four mission phases as one state machine fed with measured poses (`MissionSequencer`).

Phase 2's rules (alignment, keep-apart) are plain functions in `mrt_envs.mission.follow`; the
grids, slots and waypoints in `mrt_envs.mission.planning`. Over 400 lines because it is one
class: each phase's handler, and phase 2's arrival / re-approach / stepping aside / replanning,
which read and change the state of every robot the machine holds.

Units: mm, s, rad; image coordinates (see `mrt_envs.geometry`).
"""

from __future__ import annotations

import dataclasses
import enum
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from mrt_envs.baselines import Kanayama, PurePursuit
from mrt_envs.core.drive import FollowConfig, LeaderConfig, PathFollowCore, TrackConfig, TrackCore
from mrt_envs.dynamics import RobotConfig
from mrt_envs.geometry import CELL_MM, cells_to_mm, wrap_angle
from mrt_envs.maps import cost_to_go
from mrt_envs.mission.config import MissionConfig
from mrt_envs.mission.follow import Motion, align_turn, cells_near, clear_turn, keep_apart, keep_clear
from mrt_envs.mission.follow import keep_mm as keep_mm_of
from mrt_envs.mission.planning import (
    AStarPlanner,
    Cell,
    MissionMap,
    Planner,
    cell_centre,
    cell_of,
    cells_to_waypoints,
    default_offsets,
    formation_slots,
    nearest_free,
    path_heading,
    stack_waypoints,
)

Policy = Callable[[torch.Tensor], torch.Tensor]


HELD_SHARE = 0.1  # a robot the clearance rule cuts below this share of its speed is held by it (`clear_turn`)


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


def mission_kanayama(robot: RobotConfig | None = None, config: MissionConfig | None = None) -> Kanayama:
    """The mission's classical point follower: `Kanayama` with `MissionConfig.settle_seek_soft_mm`
    (the sequencer's default, and mrt_deploy's `kanayama` spec)."""
    return Kanayama(robot=robot or RobotConfig(), seek_soft_mm=(config or MissionConfig()).settle_seek_soft_mm)


def mission_pure_pursuit(robot: RobotConfig | None = None) -> PurePursuit:
    """The mission's classical path follower (the sequencer's default, and mrt_deploy's
    `purepursuit` spec): `PurePursuit` with its turn in place tapered to 0.4 rad/s over the
    last 0.3 rad before straight behind, so that behind the disturbance's one-period delay a robot
    starting with its path behind it turns round (mission seed 386 cycled 0.24 rad each way at
    its start, creeping away on its wheel biases, until it was 170 mm from its first waypoint: the
    abort). `benchmarks/turn_round.py` measures both rules on robots starting near straight
    behind (RESULTS.md, "Turning round behind the delay"): the taper costs about half a period
    on average and ends the plain rule's long cycles."""
    return PurePursuit(robot=robot or RobotConfig(), behind_taper_rad=0.3, behind_turn_rad_s=0.4)


def mission_leader(offsets_mm: torch.Tensor, leader: LeaderConfig | None = None) -> LeaderConfig:
    """The mission's virtual leader (the sequencer's default): `leader` (default `LeaderConfig()`)
    with its turn rate capped at `speed_mm_s` / the farthest offset, so that turning in place at a
    corner of the group path moves no robot's reference faster than the leader cruises.

    At the default 1.5 rad/s a corner swept the reference of a robot 120 mm out at 180 mm/s, near
    the cars' 200 mm/s top speed: with the disturbance the outer robot fell up to 150-170 mm behind
    (mission seed 224: the bundled disturbed point follower 172 mm, past the 170 mm abort; Kanayama
    153 mm). Capped (80 / 120 = 0.67 rad/s) the reference moves at most at 80 mm/s.
    """
    base = leader or LeaderConfig()
    reach = float(torch.linalg.vector_norm(torch.as_tensor(offsets_mm, dtype=torch.float32), dim=1).max())
    if reach <= 0.0:
        return base
    return dataclasses.replace(base, turn_max_rad_s=min(base.turn_max_rad_s, base.speed_mm_s / reach))


class MissionSequencer:
    """The four mission phases as a state machine fed with measured poses (see the module docstring).

    Args:
        arena: the planning grids (`MissionMap.from_obstacles` / `from_occupancy`).
        loading_xy, delivery_xy: (x, y) [mm]; both must lie on free cells of `arena.free_group`
            (built for the same offsets), and are snapped to those cells' centres.
        offsets_mm: [n, 2] formation offsets in the leader frame (default: triangle, radius
            `config.formation_radius_mm`).
        planner: `Planner` for phases 1 and 3 (default `AStarPlanner`).
        path_follower: PathFollow policy, "extended" obs [n, 7] -> (v, w) [n, 2] (default `mission_pure_pursuit`).
        point_follower: PointFollow / formation policy, "extended" obs [1, n, 7] -> [1, n, 2]
            ([1, n, 7 + 2 k] when it has a `preview_steps` attribute k: the core previews k steps)
            (default `Kanayama`).
        robot, leader, follow, track: the core's configs (`RobotConfig`, `LeaderConfig`,
            `FollowConfig`, `TrackConfig`); `robot.dt_s` is the update period; the default
            leader is `mission_leader(offsets)` (its turn rate capped for the offsets).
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
        self._obstacles_mm = arena.obstacle_rects_mm()
        self.offsets = default_offsets(offsets_mm, self.cfg.formation_radius_mm)
        self.n = self.offsets.shape[0]
        self.planner = planner or AStarPlanner()
        self.path_follower = path_follower or mission_pure_pursuit(self.robot)
        self.point_follower = point_follower or mission_kanayama(self.robot, self.cfg)
        self.leader_cfg = leader or mission_leader(self.offsets)
        self.follow_cfg, self.track_cfg = follow or FollowConfig(), track or TrackConfig()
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
        # Fix the formation heading at loading: the leader's, from the group path's first waypoint.
        probe = self._plan(arena.free_group, self.loading_cell, self.delivery_cell)
        if probe is None:
            raise ValueError(f"no group path from loading {self.loading} to delivery {self.delivery} mm for the formation")
        self.formation_heading = path_heading(probe, self.cfg.group_waypoint_stride)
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
        self.motion = [Motion.MOVING] * self.n
        self._waited = torch.zeros(self.n, dtype=torch.long)  # consecutive updates spent yielding
        self._held = torch.zeros(self.n, dtype=torch.long)  # consecutive updates held by the clearance rule (HELD_SHARE)
        self._turning = torch.zeros(self.n, dtype=torch.bool)  # turned by `clear_turn` at the last update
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
        """Phase 2: feed the path follower, update each robot's `Motion`, leave once every robot
        holds its slot aligned; commands: the follower's for the moving robots, the alignment
        turn for the holding ones, stopped where the keep-apart rule makes a robot yield."""
        terminated, success = self._feed_follower(poses)
        c = self.cfg
        dist = torch.linalg.vector_norm(poses[:, :2] - self.goals[:, :2], dim=1)
        herr = wrap_angle(self.goals[:, 2] - poses[:, 2])
        for i in range(self.n):
            lost = bool(terminated[i]) and not bool(success[i])
            if self.motion[i] is Motion.MOVING:
                failure = self._arrive(i, dist, bool(success[i]), lost)
            elif self.motion[i] is Motion.ASIDE:
                failure = self._aside_step(i, poses, lost)
            else:
                failure = self._reapproach(i, poses, dist)
            if failure is not None:
                return self._fail(failure)
        holding = self._holding()
        if bool(holding.all()) and bool((herr.abs() < c.align_tolerance_rad).all()):
            self._event("all robots at the loading point, aligned")
            self._enter(Phase.LOAD_OBJECT)
            return None
        if self._phase_step * self.dt >= c.follow_max_s:
            late = [f"robot {i} ({dist[i]:.0f} mm, {math.degrees(herr[i]):.0f} deg)" for i in range(self.n) if not (holding[i] and herr[i].abs() < c.align_tolerance_rad)]
            return self._fail(f"not at the loading point within {c.follow_max_s:g} s: " + ", ".join(late))
        action = self.path_follower(self.follow_core.observation()).detach().float().reshape(self.n, 2)
        turn, self._align_integral = align_turn(herr, holding, self._align_integral, c, self.robot)
        hold = torch.stack((torch.zeros(self.n), turn), dim=1)
        commands = torch.where(holding.unsqueeze(1), hold, action)
        for i, (_, wait_xy) in self._aside.items():  # aside and there: wait
            if float(torch.linalg.vector_norm(poses[i, :2] - wait_xy)) < c.arrive_tolerance_mm:
                commands[i] = 0.0
        return self._yield(poses, commands, holding)

    def _feed_follower(self, poses: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The path follower's core: started on the planned paths at the first update, else fed
        the measured poses; (terminated [n], success [n]) of its waypoints."""
        if self.follow_core is None:
            self.follow_core = PathFollowCore(self.n, robot=self.robot, follow=self.follow_cfg, obs_mode="extended")
            self._load_follow(list(range(self.n)), poses, self.paths)
            none = torch.zeros(self.n, dtype=torch.bool)
            return none, none
        _, terminated, _, success = self.follow_core.set_pose(poses)
        return terminated, success

    def _holding(self) -> torch.Tensor:
        """[n] bool: the robots holding their slots."""
        return torch.tensor([m is Motion.HOLDING for m in self.motion])

    def _arrive(self, i: int, dist: torch.Tensor, at_goal: bool, lost: bool) -> str | None:
        """Arrival of moving robot i: inside `arrive_tolerance_mm` of its slot (or at its last
        waypoint) it holds the slot; a failure (a sentence) when it lost its path."""
        if dist[i] < self.cfg.arrive_tolerance_mm or at_goal:
            self.motion[i] = Motion.HOLDING
            self._event(f"robot {i} arrived at its slot ({dist[i]:.1f} mm)")
        elif lost:
            return f"robot {i} lost its path (more than {self.follow_cfg.abort_error_mm:g} mm from its waypoint)"
        return None

    def _aside_step(self, i: int, poses: torch.Tensor, lost: bool) -> str | None:
        """Robot i stepped aside (`_make_room`): back to its slot once the robot it let by holds its own."""
        if lost:
            return f"robot {i} lost its way aside (more than {self.follow_cfg.abort_error_mm:g} mm from its waypoint)"
        if self.motion[self._aside[i][0]] is Motion.HOLDING:  # the other one is in: back to the slot
            del self._aside[i]
            self.motion[i] = Motion.MOVING
            path = self._plan_path(i, nearest_free(self.arena.free_robot, cell_of(poses[i])))
            self._load_follow([i], poses, [path or [self.paths[i][-1]]])
            self._event(f"robot {i} returns to its slot")
        return None

    def _reapproach(self, i: int, poses: torch.Tensor, dist: torch.Tensor) -> None:
        """Holding robot i drifted farther than `hold_tolerance_mm` off its slot: approach it again."""
        if dist[i] > self.cfg.hold_tolerance_mm:
            self.motion[i] = Motion.MOVING
            self._load_follow([i], poses, [[self.paths[i][-1]]])
            self._event(f"robot {i} drifted {dist[i]:.1f} mm off its slot; re-approaching")
        return None

    def _yield(self, poses: torch.Tensor, commands: torch.Tensor, holding: torch.Tensor) -> torch.Tensor:
        """The keep-apart rule (`follow.keep_apart`) and the clearance rule (`follow.keep_clear`)
        on the commands; a robot kept waiting `yield_max_s` plans again around the others
        (`_replan_around_robots`)."""
        commands, stopped = keep_apart(poses, commands, holding, self.cfg, self.robot)
        wanted = commands[:, 0].abs()
        commands, blocked = keep_clear(poses, commands, self.arena.size_mm, self._obstacles_mm, self.cfg, self.robot)
        # held: stopped, or cut to under a tenth of its speed: toward an edge the cut is continuous
        # (the look-ahead lands on the radius line), so a robot facing it creeps on at a share that
        # halves every period and never quite stops
        slowed = blocked | (commands[:, 0].abs() < HELD_SHARE * wanted)
        self._held = torch.where(slowed, self._held + 1, torch.zeros_like(self._held))
        held = self._held * self.dt >= self.cfg.clear_turn_after_s
        if bool(held.any()):
            was = self._turning.clone()
            commands, self._turning = clear_turn(poses, commands, held, self.arena.size_mm, self._obstacles_mm,
                                                 self.goals[:, :2], self.cfg, self.robot, turning=was)
            for i in torch.nonzero(self._turning & ~was).flatten().tolist():
                self._event(f"robot {i} held {self.cfg.clear_turn_after_s:g} s off a wall or obstacle; turning along it")
        else:
            self._turning = torch.zeros(self.n, dtype=torch.bool)
        stopped = stopped | blocked
        self._waited = torch.where(stopped, self._waited + 1, torch.zeros_like(self._waited))
        for i in torch.nonzero(self._waited * self.dt >= self.cfg.yield_max_s).flatten().tolist():
            self._waited[i] = 0
            self._replan_around_robots(i, poses)
        return commands

    def _replan_around_robots(self, i: int, poses: torch.Tensor) -> None:
        """Robot i's path again, from where it stands, around the other robots (cells within
        `yield_distance_mm` plus half a cell of their centres blocked). No such path (the others'
        slots close the way in): a robot holding its slot steps aside (`_make_room`), else i waits on.
        A robot at i's slot: i waits until it has gone, unless i stands at that robot's slot too
        and it is kept waiting as well; then it steps aside (two robots each at the other's slot,
        each waiting for the other to go, would wait for ever: mission seed 32 with the disturbance)."""
        if self.motion[i] is not Motion.MOVING:
            return  # a robot aside waits for the one it lets by (`_aside_step`), not for its slot
        keep_mm = keep_mm_of(self._holding(), self.cfg) + 0.5 * CELL_MM
        others = torch.arange(self.n) != i
        blocked = cells_near(self.arena.shape, poses[others, :2], keep_mm[others])
        start, goal = nearest_free(self.arena.free_robot, cell_of(poses[i])), cell_of(self.goals[i])
        blocked[start] = False
        if blocked[goal]:
            near_i = cells_near(self.arena.shape, poses[[i], :2], keep_mm[i])
            at_slot = [j for j in range(self.n) if j != i and cells_near(self.arena.shape, poses[[j], :2], keep_mm[j])[goal]]
            if all(self.motion[j] is Motion.MOVING and self._waited[j] > 0 and near_i[cell_of(self.goals[j])] for j in at_slot):
                self._make_room(i, poses, start, at_slot)  # each at the other's slot, both waiting
            return
        path = self._plan_path(i, start, blocked)
        if path is None:
            self._make_room(i, poses, start)
            return
        self.paths[i] = path
        self._load_follow([i], poses, [path])
        self._event(f"robot {i} waited {self.cfg.yield_max_s:g} s for the others; planned again around them ({len(path)} cells)")

    def _make_room(self, i: int, poses: torch.Tensor, start: Cell, candidates: list[int] | None = None) -> None:
        """The robot nearest to robot i, of `candidates` (default: the robots holding their slots),
        whose absence opens i's way in moves to the nearest cell it can reach that is clear of that
        way and of the others; back to its own slot once i holds its slot. None found: i waits on."""
        holding = self._holding()
        keep_mm = keep_mm_of(holding, self.cfg) + 0.5 * CELL_MM
        if candidates is None:
            candidates = torch.nonzero(holding).flatten().tolist()
        for j in sorted(candidates, key=lambda k: float(torch.linalg.vector_norm(poses[k, :2] - poses[i, :2]))):
            rest = torch.tensor([k for k in range(self.n) if k not in (i, j)], dtype=torch.long)
            blocked = cells_near(self.arena.shape, poses[rest, :2], keep_mm[rest])
            blocked[start] = False
            path = self._plan_path(i, start, blocked)
            if path is None:
                continue
            way = cells_to_mm(torch.tensor(path))
            not_j = torch.arange(self.n) != j
            reach = self.arena.free_robot & ~cells_near(self.arena.shape, poses[not_j, :2], keep_mm[not_j])
            j_cell = nearest_free(self.arena.free_robot, cell_of(poses[j]))
            reach[j_cell] = True
            cost = cost_to_go(torch.as_tensor(reach)[None], torch.tensor([j_cell]))[0].numpy()
            wait = reach & ~cells_near(self.arena.shape, way, self.cfg.yield_distance_mm + CELL_MM) & np.isfinite(cost)
            if not wait.any():
                continue
            target = np.unravel_index(int(np.where(wait, cost, np.inf).argmin()), cost.shape)
            aside = self._plan(reach, j_cell, (int(target[0]), int(target[1])))
            if aside is None:
                continue
            wait_xy = torch.tensor(cell_centre(aside[-1]))
            wp, count = stack_waypoints([cells_to_waypoints(aside, wait_xy, self.cfg.waypoint_stride)])
            self.follow_core.load(torch.tensor([j]), wp, count, poses[[j], :2], heading=poses[[j], 2])
            self.motion[j], self._aside[j] = Motion.ASIDE, (i, wait_xy)
            self.paths[i] = path
            self._load_follow([i], poses, [path])
            where = "from its slot" if holding[j] else "on its way"
            self._event(f"robot {j} steps aside {where} to {tuple(wait_xy.tolist())} mm to let robot {i} in")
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
                1, self.n, self.offsets, robot=self.robot, leader=self.leader_cfg, track=self.track_cfg, obs_mode="extended",
                preview_steps=getattr(self.point_follower, "preview_steps", 0),
            )
            wp, count = cells_to_waypoints(self.group_path, None, self.cfg.group_waypoint_stride)
            start = torch.tensor(cell_centre(self.group_path[0])).unsqueeze(0)
            self.track_core.load(torch.tensor([0]), wp.unsqueeze(0), torch.tensor([count]), start, robot_poses=poses.unsqueeze(0))
            reset = getattr(self.point_follower, "reset", None)
            if callable(reset):  # a follower with memory (a learned one's last command) starts afresh
                reset()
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
