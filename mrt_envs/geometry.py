"""World conventions shared by every env, the mission runner and the hardware loop.

Arena: 2000 x 1200 mm (width x height), image coordinates: x to the right, y down, heading
theta measured from +x toward +y (so a positive angular speed turns clockwise on screen).
The planning grid has 50 mm cells: 24 rows x 40 columns (thesis 3.3, "ratio 50:1").
A cell (row, col) has its centre at x = (col + 0.5) * cell_mm, y = (row + 0.5) * cell_mm.
"""

from __future__ import annotations

import math

import torch

ARENA_WIDTH_MM = 2000.0
ARENA_HEIGHT_MM = 1200.0
CELL_MM = 50.0
GRID_ROWS = 24
GRID_COLS = 40

SQRT2 = math.sqrt(2.0)

# Table 3.2: the 8 grid actions in image coordinates, as (d_row, d_col).
ACTION_NAMES = ("up-left", "up", "up-right", "left", "right", "down-left", "down", "down-right")
ACTION_DELTAS = ((-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1))
ACTION_COSTS = tuple(math.hypot(dr, dc) for dr, dc in ACTION_DELTAS)


def wrap_angle(theta: torch.Tensor) -> torch.Tensor:
    """Wrap angles [rad] to [-pi, pi)."""
    return torch.remainder(theta + math.pi, 2.0 * math.pi) - math.pi


def cells_to_mm(cells: torch.Tensor, cell_mm: float = CELL_MM) -> torch.Tensor:
    """(row, col) cells [..., 2] -> cell-centre points (x, y) [mm] [..., 2]."""
    cells = cells.to(torch.get_default_dtype())
    return torch.stack(((cells[..., 1] + 0.5) * cell_mm, (cells[..., 0] + 0.5) * cell_mm), dim=-1)


def mm_to_cells(xy: torch.Tensor, cell_mm: float = CELL_MM) -> torch.Tensor:
    """Points (x, y) [mm] [..., 2] -> (row, col) cells [..., 2] (int64, not clipped)."""
    return torch.stack(
        (torch.floor(xy[..., 1] / cell_mm), torch.floor(xy[..., 0] / cell_mm)), dim=-1
    ).long()


def to_local(dx: torch.Tensor, dy: torch.Tensor, theta: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """World offset (dx, dy) [mm] -> the robot frame of heading theta (x forward, y to the right)."""
    c, s = torch.cos(theta), torch.sin(theta)
    # addcmul fuses a multiply and an add: fewer passes over batched tensors
    return torch.addcmul(c * dx, s, dy), torch.addcmul(c * dy, s, dx, value=-1.0)


def compose(pose: torch.Tensor, offset: torch.Tensor) -> torch.Tensor:
    """Pose (x, y, theta) [..., 3] composed with a body-frame offset (ox, oy) [..., 2] -> points [..., 2].

    Thesis 3.1 / 3.5: each robot's reference is the leader's pose composed with its offset.
    """
    c, s = torch.cos(pose[..., 2]), torch.sin(pose[..., 2])
    ox, oy = offset[..., 0], offset[..., 1]
    return torch.stack((pose[..., 0] + c * ox - s * oy, pose[..., 1] + s * ox + c * oy), dim=-1)
