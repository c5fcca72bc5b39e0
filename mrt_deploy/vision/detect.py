"""Robots, obstacles and the occupancy grid from camera frames (thesis section 3.5).

Two layers:

- functions on a rectified top-view image (``TopView`` geometry), usable by the simulator
  twin directly: ``hsv_mask``, ``find_blobs``, ``detect_robots_hsv``, ``detect_obstacles``,
  ``occupancy_grid``; and ``robot_poses_from_markers`` for ArUco corners already in mm;
- ``Detector``: raw frame -> ``Detections`` (undistort + homography + the functions above).

Poses are ``RobotPose(x_mm, y_mm, theta_rad)`` in the world frame (x right, y down, theta
from +x toward +y). The grid is int8 (rows, cols) = (24, 40): 0 free, -1 obstacle.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import cv2
import numpy as np

from mrt_deploy.vision.calibration import CameraCalibration
from mrt_deploy.vision.config import HsvRange, RobotSpec, VisionConfig
from mrt_deploy.vision.geometry import TopView
from mrt_deploy.vision.homography import ArenaHomography, TopViewWarper
from mrt_deploy.vision.markers import detect_markers, make_detector, marker_center, marker_heading

FREE = 0
OBSTACLE = -1


class RobotPose(NamedTuple):
    x_mm: float
    y_mm: float
    theta_rad: float


class Blob(NamedTuple):
    x_mm: float  # centroid
    y_mm: float
    area_mm2: float
    contour_px: np.ndarray  # (N, 1, 2) int32, top-view px


class Rect(NamedTuple):
    """Axis-aligned rectangle in the world frame: top-left corner, width, height [mm]."""

    x_mm: float
    y_mm: float
    w_mm: float
    h_mm: float


@dataclass
class Detections:
    robots: dict[int, RobotPose]
    obstacles: list[Rect]
    grid: np.ndarray  # int8 (rows, cols)
    top_view: np.ndarray | None = None  # the rectified BGR image the detections came from
    missing: list[int] = field(default_factory=list)  # configured robots not found


def view_for(config: VisionConfig) -> TopView:
    return TopView(config.arena_w_mm, config.arena_h_mm, config.px_per_mm, config.margin_mm)


def hsv_mask(hsv: np.ndarray, rng: HsvRange) -> np.ndarray:
    """uint8 mask (255 inside) of an HSV image; a wrapping hue range is two ``inRange``s."""
    lo, hi = np.array(rng.lower, np.uint8), np.array(rng.upper, np.uint8)
    if not rng.wraps:
        return cv2.inRange(hsv, lo, hi)
    a = cv2.inRange(hsv, lo, np.array([179, hi[1], hi[2]], np.uint8))
    b = cv2.inRange(hsv, np.array([0, lo[1], lo[2]], np.uint8), hi)
    return cv2.bitwise_or(a, b)


_KERNEL = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))


class WindowView:
    """The pixel geometry of a window cut from a top view: window pixel (u, v) is top-view pixel
    (u0 + u, v0 + v). Has the two ``TopView`` methods the blob functions use."""

    def __init__(self, view: TopView, u0: int, v0: int) -> None:
        self.view, self.u0, self.v0 = view, int(u0), int(v0)
        self.px_per_mm = view.px_per_mm

    def px_to_mm(self, points_px) -> np.ndarray:
        return self.view.px_to_mm(np.asarray(points_px, dtype=np.float64) + (self.u0, self.v0))

    def mm2_per_px2(self) -> float:
        return self.view.mm2_per_px2()


def find_blobs(mask: np.ndarray, view: TopView | WindowView, min_area_mm2: float,
               max_area_mm2: float = float("inf"), whole_only: bool = False) -> list[Blob]:
    """Connected regions of a top-view mask within an area window, largest first.

    ``whole_only`` drops regions that touch the image border (in a window cut from the top view,
    a region cut by the window's edge would have a shifted centroid)."""
    clean = cv2.morphologyEx(mask, cv2.MORPH_OPEN, _KERNEL)
    contours, _ = cv2.findContours(clean, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    k = view.mm2_per_px2()
    h, w = mask.shape[:2]
    blobs = []
    for c in contours:
        if whole_only:
            x, y, bw, bh = cv2.boundingRect(c)
            if x == 0 or y == 0 or x + bw >= w or y + bh >= h:
                continue
        m = cv2.moments(c)
        area_mm2 = m["m00"] * k
        if m["m00"] <= 0 or not min_area_mm2 <= area_mm2 <= max_area_mm2:
            continue
        x_mm, y_mm = view.px_to_mm([m["m10"] / m["m00"], m["m01"] / m["m00"]])
        blobs.append(Blob(float(x_mm), float(y_mm), float(area_mm2), c))
    blobs.sort(key=lambda b: -b.area_mm2)
    return blobs


def detect_robots_hsv(top_bgr: np.ndarray, view: TopView | WindowView, config: VisionConfig,
                      hsv: np.ndarray | None = None, robots: tuple[RobotSpec, ...] | None = None,
                      whole_only: bool = False) -> dict[int, RobotPose]:
    """Each robot = (front blob of its front colour, back blob of its back colour) whose
    distance is closest to ``marks.separation_mm``; pairs are assigned greedily by that error,
    each blob used once. Position = midpoint, heading = back -> front.

    ``robots`` limits the search to these specs (default: all of the config);
    ``whole_only`` ignores marks cut by the image border (see ``find_blobs``)."""
    specs = config.robots if robots is None else robots
    if hsv is None:
        hsv = cv2.cvtColor(top_bgr, cv2.COLOR_BGR2HSV)
    blobs: dict[str, list[Blob]] = {}
    for colour in {c for s in specs for c in (s.front, s.back)}:
        blobs[colour] = find_blobs(hsv_mask(hsv, config.hsv[colour]), view,
                                   config.mark_min_area_mm2, config.mark_max_area_mm2, whole_only)
    candidates = []
    for spec in specs:
        for fi, f in enumerate(blobs[spec.front]):
            for bi, b in enumerate(blobs[spec.back]):
                d = float(np.hypot(f.x_mm - b.x_mm, f.y_mm - b.y_mm))
                err = abs(d - config.mark_separation_mm)
                if err <= config.mark_pair_tolerance_mm:
                    candidates.append((err, spec.robot_id, (spec.front, fi), (spec.back, bi), f, b))
    candidates.sort(key=lambda c: c[0])
    used: set[tuple[str, int]] = set()
    poses: dict[int, RobotPose] = {}
    for _err, rid, fkey, bkey, f, b in candidates:
        if rid in poses or fkey in used or bkey in used:
            continue
        used.update((fkey, bkey))
        poses[rid] = RobotPose((f.x_mm + b.x_mm) / 2.0, (f.y_mm + b.y_mm) / 2.0,
                               float(np.arctan2(f.y_mm - b.y_mm, f.x_mm - b.x_mm)))
    return poses


def robot_poses_from_markers(markers_mm: dict[int, np.ndarray], config: VisionConfig
                             ) -> dict[int, RobotPose]:
    """ArUco robot detector: marker corners already mapped to arena mm -> poses. Position =
    marker centre, heading = direction of the marker's printed top side."""
    poses = {}
    for spec in config.robots:
        corners = markers_mm.get(spec.aruco_id) if spec.aruco_id is not None else None
        if corners is not None:
            cx, cy = marker_center(corners)
            poses[spec.robot_id] = RobotPose(float(cx), float(cy), marker_heading(corners))
    return poses


def detect_obstacles(top_bgr: np.ndarray, view: TopView, config: VisionConfig,
                     hsv: np.ndarray | None = None) -> list[Rect]:
    """Blobs of the obstacle colour -> axis-aligned rectangles [mm], grown by inflate_mm."""
    if hsv is None:
        hsv = cv2.cvtColor(top_bgr, cv2.COLOR_BGR2HSV)
    mask = hsv_mask(hsv, config.hsv[config.obstacle_colour])
    rects = []
    for blob in find_blobs(mask, view, config.obstacle_min_area_mm2):
        x, y, w, h = cv2.boundingRect(blob.contour_px)
        # Pixel x covers [x - 0.5, x + 0.5) around its centre; a run of w pixels spans w px.
        (x0, y0) = view.px_to_mm([x - 0.5, y - 0.5])
        s = view.px_per_mm
        m = config.inflate_mm
        rects.append(Rect(float(x0) - m, float(y0) - m, w / s + 2 * m, h / s + 2 * m))
    return rects


def occupancy_grid(rects: list[Rect], grid_shape: tuple[int, int], cell_mm: float,
                   min_cell_overlap: float = 0.1) -> np.ndarray:
    """int8 grid: -1 where rectangles cover more than ``min_cell_overlap`` of a cell's area
    (union of rectangles, clipped to the arena), 0 elsewhere. Cell (r, c) covers
    x in [c, c+1) * cell_mm, y in [r, r+1) * cell_mm."""
    rows, cols = grid_shape
    cover = np.zeros((rows, cols), np.float64)
    edges_x = np.arange(cols + 1) * cell_mm
    edges_y = np.arange(rows + 1) * cell_mm
    for r in rects:
        ox = np.clip(np.minimum(edges_x[1:], r.x_mm + r.w_mm) - np.maximum(edges_x[:-1], r.x_mm),
                     0, None)
        oy = np.clip(np.minimum(edges_y[1:], r.y_mm + r.h_mm) - np.maximum(edges_y[:-1], r.y_mm),
                     0, None)
        # Overlapping rectangles: take the larger cover per cell (never above one full cell).
        cover = np.maximum(cover, np.outer(oy, ox) / (cell_mm * cell_mm))
    grid = np.full((rows, cols), FREE, np.int8)
    grid[cover > min_cell_overlap] = OBSTACLE
    return grid


class Detector:
    """Raw camera frame -> ``Detections``; build once per camera set-up, call per frame."""

    def __init__(self, config: VisionConfig, calibration: CameraCalibration,
                 homography: ArenaHomography):
        self.config = config
        self.view = view_for(config)
        self.warper = TopViewWarper(calibration, homography, self.view)
        self._aruco = (make_detector(config.aruco_dictionary)
                       if config.robot_detector == "aruco" else None)

    def robots_aruco(self, frame: np.ndarray) -> dict[int, RobotPose]:
        """ArUco robot markers found in the raw frame; corners mapped to mm before the pose
        is computed (marker height above the floor is not corrected)."""
        if self._aruco is None:
            raise ValueError(f"robot_detector is {self.config.robot_detector!r} in "
                             f"{self.config.source}; set it to 'aruco' to detect robot markers")
        found = detect_markers(self._aruco, frame)
        wanted = {s.aruco_id for s in self.config.robots}
        markers_mm = {i: self.warper.raw_px_to_mm(c) for i, c in found.items() if i in wanted}
        return robot_poses_from_markers(markers_mm, self.config)

    def robots_near(self, frame: np.ndarray, last: dict[int, RobotPose], window_mm: float
                    ) -> dict[int, RobotPose]:
        """HSV robot poses found in a ``window_mm`` square around each robot's ``last`` pose:
        only those windows of the top view are warped and searched (``TopViewWarper.warp_window``).
        A robot is returned only when both its marks lie wholly inside its window, so each pose
        equals what the full-frame search finds; the others (and robots without a last pose) are
        left out, for the caller to look for in the full frame."""
        view, half = self.view, 0.5 * window_mm * self.view.px_per_mm
        w, h = view.size_px
        poses: dict[int, RobotPose] = {}
        for spec in self.config.robots:
            p = last.get(spec.robot_id)
            if p is None:
                continue
            u, v = view.mm_to_px([p.x_mm, p.y_mm])
            u0, v0 = max(0, int(u - half)), max(0, int(v - half))
            u1, v1 = min(w, int(u + half) + 1), min(h, int(v + half) + 1)
            if u1 - u0 < 3 or v1 - v0 < 3:
                continue  # the last pose is outside the top view
            patch = self.warper.warp_window(frame, u0, v0, u1, v1)
            found = detect_robots_hsv(patch, WindowView(view, u0, v0), self.config, robots=(spec,),
                                      whole_only=True)
            if spec.robot_id in found:
                poses[spec.robot_id] = found[spec.robot_id]
        return poses

    def detect(self, frame: np.ndarray) -> Detections:
        top = self.warper.warp(frame)
        hsv = cv2.cvtColor(top, cv2.COLOR_BGR2HSV)
        if self.config.robot_detector == "aruco":
            robots = self.robots_aruco(frame)
        else:
            robots = detect_robots_hsv(top, self.view, self.config, hsv)
        rects = detect_obstacles(top, self.view, self.config, hsv)
        grid = occupancy_grid(rects, self.config.grid_shape, self.config.cell_mm,
                              self.config.min_cell_overlap)
        missing = [s.robot_id for s in self.config.robots if s.robot_id not in robots]
        return Detections(robots, rects, grid, top, missing)


# -- drawing ------------------------------------------------------------------------------
_LABEL_COLOURS = ((0, 0, 255), (0, 200, 0), (255, 0, 0), (0, 220, 220), (255, 0, 255),
                  (255, 255, 0), (0, 128, 255))


def annotate(top_bgr: np.ndarray, view: TopView, det: Detections, cell_mm: float) -> np.ndarray:
    """Copy of the top view with grid cells, obstacle rectangles and robot arrows drawn."""
    out = top_bgr.copy()
    rows, cols = det.grid.shape
    overlay = out.copy()
    for r, c in zip(*np.nonzero(det.grid == OBSTACLE)):
        p0 = view.mm_to_px([c * cell_mm, r * cell_mm]).astype(int)
        p1 = view.mm_to_px([(c + 1) * cell_mm, (r + 1) * cell_mm]).astype(int)
        cv2.rectangle(overlay, tuple(p0), tuple(p1), (0, 0, 0), -1)
    cv2.addWeighted(overlay, 0.35, out, 0.65, 0, out)
    for i in range(cols + 1):
        x = int(view.mm_to_px([i * cell_mm, 0])[0])
        cv2.line(out, (x, int(view.mm_to_px([0, 0])[1])),
                 (x, int(view.mm_to_px([0, rows * cell_mm])[1])), (90, 90, 90), 1)
    for j in range(rows + 1):
        y = int(view.mm_to_px([0, j * cell_mm])[1])
        cv2.line(out, (int(view.mm_to_px([0, 0])[0]), y),
                 (int(view.mm_to_px([cols * cell_mm, 0])[0]), y), (90, 90, 90), 1)
    for r in det.obstacles:
        p0 = view.mm_to_px([r.x_mm, r.y_mm]).astype(int)
        p1 = view.mm_to_px([r.x_mm + r.w_mm, r.y_mm + r.h_mm]).astype(int)
        cv2.rectangle(out, tuple(p0), tuple(p1), (0, 0, 255), 2)
    arrow_mm = 90.0
    scale = max(0.5, view.px_per_mm)
    for rid, pose in sorted(det.robots.items()):
        p = view.mm_to_px([pose.x_mm, pose.y_mm])
        q = view.mm_to_px([pose.x_mm + arrow_mm * np.cos(pose.theta_rad),
                           pose.y_mm + arrow_mm * np.sin(pose.theta_rad)])
        cv2.arrowedLine(out, tuple(p.astype(int)), tuple(q.astype(int)), (255, 255, 255),
                        max(2, int(3 * scale)), tipLength=0.3)
        text = f"{rid}: ({pose.x_mm:.0f}, {pose.y_mm:.0f}) {np.degrees(pose.theta_rad):.0f} deg"
        cv2.putText(out, text, (int(p[0]) + 12, int(p[1]) - 12), cv2.FONT_HERSHEY_SIMPLEX,
                    0.6 * scale, (255, 255, 255), max(1, int(2 * scale)), cv2.LINE_AA)
    return out


def tune(image_bgr: np.ndarray, config: VisionConfig, out_path, panel_width_px: int = 640,
         columns: int = 3) -> dict[str, dict[str, float]]:
    """Annotated PNG of what every HSV range of ``config`` picks up in ``image_bgr``.

    One panel per range (plus the original): the image dimmed, the range's mask painted in,
    contours outlined, the blob count and pixel share printed. Works on a raw frame or a top
    view; no window is opened. Returns ``{range: {"pixels": n, "fraction": f, "blobs": k}}``.
    """
    hsv = cv2.cvtColor(image_bgr, cv2.COLOR_BGR2HSV)
    h, w = image_bgr.shape[:2]
    scale = panel_width_px / float(w)
    size = (panel_width_px, max(1, int(round(h * scale))))
    panels = [_label(cv2.resize(image_bgr, size, interpolation=cv2.INTER_AREA), "original")]
    summary = {}
    for i, (name, rng) in enumerate(config.hsv.items()):
        colour = _LABEL_COLOURS[i % len(_LABEL_COLOURS)]
        mask = hsv_mask(hsv, rng)
        clean = cv2.morphologyEx(mask, cv2.MORPH_OPEN, _KERNEL)
        contours, _ = cv2.findContours(clean, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        contours = [c for c in contours if cv2.contourArea(c) >= 4]
        panel = (image_bgr * 0.4).astype(np.uint8)
        panel[mask > 0] = colour
        cv2.drawContours(panel, contours, -1, (255, 255, 255), max(1, int(round(1 / scale))))
        for c in contours[:50]:
            x, y, _, _ = cv2.boundingRect(c)
            cv2.putText(panel, name, (x, max(12, y - 4)), cv2.FONT_HERSHEY_SIMPLEX,
                        0.5 / scale, (255, 255, 255), max(1, int(round(1 / scale))), cv2.LINE_AA)
        pixels = int(np.count_nonzero(mask))
        summary[name] = {"pixels": float(pixels), "fraction": pixels / float(h * w),
                         "blobs": float(len(contours))}
        text = (f"{name} H{rng.lower[0]}-{rng.upper[0]} S{rng.lower[1]}-{rng.upper[1]} "
                f"V{rng.lower[2]}-{rng.upper[2]}: {len(contours)} blobs, "
                f"{100.0 * pixels / (h * w):.2f}% px")
        panels.append(_label(cv2.resize(panel, size, interpolation=cv2.INTER_AREA), text))
    while len(panels) % columns:
        panels.append(np.zeros_like(panels[0]))
    rows = [np.hstack(panels[i:i + columns]) for i in range(0, len(panels), columns)]
    sheet = np.vstack(rows)
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    try:
        written = cv2.imwrite(str(out_path), sheet)
    except cv2.error:  # no encoder for the suffix
        written = False
    if not written:
        raise OSError(f"could not write {out_path}; use a .png path in a writable folder")
    return summary


def _label(panel: np.ndarray, text: str) -> np.ndarray:
    bar = np.zeros((28, panel.shape[1], 3), np.uint8)
    cv2.putText(bar, text, (6, 19), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return np.vstack([bar, panel])
