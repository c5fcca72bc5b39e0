"""Synthetic camera frames with known ground truth, for tests and the simulator twin.

- ``render_top_view``: the arena seen from straight above (``TopView`` geometry): floor,
  obstacles in the obstacle colour, robots with front/back colour marks or ArUco markers,
  and the four ArUco corner markers of the vision config.
- ``CameraRenderer`` / ``warp_to_camera``: that top view as a webcam would see it: floor-plane
  homography, lens distortion (OpenCV model: ``cv2.projectPoints`` convention), blur, noise.
- ``render_chessboard_view``: a chessboard seen by the same kind of camera, for calibration.

Colours are the centres of the config's HSV ranges, so a frame rendered from a config is
detected with that config.

One module, on purpose: every renderer draws the same arena model (``TopView``, the config's colours
and markers) through the same camera model, and the samplers draw their random inputs; the tests
and the SIL camera rely on them agreeing.
"""

from __future__ import annotations

import math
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
    """A physical pinhole camera + lens distortion above the arena.

    ``rvec``/``tvec`` map arena points (x right, y down, z = x cross y, into the floor; a point
    at height h above the floor has z = -h) to camera coordinates (OpenCV convention);
    ``mm_to_undistorted_px`` = K [r1 r2 t] maps floor points to undistorted pixels, and the lens
    then distorts them (``cv2.projectPoints`` model)."""

    camera_matrix: np.ndarray
    dist_coeffs: np.ndarray
    image_size: tuple[int, int]
    rvec: np.ndarray
    tvec: np.ndarray

    def __post_init__(self) -> None:
        self.rvec = np.asarray(self.rvec, np.float64).reshape(3)
        self.tvec = np.asarray(self.tvec, np.float64).reshape(3)
        if not -self.rotation[:, 2] @ self.tvec < 0:  # camera centre z >= 0: not above the floor
            raise ValueError(f"camera pose rvec={self.rvec.tolist()} tvec={self.tvec.tolist()} "
                             "puts the camera on or below the floor")

    @property
    def rotation(self) -> np.ndarray:
        return cv2.Rodrigues(self.rvec)[0]

    @property
    def position_mm(self) -> tuple[float, float, float]:
        """Optical centre: arena x, y and height above the floor [mm]."""
        c = -self.rotation.T @ self.tvec
        return (float(c[0]), float(c[1]), float(-c[2]))

    @property
    def mm_to_undistorted_px(self) -> np.ndarray:
        return self.plane_to_undistorted_px(0.0)

    def plane_to_undistorted_px(self, height_mm: float) -> np.ndarray:
        """3x3 homography: points (x, y) of the plane ``height_mm`` above the floor ->
        undistorted pixels."""
        r = self.rotation
        m = self.camera_matrix @ np.column_stack([r[:, 0], r[:, 1],
                                                  self.tvec - float(height_mm) * r[:, 2]])
        return m / m[2, 2]

    def project_undistorted(self, points_xyz_mm) -> np.ndarray:
        """Arena points (x, y, height above the floor) [mm] -> undistorted pixels (N, 2)."""
        p = np.asarray(points_xyz_mm, np.float64).reshape(-1, 3) * (1.0, 1.0, -1.0)
        cam = p @ self.rotation.T + self.tvec
        uv = cam @ self.camera_matrix.T
        return uv[:, :2] / uv[:, 2:3]

    @classmethod
    def overhead(cls, arena_w_mm: float = 2000.0, arena_h_mm: float = 1200.0, *,
                 height_mm: float = 2000.0, tilt_deg: float = 8.0, tilt_toward_deg: float = 90.0,
                 image_size: tuple[int, int] = (1920, 1080), focal_px: float | None = None,
                 dist_coeffs=(-0.28, 0.09, 0.0005, -0.0004, 0.0), fit_margin_mm: float = 150.0,
                 fill: float = 0.92, target_mm: tuple[float, float] | None = None
                 ) -> SyntheticCamera:
        """A camera ``height_mm`` above the floor whose optical axis meets the floor at
        ``target_mm`` (default: the arena centre), tilted ``tilt_deg`` from the vertical: the
        camera stands back from the target toward the arena direction ``tilt_toward_deg``
        (0 = +x, 90 = +y). Image x runs along arena +x as far as the tilt allows. ``focal_px``
        None: the focal length that fits the arena plus ``fit_margin_mm`` around it into
        ``fill`` of the undistorted image."""
        w, h = image_size
        if not height_mm > 0 or not 0 <= tilt_deg < 80:
            raise ValueError(f"height_mm must be > 0 and tilt_deg in [0, 80), got {height_mm}, "
                             f"{tilt_deg}")
        tx, ty = target_mm if target_mm is not None else (arena_w_mm / 2.0, arena_h_mm / 2.0)
        back = height_mm * math.tan(math.radians(tilt_deg))
        a = math.radians(tilt_toward_deg)
        centre = np.array([tx + back * math.cos(a), ty + back * math.sin(a), -height_mm])
        z = np.array([tx, ty, 0.0]) - centre
        z /= np.linalg.norm(z)
        x = np.array([1.0, 0.0, 0.0]) - z[0] * z
        if np.linalg.norm(x) < 1e-6:
            x = np.array([0.0, 1.0, 0.0]) - z[1] * z
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        r = np.stack([x, y, z])
        tvec = -r @ centre
        rvec = cv2.Rodrigues(r)[0].ravel()
        m = fit_margin_mm
        box = np.array([[-m, -m, 0], [arena_w_mm + m, -m, 0], [arena_w_mm + m, arena_h_mm + m, 0],
                        [-m, arena_h_mm + m, 0]], np.float64)
        cam = box @ r.T + tvec
        xn, yn = cam[:, 0] / cam[:, 2], cam[:, 1] / cam[:, 2]
        if focal_px is None:
            # the principal point at the image centre: the widest ray on each side sets f
            focal_px = fill * min((w - 1) / 2.0 / np.abs(xn).max(), (h - 1) / 2.0 / np.abs(yn).max())
        k = np.array([[focal_px, 0, (w - 1) / 2.0], [0, focal_px, (h - 1) / 2.0], [0, 0, 1.0]])
        return cls(k, np.asarray(dist_coeffs, np.float64), (int(w), int(h)), rvec, tvec)

    @classmethod
    def looking_at_arena(cls, arena_w_mm: float = 2000.0, arena_h_mm: float = 1200.0,
                         corners_px=((235, 160), (1690, 125), (1745, 950), (190, 985)),
                         image_size: tuple[int, int] = (1920, 1080), focal_px: float = 1450.0,
                         dist_coeffs=(-0.28, 0.09, 0.0005, -0.0004, 0.0)) -> SyntheticCamera:
        """A 1080p webcam with barrel distortion, posed so that the arena corners (TL, TR, BR,
        BL) land as near ``corners_px`` of the undistorted image as a physical camera with
        this focal length allows (``cv2.solvePnP`` fit: the default corners come out up to
        ~80 px off; a slightly oblique view from about 1.75 m)."""
        w, h = image_size
        k = np.array([[focal_px, 0, (w - 1) / 2.0], [0, focal_px, (h - 1) / 2.0], [0, 0, 1.0]])
        obj = np.column_stack([arena_corners_mm(arena_w_mm, arena_h_mm), np.zeros(4)])
        _ok, rvec, tvec = cv2.solvePnP(obj, np.asarray(corners_px, np.float64), k, None,
                                       flags=cv2.SOLVEPNP_IPPE)
        return cls(k, np.asarray(dist_coeffs, np.float64), (int(w), int(h)), rvec, tvec)

    @property
    def calibration(self) -> CameraCalibration:
        """The true intrinsics (what a perfect calibration would return)."""
        return CameraCalibration(self.camera_matrix.copy(), self.dist_coeffs.copy(),
                                 tuple(self.image_size))

    def mm_to_raw_px(self, points_mm, height_mm: float = 0.0) -> np.ndarray:
        undist = apply_homography(self.plane_to_undistorted_px(height_mm), points_mm)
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
        self._grid = grid if self.supersample == 1 else None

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


