"""Paths for the drive cores: cell paths to waypoints, random (map, path) pairs, batched
waypoint storage, waypoint switching and the cross-track distance to a polyline.

Units: mm, s, rad; image coordinates (see `mrt_envs.geometry`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar

import torch

from mrt_envs.core.drive.common import copy_tensors, set_tensors
from mrt_envs.geometry import CELL_MM, cells_to_mm
from mrt_envs.maps import MapConfig, descend, sample_maps
from mrt_envs.validation import NON_NEGATIVE, ArgumentTypeError, Range, at_least, check_fields

def cells_path_to_waypoints(paths: torch.Tensor, lengths: torch.Tensor, stride: int, cell_mm: float = CELL_MM):
    """Cell paths [n, L, 2] (row, col) -> waypoints [n, P, 2] (x, y) mm, counts [n], start points [n, 2].

    The start cell is dropped (the robot stands on it); every `stride`-th cell after it is
    kept and the goal always is. Rows are padded by repeating the goal.
    """
    n, big_l, _ = paths.shape
    xy = cells_to_mm(paths, cell_mm).float()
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


def pad_waypoints(wp: torch.Tensor, p: int) -> torch.Tensor:
    """Waypoints [..., P', 2] -> [..., p, 2] (p >= P'), padded by repeating the last one (the goal)."""
    if wp.shape[-2] >= p:
        return wp
    return torch.cat((wp, wp[..., -1:, :].expand(*wp.shape[:-2], p - wp.shape[-2], wp.shape[-1])), dim=-2)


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
        a, b = pad_waypoints(a, p), pad_waypoints(b, p)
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
            self.wp = pad_waypoints(self.wp, p)
            self.row0 = torch.arange(self.wp.shape[0], device=self.wp.device) * p
        wp = pad_waypoints(wp, p)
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
