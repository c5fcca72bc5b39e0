"""Random missions: an arena, loading and delivery points and the robots' start poses, drawn from a seed."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import torch

from mrt_envs.dynamics import RobotConfig
from mrt_envs.geometry import CELL_MM
from mrt_envs.maps import MapConfig, astar, footprint_cells, rasterise, sample_maps
from mrt_envs.mission.config import MissionConfig
from mrt_envs.mission.planning import Cell, MissionMap, cell_centre, cell_of, default_offsets, formation_slots, path_heading
from mrt_envs.validation import check_seed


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
    k, border = footprint_cells(offsets, robot, cfg.group_clearance_mm, wall_clearance_mm=cfg.group_clearance_mm)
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
        goals = formation_slots(cell_centre(loading), path_heading(group, cfg.group_waypoint_stride), offsets)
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