class _PlateView:
    """Drawing geometry of a car's top-plate texture: plate coordinates (a along the heading,
    b to its left, from the car centre) [mm] -> texture px (pixel centres at integers)."""

    def __init__(self, length_mm: float, width_mm: float, px_per_mm: float) -> None:
        self.length_mm, self.width_mm, self.px_per_mm = length_mm, width_mm, px_per_mm
        self.size_px = (int(math.ceil(length_mm * px_per_mm)), int(math.ceil(width_mm * px_per_mm)))

    def mm_to_px(self, points_mm) -> np.ndarray:
        p = np.asarray(points_mm, dtype=np.float64)
        return (p + (self.length_mm / 2.0, self.width_mm / 2.0)) * self.px_per_mm - 0.5

    def px_to_plate_matrix(self) -> np.ndarray:
        k = 1.0 / self.px_per_mm
        return np.array([[k, 0, 0.5 * k - self.length_mm / 2.0],
                         [0, k, 0.5 * k - self.width_mm / 2.0], [0, 0, 1.0]])


class SceneRenderer:
    """Camera frames of the arena with the cars as boxes: floor, obstacles and corner markers
    (``render_top_view`` on the floor plane through ``CameraRenderer``), then each car as a
    box of its footprint (``robot_size_mm``, length x width) and its mark height
    (``RobotSpec.mark_height_mm``), its marks (or ArUco marker) on the top plate, drawn farthest
    car first so nearer bodies hide what is behind them. The marks are where a camera at
    ``camera``'s pose sees them: displaced from their floor position by the parallax of their
    height.

    Each car is drawn in undistorted pixels (a supersampled patch: visible side faces as
    polygons, the top plate as a texture warped by the plate's homography) and then brought
    into the distorted frame with the lens map of the pixels it covers (``cv2.remap``). The
    floor frame is kept between calls while the obstacles stay the same."""

    def __init__(self, view: TopView, camera: SyntheticCamera, config: VisionConfig, *,
                 robot_size_mm: tuple[float, float] = (130.0, 100.0), mark_radius_mm: float = 20.0,
                 supersample: int = 2, plate_px_per_mm: float = 3.0) -> None:
        self.view, self.camera, self.config = view, camera, config
        self.floor_renderer = CameraRenderer(view, camera)
        w, h = camera.image_size
        self._undist = self.floor_renderer._grid.reshape(h, w, 2).astype(np.float32)
        self.robot_size_mm = (float(robot_size_mm[0]), float(robot_size_mm[1]))
        self.mark_radius_mm = float(mark_radius_mm)
        self.supersample = int(supersample)
        self.plate_px_per_mm = float(plate_px_per_mm)
        self._floor_key = None
        self._floor: np.ndarray | None = None
        self._centre = np.array(camera.position_mm)

    def floor(self, obstacles: Iterable[Rect] = (), *, corner_markers: bool = True,
              blur_sigma_px: float = 0.7) -> np.ndarray:
        """The noise-free frame without cars (kept for the next call with the same floor)."""
        obstacles = tuple(obstacles)
        key = (obstacles, corner_markers, blur_sigma_px)
        if key != self._floor_key:
            top = render_top_view(self.view, self.config, {}, obstacles,
                                  corner_markers=corner_markers)
            self._floor = self.floor_renderer.render(top, noise_std=0.0, blur_sigma_px=blur_sigma_px)
            self._floor_key = key
        return self._floor

    def render(self, robots: Mapping[int, tuple[float, float, float]],
               obstacles: Iterable[Rect] = (), *, style: str = "hsv", corner_markers: bool = True,
               noise_std: float = 2.0, blur_sigma_px: float = 0.7,
               rng: np.random.Generator | None = None) -> np.ndarray:
        """BGR frame; ``robots``: ``{robot_id: (x_mm, y_mm, theta_rad)}`` (their centres on
        the floor); ``style`` as for ``render_top_view``."""
        if style not in ("hsv", "aruco"):
            raise ValueError(f"style must be 'hsv' or 'aruco', got {style!r}")
        frame = self.floor(obstacles, corner_markers=corner_markers,
                           blur_sigma_px=blur_sigma_px).copy()
        order = sorted(robots.items(), key=lambda kv: -float(np.hypot(
            kv[1][0] - self._centre[0], kv[1][1] - self._centre[1])))
        for rid, pose in order:
            self._draw_car(frame, self.config.robot(rid), pose, style, blur_sigma_px)
        if noise_std > 0:
            rng = rng if rng is not None else np.random.default_rng(0)
            noisy = frame.astype(np.float32) + rng.normal(0.0, noise_std, frame.shape)
            frame = np.clip(noisy, 0, 255).astype(np.uint8)
        return frame

    def _plate_texture(self, spec, style: str) -> tuple[np.ndarray, _PlateView]:
        length, width = self.robot_size_mm
        pv = _PlateView(length, width, self.plate_px_per_mm)
        tw, th = pv.size_px
        tex = np.empty((th, tw, 3), np.uint8)
        tex[:] = ROBOT_BODY_BGR
        if style == "aruco":
            if spec.aruco_id is None:
                raise ValueError(f"robot {spec.robot_id} has no aruco_id in the config")
            draw_aruco(tex, pv, self.config.aruco_dictionary, spec.aruco_id, (0.0, 0.0), 0.0,
                       self.config.robot_marker_size_mm)
        else:
            half = self.config.mark_separation_mm / 2.0
            for colour, sign in ((spec.front, 1.0), (spec.back, -1.0)):
                p = np.round(pv.mm_to_px([sign * half, 0.0]) * _ONE).astype(int)
                cv2.circle(tex, (int(p[0]), int(p[1])),
                           int(round(self.mark_radius_mm * pv.px_per_mm * _ONE)),
                           range_colour_bgr(self.config.hsv[colour]), -1, cv2.LINE_AA, _SHIFT)
        return tex, pv

    def _draw_car(self, frame: np.ndarray, spec, pose, style: str, blur_sigma_px: float) -> None:
        cam, s = self.camera, self.supersample
        x, y, theta = (float(v) for v in pose)
        hgt = float(spec.mark_height_mm)
        length, width = self.robot_size_mm
        d = np.array([math.cos(theta), math.sin(theta)])
        n = np.array([-d[1], d[0]])
        c = np.array([x, y])
        foot = np.array([c + length / 2 * d - width / 2 * n, c + length / 2 * d + width / 2 * n,
                         c - length / 2 * d + width / 2 * n, c - length / 2 * d - width / 2 * n])
        low = cam.project_undistorted(np.column_stack([foot, np.zeros(4)]))
        high = cam.project_undistorted(np.column_stack([foot, np.full(4, hgt)]))
        pts = np.vstack([low, high])
        pad = 4
        ox, oy = np.floor(pts.min(axis=0)) - pad
        cw, ch = (np.ceil(pts.max(axis=0)) + pad - (ox, oy)).astype(int) + 1
        to_canvas = np.array([[s, 0, (0.5 - ox) * s - 0.5], [0, s, (0.5 - oy) * s - 0.5], [0, 0, 1.0]])
        canvas = np.zeros((ch * s, cw * s, 3), np.uint8)
        alpha = np.zeros((ch * s, cw * s), np.uint8)
        # side faces the camera sees (outward normal toward the camera), shaded by direction
        for i in range(4):
            j = (i + 1) % 4
            mid = (foot[i] + foot[j]) / 2.0
            normal = mid - c
            if hgt <= 0 or np.dot(self._centre[:2] - mid, normal) <= 0:
                continue
            shade = 0.55 + 0.25 * (0.5 + 0.5 * float(np.dot(normal / np.linalg.norm(normal),
                                                           (0.6, -0.8))))
            colour = tuple(int(v * shade) for v in ROBOT_BODY_BGR)
            quad = apply_homography(to_canvas, np.array([low[i], low[j], high[j], high[i]]))
            q = np.round(quad * _ONE).astype(np.int32)
            cv2.fillConvexPoly(canvas, q, colour, cv2.LINE_AA, _SHIFT)
            cv2.fillConvexPoly(alpha, q, 255, cv2.LINE_AA, _SHIFT)
        # top plate: texture -> plate (a, b) -> arena (x, y) -> undistorted px -> canvas
        tex, pv = self._plate_texture(spec, style)
        plate_to_arena = np.array([[d[0], n[0], x], [d[1], n[1], y], [0, 0, 1.0]])
        m = to_canvas @ cam.plane_to_undistorted_px(hgt) @ plate_to_arena @ pv.px_to_plate_matrix()
        size = (cw * s, ch * s)
        top = cv2.warpPerspective(tex, m, size, flags=cv2.INTER_LINEAR,
                                  borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        top_a = cv2.warpPerspective(np.full(tex.shape[:2], 255, np.uint8), m, size,
                                    flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                                    borderValue=0)
        a = top_a[..., None].astype(np.float32) / 255.0
        canvas = (canvas * (1.0 - a) + top * a).astype(np.float32)
        alpha = np.maximum(alpha, top_a)
        if s > 1:
            canvas = cv2.resize(canvas, (cw, ch), interpolation=cv2.INTER_AREA)
            alpha = cv2.resize(alpha, (cw, ch), interpolation=cv2.INTER_AREA)
        # the raw pixels the car covers: the lens map of its (distorted) bounding box
        raw = cam.calibration.distort_points(pts)
        fw, fh = cam.image_size
        u0, v0 = (max(0, int(math.floor(v)) - pad) for v in raw.min(axis=0))
        u1, v1 = (min(lim, int(math.ceil(v)) + pad + 1) for v, lim in zip(raw.max(axis=0), (fw, fh)))
        if u1 <= u0 or v1 <= v0:
            return
        grid = self._undist[v0:v1, u0:u1]
        mx, my = grid[..., 0] - np.float32(ox), grid[..., 1] - np.float32(oy)
        car = cv2.remap(canvas, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                        borderValue=0)
        ca = cv2.remap(alpha, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                       borderValue=0)[..., None].astype(np.float32) / 255.0
        region = frame[v0:v1, u0:u1].astype(np.float32)
        out = region * (1.0 - ca) + car * ca
        if blur_sigma_px > 0:
            # blur the car like the floor (whose frame was blurred whole); a margin keeps the
            # patch edge from showing
            out = cv2.GaussianBlur(out, (0, 0), blur_sigma_px)
            e = pad - 1
            inner = out[e:out.shape[0] - e, e:out.shape[1] - e]
            frame[v0 + e:v1 - e, u0 + e:u1 - e] = np.clip(inner + 0.5, 0, 255).astype(np.uint8)
        else:
            frame[v0:v1, u0:u1] = np.clip(out + 0.5, 0, 255).astype(np.uint8)


def camera_effects(frame: np.ndarray, rng: np.random.Generator, *, light: float = 0.15,
                   white_balance: float = 0.05, jpeg_quality: int | None = 90) -> np.ndarray:
    """A real webcam's flaws on a rendered frame: uneven light (a smooth brightness ramp of
    +-``light`` across the frame, random direction), a white-balance shift (per-channel gain
    within +-``white_balance``) and JPEG compression (``jpeg_quality``; None: none)."""
    h, w = frame.shape[:2]
    a = rng.uniform(0, 2 * math.pi)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    ramp = ((xx / w - 0.5) * math.cos(a) + (yy / h - 0.5) * math.sin(a)) * 2.0 * light
    gain = 1.0 + rng.uniform(-white_balance, white_balance, 3).astype(np.float32)
    out = frame.astype(np.float32) * (1.0 + ramp)[..., None] * gain
    out = np.clip(out, 0, 255).astype(np.uint8)
    if jpeg_quality is not None:
        ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
        out = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    return out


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


# -- accuracy trials (tests and benchmarks/deploy_loop.py) ----------------------------------
def sample_camera(rng: np.random.Generator, image_size: tuple[int, int] = (1920, 1080), *,
                  height_mm: tuple[float, float] = (1900.0, 2900.0), max_tilt_deg: float = 15.0
                  ) -> SyntheticCamera:
    """A random overhead webcam: height and tilt (any direction) uniform in the ranges, the
    optical axis within 100 mm of the arena centre, barrel distortion k1 in [-0.32, -0.15],
    k2 in [0.03, 0.12], small tangential terms."""
    dist = (rng.uniform(-0.32, -0.15), rng.uniform(0.03, 0.12), rng.uniform(-1e-3, 1e-3),
            rng.uniform(-1e-3, 1e-3), 0.0)
    return SyntheticCamera.overhead(height_mm=float(rng.uniform(*height_mm)),
                                    tilt_deg=float(rng.uniform(0.0, max_tilt_deg)),
                                    tilt_toward_deg=float(rng.uniform(0.0, 360.0)),
                                    target_mm=(1000.0 + rng.uniform(-100, 100),
                                               600.0 + rng.uniform(-100, 100)),
                                    image_size=image_size, dist_coeffs=dist)


def sample_poses(rng: np.random.Generator, robot_ids, arena_w_mm: float = 2000.0,
                 arena_h_mm: float = 1200.0, *, edge_mm: float = 70.0, min_separation_mm: float = 170.0
                 ) -> dict[int, tuple[float, float, float]]:
    """Random car poses ``edge_mm`` or more inside the arena, centres ``min_separation_mm`` apart."""
    out: dict[int, tuple[float, float, float]] = {}
    for rid in robot_ids:
        for _ in range(1000):
            x = float(rng.uniform(edge_mm, arena_w_mm - edge_mm))
            y = float(rng.uniform(edge_mm, arena_h_mm - edge_mm))
            if all(math.hypot(x - p[0], y - p[1]) >= min_separation_mm for p in out.values()):
                out[rid] = (x, y, float(rng.uniform(-math.pi, math.pi)))
                break
        else:
            raise ValueError(f"no room for robot {rid} {min_separation_mm} mm from the others")
    return out


def sample_board_poses(rng: np.random.Generator, calibration: CameraCalibration, n: int = 12,
                       pattern_size: tuple[int, int] = (9, 6), square_mm: float = 40.0,
                       fill: float = 0.35) -> list[tuple[tuple, tuple]]:
    """``n`` chessboard poses (rvec, tvec [mm]) a calibration would be shot from with this
    camera: the board about ``fill`` of the image wide, its centre within the middle 60 % of the
    frame, tilted up to ~0.45 rad about each axis."""
    k = calibration.camera_matrix
    w, h = calibration.image_size
    cols, rows = pattern_size
    board_w = (cols + 1) * square_mm
    z = k[0, 0] * board_w / (fill * w)
    centre = np.array([(cols - 1) * square_mm / 2.0, (rows - 1) * square_mm / 2.0, 0.0])
    poses = []
    for _ in range(n):
        rvec = rng.uniform(-0.45, 0.45, 3) * (1.0, 1.0, 0.7)
        r = cv2.Rodrigues(rvec)[0]
        u, v = rng.uniform(0.2, 0.8) * w, rng.uniform(0.2, 0.8) * h
        dz = z * rng.uniform(0.85, 1.15)
        target = np.array([(u - k[0, 2]) / k[0, 0] * dz, (v - k[1, 2]) / k[1, 1] * dz, dz])
        tvec = target - r @ centre
        poses.append((tuple(float(x) for x in rvec), tuple(float(x) for x in tvec)))
    return poses
