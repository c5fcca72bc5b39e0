"""The top-view image frame: which pixel shows which arena point.

World frame (shared with the simulator): origin at the arena's top-left corner, x right,
y down, millimetres; heading theta from +x toward +y [rad]. A top-view image at scale
``px_per_mm`` with a border of ``margin_mm`` around the arena maps a world point to
``u = (x_mm + margin_mm) * px_per_mm``, ``v = (y_mm + margin_mm) * px_per_mm``, with OpenCV's
convention that integer pixel coordinates are pixel centres.

A top view rectified from a camera frame shows every point where the camera's ray through it
meets the floor. ``camera_mm`` (the camera's optical centre: arena x, y and its height above
the floor [mm]) lets ``to_height`` move such floor points to where a point at a known height
really is (parallax of the cars' raised marks); without it (None) the view is a true
orthographic top view, as ``synthetic.render_top_view`` draws, and ``to_height`` changes
nothing.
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
    camera_mm: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        if self.px_per_mm <= 0 or self.arena_w_mm <= 0 or self.arena_h_mm <= 0:
            raise ValueError(f"TopView needs positive sizes and scale, got {self}")
        if self.margin_mm < 0:
            raise ValueError(f"TopView margin_mm must be >= 0, got {self.margin_mm}")
        if self.camera_mm is not None:
            c = tuple(float(v) for v in self.camera_mm)
            if len(c) != 3 or not all(np.isfinite(c)) or c[2] <= 0:
                raise ValueError(f"TopView camera_mm must be (x, y, height above the floor > 0) "
                                 f"[mm], got {self.camera_mm!r}")
            object.__setattr__(self, "camera_mm", c)

    def to_height(self, floor_mm, height_mm: float) -> np.ndarray:
        """Floor points [mm] (where the camera's rays meet the floor) -> the points at
        ``height_mm`` above the floor on the same rays, (N, 2).

        The ray from the camera centre C through floor point F meets the plane z = h at
        C + (F - C) (1 - h / C_z): exact for a pinhole camera (the undistorted frame), the mark
        plane parallel to the floor. Without ``camera_mm`` (an orthographic view) the points are
        returned unchanged."""
        p = np.asarray(floor_mm, dtype=np.float64).reshape(-1, 2)
        h = float(height_mm)
        if self.camera_mm is None or h == 0.0:
            return p.copy()
        cx, cy, cz = self.camera_mm
        if not h < cz:
            raise ValueError(f"height {h:g} mm is not below the camera ({cz:.0f} mm above the floor)")
        c = np.array([cx, cy])
        return c + (p - c) * (1.0 - h / cz)

    def floor_scale(self, height_mm: float) -> float:
        """How much larger a length at ``height_mm`` looks on the floor: C_z / (C_z - h) (1.0
        without ``camera_mm``)."""
        if self.camera_mm is None:
            return 1.0
        return self.camera_mm[2] / (self.camera_mm[2] - float(height_mm))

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
