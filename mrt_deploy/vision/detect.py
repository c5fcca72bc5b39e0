"""Robots, obstacles and the occupancy grid from camera frames (thesis section 3.5).

Two layers:

- functions on a rectified top-view image (``TopView`` geometry), usable by the simulator
  twin directly: ``hsv_mask``, ``find_blobs``, ``detect_robots_hsv``, ``detect_obstacles``,
  ``occupancy_grid``; and ``robot_poses_from_markers`` for ArUco corners already in mm;
- ``Detector``: raw frame -> ``Detections`` (undistort + homography + the functions above).

Poses are ``RobotPose(x_mm, y_mm, theta_rad)`` in the world frame (x right, y down, theta
from +x toward +y). The grid is int8 (rows, cols) = (24, 40): 0 free, -1 obstacle.

One module, on purpose: both layers work on the same types (``Rect``, ``Blob``, ``RobotPose``,
``Detections``) and ``Detector`` calls the functions directly; the drawing (``annotate``, ``tune``)
stays beside the detection whose output it shows.
"""

from __future__ import annotations

import math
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


def view_for(config: VisionConfig, camera_mm: tuple[float, float, float] | None = None
             ) -> TopView:
    """The config's top view; ``camera_mm`` (x, y, height [mm]) makes it correct parallax."""
    return TopView(config.arena_w_mm, config.arena_h_mm, config.px_per_mm, config.margin_mm,
                   camera_mm)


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

    def to_height(self, floor_mm, height_mm: float) -> np.ndarray:
        return self.view.to_height(floor_mm, height_mm)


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


# Weights of the last-pose prior in the pairing cost: a pair whose midpoint lies PRIOR_MM from
# the robot's last pose, or whose heading turned PRIOR_RAD from it, costs as much as one whose
# mark distance is off by the whole pair tolerance.
PRIOR_MM = 60.0
PRIOR_RAD = math.radians(45.0)
MAX_PAIRS_PER_ROBOT = 12  # candidate pairs kept per robot (lowest cost first) for the assignment


class PairCandidate(NamedTuple):
    cost: float
    robot_id: int
    front: tuple[str, int]  # (colour, blob index)
    back: tuple[str, int]
    pose: RobotPose


def _angle_diff(a: float, b: float) -> float:
    return abs((a - b + math.pi) % (2 * math.pi) - math.pi)


def pair_candidates(blobs: dict[str, list[Blob]], view, config: VisionConfig,
                    specs: tuple[RobotSpec, ...], last: dict[int, RobotPose] | None = None
                    ) -> list[PairCandidate]:
    """Every (front blob, back blob) pair of every robot whose mark distance, at the robot's
    mark height (``view.to_height``: parallax corrected), is within ``marks.pair_tolerance_mm``
    of ``marks.separation_mm``; cost = (separation error / tolerance)^2, plus, for a robot with
    a ``last`` pose, (midpoint distance / PRIOR_MM)^2 + (heading change / PRIOR_RAD)^2."""
    to_height = getattr(view, "to_height", None)
    sep, tol = config.mark_separation_mm, config.mark_pair_tolerance_mm
    out: list[PairCandidate] = []
    for spec in specs:
        fronts, backs = blobs.get(spec.front, []), blobs.get(spec.back, [])
        if not fronts or not backs:
            continue
        f_xy = np.array([[b.x_mm, b.y_mm] for b in fronts])
        b_xy = np.array([[b.x_mm, b.y_mm] for b in backs])
        if to_height is not None:
            f_xy, b_xy = to_height(f_xy, spec.mark_height_mm), to_height(b_xy, spec.mark_height_mm)
        prior = None if last is None else last.get(spec.robot_id)
        mine = []
        for fi, f in enumerate(f_xy):
            for bi, b in enumerate(b_xy):
                if spec.front == spec.back and fi == bi:
                    continue
                d = float(np.hypot(*(f - b)))
                err = abs(d - sep)
                if err > tol:
                    continue
                pose = RobotPose(float((f[0] + b[0]) / 2.0), float((f[1] + b[1]) / 2.0),
                                 float(np.arctan2(f[1] - b[1], f[0] - b[0])))
                cost = (err / tol) ** 2
                if prior is not None:
                    cost += ((math.hypot(pose.x_mm - prior.x_mm, pose.y_mm - prior.y_mm)
                              / PRIOR_MM) ** 2
                             + (_angle_diff(pose.theta_rad, prior.theta_rad) / PRIOR_RAD) ** 2)
                mine.append(PairCandidate(cost, spec.robot_id, (spec.front, fi),
                                          (spec.back, bi), pose))
        mine.sort(key=lambda c: c.cost)
        out.extend(mine[:MAX_PAIRS_PER_ROBOT])
    return out


