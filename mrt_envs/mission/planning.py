"""Phases 1 and 3's vocabulary: planners, the planning grids, slots and waypoints.

A `Planner` plans a cell path on a free grid (A* by default); `MissionMap` holds the two grids
it plans on (one robot, the whole formation), both inflated by `mrt_envs.maps.footprint_cells`;
`formation_slots` are the robots' goals at the loading point and `cells_to_waypoints` turns a
cell path into the path follower's waypoints.

Units: mm, s, rad; image coordinates (see `mrt_envs.geometry`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Protocol

import numpy as np
import torch

from mrt_envs.core.drive import FORMATION_RADIUS_MM, cells_path_to_waypoints, pad_waypoints, regular_offsets
from mrt_envs.dynamics import RobotConfig
from mrt_envs.geometry import CELL_MM, cells_to_mm, compose, mm_to_cells
from mrt_envs.maps import GROUP_CLEARANCE_MM, MapConfig, astar, footprint_cells, inflate_mask, rasterise

Cell = tuple[int, int]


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


@dataclass
class MissionMap:
    """The arena as the planners see it.

    free_robot: [R, C] bool, where one robot may stand: obstacles inflated and the wall kept
        clear by its body radius (`footprint_cells` of one robot), so its body stays in the arena.
    free_group: [R, C] bool, where the virtual leader may stand with the whole formation clear
        of the obstacles and the edges by `group_clearance_mm` (`footprint_cells`).
    obstacles: [K, 4] int64 rectangles (row, col, height, width) for drawing; may be [0, 4].
    obstacles_mm: [K, 4] float rectangles (x0, y0, x1, y1) [mm] as measured (the camera's boxes),
        or None: the cell rectangles `obstacles`. Phase 2's clearance rule holds the robots a body
        radius off these (`obstacle_rects_mm`).
    group_clearance_mm: the clearance `free_group` was inflated with, off the obstacles and the
        edges alike (`footprint_cells`), kept
        so that a run log can say which group grid its mission planned on.
    """

    free_robot: np.ndarray
    free_group: np.ndarray
    obstacles: torch.Tensor = field(default_factory=lambda: torch.zeros(0, 4, dtype=torch.long))
    group_clearance_mm: float = GROUP_CLEARANCE_MM
    obstacles_mm: torch.Tensor | None = None

    @classmethod
    def from_occupancy(
        cls,
        occupied: np.ndarray | torch.Tensor,
        offsets_mm: torch.Tensor | None = None,
        robot: RobotConfig | None = None,
        robot_inflate_cells: int | None = None,
        clearance_mm: float = GROUP_CLEARANCE_MM,
        obstacles: torch.Tensor | None = None,
        obstacles_mm: torch.Tensor | None = None,
    ) -> "MissionMap":
        """From raw obstacle cells [R, C] bool (e.g. the camera's mask on the planning grid).

        `robot_inflate_cells` overrides the robot grid's obstacle inflation (None: the body
        radius's, `footprint_cells` of one robot); its wall border is always the body radius's.
        `obstacles_mm`: the measured boxes (x0, y0, x1, y1) [mm] the cells were drawn from.
        """
        robot = robot or RobotConfig()
        offsets = default_offsets(offsets_mm)
        k, border = footprint_cells(offsets, robot, clearance_mm, wall_clearance_mm=clearance_mm)
        k_robot, border_robot = footprint_cells(torch.zeros(1, 2), robot, 0.0)
        if robot_inflate_cells is not None:
            k_robot = robot_inflate_cells
        occ = torch.as_tensor(np.asarray(occupied, dtype=bool)).unsqueeze(0)
        rects = torch.zeros(0, 4, dtype=torch.long) if obstacles is None else torch.as_tensor(obstacles).long().reshape(-1, 4)
        free_robot = ~inflate_mask(occ, k_robot, border_robot)[0].numpy()
        boxes = None
        if obstacles_mm is not None:
            boxes = torch.as_tensor(obstacles_mm, dtype=torch.float32).reshape(-1, 4)
            if not bool(torch.isfinite(boxes).all()) or bool((boxes[:, 2:] < boxes[:, :2]).any()):
                raise ValueError("obstacles_mm must be finite (x0, y0, x1, y1) boxes with x1 >= x0 and y1 >= y0, "
                                 f"got {boxes.tolist()}")
        return cls(free_robot=free_robot, free_group=~inflate_mask(occ, k, border)[0].numpy(), obstacles=rects,
                   group_clearance_mm=float(clearance_mm), obstacles_mm=boxes)

    @classmethod
    def from_obstacles(
        cls,
        rects: torch.Tensor,
        map_cfg: MapConfig | None = None,
        offsets_mm: torch.Tensor | None = None,
        robot: RobotConfig | None = None,
        clearance_mm: float = GROUP_CLEARANCE_MM,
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

    def obstacle_rects_mm(self) -> torch.Tensor:
        """[K, 4] float32 (x0, y0, x1, y1) [mm]: the measured boxes `obstacles_mm`, else the cell
        rectangles `obstacles` (row, col, height, width) times the cell size."""
        if self.obstacles_mm is not None:
            return self.obstacles_mm.float().reshape(-1, 4)
        row, col, h, w = self.obstacles.reshape(-1, 4).double().unbind(1)
        return (torch.stack((col, row, col + w, row + h), dim=1) * CELL_MM).float()

    @property
    def size_mm(self) -> tuple[float, float]:
        """The arena's (width, height) [mm]: the grid times the cell size."""
        rows, cols = self.shape
        return cols * CELL_MM, rows * CELL_MM


def default_offsets(offsets_mm: torch.Tensor | None, radius_mm: float = FORMATION_RADIUS_MM) -> torch.Tensor:
    """The formation offsets [n, 2] (leader frame, mm); the default is a triangle of three robots."""
    if offsets_mm is None:
        return regular_offsets(3, radius_mm)
    off = torch.as_tensor(offsets_mm, dtype=torch.float32)
    if off.ndim != 2 or off.shape[1] != 2 or off.shape[0] < 2 or not bool(torch.isfinite(off).all()):
        raise ValueError(f"offsets_mm must be a finite [n, 2] tensor with n >= 2 robots, got shape {tuple(off.shape)}")
    return off


def cell_of(xy: Sequence[float] | torch.Tensor, cell_mm: float = CELL_MM) -> Cell:
    """The (row, col) cell holding the point (x, y) [mm] (`mrt_envs.geometry.mm_to_cells`, in float64)."""
    r, c = mm_to_cells(torch.tensor((float(xy[0]), float(xy[1])), dtype=torch.float64), cell_mm).tolist()
    return r, c


def cell_centre(cell: Cell, cell_mm: float = CELL_MM) -> tuple[float, float]:
    """The centre (x, y) [mm] of the cell (row, col) (`mrt_envs.geometry.cells_to_mm`)."""
    x, y = cells_to_mm(torch.tensor(cell, dtype=torch.float64), cell_mm).tolist()
    return x, y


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


def path_heading(path: Sequence[Cell], stride: int = 1) -> float:
    """Heading [rad] from a cell path's first cell to its first waypoint (`cells_to_waypoints`
    with `stride`; 0 for a one-cell path): the heading `Leader.reset` gives a leader started on
    that path's waypoints, so slots placed with it are where phase 4's references start.

    Not the first move: with the leader's stride 3 a path that steps diagonally and then
    straight (or, a learned planner's, zigzags) heads elsewhere (mission seed 750: the first move
    at -135 deg, the leader at +135 deg, every reference 150-170 mm off its slot)."""
    if len(path) < 2:
        return 0.0
    (r0, c0) = path[0]
    wp, _ = cells_to_waypoints(path, None, stride)
    x0, y0 = cell_centre((r0, c0))
    return math.atan2(float(wp[0, 1]) - y0, float(wp[0, 0]) - x0)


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
    return torch.stack([pad_waypoints(w, p) for w, _ in items]), torch.tensor([c for _, c in items], dtype=torch.long)
