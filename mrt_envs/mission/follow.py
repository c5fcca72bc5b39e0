"""Phase 2's rules (FOLLOW_TO_LOADING) as plain functions: how a robot on its way to its slot
moves (`Motion`), the holding robots' alignment turn (`align_turn`), the keep-apart rule that
makes a robot yield (`keep_apart`, `keep_mm`), the clearance rule off walls and obstacles
(`keep_clear`) and the turn that frees a robot it holds (`clear_turn`), and the grid cells near
robots (`cells_near`).

`mrt_envs.mission.sequencer.MissionSequencer` holds the state these functions read and update.
Units: mm, s, rad; image coordinates (see `mrt_envs.geometry`).
"""

from __future__ import annotations

import enum

import numpy as np
import torch

from mrt_envs.dynamics import RobotConfig
from mrt_envs.geometry import CELL_MM, cells_to_mm
from mrt_envs.mission.config import MissionConfig


class Motion(enum.Enum):
    """What a robot does in phase 2."""

    MOVING = "moving"
    HOLDING = "holding"
    ASIDE = "aside"  # left its slot to let another robot by; back once that one holds its slot


def align_turn(herr: torch.Tensor, holding: torch.Tensor, integral: torch.Tensor, cfg: MissionConfig, robot: RobotConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """The holding robots' turn in place [n] rad/s toward the formation heading: a PI on the
    heading error `herr` [n] (`MissionConfig.align_gain` / `align_ki`), and its new integral [n]
    [rad s] from the last one (`integral`; 0 for the robots not `holding`).

    Aligned within half the tolerance: no more turning, whose every twitch moves the centre on
    the real cars (wheel bias, slip) and lets a holding robot drift into a waiting one.
    """
    w_max = robot.w_max_rad_s
    outside = herr.abs() >= 0.5 * cfg.align_tolerance_rad
    integral = torch.where(outside, integral + herr * robot.dt_s, torch.zeros_like(herr))
    if cfg.align_ki > 0:  # anti-windup: the integral term adds at most align_integral_max_rad_s
        integral = integral.clamp(-cfg.align_integral_max_rad_s / cfg.align_ki, cfg.align_integral_max_rad_s / cfg.align_ki)
    integral = torch.where(holding, integral, torch.zeros_like(integral))
    turn = cfg.align_gain * herr + cfg.align_ki * integral
    return torch.where(outside, turn, torch.zeros_like(turn)).clamp(-w_max, w_max), integral


def keep_mm(holding: torch.Tensor, cfg: MissionConfig) -> torch.Tensor:
    """[n] the keep-apart distance to each robot [mm]: `yield_holding_mm` if it holds its slot."""
    return torch.where(holding, cfg.yield_holding_mm, cfg.yield_distance_mm)


def keep_apart(poses: torch.Tensor, commands: torch.Tensor, holding: torch.Tensor, cfg: MissionConfig, robot: RobotConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """Phase 2's keep-apart rule (`MissionConfig.yield_distance_mm`) on the commands [n, 2]:
    (commands with the robots that must yield stopped, [n] bool which ones).

    Robots decide in turn, the holding ones first, then by index: each checks its position
    `yield_lookahead_s` ahead against where the robots decided before it will be and where the
    others stand, and stops if it would come closer than `keep_mm`.
    """
    n = poses.shape[0]
    stopped = torch.zeros(n, dtype=torch.bool)
    if cfg.yield_distance_mm <= 0:
        return commands, stopped
    commands = commands.clone()
    v = commands[:, 0].clamp(-robot.v_max_mm_s, robot.v_max_mm_s)
    xy = poses[:, :2]
    ahead = xy + (v * cfg.yield_lookahead_s).unsqueeze(1) * torch.stack((torch.cos(poses[:, 2]), torch.sin(poses[:, 2])), dim=1)
    will_be = xy.clone()  # where each robot will be: its look-ahead once it may drive, else where it stands
    keep = keep_mm(holding, cfg)
    for i in sorted(range(n), key=lambda k: (not bool(holding[k]), k)):
        others = torch.arange(n) != i
        d_now = torch.linalg.vector_norm(will_be[others] - xy[i], dim=1)
        d_next = torch.linalg.vector_norm(will_be[others] - ahead[i], dim=1)
        if float(v[i]) != 0.0 and bool(((d_next < keep[others]) & (d_next < d_now)).any()):
            commands[i, 0] = 0.0
            stopped[i] = True
            # it may turn toward its way, but not twitch on the follower's noise: every small
            # turn moves the centre on the real cars (wheel bias, slip), into the one it waits for
            if abs(float(commands[i, 1])) < 0.25 * robot.w_max_rad_s:
                commands[i, 1] = 0.0
        elif float(v[i]) != 0.0:
            will_be[i] = ahead[i]
    return commands, stopped


GRAZE_MM = 0.5  # [mm] how far inside the radius line a way past an obstacle's corner may dip (seed 310: 0.24)
CLOSER_MM = 1e-3  # [mm] inside the radius, a look-ahead nearer than now by more than this is closer (float noise)
OBSTACLE_SAMPLES = 32  # speeds tried against the obstacles, 0 to the commanded one (look-ahead points ~1 mm apart at top speed)


def rect_distance(xy: torch.Tensor, rects_mm: torch.Tensor) -> torch.Tensor:
    """[..., K] distance from each point [..., 2] to each axis-aligned rectangle [K, 4] (x0, y0,
    x1, y1) [mm]; 0 inside."""
    x, y = xy[..., :1], xy[..., 1:2]
    dx = torch.maximum(rects_mm[:, 0] - x, x - rects_mm[:, 2]).clamp(min=0.0)
    dy = torch.maximum(rects_mm[:, 1] - y, y - rects_mm[:, 3]).clamp(min=0.0)
    return torch.hypot(dx, dy)


def keep_clear(poses: torch.Tensor, commands: torch.Tensor, arena_mm: tuple[float, float], rects_mm: torch.Tensor,
               cfg: MissionConfig, robot: RobotConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """Phase 2's clearance rule on the commands [n, 2]: (commands with the speeds toward the walls
    and obstacles cut, [n] bool the robots stopped by it).

    Each robot's centre, `yield_lookahead_s` ahead at its commanded speed (forward or in
    reverse), must stay at least one body radius (`RobotConfig.radius_mm`) off every edge of
    the arena (`arena_mm` = (width, height)) and off every obstacle (`rects_mm` [K, 4] (x0, y0,
    x1, y1) mm): where that look-ahead point would come closer, and closer than it is now, its
    speed is scaled down until the point lands on the radius line (to 0, a stop, if it stands on
    it). A robot already inside the radius of an edge or obstacle (placed there, or pushed there
    by slip or by a turn's arc, which the straight look-ahead does not see) may drive away from
    it or along it but come no closer: its look-ahead may not come nearer than it is now, else
    it stops (and, held, turns along it: `clear_turn`). Left free of it (the rule's earlier
    form), the bundled path follower in mission seed 401 (the scenario since the group grid's
    wider border), 49.97 mm off an obstacle after a reversing turn at 2 rad/s, reversed on into
    it: its centre reached the obstacle. Exact for the edges (the distance is linear in the speed); for the obstacles
    `OBSTACLE_SAMPLES` speeds from 0 to the commanded one are tried and the highest up to which
    every point clears is kept (a way past a corner may dip `GRAZE_MM` inside the line: mission
    seed 310's started 50.04 mm off a corner and passed it at 49.8). Turns are kept: a turn's arc,
    which the straight look-ahead does not see, and the disturbance's slip, wheel bias and delay
    can still take a centre a few mm inside the line. A slot near the line (59 mm off an edge
    for a loading point by a wall, before the group grid kept the formation's clearance off the
    edges; with a smaller `MissionConfig.group_clearance_mm` still): scaled, not stopped, a robot
    creeps onto it, unless its speed is cut below a tenth for `clear_turn_after_s`, when the
    sequencer turns it along the edge (`clear_turn`). Pure pursuit drives forward along paths
    kept a body radius off walls and obstacles; a learned follower may reverse to turn round,
    and did (mission seed 21: a robot starting 75 mm off the bottom edge reversed to 0.3 mm of
    it; seed 41: one 75 mm off an obstacle reversed to 0.3 mm of it).
    """
    v = commands[:, 0].clamp(-robot.v_max_mm_s, robot.v_max_mm_s)
    xy = poses[:, :2]
    step = (v * cfg.yield_lookahead_s).unsqueeze(1) * torch.stack((torch.cos(poses[:, 2]), torch.sin(poses[:, 2])), dim=1)
    w, h = arena_mm

    def edges(p: torch.Tensor) -> torch.Tensor:  # [n, 4] distance of each centre to each edge
        return torch.stack((p[:, 0], w - p[:, 0], p[:, 1], h - p[:, 1]), dim=1)

    now, nxt = edges(xy), edges(xy + step)
    inside = now < robot.radius_mm  # [n, 4]
    # [n, 4]: edges the look-ahead closes in on, from outside the radius
    closing = (nxt < robot.radius_mm) & (nxt < now) & ~inside
    # the share of the speed that keeps each such edge's distance at the radius (linear in v);
    # inside the radius no share comes closer (an earlier form left such a robot free, since held to
    # "only away" a car 25 mm off an edge whose way ran along it stalled in issue 13's SIL starts:
    # held, it now turns along the edge, `clear_turn`)
    share = ((now - robot.radius_mm) / (now - nxt).clamp(min=1e-9)).clamp(0.0, 1.0)
    share = torch.where(inside, 0.0, share)
    scale = torch.where(closing | (inside & (nxt < now - CLOSER_MM)), share, torch.ones_like(share)).amin(dim=1)
    rects = torch.as_tensor(rects_mm, dtype=xy.dtype).reshape(-1, 4)
    if rects.shape[0] > 0:
        f = torch.linspace(0.0, 1.0, OBSTACLE_SAMPLES + 1, dtype=xy.dtype)  # [S + 1]
        d = rect_distance(xy.unsqueeze(1) + f.view(1, -1, 1) * step.unsqueeze(1), rects)  # [n, S + 1, K]
        # [n, S + 1]; f = 0 always ok: a radius off (less GRAZE_MM), or no closer than now (so
        # inside the radius already, no closer)
        ok = ((d >= robot.radius_mm - GRAZE_MM) | (d >= d[:, :1] - CLOSER_MM)).all(dim=2)
        # the largest share whose whole way up to its look-ahead point clears: the largest whose
        # end alone cleared let a way past a corner dip inside the line between (4 mm for a 40 mm
        # look-ahead; a robot reversing into the radius by a turn's arc, then held to "no
        # closer", passed 1.2 mm deeper in: mission seed 315 with the disturbance)
        first_bad = torch.where(ok, OBSTACLE_SAMPLES + 1, torch.arange(OBSTACLE_SAMPLES + 1)).amin(dim=1)
        scale = torch.minimum(scale, f[first_bad - 1])
    commands = commands.clone()
    commands[:, 0] = commands[:, 0] * scale
    return commands, (scale == 0.0) & (v != 0.0)


def clear_turn(poses: torch.Tensor, commands: torch.Tensor, held: torch.Tensor, arena_mm: tuple[float, float],
               rects_mm: torch.Tensor, goals_xy: torch.Tensor, cfg: MissionConfig, robot: RobotConfig,
               turning: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Phase 2's way out of the clearance rule (`keep_clear`): (commands [n, 2], [n] bool the
    robots turned by it).

    A robot `held` [n] bool (stopped by `keep_clear`, or cut to under a tenth of its speed, for
    `MissionConfig.clear_turn_after_s`: the sequencer's count) whose own turn is slower than
    `MissionConfig.clear_turn_rad_s` turns in place at that rate toward the tangent of the
    nearest edge or obstacle (`rects_mm` [K, 4] (x0, y0, x1, y1) mm) that lies nearer its heading (a tie: the one nearer the way to its slot, `goals_xy` [n, 2]).
    A robot it turned at the last update (`turning` [n] bool) turns on while held, whatever
    its own turn: a learned follower's turn back (1 rad/s) undid each 0.1 rad of it, for good
    (mission seed 315's scenario below, after `keep_clear`'s "no closer" inside the radius).
    Once it faces along that tangent its look-ahead no longer closes in and `keep_clear` lets
    it drive. Without this a policy whose command does not change while its state does not
    stands for good: a learned follower's deterministic action (v > 0, w ~ 0) 50.2 mm off an
    obstacle's face, heading 16 deg into it (mission seed 315 with the group grid's wall
    border widened), stood 1,400 steps until phase 2's time limit.
    """
    xy, heading = poses[:, :2], torch.stack((torch.cos(poses[:, 2]), torch.sin(poses[:, 2])), dim=1)
    w, h = arena_mm
    x, y = xy[:, 0], xy[:, 1]
    points = [torch.stack((torch.zeros_like(x), y), 1), torch.stack((torch.full_like(x, w), y), 1),
              torch.stack((x, torch.zeros_like(y)), 1), torch.stack((x, torch.full_like(y, h)), 1)]
    rects = torch.as_tensor(rects_mm, dtype=xy.dtype).reshape(-1, 4)
    for r in rects:  # the nearest point of each obstacle: the centre clamped into its box
        points.append(torch.stack((x.clamp(float(r[0]), float(r[2])), y.clamp(float(r[1]), float(r[3]))), 1))
    near = torch.stack(points, dim=1)  # [n, 4 + K, 2]
    away = xy.unsqueeze(1) - near
    k = torch.linalg.vector_norm(away, dim=-1).argmin(dim=1)
    normal = away[torch.arange(xy.shape[0]), k]
    tangent = torch.stack((-normal[:, 1], normal[:, 0]), dim=1)
    to_goal = goals_xy - xy
    score = (tangent * heading).sum(1) + 1e-3 * (tangent * to_goal).sum(1) / torch.linalg.vector_norm(to_goal, dim=1).clamp(min=1e-9)
    tangent = torch.where((score >= 0).unsqueeze(1), tangent, -tangent)
    side = torch.where(heading[:, 0] * tangent[:, 1] - heading[:, 1] * tangent[:, 0] >= 0, 1.0, -1.0)
    rate = min(cfg.clear_turn_rad_s, robot.w_max_rad_s)
    own = commands[:, 1].abs() < rate  # not turning as fast on its own, or turned by this at the last update
    if turning is not None:
        own = own | turning
    turn = held & own & (torch.linalg.vector_norm(normal, dim=1) > 0)
    commands = commands.clone()
    commands[:, 1] = torch.where(turn, side * rate, commands[:, 1])
    return commands, turn


def cells_near(shape: tuple[int, int], xy: torch.Tensor, radius_mm: float | torch.Tensor, cell_mm: float = CELL_MM) -> np.ndarray:
    """[R, C] bool: the cells of a grid of `shape` whose centres lie within `radius_mm` (one, or
    one per point) of one of the points [m, 2] mm."""
    rows, cols = shape
    if xy.shape[0] == 0:
        return np.zeros((rows, cols), dtype=bool)
    rr, cc = torch.meshgrid(torch.arange(rows), torch.arange(cols), indexing="ij")
    centres = cells_to_mm(torch.stack((rr, cc), dim=-1), cell_mm)
    radius = torch.as_tensor(radius_mm, dtype=torch.float32).reshape(-1, 1, 1)
    return (torch.linalg.vector_norm(centres[None] - xy.reshape(-1, 1, 1, 2), dim=-1) < radius).any(0).numpy()
