"""Synthetic camera frames with known ground truth, for tests and the simulator twin.

- ``render_top_view``: the arena seen from straight above (``TopView`` geometry): floor,
  obstacles in the obstacle colour, robots with front/back colour marks or ArUco markers,
  and the four ArUco corner markers of the vision config.
- ``CameraRenderer`` / ``warp_to_camera``: that top view as a webcam would see it: floor-plane
  homography, lens distortion (OpenCV model: ``cv2.projectPoints`` convention), blur, noise.
- ``render_chessboard_view``: a chessboard seen by the same kind of camera, for calibration.

Colours are the centres of the config's HSV ranges, so a frame rendered from a config is
detected with that config.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import cv2
import numpy as np

from mrt_deploy.vision.calibration import CameraCalibration
from mrt_deploy.vision.config import HsvRange, VisionConfig
from mrt_deploy.vision.detect import Rect
from mrt_deploy.vision.geometry import TopView, apply_homography
from mrt_deploy.vision.homography import arena_corners_mm
from mrt_deploy.vision.markers import aruco_dictionary

FLOOR_BGR = (185, 185, 180)
ROBOT_BODY_BGR = (55, 55, 55)
_SHIFT = 4  # sub-pixel bits for cv2 drawing
_ONE = 1 << _SHIFT


def range_colour_bgr(rng: HsvRange) -> tuple[int, int, int]:
    """BGR colour at the centre of an HSV range (wrapping hue handled)."""
    lo, hi = rng.lower, rng.upper
    hue = (lo[0] + hi[0]) / 2.0 if not rng.wraps else ((lo[0] + hi[0] + 180) / 2.0) % 180
    hsv = np.array([[[hue, (lo[1] + hi[1]) / 2.0, (lo[2] + hi[2]) / 2.0]]], np.uint8)
    b, g, r = cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)[0, 0]
    return int(b), int(g), int(r)


def _fill_quad(img: np.ndarray, view: TopView, corners_mm, colour) -> None:
    pts = np.round(view.mm_to_px(corners_mm) * _ONE).astype(np.int32)
    cv2.fillConvexPoly(img, pts, colour, cv2.LINE_8, _SHIFT)


def _square(center_mm, up, size_mm: float) -> np.ndarray:
    """Corners (TL, TR, BR, BL) of a square whose 'top' points along unit vector ``up``."""
    up = np.asarray(up, dtype=np.float64)
    right = np.array([-up[1], up[0]])
    c = np.asarray(center_mm, dtype=np.float64)
    h = size_mm / 2.0
    return np.array([c + h * (up - right), c + h * (up + right), c + h * (-up + right),
                     c + h * (-up - right)])


def draw_aruco(img: np.ndarray, view: TopView, dictionary_name: str, marker_id: int,
               center_mm, heading_rad: float, size_mm: float) -> None:
    """An ArUco marker (printed top toward ``heading_rad``) on a white quiet zone."""
    dictionary = aruco_dictionary(dictionary_name)
    n = dictionary.markerSize + 2  # cells per side including the black border
    bits = cv2.aruco.generateImageMarker(dictionary, int(marker_id), n, borderBits=1)
    up = np.array([np.cos(heading_rad), np.sin(heading_rad)])
    right = np.array([-up[1], up[0]])
    c = np.asarray(center_mm, dtype=np.float64)
    _fill_quad(img, view, _square(c, up, size_mm * (n + 2) / n), (255, 255, 255))
    cell = size_mm / n
    for i in range(n):
        for j in range(n):
            if bits[i, j] > 127:
                continue
            offset = right * ((j + 0.5) / n - 0.5) * size_mm + up * (0.5 - (i + 0.5) / n) * size_mm
            _fill_quad(img, view, _square(c + offset, up, cell * 1.02), (0, 0, 0))


def render_top_view(view: TopView, config: VisionConfig,
                    robots: Mapping[int, tuple[float, float, float]],
                    obstacles: Iterable[Rect] = (), *, style: str = "hsv",
                    corner_markers: bool = True, robot_size_mm: tuple[float, float] = (130, 100),
                    mark_radius_mm: float = 20.0) -> np.ndarray:
    """BGR top view. ``robots``: ``{robot_id: (x_mm, y_mm, theta_rad)}``; ``style``:
    ``"hsv"`` (front/back colour marks from the config) or ``"aruco"`` (robot markers)."""
    if style not in ("hsv", "aruco"):
        raise ValueError(f"style must be 'hsv' or 'aruco', got {style!r}")
    w, h = view.size_px
    img = np.empty((h, w, 3), np.uint8)
    img[:] = FLOOR_BGR
    border = arena_corners_mm(view.arena_w_mm, view.arena_h_mm)
    cv2.polylines(img, [np.round(view.mm_to_px(border) * _ONE).astype(np.int32)], True,
                  (90, 90, 90), max(1, int(round(3 * view.px_per_mm))), cv2.LINE_8, _SHIFT)
    obstacle_bgr = range_colour_bgr(config.hsv[config.obstacle_colour])
    for r in obstacles:
        _fill_quad(img, view, [[r.x_mm, r.y_mm], [r.x_mm + r.w_mm, r.y_mm],
                               [r.x_mm + r.w_mm, r.y_mm + r.h_mm], [r.x_mm, r.y_mm + r.h_mm]],
                   obstacle_bgr)
    if corner_markers:
        need = max(max(-x, -y, x - view.arena_w_mm, y - view.arena_h_mm)
                   for x, y in config.corner_centers_mm) + 0.75 * config.corner_size_mm
        if need > view.margin_mm:
            raise ValueError(f"corner markers reach {need:.0f} mm outside the arena but the "
                             f"top view margin is {view.margin_mm:.0f} mm; use "
                             f"TopView(margin_mm>={need:.0f}) or corner_markers=False")
        for marker_id, center in zip(config.corner_ids, config.corner_centers_mm):
            draw_aruco(img, view, config.aruco_dictionary, marker_id, center, -np.pi / 2,
                       config.corner_size_mm)
    length, width = robot_size_mm
    for rid, (x, y, theta) in robots.items():
        spec = config.robot(rid)
        d = np.array([np.cos(theta), np.sin(theta)])
        n = np.array([-d[1], d[0]])
        c = np.array([x, y], dtype=np.float64)
        body = [c + length / 2 * d - width / 2 * n, c + length / 2 * d + width / 2 * n,
                c - length / 2 * d + width / 2 * n, c - length / 2 * d - width / 2 * n]
        _fill_quad(img, view, body, ROBOT_BODY_BGR)
        if style == "aruco":
            if spec.aruco_id is None:
                raise ValueError(f"robot {rid} has no aruco_id in the config")
            draw_aruco(img, view, config.aruco_dictionary, spec.aruco_id, c, theta,
                       config.robot_marker_size_mm)
            continue
        half = config.mark_separation_mm / 2.0
        for colour, sign in ((spec.front, 1.0), (spec.back, -1.0)):
            p = np.round(view.mm_to_px(c + sign * half * d) * _ONE).astype(int)
            cv2.circle(img, (int(p[0]), int(p[1])), int(round(mark_radius_mm * view.px_per_mm * _ONE)),
                       range_colour_bgr(config.hsv[colour]), -1, cv2.LINE_AA, _SHIFT)
    return img


@dataclass
class SyntheticCamera:
    """Pinhole camera + distortion looking at the floor: ``mm_to_undistorted_px`` maps arena
    mm to undistorted pixels (a plane homography), then the lens distorts them."""

    camera_matrix: np.ndarray
    dist_coeffs: np.ndarray
    image_size: tuple[int, int]
    mm_to_undistorted_px: np.ndarray

    @classmethod
    def looking_at_arena(cls, arena_w_mm: float = 2000.0, arena_h_mm: float = 1200.0,
                         corners_px=((235, 160), (1690, 125), (1745, 950), (190, 985)),
                         image_size: tuple[int, int] = (1920, 1080), focal_px: float = 1450.0,
                         dist_coeffs=(-0.28, 0.09, 0.0005, -0.0004, 0.0)) -> SyntheticCamera:
        """A 1080p webcam with barrel distortion; the arena corners (TL, TR, BR, BL) land at
        ``corners_px`` in the undistorted image (slightly oblique view)."""
        w, h = image_size
        k = np.array([[focal_px, 0, (w - 1) / 2.0], [0, focal_px, (h - 1) / 2.0], [0, 0, 1.0]])
        m, _ = cv2.findHomography(arena_corners_mm(arena_w_mm, arena_h_mm),
                                  np.asarray(corners_px, np.float64), 0)
        return cls(k, np.asarray(dist_coeffs, np.float64), (w, h), m)

    @property
    def calibration(self) -> CameraCalibration:
        """The true intrinsics (what a perfect calibration would return)."""
        return CameraCalibration(self.camera_matrix.copy(), self.dist_coeffs.copy(),
                                 tuple(self.image_size))

    def mm_to_raw_px(self, points_mm) -> np.ndarray:
        undist = apply_homography(self.mm_to_undistorted_px, points_mm)
        return self.calibration.distort_points(undist)


def _undistorted_grid(calibration: CameraCalibration, supersample: int) -> np.ndarray:
    """Undistorted pixel coordinates (N, 2) of every (super-sampled) raw camera pixel."""
    w, h = calibration.image_size
    s = int(supersample)
    us = (np.arange(w * s, dtype=np.float64) + 0.5) / s - 0.5
    vs = (np.arange(h * s, dtype=np.float64) + 0.5) / s - 0.5
    uu, vv = np.meshgrid(us, vs)
    return calibration.undistort_points(np.stack([uu.ravel(), vv.ravel()], axis=1))


def _camera_source_maps(src_to_undist: np.ndarray, undistorted_grid: np.ndarray,
                        shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """For each raw camera pixel: the source-image pixel it sees (float32 remap tables)."""
    src = apply_homography(np.linalg.inv(src_to_undist), undistorted_grid)
    return (src[:, 0].reshape(shape).astype(np.float32),
            src[:, 1].reshape(shape).astype(np.float32))


def _finish(image: np.ndarray, size: tuple[int, int], supersample: int, blur_sigma_px: float,
            noise_std: float, rng: np.random.Generator | None) -> np.ndarray:
    if supersample > 1:
        image = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
    if blur_sigma_px > 0:
        image = cv2.GaussianBlur(image, (0, 0), blur_sigma_px)
    if noise_std > 0:
        rng = rng if rng is not None else np.random.default_rng(0)
        noisy = image.astype(np.float32) + rng.normal(0.0, noise_std, image.shape)
        image = np.clip(noisy, 0, 255).astype(np.uint8)
    return image


class CameraRenderer:
    """Top view -> camera frame for a fixed (view, camera); the lookup table is built once."""

    def __init__(self, view: TopView, camera: SyntheticCamera, supersample: int = 1):
        self.view = view
        self.camera = camera
        self.supersample = int(supersample)
        src_to_undist = camera.mm_to_undistorted_px @ np.linalg.inv(view.mm_to_px_matrix())
        w, h = camera.image_size
        grid = _undistorted_grid(camera.calibration, self.supersample)
        self._maps = _camera_source_maps(src_to_undist, grid,
                                         (h * self.supersample, w * self.supersample))

    def render(self, top_bgr: np.ndarray, *, noise_std: float = 2.0, blur_sigma_px: float = 0.7,
               rng: np.random.Generator | None = None,
               background_bgr: tuple[int, int, int] = (60, 60, 60)) -> np.ndarray:
        if top_bgr.shape[1::-1] != self.view.size_px:
            raise ValueError(f"top view is {top_bgr.shape[1]}x{top_bgr.shape[0]} px but the "
                             f"TopView expects {self.view.size_px[0]}x{self.view.size_px[1]}")
        frame = cv2.remap(top_bgr, self._maps[0], self._maps[1], cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=background_bgr)
        return _finish(frame, self.camera.image_size, self.supersample, blur_sigma_px,
                       noise_std, rng)


def warp_to_camera(top_bgr: np.ndarray, view: TopView, camera: SyntheticCamera, *,
                   noise_std: float = 2.0, blur_sigma_px: float = 0.7,
                   rng: np.random.Generator | None = None) -> np.ndarray:
    """One camera-like frame (e.g. 1920x1080) of a rendered top view. For many frames of the
    same set-up build a ``CameraRenderer`` once instead."""
    return CameraRenderer(view, camera).render(top_bgr, noise_std=noise_std,
                                                blur_sigma_px=blur_sigma_px, rng=rng)


class ChessboardRenderer:
    """Chessboard views through one camera; the per-pixel undistortion is computed once.

    The board has ``pattern_size`` inner corners (columns, rows), squares of ``square_mm``
    and a one-square white border; board corner (0, 0) is its first inner corner."""

    def __init__(self, calibration: CameraCalibration, pattern_size: tuple[int, int] = (9, 6),
                 square_mm: float = 25.0, supersample: int = 2):
        self.calibration = calibration
        self.supersample = int(supersample)
        cols, rows = pattern_size
        s = 32.0 / square_mm  # texture px per mm: 32 px per square
        x0 = y0 = -2 * square_mm  # board mm at the texture's top-left edge
        tw, th = int(round((cols + 3) * 32)), int(round((rows + 3) * 32))
        tu, tv = np.meshgrid(np.arange(tw), np.arange(th))
        i = np.floor(((tu + 0.5) / s + x0) / square_mm).astype(int)
        j = np.floor(((tv + 0.5) / s + y0) / square_mm).astype(int)
        inside = (i >= -1) & (i <= cols - 1) & (j >= -1) & (j <= rows - 1)
        self.texture = np.full((th, tw), 245, np.uint8)
        self.texture[inside & ((i + j) % 2 == 0)] = 20
        # Texture pixel centre u shows board x = (u + 0.5) / s + x0 (same for v, y).
        self._tex_to_mm = np.array([[1 / s, 0, x0 + 0.5 / s], [0, 1 / s, y0 + 0.5 / s],
                                    [0, 0, 1.0]])
        self._grid = _undistorted_grid(calibration, self.supersample)

    def render(self, rvec, tvec_mm, *, noise_std: float = 1.5,
               rng: np.random.Generator | None = None) -> np.ndarray:
        """Grey image of the board posed at (``rvec``, ``tvec_mm``) in camera coordinates."""
        r, _ = cv2.Rodrigues(np.asarray(rvec, np.float64))
        plane_to_undist = self.calibration.camera_matrix @ np.column_stack(
            [r[:, 0], r[:, 1], np.asarray(tvec_mm, np.float64)])
        w, h = self.calibration.image_size
        s = self.supersample
        maps = _camera_source_maps(plane_to_undist @ self._tex_to_mm, self._grid, (h * s, w * s))
        image = cv2.remap(self.texture, maps[0], maps[1], cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=200)
        return _finish(image, self.calibration.image_size, s, 0.0, noise_std, rng)


def render_chessboard_view(calibration: CameraCalibration, rvec, tvec_mm,
                           pattern_size: tuple[int, int] = (9, 6), square_mm: float = 25.0, *,
                           supersample: int = 2, noise_std: float = 1.5,
                           rng: np.random.Generator | None = None) -> np.ndarray:
    """One chessboard view (see ``ChessboardRenderer`` for many views of one camera)."""
    return ChessboardRenderer(calibration, pattern_size, square_mm, supersample).render(
        rvec, tvec_mm, noise_std=noise_std, rng=rng)
