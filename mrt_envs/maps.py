"""Random maps, exact grid distances and A*: the planning half of the simulation core.

Everything here is batched over a leading dimension (torch, any device) except `astar`,
the classical single-map planner, which the mission runner uses and which the tests check
against the batched distance field (two independent shortest-path computations).

Moves are 8-connected with cost 1 (orthogonal) and sqrt(2) (diagonal). A diagonal move may
pass an obstacle's corner as long as the target cell is free: the env (table 3.3) only
checks the target cell, and obstacles are already inflated by the robot radius, so the
planners and the env agree on what a legal move is.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

import numpy as np
import torch
import torch.nn.functional as F

from mrt_envs.geometry import ACTION_COSTS, ACTION_DELTAS, CELL_MM, GRID_COLS, GRID_ROWS, SQRT2
from mrt_envs.validation import NON_NEGATIVE, Range, at_least, check_fields

if TYPE_CHECKING:
    from mrt_envs.dynamics import RobotConfig


@dataclass(frozen=True)
class MapConfig:
    """Random map parameters (thesis 3.3 defaults).

    Attributes:
        rows: grid rows (24 = 1200 mm / 50 mm).
        cols: grid columns (40 = 2000 mm / 50 mm).
        num_obstacles: rectangular obstacles per map (3).
        obstacle_min_cells: smallest side of an obstacle [cells] (2).
        obstacle_max_cells: largest side of an obstacle [cells] (4).
        min_start_goal_cells: least Euclidean start-goal distance [cells] (32).
        inflate_cells: obstacle inflation by the robot radius [cells]; 1 cell = 50 mm, which
            covers the ~45 mm half-width of a Yahboom micro:bit car (the thesis inflates by
            "the robot's radius" without a number).
        max_tries: rejection-sampling rounds before giving up with an error.
    """

    rows: int = GRID_ROWS
    cols: int = GRID_COLS
    num_obstacles: int = 3
    obstacle_min_cells: int = 2
    obstacle_max_cells: int = 4
    min_start_goal_cells: float = 32.0
    inflate_cells: int = 1
    max_tries: int = 200

    LIMITS: ClassVar[dict[str, Range]] = {
        "rows": at_least(2, "the grid needs at least 2 x 2 cells"),
        "cols": at_least(2, "the grid needs at least 2 x 2 cells"),
        "num_obstacles": NON_NEGATIVE,
        "obstacle_min_cells": at_least(1),
        "obstacle_max_cells": at_least(1),
        "min_start_goal_cells": NON_NEGATIVE,
        "inflate_cells": NON_NEGATIVE,
        "max_tries": at_least(1),
    }

    def __post_init__(self) -> None:
        check_fields(self)

        def bad(msg: str) -> None:
            raise ValueError(f"MapConfig: {msg}")

        if not 1 <= self.obstacle_min_cells <= self.obstacle_max_cells:
            bad(
                f"obstacle sides must satisfy 1 <= obstacle_min_cells ({self.obstacle_min_cells})"
                f" <= obstacle_max_cells ({self.obstacle_max_cells})"
            )
        if self.obstacle_max_cells > min(self.rows, self.cols):
            bad(
                f"obstacle_max_cells={self.obstacle_max_cells} does not fit a {self.rows} x {self.cols} grid"
            )
        # Obstacles are placed without overlap: if even the smallest ones cannot all fit,
        # sampling would loop forever. Half the grid area is a safe bound for rejection sampling.
        min_area = self.num_obstacles * self.obstacle_min_cells**2
        if min_area > 0.5 * self.rows * self.cols:
            bad(
                f"{self.num_obstacles} obstacles of at least {self.obstacle_min_cells}x"
                f"{self.obstacle_min_cells} cells cover more than half of the {self.rows} x {self.cols}"
                " grid; lower num_obstacles or obstacle_min_cells"
            )
        diag = math.hypot(self.rows - 1, self.cols - 1)
        if self.min_start_goal_cells > diag:
            bad(
                f"min_start_goal_cells={self.min_start_goal_cells} exceeds the grid diagonal"
                f" ({diag:.1f} cells); no start/goal pair can satisfy it"
            )


@dataclass
class MapBatch:
    """A batch of maps. Shapes: B maps, K obstacles, R x C cells.

    free: [B, R, C] bool, True where the robot may stand (after inflation).
    obstacles: [B, K, 4] int64 rectangles (row, col, height, width) before inflation.
    start, goal: [B, 2] int64 (row, col) cells.
    cost_to_go: [B, R, C] float32, exact shortest-path cost to the goal [cells] (inf if unreachable).
    """

    free: torch.Tensor
    obstacles: torch.Tensor
    start: torch.Tensor
    goal: torch.Tensor
    cost_to_go: torch.Tensor


def _randint(low: torch.Tensor | int, high: torch.Tensor | int, shape, gen, device) -> torch.Tensor:
    """Uniform integers in [low, high] (inclusive), elementwise for tensor bounds."""
    u = torch.rand(shape, generator=gen, device=device)
    return (low + torch.floor(u * (torch.as_tensor(high, device=device) - low + 1))).long()


def _sample_obstacles(cfg: MapConfig, n: int, gen: torch.Generator, device) -> torch.Tensor:
    """[n, K, 4] non-overlapping rectangles (row, col, h, w), by vectorised rejection sampling."""
    k_obs, cands = cfg.num_obstacles, 16
    rects = torch.zeros(n, k_obs, 4, dtype=torch.long, device=device)
    for k in range(k_obs):
        todo = torch.arange(n, device=device)
        for _ in range(cfg.max_tries):
            m = todo.numel()
            h = _randint(cfg.obstacle_min_cells, cfg.obstacle_max_cells, (m, cands), gen, device)
            w = _randint(cfg.obstacle_min_cells, cfg.obstacle_max_cells, (m, cands), gen, device)
            r = _randint(0, cfg.rows - h, (m, cands), gen, device)
            c = _randint(0, cfg.cols - w, (m, cands), gen, device)
            ok = torch.ones(m, cands, dtype=torch.bool, device=device)
            for j in range(k):  # no overlap with the obstacles already placed
                pr, pc, ph, pw = (rects[todo, j, i].unsqueeze(1) for i in range(4))
                overlap = (r < pr + ph) & (pr < r + h) & (c < pc + pw) & (pc < c + w)
                ok &= ~overlap
            has = ok.any(dim=1)
            first = ok.float().argmax(dim=1)
            sel = torch.stack((r, c, h, w), dim=-1)[torch.arange(m, device=device), first]
            rects[todo[has], k] = sel[has]
            todo = todo[~has]
            if todo.numel() == 0:
                break
        else:
            raise RuntimeError(
                f"could not place obstacle {k + 1} of {k_obs} without overlap after {cfg.max_tries}"
                " tries; lower num_obstacles or obstacle_max_cells"
            )
    return rects


def rasterise(cfg: MapConfig, rects: torch.Tensor, border_cells: int = 0) -> torch.Tensor:
    """Rectangles [n, K, 4] -> blocked mask [n, R, C] bool: obstacles inflated by
    `cfg.inflate_cells`, plus the `border_cells` next to the arena wall."""
    n = rects.shape[0]
    device = rects.device
    rows = torch.arange(cfg.rows, device=device).view(1, 1, -1, 1)
    cols = torch.arange(cfg.cols, device=device).view(1, 1, 1, -1)
    r, c, h, w = (rects[..., i].view(n, -1, 1, 1) for i in range(4))
    inside = (rows >= r) & (rows < r + h) & (cols >= c) & (cols < c + w)
    occ = inside.any(dim=1) if rects.shape[1] else torch.zeros(n, cfg.rows, cfg.cols, dtype=torch.bool, device=device)
    return inflate_mask(occ, cfg.inflate_cells, border_cells)


def inflate_mask(occupied: torch.Tensor, cells: int, border_cells: int = 0) -> torch.Tensor:
    """Blocked cells [n, R, C] bool -> the same grown by `cells` (Chebyshev: a square of
    2 * cells + 1), plus the `border_cells` next to the arena wall; what `rasterise` does to its
    rectangles, for a mask from elsewhere (the camera's occupancy grid)."""
    occ = occupied.bool()
    if cells > 0:
        k = 2 * cells + 1
        occ = F.max_pool2d(occ.float().unsqueeze(1), k, stride=1, padding=cells).squeeze(1) > 0
    if border_cells > 0:
        rows, cols = occ.shape[-2:]
        rr = torch.arange(rows, device=occ.device).view(1, -1, 1)
        cc = torch.arange(cols, device=occ.device).view(1, 1, -1)
        near = (rr < border_cells) | (rr >= rows - border_cells) | (cc < border_cells) | (cc >= cols - border_cells)
        occ = occ | near
    return occ


# Extra clearance [mm] between a formation's footprint and the obstacles on the group grid, used by
# the mission (`MissionConfig.group_clearance_mm`) and by `mrt_envs.formation_v0` alike: the
# formation's robots lag their offset references in the leader's turns by up to ~40-50 mm per
# episode with the disturbance (benchmarks/RESULTS.md, trackers section), so a plan that clears
# the obstacles by only the body radius leaves no room for that lag. 30 mm gives 4 cells for the
# thesis triangle (120 mm + 50 mm body radius): a leader on a free cell centre keeps every robot's
# reference >= 55 mm off the inflated-away cells. The mission keeps it off the arena's edges too
# (`footprint_cells(..., wall_clearance_mm=...)`: a border of 4 cells, references >= 105 mm off an
# edge); the formation env's maps keep the border of the footprint alone (3 cells, >= 55 mm), the
# distribution its bundled policy was trained on.
GROUP_CLEARANCE_MM = 30.0


def footprint_cells(offsets_mm: torch.Tensor, robot: RobotConfig, clearance_mm: float = 0.0, cell_mm: float = CELL_MM,
                    wall_clearance_mm: float = 0.0) -> tuple[int, int]:
    """(obstacle inflation, wall border) [cells] for the grid of a virtual leader with robots at
    `offsets_mm` [n, 2] around it: the one footprint rule of the mission's group grid and of the
    formation env's maps (`mrt_envs.formation_v0`); with one zero offset, for one robot's grid
    (`mrt_envs.mission.MissionMap.free_robot`): 1 and 1 for the 50 mm body radius.

    A leader on a free cell centre is at least (k + 1/2) cells from a cell blocked before an
    inflation of k, so every robot (offset + radius from the leader) clears the obstacles when
    (k + 1/2) * cell >= footprint + clearance, and the wall when (border + 1/2) * cell >= footprint
    + wall_clearance.
    A robot anywhere inside a free cell of its own grid is at least k cells from an obstacle
    and `border` cells from the wall, so its body (k = border = 1 >= 50 mm) at most touches them.
    The thesis triangle (120 mm + 50 mm body radius) gives 3 and 3; with the groups'
    `GROUP_CLEARANCE_MM` as `clearance_mm` (the formation env's call) 4 and 3, and as both
    (the mission's group grid, `mrt_envs.mission.MissionMap`) 4 and 4: without the wall's
    clearance phase 4's references ran 55 mm off an edge, and its robots, lagging them, came
    within 23-40 mm (centre to edge; a body over it) in 3-10 of 200 missions (session 24).
    """
    reach = float(torch.linalg.vector_norm(torch.as_tensor(offsets_mm, dtype=torch.float32), dim=-1).max()) + robot.radius_mm
    inflate_k = max(0, math.ceil((reach + clearance_mm) / cell_mm - 0.5))
    border = max(0, math.ceil((reach + wall_clearance_mm) / cell_mm - 0.5))
    return inflate_k, border


def _pad_inf(x: torch.Tensor) -> torch.Tensor:
    return F.pad(x, (1, 1, 1, 1), value=math.inf)


def cost_to_go(free: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
    """Exact 8-connected shortest-path cost from every cell to `goal` [cells].

    Wavefront relaxation (Bellman-Ford on the grid graph) over the whole batch at once:
    each sweep relaxes every cell from its 8 neighbours, and after as many sweeps as the
    longest shortest path has moves, nothing changes. Equivalent to Dijkstra from the goal,
    batched; written by hand because no library here offers a batched grid planner.

    Args:
        free: [B, R, C] bool.
        goal: [B, 2] int64 (row, col); must be free.
    Returns:
        [B, R, C] float32, inf where the goal cannot be reached (and on obstacles).
    """
    b, rows, cols = free.shape
    idx = torch.arange(b, device=free.device)
    dist = torch.full((b, rows, cols), math.inf, device=free.device)
    dist[idx, goal[:, 0], goal[:, 1]] = 0.0
    blocked = ~free
    for sweep in range(rows * cols):
        p = _pad_inf(dist)
        ortho = torch.minimum(
            torch.minimum(p[:, :-2, 1:-1], p[:, 2:, 1:-1]), torch.minimum(p[:, 1:-1, :-2], p[:, 1:-1, 2:])
        )
        diag = torch.minimum(
            torch.minimum(p[:, :-2, :-2], p[:, :-2, 2:]), torch.minimum(p[:, 2:, :-2], p[:, 2:, 2:])
        )
        new = torch.minimum(dist, torch.minimum(ortho + 1.0, diag + SQRT2))
        new.masked_fill_(blocked, math.inf)
        if sweep % 4 == 3 and torch.equal(new, dist):
            break
        dist = new
    return dist


_DELTAS = torch.tensor(ACTION_DELTAS, dtype=torch.long)
_COSTS = torch.tensor(ACTION_COSTS, dtype=torch.float32)


def expert_actions(cost: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
    """The optimal move (table 3.2 index) from `pos` [B, 2] given cost-to-go [B, R, C].

    Ties go to the lowest action index; at the goal or where the goal is unreachable the
    result is an arbitrary legal index (0) and should be ignored.
    """
    b = cost.shape[0]
    p = _pad_inf(cost)
    deltas, costs = _DELTAS.to(cost.device), _COSTS.to(cost.device)
    nb = pos.unsqueeze(1) + deltas + 1  # [B, 8, 2] in padded coordinates
    vals = p[torch.arange(b, device=cost.device).unsqueeze(1), nb[..., 0], nb[..., 1]] + costs
    return vals.argmin(dim=1)


def descend(cost: torch.Tensor, start: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Follow the expert from `start` to the goal: an optimal path per map.

    Returns (paths [B, L, 2] int64 cells padded by repeating the goal, lengths [B] in cells
    visited, start and goal included). Maps whose goal is unreachable get length 1.
    """
    b = cost.shape[0]
    idx = torch.arange(b, device=cost.device)
    pos = start.clone()
    steps = [pos]
    deltas = _DELTAS.to(cost.device)
    length = torch.ones(b, dtype=torch.long, device=cost.device)
    for _ in range(cost.shape[1] * cost.shape[2]):
        active = cost[idx, pos[:, 0], pos[:, 1]] > 0
        active &= torch.isfinite(cost[idx, pos[:, 0], pos[:, 1]])
        if not bool(active.any()):
            break
        move = deltas[expert_actions(cost, pos)]
        pos = torch.where(active.unsqueeze(1), pos + move, pos)
        length += active.long()
        steps.append(pos)
    return torch.stack(steps, dim=1), length


def sample_maps(
    cfg: MapConfig, n: int, gen: torch.Generator, device: torch.device | str = "cpu", border_cells: int = 0
) -> MapBatch:
    """Draw `n` random maps (thesis 3.3): obstacles, then a reachable start/goal pair.

    `border_cells` keeps start, goal and path that many cells away from the arena wall.
    """
    if 2 * border_cells >= min(cfg.rows, cfg.cols):
        raise ValueError(f"border_cells={border_cells} leaves no free cell on a {cfg.rows} x {cfg.cols} grid")
    rects = _sample_obstacles(cfg, n, gen, device)
    free = ~rasterise(cfg, rects, border_cells)
    start = torch.zeros(n, 2, dtype=torch.long, device=device)
    goal = torch.zeros(n, 2, dtype=torch.long, device=device)
    cost = torch.zeros(n, cfg.rows, cfg.cols, device=device)
    todo = torch.arange(n, device=device)
    cands = 32
    cells = cfg.rows * cfg.cols
    for attempt in range(cfg.max_tries):
        if attempt % 8 == 7:  # this obstacle layout leaves no valid pair: draw a new one
            rects[todo] = _sample_obstacles(cfg, todo.numel(), gen, device)
            free[todo] = ~rasterise(cfg, rects[todo], border_cells)
        m = todo.numel()
        a = torch.randint(0, cells, (m, cands), generator=gen, device=device)
        z = torch.randint(0, cells, (m, cands), generator=gen, device=device)
        ar, ac, zr, zc = a // cfg.cols, a % cfg.cols, z // cfg.cols, z % cfg.cols
        fr = free[todo].view(m, -1)
        ok = fr.gather(1, a) & fr.gather(1, z)
        ok &= torch.hypot((ar - zr).float(), (ac - zc).float()) >= cfg.min_start_goal_cells
        has = ok.any(dim=1)
        first = ok.float().argmax(dim=1)
        rng = torch.arange(m, device=device)
        s = torch.stack((ar[rng, first], ac[rng, first]), dim=1)
        g = torch.stack((zr[rng, first], zc[rng, first]), dim=1)
        sel = todo[has]
        if sel.numel():
            c = cost_to_go(free[sel], g[has])
            reach = torch.isfinite(c[torch.arange(sel.numel(), device=device), s[has, 0], s[has, 1]])
            done = sel[reach]
            start[done], goal[done], cost[done] = s[has][reach], g[has][reach], c[reach]
            keep = torch.ones(n, dtype=torch.bool, device=device)
            keep[done] = False
            todo = todo[keep[todo]]
        if todo.numel() == 0:
            return MapBatch(free, rects, start, goal, cost)
    raise RuntimeError(
        f"no reachable start/goal pair at least {cfg.min_start_goal_cells} cells apart after"
        f" {cfg.max_tries} tries; lower min_start_goal_cells or the obstacle count/size"
    )


def octile(a: tuple[int, int], b: tuple[int, int]) -> float:
    """Octile distance between cells: the exact cost on an empty 8-connected grid."""
    dr, dc = abs(a[0] - b[0]), abs(a[1] - b[1])
    return (SQRT2 - 1.0) * min(dr, dc) + max(dr, dc)


def astar(free: np.ndarray, start: tuple[int, int], goal: tuple[int, int]) -> list[tuple[int, int]] | None:
    """A* on the 8-connected grid, octile heuristic (admissible and consistent, so exact).

    Args:
        free: [R, C] bool array, True where the robot may stand.
        start, goal: (row, col) cells.
    Returns:
        The cells from start to goal inclusive, or None when the goal is unreachable.
    """
    free = np.asarray(free, dtype=bool)
    rows, cols = free.shape
    for name, cell in (("start", start), ("goal", goal)):
        r, c = cell
        if not (0 <= r < rows and 0 <= c < cols):
            raise ValueError(f"astar: {name} {cell} lies outside the {rows} x {cols} grid")
        if not free[r, c]:
            raise ValueError(f"astar: {name} {cell} is on an obstacle")
    start, goal = (int(start[0]), int(start[1])), (int(goal[0]), int(goal[1]))
    g = {start: 0.0}
    parent: dict[tuple[int, int], tuple[int, int]] = {}
    heap = [(octile(start, goal), 0.0, start)]
    closed = set()
    while heap:
        _, gc, cell = heapq.heappop(heap)
        if cell in closed:
            continue
        if cell == goal:
            path = [cell]
            while cell in parent:
                cell = parent[cell]
                path.append(cell)
            return path[::-1]
        closed.add(cell)
        for (dr, dc), step in zip(ACTION_DELTAS, ACTION_COSTS):
            nr, nc = cell[0] + dr, cell[1] + dc
            if 0 <= nr < rows and 0 <= nc < cols and free[nr, nc] and (nr, nc) not in closed:
                ng = gc + step
                if ng < g.get((nr, nc), math.inf) - 1e-9:
                    g[(nr, nc)] = ng
                    parent[(nr, nc)] = cell
                    heapq.heappush(heap, (ng + octile((nr, nc), goal), ng, (nr, nc)))
    return None


def path_cost(path: list[tuple[int, int]]) -> float:
    """Length of a cell path [cells]."""
    return float(sum(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in zip(path, path[1:])))
