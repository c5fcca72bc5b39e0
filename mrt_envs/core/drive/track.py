"""Batched motion-control simulation: path following, point following and the formation.

One family of classes, batched over B worlds (torch, any device):

- `PathSource` draws A* paths on random maps (a seeded bank of maps, or fresh maps per reset);
- `Leader` is the virtual leader, a unicycle that a PID steers along a path (thesis 3.1, 3.5);
- `TrackCore` is n robots tracking reference points rigidly attached to the leader:
  PointFollow is n = 1 with a zero offset, the formation is n >= 2;
- `PathFollowCore` is one robot following the waypoints of its path (thesis 3.5).

Units: mm, s, rad; image coordinates (see `mrt_envs.geometry`). Every tensor handed out is
fresh: nothing returned is written to later.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar

import torch

from mrt_envs.dynamics import Actuation, DisturbanceConfig, RobotConfig, step_pose
from mrt_envs.geometry import CELL_MM, compose, to_local, wrap_angle
from mrt_envs.maps import MapConfig, descend, sample_maps
from mrt_envs.validation import (
    NON_NEGATIVE,
    POSITIVE,
    ArgumentTypeError,
    Range,
    at_least,
    check_bool,
    check_choice,
    check_device,
    check_fields,
    check_int,
    check_real_dtype,
    check_seed,
    check_time_limit,
)


def cells_path_to_waypoints(paths: torch.Tensor, lengths: torch.Tensor, stride: int, cell_mm: float = CELL_MM):
    """Cell paths [n, L, 2] (row, col) -> waypoints [n, P, 2] (x, y) mm, counts [n], start points [n, 2].

    The start cell is dropped (the robot stands on it); every `stride`-th cell after it is
    kept and the goal always is. Rows are padded by repeating the goal.
    """
    n, big_l, _ = paths.shape
    xy = torch.stack(((paths[..., 1] + 0.5) * cell_mm, (paths[..., 0] + 0.5) * cell_mm), dim=-1).float()
    start = xy[:, 0]
    steps = torch.arange(stride, big_l - 1 + stride, stride, device=paths.device)  # positions 1.. along the path
    last = (lengths - 1).clamp_min(0).unsqueeze(1)
    pos = torch.minimum(steps.unsqueeze(0).expand(n, -1), last)
    # the goal appears once the stride passes it; count = number of distinct positions
    counts = torch.where(last.squeeze(1) > 0, torch.div(last.squeeze(1) + stride - 1, stride, rounding_mode="floor"), 1)
    wp = xy[torch.arange(n, device=paths.device).unsqueeze(1), pos]
    p_max = int(counts.max())
    return wp[:, :p_max].contiguous(), counts, start


@dataclass(frozen=True)
class PathSourceConfig:
    """Where paths come from.

    Attributes:
        map: random map parameters (obstacle inflation included).
        bank_size: number of random maps kept: the first bank_size resets after a seed plan
            fresh maps and keep them, later resets draw from them (cheap for large batches);
            0 plans a fresh map at every reset (the thesis's behaviour).
        waypoint_stride: keep every k-th path cell as a waypoint (1: every 50 mm cell).
        border_cells: extra cells next to the arena wall that paths may not use (for a
            formation, whose robots stand around the planned point).
    """

    map: MapConfig = field(default_factory=MapConfig)
    bank_size: int = 1024
    waypoint_stride: int = 1
    border_cells: int = 0

    LIMITS: ClassVar[dict[str, Range]] = {
        "bank_size": at_least(0, "0: fresh maps"),
        "waypoint_stride": at_least(1),
        "border_cells": NON_NEGATIVE,
    }

    def __post_init__(self) -> None:
        if not isinstance(self.map, MapConfig):
            raise ArgumentTypeError(f"PathSourceConfig.map={self.map!r} must be a MapConfig")
        check_fields(self)


# What a reset or a step changes in the classes below: their state_dict. The constructor's
# arguments (configs, offsets, batch size, device) are not part of it.
ACTUATION_STATE = ("gain", "bias", "queue")  # mrt_envs.dynamics.Actuation


def copy_tensors(obj, names: tuple[str, ...]) -> dict[str, torch.Tensor | None]:
    """``{name: a copy of obj.name}`` for the tensor attributes ``names``; an empty tensor (no
    delay line, no obstacles: its shape comes from the config) is None."""
    return {name: getattr(obj, name).clone() if getattr(obj, name).numel() else None for name in names}


def set_tensors(obj, state: dict, names: tuple[str, ...]) -> None:
    """The inverse of :func:`copy_tensors`: each attribute becomes a copy of its entry, on its device.
    Dtypes and ranks are checked; sizes are not (waypoint tables grow with the longest path so far)."""
    missing = [name for name in names if name not in state]
    if missing:
        raise KeyError(f"{type(obj).__name__}.load_state_dict: missing entries {missing}")
    for name in names:
        live, value = getattr(obj, name), state[name]
        if value is None:  # empty when saved: it must be empty here too (same config)
            if live.numel():
                raise ValueError(f"{type(obj).__name__}.load_state_dict: {name} was empty when saved, this one has "
                                 f"shape {tuple(live.shape)} (another config)")
            continue
        if value.dtype != live.dtype or value.dim() != live.dim():
            raise ValueError(f"{type(obj).__name__}.load_state_dict: {name} is {tuple(value.shape)} {value.dtype}, "
                             f"expected {live.dim()} dims of {live.dtype}")
        setattr(obj, name, value.to(live.device).clone())


class PathSource:
    """Draws (map, path) pairs: obstacles [n, K, 4] cells, waypoints [n, P, 2] mm, counts, start points."""

    def __init__(self, cfg: PathSourceConfig, device) -> None:
        self.cfg, self.device = cfg, torch.device(device)
        self.bank: tuple[torch.Tensor, ...] | None = None

    def _plan(self, n: int, gen: torch.Generator):
        mc = self.cfg.map
        maps = sample_maps(mc, n, gen, self.device, border_cells=self.cfg.border_cells)
        paths, lengths = descend(maps.cost_to_go, maps.start)
        wp, counts, start = cells_path_to_waypoints(paths, lengths, self.cfg.waypoint_stride, CELL_MM)
        return maps.obstacles, maps.free, wp, counts, start

    def reseed(self) -> None:
        self.bank = None

    def state_dict(self) -> dict:
        """The bank of planned maps so far (None right after a seed), as copies."""
        return {"bank": None if self.bank is None else [t.clone() for t in self.bank]}

    def load_state_dict(self, state: dict) -> None:
        bank = state["bank"]
        self.bank = None if bank is None else tuple(t.to(self.device).clone() for t in bank)

    def draw(self, n: int, gen: torch.Generator):
        """n (obstacles, free, waypoints, counts, starts) rows.

        With a bank, the first `bank_size` maps are planned fresh as resets ask for them and
        kept; once the bank is full, resets draw from it. So a seeded env costs one plan per
        reset until then, never a whole bank at once.
        """
        if self.cfg.bank_size == 0:
            return self._plan(n, gen)
        if self.bank is None or self.bank[0].shape[0] < self.cfg.bank_size:
            fresh = self._plan(n, gen)
            room = self.cfg.bank_size - (0 if self.bank is None else self.bank[0].shape[0])
            keep = tuple(t[:room] for t in fresh)
            if self.bank is None:
                self.bank = keep
            else:
                self.bank = tuple(_cat_padded(a, b) for a, b in zip(self.bank, keep))
            return fresh
        ids = torch.randint(0, self.cfg.bank_size, (n,), generator=gen, device=self.device)
        return tuple(t.index_select(0, ids) for t in self.bank)


def _cat_padded(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Concatenate along dim 0, padding dim 1 of waypoint tensors by repeating their last entry."""
    if a.dim() == 3 and a.shape[-1] == 2 and a.shape[1] != b.shape[1]:
        p = max(a.shape[1], b.shape[1])
        a = torch.cat((a, a[:, -1:].expand(-1, p - a.shape[1], -1)), dim=1)
        b = torch.cat((b, b[:, -1:].expand(-1, p - b.shape[1], -1)), dim=1)
    return torch.cat((a, b), dim=0)


class Paths:
    """Per-env waypoint storage [B, P, 2] mm with counts [B]; grows P when a longer path arrives."""

    def __init__(self, b: int, device) -> None:
        self.wp = torch.zeros(b, 1, 2, device=device)
        self.count = torch.ones(b, dtype=torch.long, device=device)
        self.row0 = torch.arange(b, device=device)  # first flat row of each env (P = 1 so far)

    STATE = ("wp", "count", "row0")

    def state_dict(self) -> dict:
        return copy_tensors(self, self.STATE)

    def load_state_dict(self, state: dict) -> None:
        set_tensors(self, state, self.STATE)

    def load(self, idx: torch.Tensor, wp: torch.Tensor, count: torch.Tensor, goal_padded: bool = False) -> None:
        """Store paths `wp` [m, P', 2] (counts [m]) for envs `idx` [m]; `goal_padded`: the rows
        already repeat their goal after `count` (PathSource rows do), which skips that pass."""
        p = max(self.wp.shape[1], wp.shape[1])
        if p > self.wp.shape[1]:
            pad = self.wp[:, -1:].expand(-1, p - self.wp.shape[1], -1)
            self.wp = torch.cat((self.wp, pad), dim=1)
            self.row0 = torch.arange(self.wp.shape[0], device=self.wp.device) * p
        if wp.shape[1] < p:
            wp = torch.cat((wp, wp[:, -1:].expand(-1, p - wp.shape[1], -1)), dim=1)
        if not goal_padded:  # pad each new row by its own goal
            last = wp[torch.arange(wp.shape[0], device=wp.device), count - 1]
            keep = torch.arange(p, device=wp.device).unsqueeze(0) < count.unsqueeze(1)
            wp = torch.where(keep.unsqueeze(-1), wp, last.unsqueeze(1))
        self.wp.index_copy_(0, idx, wp.to(self.wp))
        self.count.index_copy_(0, idx, count.to(self.count))

    def point(self, k: torch.Tensor) -> torch.Tensor:
        """Waypoint k [B] of every env -> [B, 2]."""
        b, p, _ = self.wp.shape
        rows = self.row0 + k.clamp(max=p - 1)
        # index_select on flat rows: measured ~50x faster on CPU than gather or advanced indexing
        return self.wp.view(b * p, 2).index_select(0, rows)

    def point_at(self, ids: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
        """Waypoint k [m] of envs ids [m] -> [m, 2]."""
        b, p, _ = self.wp.shape
        return self.wp.view(b * p, 2).index_select(0, self.row0.index_select(0, ids) + k.clamp(max=p - 1))

    def goal(self) -> torch.Tensor:
        return self.point(self.count - 1)


def advance_waypoints(paths: Paths, k: torch.Tensor, target: torch.Tensor, xy: torch.Tensor, radius_mm: float, rounds: int):
    """Move on to the next waypoint while the current one is inside `radius_mm` (never past the last).

    Only the envs that advance look their new waypoint up, so a step costs a distance per env
    and a few lookups. Returns (k [B], target [B, 2], distance to target [B]); k and target
    are new tensors.
    """
    last = paths.count - 1
    # per-component subtraction then hypot: on CPU, ops on the strided columns of [B, 2]
    # tensors (linalg.vector_norm over dim 1, atan2 of views) run several times slower
    dist = torch.hypot(target[:, 0] - xy[:, 0], target[:, 1] - xy[:, 1])
    ids = ((dist < radius_mm) & (k < last)).nonzero().squeeze(1)
    for _ in range(rounds):
        if ids.numel() == 0:
            break
        k = k.index_add(0, ids, torch.ones_like(ids))
        k_ids = k.index_select(0, ids)
        new = paths.point_at(ids, k_ids)
        target = target.index_copy(0, ids, new)
        xy_ids = xy.index_select(0, ids)
        d_ids = torch.hypot(new[:, 0] - xy_ids[:, 0], new[:, 1] - xy_ids[:, 1])
        dist = dist.index_copy(0, ids, d_ids)
        ids = ids[(d_ids < radius_mm) & (k_ids < last.index_select(0, ids))]
    return k, target, dist


@dataclass(frozen=True)
class LeaderConfig:
    """The virtual leader's PID (thesis 3.1: "The virtual leader is controlled by PID control").

    Attributes:
        speed_mm_s: cruise speed [mm/s]; below the robots' top speed so followers can catch up.
        kp, ki, kd: PID gains on the heading error to the current waypoint [1/s, 1/s^2, 1].
        turn_max_rad_s: turn-rate limit [rad/s].
        waypoint_radius_mm: switch to the next waypoint inside this radius [mm].
        goal_tolerance_mm: the leader stops within this distance of its last waypoint [mm].
        slow_radius_mm: it slows down linearly inside this distance of the last waypoint [mm].
    """

    speed_mm_s: float = 80.0
    kp: float = 3.0
    ki: float = 0.05
    kd: float = 0.1
    turn_max_rad_s: float = 1.5
    waypoint_radius_mm: float = 40.0
    goal_tolerance_mm: float = 3.0
    slow_radius_mm: float = 100.0

    LIMITS: ClassVar[dict[str, Range]] = {
        **{name: POSITIVE for name in ("speed_mm_s", "kp", "turn_max_rad_s", "waypoint_radius_mm", "goal_tolerance_mm",
                                        "slow_radius_mm")},
        "ki": NON_NEGATIVE,
        "kd": NON_NEGATIVE,
    }

    def __post_init__(self) -> None:
        check_fields(self)


class Leader:
    """B virtual leaders driven by a PID along their paths (batched; no disturbance)."""

    def __init__(self, b: int, cfg: LeaderConfig, dt_s: float, device) -> None:
        self.cfg, self.dt = cfg, dt_s
        self.paths = Paths(b, device)
        self.pose = torch.zeros(b, 3, device=device)
        self.k = torch.zeros(b, dtype=torch.long, device=device)
        self.target = torch.zeros(b, 2, device=device)  # waypoint k of each path
        self.integral = torch.zeros(b, device=device)
        self.prev_err = torch.zeros(b, device=device)
        self.finished = torch.zeros(b, dtype=torch.bool, device=device)
        self.twist = torch.zeros(b, 2, device=device)  # last (v, w)

    STATE = ("pose", "k", "target", "integral", "prev_err", "finished", "twist")

    def state_dict(self) -> dict:
        return {**copy_tensors(self, self.STATE), "paths": self.paths.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        set_tensors(self, state, self.STATE)
        self.paths.load_state_dict(state["paths"])

    def reset(self, idx: torch.Tensor, start: torch.Tensor, wp: torch.Tensor, count: torch.Tensor,
              goal_padded: bool = False) -> None:
        self.paths.load(idx, wp, count, goal_padded)
        first = wp[:, 0].to(self.target)
        heading = torch.atan2(first[:, 1] - start[:, 1], first[:, 0] - start[:, 0])
        self.pose.index_copy_(0, idx, torch.cat((start.to(first), heading.unsqueeze(1)), dim=1))
        self.k.index_fill_(0, idx, 0)
        self.target.index_copy_(0, idx, first)
        for t in (self.integral, self.prev_err, self.twist):
            t.index_fill_(0, idx, 0.0)
        self.finished.index_fill_(0, idx, False)

    def progress(self) -> torch.Tensor:
        """Fraction of waypoints passed [B] in [0, 1]."""
        return torch.where(self.finished, 1.0, self.k.float() / self.paths.count.float())

    def step(self) -> None:
        c, dt = self.cfg, self.dt
        self.k, self.target, dist = advance_waypoints(self.paths, self.k, self.target, self.pose[:, :2], c.waypoint_radius_mm, 3)
        at_last = self.k == self.paths.count - 1
        self.finished = self.finished | (at_last & (dist < c.goal_tolerance_mm))
        heading = torch.atan2(self.target[:, 1] - self.pose[:, 1], self.target[:, 0] - self.pose[:, 0])
        err = wrap_angle(heading - self.pose[:, 2])
        self.integral = torch.add(self.integral, err, alpha=dt).clamp(-1.0, 1.0)
        # kp e + ki I + kd (e - e_prev) / dt
        w = torch.add(err * (c.kp + c.kd / dt), self.integral, alpha=c.ki)
        w = w.sub_(self.prev_err, alpha=c.kd / dt).clamp_(-c.turn_max_rad_s, c.turn_max_rad_s)
        self.prev_err = err
        # on the last segment: slow down inside slow_radius_mm and never overshoot the goal
        remaining = torch.where(at_last, dist, math.inf)
        slow = (remaining / c.slow_radius_mm).clamp_(max=1.0)
        v = torch.cos(err).clamp_(min=0.0).mul_(slow).mul_(c.speed_mm_s)
        v = torch.minimum(v, remaining / dt)
        v, w = v.masked_fill_(self.finished, 0.0), w.masked_fill_(self.finished, 0.0)
        self.twist = torch.stack((v, w), dim=1)
        self.pose = step_pose(self.pose, v, w, dt)


def regular_offsets(n: int, radius_mm: float) -> torch.Tensor:
    """n points on a circle around the leader, robot_0 straight ahead [n, 2] (leader frame, mm).

    n = 3 gives the default equilateral triangle.
    """
    if n == 1:
        return torch.zeros(1, 2)
    ang = torch.arange(n, dtype=torch.float32) * (2.0 * math.pi / n)
    return torch.stack((radius_mm * torch.cos(ang), radius_mm * torch.sin(ang)), dim=1)


def ring_edges(n: int) -> list[tuple[int, int]]:
    """Formation lines: robot_i to robot_(i+1) mod n (line1 = 0-1, line2 = 1-2, line3 = 2-0 for n = 3)."""
    if n < 2:
        return []
    if n == 2:
        return [(0, 1)]
    return [(i, (i + 1) % n) for i in range(n)]


@dataclass(frozen=True)
class TrackConfig:
    """Point-following task parameters (PointFollow and the formation).

    The thesis states no threshold for point following: `abort_error_mm` (170) and
    `error_scale_mm` (50) reuse its path-following thresholds, given there in pixels (thesis 3.5:
    50 and 170 px) and read here as mm; `done_tolerance_mm` is this project's choice.

    Attributes:
        abort_error_mm: an episode fails when a robot is farther than this from its reference [mm].
        done_tolerance_mm: success once the leader has stopped and every robot is this close [mm].
        init_pos_noise_mm: std of each robot's start position around its reference [mm].
        init_heading_noise_rad: std of each robot's start heading around the leader's [rad].
        collision_penalty: reward subtracted per step while a robot overlaps another.
        abort_penalty: reward subtracted on the failing step.
        error_scale_mm: distance error at which the step reward crosses zero [mm].
    """

    abort_error_mm: float = 170.0
    done_tolerance_mm: float = 10.0
    init_pos_noise_mm: float = 10.0
    init_heading_noise_rad: float = 0.1
    collision_penalty: float = 1.0
    abort_penalty: float = 100.0
    error_scale_mm: float = 50.0

    LIMITS: ClassVar[dict[str, Range]] = {
        "abort_error_mm": POSITIVE,
        "done_tolerance_mm": POSITIVE,
        "init_pos_noise_mm": NON_NEGATIVE,
        "init_heading_noise_rad": NON_NEGATIVE,
        "collision_penalty": NON_NEGATIVE,
        "abort_penalty": NON_NEGATIVE,
        "error_scale_mm": POSITIVE,
    }

    def __post_init__(self) -> None:
        check_fields(self)


def _check_action(action: torch.Tensor, low: torch.Tensor, high: torch.Tensor, shape: tuple, name: str) -> None:
    if not isinstance(action, torch.Tensor):
        raise ArgumentTypeError(f"{name}: action must be a torch.Tensor of shape {shape}, not {type(action).__name__}")
    check_real_dtype(action.dtype, f"{name}: action")
    if tuple(action.shape) != shape:
        raise ValueError(f"{name}: action shape {tuple(action.shape)} != {shape}; actions are (v mm/s, w rad/s)")
    # one reduction on the happy path; min and max propagate NaN, so NaN fails it too
    lo, hi = torch.aminmax(action.reshape(-1, action.shape[-1]), dim=0)
    if bool(((lo >= low) & (hi <= high)).all()):
        return
    if not bool(torch.isfinite(action).all()):
        raise ValueError(f"{name}: action contains NaN or inf: {action.flatten()[:6].tolist()}")
    if bool(((action < low) | (action > high)).any()):
        raise ValueError(
            f"{name}: action outside the bounds v in [{low[0].item():g}, {high[0].item():g}] mm/s,"
            f" w in [{low[1].item():g}, {high[1].item():g}] rad/s; clip it to the action space first"
        )


def target_features(pose: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """(distance [mm], heading error [rad], dx_local, dy_local [mm]) from pose [..., 3] to target [..., 2] (fig. 3.15)."""
    dx, dy = target[..., 0] - pose[..., 0], target[..., 1] - pose[..., 1]
    lx, ly = to_local(dx, dy, pose[..., 2])
    dist = torch.hypot(dx, dy)
    return dist, torch.atan2(ly, lx), lx, ly


def polyline_distance(points: torch.Tensor, polyline: torch.Tensor, counts: torch.Tensor | None = None) -> torch.Tensor:
    """Shortest distance [mm] from each point [B, 2] to its polyline [B, P, 2]: the cross-track error.

    The polyline of row b is its first ``counts[b]`` vertices (all P when None) joined by straight
    segments; a point's distance is the smallest over the segments of its distance to the segment
    (the foot of the perpendicular, or the nearer end when the foot falls outside it). A polyline
    of one vertex is that point. Vertices after ``counts[b]`` are ignored.
    """
    b, p, _ = polyline.shape
    if counts is None:
        counts = torch.full((b,), p, dtype=torch.long, device=polyline.device)
    if p == 1:
        d = points - polyline[:, 0]
        return torch.hypot(d[:, 0], d[:, 1])
    a, e = polyline[:, :-1], polyline[:, 1:]  # segment j runs from vertex j to vertex j + 1
    ab = e - a
    ap = points.unsqueeze(1) - a
    t = ((ap * ab).sum(-1) / (ab * ab).sum(-1).clamp_min(1e-12)).clamp(0.0, 1.0)
    off = ap - t.unsqueeze(-1) * ab
    d = torch.hypot(off[..., 0], off[..., 1])  # [B, P - 1]
    j = torch.arange(p - 1, device=polyline.device).unsqueeze(0)
    valid = j + 1 < counts.unsqueeze(1)  # segment j exists when vertex j + 1 does
    seg = d.masked_fill(~valid, math.inf).amin(dim=1)
    first = points - polyline[:, 0]
    return torch.where(counts <= 1, torch.hypot(first[:, 0], first[:, 1]), seg)


def rms_line_error(line_errors: torch.Tensor) -> torch.Tensor:
    """Root mean square [mm] of formation line errors [..., E] over the lines -> [...] (0 for E = 0)."""
    if line_errors.shape[-1] == 0:
        return line_errors.new_zeros(line_errors.shape[:-1])
    return line_errors.square().mean(dim=-1).sqrt()


class TrackCore:
    """B worlds, each with a leader and n robots tracking `offsets` around it.

    Observation per robot ("basic", D = 2): distance [mm] and heading error [rad] to its
    reference, measured from its (noisy, under disturbance) camera pose. "extended" (D = 7) adds
    the reference in the robot frame (dx, dy [mm]), the reference's direction of motion minus
    the robot's heading [rad], its speed [mm/s] and turn rate [rad/s] (`reference_motion`),
    which is what a Kanayama tracker needs;
    `neighbours=True` appends every other robot's position in this robot's frame.

    Reward per robot and step: 1 - e / error_scale_mm, floored at -3, minus collision_penalty
    while it overlaps another robot, minus abort_penalty on the failing step (e = distance to
    the reference). A robot on its reference earns +1 per step.
    """

    OBS_MODES = ("basic", "extended")

    def __init__(
        self,
        num_envs: int,
        num_robots: int = 1,
        offsets_mm: torch.Tensor | None = None,
        source: PathSourceConfig | None = None,
        robot: RobotConfig | None = None,
        leader: LeaderConfig | None = None,
        track: TrackConfig | None = None,
        disturbance: DisturbanceConfig | None = None,
        obs_mode: str = "basic",
        neighbours: bool = False,
        max_steps: int | None = None,
        device: torch.device | str = "cpu",
    ) -> None:
        owner = "PointFollow/formation"
        check_choice(obs_mode, f"{owner}: obs_mode", self.OBS_MODES)
        num_envs = check_int(num_envs, f"{owner}: num_envs", at_least(1))
        num_robots = check_int(num_robots, f"{owner}: num_robots", at_least(1))
        neighbours = check_bool(neighbours, f"{owner}: neighbours")
        max_steps = check_time_limit(max_steps, f"{owner}: max_steps")
        self.device = check_device(device, owner)
        dev = self.device
        self.num_envs, self.n = num_envs, num_robots
        self.robot = robot or RobotConfig()
        self.track = track or TrackConfig()
        self.dist_cfg = disturbance or DisturbanceConfig()
        self.obs_mode, self.neighbours, self.max_steps = obs_mode, neighbours, max_steps
        if offsets_mm is None:
            offsets_mm = regular_offsets(num_robots, 120.0 if num_robots > 1 else 0.0)
        offsets_mm = torch.as_tensor(offsets_mm, dtype=torch.float32)
        if offsets_mm.shape != (num_robots, 2) or not bool(torch.isfinite(offsets_mm).all()):
            raise ValueError(f"offsets_mm must be finite with shape ({num_robots}, 2), got {tuple(offsets_mm.shape)}")
        self.offsets = offsets_mm.to(dev)
        self.zero_offsets = not bool(offsets_mm.any())
        self.source = PathSource(source or PathSourceConfig(), dev)
        self.leader = Leader(num_envs, leader or LeaderConfig(), self.robot.dt_s, dev)
        self.act = Actuation((num_envs, num_robots), self.robot, self.dist_cfg, dev)
        self.gen = torch.Generator(device=dev)
        self.gen.manual_seed(0)
        self.pose = torch.zeros(num_envs, num_robots, 3, device=dev)
        self.measured = torch.zeros_like(self.pose)
        self.steps = torch.zeros(num_envs, dtype=torch.long, device=dev)
        self.err_sum = torch.zeros(num_envs, num_robots, device=dev)
        self.err_max = torch.zeros(num_envs, num_robots, device=dev)
        self.err_min = torch.full((num_envs, num_robots), math.inf, device=dev)
        self.obstacles = torch.zeros(num_envs, self.source.cfg.map.num_obstacles, 4, dtype=torch.long, device=dev)
        self.edges = ring_edges(num_robots)
        if self.edges:
            e = torch.tensor(self.edges, device=dev)
            self.edge_i, self.edge_j = e[:, 0], e[:, 1]
            self.edge_ideal = torch.linalg.vector_norm(self.offsets[self.edge_i] - self.offsets[self.edge_j], dim=1)
        r = self.robot
        self.low = torch.tensor((-r.v_max_mm_s, -r.w_max_rad_s), device=dev)
        self.high = torch.tensor((r.v_max_mm_s, r.w_max_rad_s), device=dev)
        self.env_idx = torch.arange(num_envs, device=dev)
        self._refs: torch.Tensor | None = None
        self.initialised = False

    @property
    def obs_dim(self) -> int:
        d = 2 if self.obs_mode == "basic" else 7
        return d + (2 * (self.n - 1) if self.neighbours else 0)

    @property
    def state_dim(self) -> int:
        return 3 + 5 * self.n + 2  # leader pose, robot poses and references, leader twist

    def seed(self, seed: int) -> None:
        self.gen.manual_seed(check_seed(seed, "PointFollow/formation", allow_none=False))
        self.source.reseed()

    STATE = ("pose", "measured", "steps", "err_sum", "err_max", "err_min", "obstacles")

    def state_dict(self) -> dict:
        """The whole simulation state as plain tensors (copies) plus a bool: robots, leader, paths,
        map bank, actuation terms and the generator. ``load_state_dict`` of it on a core built with
        the same arguments continues bit for bit, episodes in flight included."""
        return {**copy_tensors(self, self.STATE), "leader": self.leader.state_dict(), "source": self.source.state_dict(),
                "actuation": copy_tensors(self.act, ACTUATION_STATE), "generator": self.gen.get_state(),
                "initialised": bool(self.initialised)}

    def load_state_dict(self, state: dict) -> None:
        set_tensors(self, state, self.STATE)
        self.leader.load_state_dict(state["leader"])
        self.source.load_state_dict(state["source"])
        set_tensors(self.act, state["actuation"], ACTUATION_STATE)
        self.gen.set_state(state["generator"])
        self.initialised = bool(state["initialised"])
        self._refs = None  # a cache of the leader's pose

    def references(self) -> torch.Tensor:
        """Each robot's reference point [B, n, 2]: the leader's pose composed with its offset."""
        if self._refs is None:
            if self.zero_offsets:  # PointFollow: the reference is the leader itself
                self._refs = self.leader.pose[:, None, :2].expand(self.num_envs, self.n, 2)
            else:
                self._refs = compose(self.leader.pose.unsqueeze(1), self.offsets.unsqueeze(0))
        return self._refs

    def errors(self) -> torch.Tensor:
        """[B, n] true distance of each robot to its reference [mm]."""
        ref = self.references()
        return torch.hypot(ref[..., 0] - self.pose[..., 0], ref[..., 1] - self.pose[..., 1])

    def reference_motion(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Each reference point's speed [mm/s], direction of motion [rad] and turn rate [rad/s], [B, n].

        A point rigidly attached at (ox, oy) to a leader moving at (v, w) moves at
        (v - w oy, w ox) in the leader frame, so in a turn it is faster or slower than the
        leader and its direction is rotated; when it barely moves, the leader's heading is used.
        """
        v, w = self.leader.twist[:, 0:1], self.leader.twist[:, 1:2]
        vx = v - w * self.offsets[:, 1]
        vy = w * self.offsets[:, 0].expand_as(vx)
        speed = torch.hypot(vx, vy)
        heading = self.leader.pose[:, 2:3] + torch.atan2(vy, vx)
        heading = torch.where(speed > 1e-3, wrap_angle(heading), self.leader.pose[:, 2:3].expand_as(speed))
        return speed, heading, w.expand_as(speed)

    def reset(self, mask: torch.Tensor | None = None) -> None:
        idx = self.env_idx if mask is None else mask.to(self.device).nonzero().squeeze(1)
        n = idx.numel()
        if n == 0:
            return
        obstacles, _, wp, count, start = self.source.draw(n, self.gen)
        self.load(idx, wp, count, start, obstacles=obstacles, goal_padded=True)

    def load(self, idx, wp, count, start, obstacles=None, robot_poses: torch.Tensor | None = None,
             goal_padded: bool = False) -> None:
        """Start envs `idx` on given leader paths; robots at `robot_poses` [n, N, 3] or around their
        references. `goal_padded`: see `Paths.load`."""
        m = idx.numel()
        self.leader.reset(idx, start, wp, count, goal_padded)
        self._refs = None
        if obstacles is not None:
            self.obstacles.index_copy_(0, idx, obstacles.to(self.obstacles))
        if robot_poses is None:
            lp = self.leader.pose[idx].unsqueeze(1)
            ref = compose(lp, self.offsets.unsqueeze(0)).expand(m, self.n, 2)
            noise = torch.randn(m, self.n, 3, generator=self.gen, device=self.device)
            xy = ref + self.track.init_pos_noise_mm * noise[..., :2]
            th = lp[..., 2] + self.track.init_heading_noise_rad * noise[..., 2]
            robot_poses = torch.cat((xy, wrap_angle(th).unsqueeze(-1)), dim=-1)
        self.pose.index_copy_(0, idx, robot_poses.to(self.pose))
        if self.dist_cfg.enabled:
            mask = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
            mask[idx] = True
            self.act.reset(mask, self.gen)
        self.measured = self.act.measure(self.pose, self.gen)
        self.steps.index_fill_(0, idx, 0)
        self.err_sum.index_fill_(0, idx, 0.0)
        self.err_max.index_fill_(0, idx, 0.0)
        self.err_min.index_fill_(0, idx, math.inf)
        self.initialised = True

    def step(self, action: torch.Tensor):
        """action [B, n, 2] (v, w): move the robots, then the leader, and score.

        Returns reward [B, n], terminated [B], truncated [B], success [B].
        """
        if not self.initialised:
            raise RuntimeError("step() called before reset(); call reset() first")
        _check_action(action, self.low, self.high, (self.num_envs, self.n, 2), "PointFollow/Formation")
        action = action.to(self.device, torch.float32)
        v, w = self.act.apply(action[..., 0], action[..., 1], self.gen)
        self.pose = step_pose(self.pose, v, w, self.robot.dt_s)
        self.measured = self.act.measure(self.pose, self.gen)
        return self._advance()

    def set_poses(self, poses: torch.Tensor):
        """Hardware / external simulation: robots are where the camera says [B, n, 3]; advance the
        leader one period and score, exactly as `step` does after its dynamics."""
        if not self.initialised:
            raise RuntimeError("set_poses() called before reset(); call reset() or load() first")
        self.pose = poses.to(self.pose)
        self.measured = self.pose
        return self._advance()

    def _advance(self):
        self.leader.step()
        self._refs = None
        err = self.errors()  # true error [B, n]
        self.steps += 1
        self.err_sum += err
        self.err_max = torch.maximum(self.err_max, err)
        self.err_min = torch.minimum(self.err_min, err)
        t = self.track
        reward = err.mul(-1.0 / t.error_scale_mm).add_(1.0).clamp_(min=-3.0)  # 1 - e / scale, floored
        collide = self.collisions()
        if collide is not None:
            reward = reward.sub_(collide.float(), alpha=t.collision_penalty)
        over = err > t.abort_error_mm
        abort = over.any(dim=1)
        reward = reward.sub_(over.float(), alpha=t.abort_penalty)
        success = self.leader.finished & (err < t.done_tolerance_mm).all(dim=1) & ~abort
        terminated = abort | success
        if self.max_steps is None:
            truncated = torch.zeros_like(terminated)
        else:
            truncated = (self.steps >= self.max_steps) & ~terminated
        return reward, terminated, truncated, success

    def collisions(self) -> torch.Tensor | None:
        """[B, n] bool: the robot overlaps another (centres closer than two radii); None for n = 1."""
        if self.n < 2:
            return None
        d = torch.cdist(self.pose[..., :2], self.pose[..., :2])
        d = d + torch.eye(self.n, device=self.device) * 1e9
        return (d < 2.0 * self.robot.radius_mm).any(dim=-1)

    def line_errors(self) -> torch.Tensor:
        """[B, E] formation line errors [mm]: distance between robots minus the ideal distance."""
        if not self.edges:
            return torch.zeros(self.num_envs, 0, device=self.device)
        p = self.pose[..., :2]
        d = torch.linalg.vector_norm(p[:, self.edge_i] - p[:, self.edge_j], dim=-1)
        return d - self.edge_ideal

    def rms_line_errors(self) -> torch.Tensor:
        """[B] root mean square of this step's formation line errors [mm] (`rms_line_error`)."""
        return rms_line_error(self.line_errors())

    def observation(self) -> torch.Tensor:
        """[B, n, D] float32, from the measured poses."""
        ref = self.references()
        dist, herr, lx, ly = target_features(self.measured, ref)
        feats = [dist, herr]
        if self.obs_mode == "extended":
            ref_speed, ref_heading, ref_turn = self.reference_motion()
            eth = wrap_angle(ref_heading - self.measured[..., 2])
            feats += [lx, ly, eth, ref_speed, ref_turn]
        obs = torch.stack(feats, dim=-1)
        if self.neighbours and self.n > 1:
            p = self.measured
            dx = p[:, None, :, 0] - p[:, :, None, 0]  # [B, i, j]: j relative to i
            dy = p[:, None, :, 1] - p[:, :, None, 1]
            lx, ly = to_local(dx, dy, p[:, :, None, 2])
            keep = ~torch.eye(self.n, dtype=torch.bool, device=self.device)
            rel = torch.stack((lx, ly), dim=-1)[:, keep].view(self.num_envs, self.n, self.n - 1, 2)
            obs = torch.cat((obs, rel.flatten(2)), dim=-1)
        return obs

    def state(self) -> torch.Tensor:
        """[B, 3 + 5 n + 2]: leader pose, every robot pose, every reference, the leader's (v, w)."""
        b = self.num_envs
        return torch.cat(
            (self.leader.pose, self.pose.reshape(b, -1), self.references().reshape(b, -1), self.leader.twist), dim=1
        )

    def episode_errors(self) -> dict[str, torch.Tensor]:
        """Per env: mean / max / min distance error over the episode so far [mm] (tables 4.6, 4.7)."""
        steps = self.steps.clamp_min(1).float().unsqueeze(1)
        return {"mean": self.err_sum / steps, "max": self.err_max, "min": self.err_min}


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
        _check_action(action, self.low, self.high, (self.num_envs, 2), "PathFollow")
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
