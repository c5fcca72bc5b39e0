"""The top-view image frame: which pixel shows which arena point.

World frame (shared with the simulator): origin at the arena's top-left corner, x right,
y down, millimetres; heading theta from +x toward +y [rad]. A top-view image at scale
``px_per_mm`` with a border of ``margin_mm`` around the arena maps a world point to
``u = (x_mm + margin_mm) * px_per_mm``, ``v = (y_mm + margin_mm) * px_per_mm``, with OpenCV's
convention that integer pixel coordinates are pixel centres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class TopView:
    arena_w_mm: float = 2000.0
    arena_h_mm: float = 1200.0
    px_per_mm: float = 1.0
    margin_mm: float = 0.0

    def __post_init__(self) -> None:
        if self.px_per_mm <= 0 or self.arena_w_mm <= 0 or self.arena_h_mm <= 0:
            raise ValueError(f"TopView needs positive sizes and scale, got {self}")
        if self.margin_mm < 0:
            raise ValueError(f"TopView margin_mm must be >= 0, got {self.margin_mm}")

    @property
    def size_px(self) -> tuple[int, int]:
        """(width, height) of the top-view image [px]."""
        s = self.px_per_mm
        return (int(round((self.arena_w_mm + 2 * self.margin_mm) * s)),
                int(round((self.arena_h_mm + 2 * self.margin_mm) * s)))

    def mm_to_px_matrix(self) -> np.ndarray:
        """3x3 homogeneous matrix: world mm -> top-view px."""
        s, m = self.px_per_mm, self.margin_mm
        return np.array([[s, 0.0, m * s], [0.0, s, m * s], [0.0, 0.0, 1.0]])

    def mm_to_px(self, points_mm) -> np.ndarray:
        p = np.asarray(points_mm, dtype=np.float64)
        return (p + self.margin_mm) * self.px_per_mm

    def px_to_mm(self, points_px) -> np.ndarray:
        p = np.asarray(points_px, dtype=np.float64)
        return p / self.px_per_mm - self.margin_mm

    def mm2_per_px2(self) -> float:
        return 1.0 / (self.px_per_mm * self.px_per_mm)


def apply_homography(matrix: np.ndarray, points) -> np.ndarray:
    """Map (N, 2) points through a 3x3 homography."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    m = np.asarray(matrix, dtype=np.float64)
    x, y = p[:, 0], p[:, 1]
    w = m[2, 0] * x + m[2, 1] * y + m[2, 2]  # elementwise: much faster than (N,3)@(3,3)
    return np.stack([(m[0, 0] * x + m[0, 1] * y + m[0, 2]) / w,
                     (m[1, 0] * x + m[1, 1] * y + m[1, 2]) / w], axis=1)