def assign_pairs(candidates: list[PairCandidate]) -> dict[int, PairCandidate]:
    """Global assignment of candidate mark pairs to robots, each blob used at most once: the
    assignment with the most robots, and among those the least total cost. Exact over the
    candidates given (a depth-first search with bounds; written here because the project has no
    scipy, and ``linear_sum_assignment`` alone could not forbid one blob in two robots' pairs).
    Its cost grows with the product of the robots' candidate counts: meant for the few cars of
    one arena (each robot keeps at most MAX_PAIRS_PER_ROBOT candidates)."""
    by_robot: dict[int, list[PairCandidate]] = {}
    for c in sorted(candidates, key=lambda c: c.cost):
        by_robot.setdefault(c.robot_id, []).append(c)
    robots = sorted(by_robot, key=lambda r: len(by_robot[r]))
    best: list = [0, math.inf, {}]  # count, cost, choice

    def search(i: int, used: set, count: int, cost: float, choice: dict) -> None:
        left = len(robots) - i
        if count + left < best[0] or (count + left == best[0] and cost >= best[1]):
            return
        if i == len(robots):
            best[:] = [count, cost, dict(choice)]
            return
        rid = robots[i]
        for c in by_robot[rid]:
            if c.front in used or c.back in used:
                continue
            used.add(c.front), used.add(c.back)
            choice[rid] = c
            search(i + 1, used, count + 1, cost + c.cost, choice)
            del choice[rid]
            used.discard(c.front), used.discard(c.back)
        search(i + 1, used, count, cost, choice)

    search(0, set(), 0, 0.0, {})
    return best[2]


def detect_robots_hsv(top_bgr: np.ndarray, view: TopView | WindowView, config: VisionConfig,
                      hsv: np.ndarray | None = None, robots: tuple[RobotSpec, ...] | None = None,
                      whole_only: bool = False, last: dict[int, RobotPose] | None = None
                      ) -> dict[int, RobotPose]:
    """Each robot = a (front blob of its front colour, back blob of its back colour) pair:
    ``pair_candidates`` (mark distance at the robot's mark height near ``marks.separation_mm``,
    and near the ``last`` poses when given), assigned to all robots at once (``assign_pairs``:
    the most robots, then the least cost; each blob used once). Position = midpoint of the
    marks at their height (parallax corrected when ``view`` knows the camera), heading = back
    -> front.

    ``robots`` limits the search to these specs (default: all of the config);
    ``whole_only`` ignores marks cut by the image border (see ``find_blobs``)."""
    specs = config.robots if robots is None else robots
    if hsv is None:
        hsv = cv2.cvtColor(top_bgr, cv2.COLOR_BGR2HSV)
    blobs: dict[str, list[Blob]] = {}
    for colour in {c for s in specs for c in (s.front, s.back)}:
        blobs[colour] = find_blobs(hsv_mask(hsv, config.hsv[colour]), view,
                                   config.mark_min_area_mm2, config.mark_max_area_mm2, whole_only)
    chosen = assign_pairs(pair_candidates(blobs, view, config, specs, last))
    return {rid: c.pose for rid, c in chosen.items()}


def robot_poses_from_markers(markers_mm: dict[int, np.ndarray], config: VisionConfig,
                             view: TopView | None = None) -> dict[int, RobotPose]:
    """ArUco robot detector: marker corners already mapped to arena mm (on the floor) -> poses.
    With a ``view`` that knows the camera, the corners are first moved to the robot's mark
    height (``TopView.to_height``). Position = marker centre, heading = direction of the
    marker's printed top side."""
    poses = {}
    for spec in config.robots:
        corners = markers_mm.get(spec.aruco_id) if spec.aruco_id is not None else None
        if corners is not None:
            if view is not None:
                corners = view.to_height(corners, spec.mark_height_mm)
            cx, cy = marker_center(corners)
            poses[spec.robot_id] = RobotPose(float(cx), float(cy), marker_heading(corners))
    return poses


def estimate_mark_height(detector: "Detector", frame: np.ndarray,
                         true_xy_mm: dict[int, tuple[float, float]]) -> dict[int, float]:
    """Each robot's mark height [mm] from one frame of the cars standing with their centres on
    known floor points ``true_xy_mm`` (e.g. crosses taped at measured positions, far from the
    point under the camera: the parallax grows with that distance).

    The marks are found on the floor plane (no height correction); the ray from the camera
    centre C through the seen floor point F meets the true point P at height
    h = C_z |P - F| / |F - C| (least squares along F - C). A robot not found is left out. Put
    the result in the config as ``robots[i].mark_height_mm`` (or ``marks.height_mm``)."""
    flat = view_for(detector.config)  # orthographic: poses where the rays meet the floor
    if detector.config.robot_detector == "aruco":
        found = detector._aruco_floor(frame)
        floor = robot_poses_from_markers(found, detector.config)
    else:
        floor = detect_robots_hsv(detector.warper.warp(frame), flat, detector.config)
    cx, cy, cz = detector.camera.position_mm
    out = {}
    for rid, (x, y) in true_xy_mm.items():
        if rid not in floor:
            continue
        f = np.array([floor[rid].x_mm - cx, floor[rid].y_mm - cy])
        shift = np.array([floor[rid].x_mm - x, floor[rid].y_mm - y])
        out[rid] = float(cz * np.dot(shift, f) / np.dot(f, f))
    return out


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
        # Where the camera is (solvePnP on the homography's reference points): the top view
        # corrects the parallax of the marks above the floor with it.
        self.camera = homography.camera_pose(calibration)
        for spec in config.robots:
            if not spec.mark_height_mm < 0.5 * self.camera.position_mm[2]:
                raise ValueError(
                    f"robot {spec.robot_id}: mark_height_mm {spec.mark_height_mm:g} is not below "
                    f"half the camera height ({self.camera.position_mm[2]:.0f} mm, from the "
                    f"homography and calibration); check the config ({config.source})")
        self.view = view_for(config, self.camera.position_mm)
        self.warper = TopViewWarper(calibration, homography, self.view)
        self._coarse: dict[float, tuple[TopView, TopViewWarper]] = {}
        self._aruco = (make_detector(config.aruco_dictionary)
                       if config.robot_detector == "aruco" else None)

    def robots_aruco(self, frame: np.ndarray) -> dict[int, RobotPose]:
        """ArUco robot markers found in the raw frame; corners mapped to the floor, moved to the
        robot's mark height (parallax), then the pose is computed."""
        if self._aruco is None:
            raise ValueError(f"robot_detector is {self.config.robot_detector!r} in "
                             f"{self.config.source}; set it to 'aruco' to detect robot markers")
        return robot_poses_from_markers(self._aruco_floor(frame), self.config, self.view)

    def _aruco_floor(self, frame: np.ndarray) -> dict[int, np.ndarray]:
        """The robots' ArUco marker corners where their rays meet the floor [mm]."""
        found = detect_markers(self._aruco, frame)
        wanted = {s.aruco_id for s in self.config.robots}
        return {i: self.warper.raw_px_to_mm(c) for i, c in found.items() if i in wanted}

    def robots_near(self, frame: np.ndarray, last: dict[int, RobotPose], window_mm: float,
                    cache: dict | None = None, searched: list | None = None
                    ) -> dict[int, RobotPose]:
        """HSV robot poses found in ``window_mm`` squares around the robots' ``last`` poses:
        only those windows of the top view are warped and searched (``TopViewWarper.warp_window``).

        The marks seen wholly inside any window are pooled (a blob seen whole in two overlapping
        windows counts once) and assigned to the windowed robots together (``assign_pairs``, with
        the last poses as prior), so a blob serves one robot only: cars nose to tail, whose
        windows share each other's marks, are not mispaired. A robot is returned only when both
        its marks were seen whole, so each pose is made of the same blobs (the same pixels of the
        same lookup table) as in the full-frame search; the others (and robots without a last
        pose) are left out, for the caller to look for elsewhere (``RobotsOnly``).

        ``cache`` (a dict the caller keeps for one frame) keeps each window's HSV image and
        blobs, so a second call on the same frame warps only the windows not searched yet;
        ``searched`` (a list) gets ``("window", (u0, v0, u1, v1))`` for every window warped
        (top-view px)."""
        view, half = self.view, 0.5 * window_mm * self.view.px_per_mm
        w, h = view.size_px
        specs = tuple(s for s in self.config.robots if last.get(s.robot_id) is not None)
        blobs: dict[str, list[Blob]] = {c: [] for s in specs for c in (s.front, s.back)}
        windowed = []
        for spec in specs:
            p = last[spec.robot_id]
            u, v = view.mm_to_px([p.x_mm, p.y_mm])
            u0, v0 = max(0, int(u - half)), max(0, int(v - half))
            u1, v1 = min(w, int(u + half) + 1), min(h, int(v + half) + 1)
            if u1 - u0 < 3 or v1 - v0 < 3:
                continue  # the last pose is outside the top view
            windowed.append(spec)
            key = (u0, v0, u1, v1)
            found = None if cache is None else cache.get(key)
            if found is None:
                if searched is not None:
                    searched.append(("window", key))
                patch = self.warper.warp_window(frame, u0, v0, u1, v1)
                found = {"hsv": cv2.cvtColor(patch, cv2.COLOR_BGR2HSV)}
                if cache is not None:
                    cache[key] = found
            wv = WindowView(view, u0, v0)
            # the colours of the robots whose windows overlap this one (their marks may be here)
            colours = sorted({c for o in specs for c in (o.front, o.back)
                              if max(abs(last[o.robot_id].x_mm - p.x_mm),
                                     abs(last[o.robot_id].y_mm - p.y_mm)) < window_mm})
            for colour in colours:
                if colour not in found:
                    found[colour] = find_blobs(
                        hsv_mask(found["hsv"], self.config.hsv[colour]), wv,
                        self.config.mark_min_area_mm2, self.config.mark_max_area_mm2,
                        whole_only=True)
                for b in found[colour]:
                    # the same blob in another window: same pixels, same centroid
                    if not any(abs(b.x_mm - o.x_mm) < 0.5 and abs(b.y_mm - o.y_mm) < 0.5
                               for o in blobs[colour]):
                        blobs[colour].append(b)
        chosen = assign_pairs(pair_candidates(blobs, view, self.config, tuple(windowed), last))
        return {rid: c.pose for rid, c in chosen.items()}

    def coarse_view(self, px_per_mm: float) -> tuple[TopView, TopViewWarper]:
        """The top view at another scale (same arena, margin and camera) and its warper, built
        once per scale."""
        key = float(px_per_mm)
        cached = self._coarse.get(key)
        if cached is None:
            v, w = self.view, self.warper
            coarse = TopView(v.arena_w_mm, v.arena_h_mm, key, v.margin_mm, v.camera_mm)
            cached = self._coarse[key] = (coarse, TopViewWarper(w.calibration, w.homography,
                                                                coarse))
        return cached

    def robots_coarse(self, frame: np.ndarray, last: dict[int, RobotPose] | None,
                      px_per_mm: float, searched: list | None = None) -> dict[int, RobotPose]:
        """HSV robot poses in the whole top view warped at ``px_per_mm`` (0.2: 1/25 of the
        pixels of the 1 px/mm view; nearest-pixel sampling), all robots assigned at once with
        the ``last`` poses as prior (``detect_robots_hsv``). Coarse (mark centroids from 5 mm
        pixels): it says where a lost robot is, for a window search at full scale there.
        ``searched`` gets ``("coarse", (width, height, px_per_mm))``."""
        view, warper = self.coarse_view(px_per_mm)
        if searched is not None:
            searched.append(("coarse", (*view.size_px, view.px_per_mm)))
        return detect_robots_hsv(warper.warp(frame, cv2.INTER_NEAREST), view, self.config,
                                 last=last)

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
