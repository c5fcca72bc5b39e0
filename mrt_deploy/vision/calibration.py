"""Camera intrinsics and lens distortion from chessboard views (thesis section 3.5, fig. 3.23).

``calibrate_camera`` runs ``cv2.findChessboardCorners`` + ``cv2.cornerSubPix`` on each view and
``cv2.calibrateCamera`` on all of them; corners are refined on the full-resolution image and
checked against their neighbours, views whose reprojection error stands out are dropped, and a
calibration above an rms bound is refused unless forced. The result saves to / loads from JSON (no pickle):

    {"format": "mrt-camera-calibration", "version": 1, "image_size": [w, h],
     "camera_matrix": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], "dist_coeffs": [k1, k2, p1, p2, k3],
     "rms_px": 0.2, "views": 12, "pattern_size": [9, 6], "square_mm": 25.0,
     "view_rms_px": {"a.png": 0.18, ...}, "dropped_views_rms_px": {}, "views_without_board": []}

Undistorted images keep the original camera matrix, so undistorted pixel coordinates are
``K @ normalised ray``; the homography (homography.py) is defined on those coordinates.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
FORMAT = "mrt-camera-calibration"


class CalibrationError(ValueError):
    """Calibration input or file is unusable; the message says which and how to fix it."""


@dataclass
class CameraCalibration:
    camera_matrix: np.ndarray  # (3, 3) [px]
    dist_coeffs: np.ndarray  # (N,) OpenCV order k1, k2, p1, p2[, k3, ...]
    image_size: tuple[int, int]  # (width, height) [px]
    rms_px: float = float("nan")
    views: int = 0
    pattern_size: tuple[int, int] = (0, 0)
    square_mm: float = 0.0
    _maps: tuple | None = field(default=None, repr=False, compare=False)
    report: CalibrationReport | None = field(default=None, repr=False, compare=False)

    @classmethod
    def ideal(cls, image_size: tuple[int, int], focal_px: float | None = None) -> CameraCalibration:
        """A distortion-free pinhole camera (use when no calibration is available)."""
        w, h = image_size
        f = float(focal_px if focal_px is not None else max(w, h))
        k = np.array([[f, 0, (w - 1) / 2.0], [0, f, (h - 1) / 2.0], [0, 0, 1.0]])
        return cls(k, np.zeros(5), (int(w), int(h)))

    # -- points and images ----------------------------------------------------------------
    def check_frame(self, image: np.ndarray, what: str = "frame") -> None:
        h, w = image.shape[:2]
        if (w, h) != tuple(self.image_size):
            raise CalibrationError(f"{what} is {w}x{h} px but the camera calibration was made at "
                                   f"{self.image_size[0]}x{self.image_size[1]} px; recalibrate "
                                   "or capture at the calibrated resolution")

    def undistort_points(self, points_px) -> np.ndarray:
        """Raw (distorted) pixel coordinates -> undistorted pixel coordinates, (N, 2)."""
        p = np.asarray(points_px, dtype=np.float64).reshape(-1, 1, 2)
        if not np.any(self.dist_coeffs):
            return p.reshape(-1, 2).copy()
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)
        out = cv2.undistortPoints(p, self.camera_matrix, self.dist_coeffs,
                                  P=self.camera_matrix, criteria=criteria)
        return out.reshape(-1, 2)

    def distort_points(self, points_px) -> np.ndarray:
        """Undistorted pixel coordinates -> raw (distorted) pixel coordinates, (N, 2).

        OpenCV's model (as ``cv2.projectPoints``); written out in numpy for up to 8
        coefficients because it runs on every top-view pixel once per set-up."""
        p = np.asarray(points_px, dtype=np.float64).reshape(-1, 2)
        k = self.camera_matrix
        x = (p[:, 0] - k[0, 2]) / k[0, 0]
        y = (p[:, 1] - k[1, 2]) / k[1, 1]
        d = np.zeros(8)
        coeffs = np.asarray(self.dist_coeffs, dtype=np.float64).ravel()
        if coeffs.size > 8:
            rays = np.stack([x, y, np.ones_like(x)], axis=1).reshape(-1, 1, 3)
            out, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), k, coeffs)
            return out.reshape(-1, 2)
        d[:coeffs.size] = coeffs
        k1, k2, p1, p2, k3, k4, k5, k6 = d
        r2 = x * x + y * y
        radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        return np.stack([xd * k[0, 0] + k[0, 2], yd * k[1, 1] + k[1, 2]], axis=1)

    def undistort(self, image: np.ndarray) -> np.ndarray:
        """Undistorted copy of a raw frame (same size and camera matrix)."""
        self.check_frame(image)
        if self._maps is None:
            self._maps = cv2.initUndistortRectifyMap(
                self.camera_matrix, self.dist_coeffs, None, self.camera_matrix,
                tuple(self.image_size), cv2.CV_16SC2)
        return cv2.remap(image, self._maps[0], self._maps[1], cv2.INTER_LINEAR)

    # -- files ----------------------------------------------------------------------------
    def to_json(self) -> dict:
        return {
            "format": FORMAT, "version": 1, "image_size": list(self.image_size),
            "camera_matrix": self.camera_matrix.tolist(),
            "dist_coeffs": np.asarray(self.dist_coeffs).ravel().tolist(),
            "rms_px": float(self.rms_px), "views": int(self.views),
            "pattern_size": list(self.pattern_size), "square_mm": float(self.square_mm),
            **({} if self.report is None else {
                "view_rms_px": self.report.view_rms_px, "dropped_views_rms_px": self.report.dropped,
                "views_without_board": self.report.not_found}),
        }

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_json(), indent=2))
        return path

    @classmethod
    def load(cls, path: str | Path) -> CameraCalibration:
        path = Path(path)
        if not path.is_file():
            raise CalibrationError(f"camera calibration {path} does not exist; create it with "
                                   "`mrt-deploy calibrate IMAGE_FOLDER --out FILE`")
        try:
            raw = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            raise CalibrationError(f"camera calibration {path} is not valid JSON ({err}); "
                                   "recreate it with `mrt-deploy calibrate`") from err
        if not isinstance(raw, dict) or raw.get("format") != FORMAT:
            raise CalibrationError(f"{path} is not a camera calibration file (expected "
                                   f"\"format\": \"{FORMAT}\"); recreate it with "
                                   "`mrt-deploy calibrate`")
        try:
            k = np.array(raw["camera_matrix"], dtype=np.float64)
            d = np.array(raw["dist_coeffs"], dtype=np.float64).ravel()
            w, h = (int(v) for v in raw["image_size"])
            extra = (float(raw.get("rms_px", float("nan"))), int(raw.get("views", 0)),
                     tuple(int(v) for v in raw.get("pattern_size", (0, 0))),
                     float(raw.get("square_mm", 0.0)))
        except (KeyError, TypeError, ValueError, OverflowError) as err:
            raise CalibrationError(f"camera calibration {path} lacks or garbles field {err}; "
                                   "needs camera_matrix (3x3), dist_coeffs, image_size [w, h] (and "
                                   "numbers for rms_px, views, pattern_size, square_mm)") from err
        if k.shape != (3, 3) or d.size not in (4, 5, 8, 12, 14) or w <= 0 or h <= 0:
            raise CalibrationError(f"camera calibration {path}: camera_matrix must be 3x3, "
                                   "dist_coeffs 4/5/8/12/14 numbers, image_size positive; got "
                                   f"{k.shape}, {d.size}, {(w, h)}")
        if not (np.all(np.isfinite(k)) and np.all(np.isfinite(d))):
            raise CalibrationError(f"camera calibration {path} contains non-finite numbers")
        return cls(k, d, (w, h), *extra)


MAX_RMS_PX = 0.5  # default bound on a calibration's rms reprojection error [px]
OUTLIER_VIEW_FACTOR = 3.0  # a view whose rms is this many times the median is dropped ...
OUTLIER_VIEW_MIN_PX = 0.3  # ... when it is also above this [px]


def _subpix(gray: np.ndarray, corners: np.ndarray, half_window: int) -> np.ndarray:
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)
    c = np.ascontiguousarray(corners, np.float32).reshape(-1, 1, 2)
    return cv2.cornerSubPix(gray, c, (half_window, half_window), (-1, -1), criteria).reshape(-1, 2)


def _neighbour_predictions(corners: np.ndarray, pattern_size: tuple[int, int]) -> np.ndarray:
    """Each inner corner where the homography of its neighbours (within two squares, itself
    left out) puts it: a corner far from it was refined onto the wrong saddle. (By hand: OpenCV
    checks no single corner against the grid.)"""
    cols, rows = pattern_size
    grid = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2).astype(np.float64)
    pred = np.empty_like(corners)
    for k, (i, j) in enumerate(grid):
        near = (np.abs(grid[:, 0] - i) <= 2) & (np.abs(grid[:, 1] - j) <= 2)
        near[k] = False
        h, _ = cv2.findHomography(grid[near], corners[near], 0)
        if h is None:
            pred[k] = corners[k]
            continue
        q = h @ np.array([i, j, 1.0])
        pred[k] = q[:2] / q[2]
    return pred


def find_chessboard(image: np.ndarray, pattern_size: tuple[int, int],
                    search_width_px: int = 960) -> np.ndarray | None:
    """Inner corners (N, 2) px refined to sub-pixel at full resolution, or None when the board
    is not found (or a corner cannot be placed consistently with its neighbours).

    The board is searched for in a copy scaled down to ``search_width_px`` (the search is slow
    on 1080p frames). Its corners, scaled up, are refined with ``cv2.cornerSubPix`` on the full
    image with a window of a third of the median square size (not the downscale's few pixels, so
    a corner the small image put a few pixels off is pulled back); while a corner is more than
    max(1.5 px, 5 % of a square) from where its neighbours put it, the worst is moved there and
    refined again, and the view is refused when a few such moves do not settle it."""
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    scale = min(1.0, search_width_px / float(gray.shape[1]))
    small = gray if scale == 1.0 else cv2.resize(gray, None, fx=scale, fy=scale,
                                                 interpolation=cv2.INTER_AREA)
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_FAST_CHECK
    found, corners = cv2.findChessboardCorners(small, tuple(pattern_size), flags=flags)
    if not found:
        return None
    corners = np.asarray(corners, np.float64).reshape(-1, 2)
    if scale != 1.0:
        # Pixel centres: full-res coordinate = (small + 0.5) / scale - 0.5.
        corners = (corners + 0.5) / scale - 0.5
    cols, rows = pattern_size
    grid = corners.reshape(rows, cols, 2)
    steps = np.concatenate([np.linalg.norm(np.diff(grid, axis=a), axis=2).ravel()
                            for a in (0, 1) if grid.shape[a] > 1])
    square_px = float(np.median(steps)) if steps.size else 10.0  # a stray corner: not the min
    half = int(np.clip(square_px / 3.0, 3, 25))
    refined = _subpix(gray, corners, half)
    tol = max(1.5, 0.05 * square_px)
    for _ in range(max(3, len(refined) // 10)):
        pred = _neighbour_predictions(refined.astype(np.float64), pattern_size)
        off = np.linalg.norm(refined - pred, axis=1)
        worst = int(np.argmax(off))
        if off[worst] <= tol:
            return refined.astype(np.float64)
        # the worst corner also spoils its neighbours' predictions: move it alone, then recheck
        refined[worst] = _subpix(gray, pred[worst:worst + 1], half)[0]
    return None


@dataclass
class CalibrationReport:
    """Per-view figures of ``calibrate_camera``: rms reprojection error of every view used
    [px] (name -> rms), views dropped as outliers (name -> rms when dropped), views where the
    board was not found."""

    view_rms_px: dict[str, float]
    dropped: dict[str, float]
    not_found: list[str]


def _view_errors(object_points, image_points, k, d, rvecs, tvecs) -> list[float]:
    out = []
    for obj, img, r, t in zip(object_points, image_points, rvecs, tvecs):
        proj, _ = cv2.projectPoints(obj, r, t, k, d)
        out.append(float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img.reshape(-1, 2)) ** 2,
                                                axis=1)))))
    return out


def calibrate_camera(images: Iterable[np.ndarray], pattern_size: tuple[int, int] = (9, 6),
                     square_mm: float = 25.0, names: Sequence[str] | None = None,
                     min_views: int = 5, max_rms_px: float = MAX_RMS_PX, force: bool = False
                     ) -> CameraCalibration:
    """Intrinsics + distortion from chessboard views.

    ``pattern_size`` is the number of *inner* corners (columns, rows); ``square_mm`` the side
    of one square. Views where the board is not found are skipped; fewer than ``min_views``
    usable views raise CalibrationError listing the ones that failed. After
    ``cv2.calibrateCamera`` each view's rms reprojection error is computed
    (``cv2.projectPoints``); the worst view is dropped while it is above both
    ``OUTLIER_VIEW_FACTOR`` x the median and ``OUTLIER_VIEW_MIN_PX`` (and ``min_views`` remain),
    and the camera is calibrated again without it. A result whose rms is above ``max_rms_px``
    raises CalibrationError naming the worst views, unless ``force``. The result's ``report``
    holds the per-view figures.
    """
    if square_mm <= 0:
        raise CalibrationError(f"square_mm must be > 0, got {square_mm}")
    if not max_rms_px > 0:
        raise CalibrationError(f"max_rms_px must be > 0, got {max_rms_px}")
    cols, rows = pattern_size
    board = np.zeros((cols * rows, 3), np.float32)
    board[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square_mm
    object_points, image_points, used, failed = [], [], [], []
    size: tuple[int, int] | None = None
    for i, image in enumerate(images):
        name = names[i] if names is not None else f"image {i}"
        h, w = image.shape[:2]
        if size is None:
            size = (w, h)
        elif size != (w, h):
            raise CalibrationError(f"{name} is {w}x{h} px but earlier views are "
                                   f"{size[0]}x{size[1]}; use one camera resolution")
        corners = find_chessboard(image, pattern_size)
        if corners is None:
            failed.append(name)
            continue
        object_points.append(board)
        image_points.append(corners.astype(np.float32).reshape(-1, 1, 2))
        used.append(name)
    if size is None:
        raise CalibrationError("no calibration images given")
    if len(image_points) < min_views:
        raise CalibrationError(
            f"chessboard with {cols}x{rows} inner corners found in only {len(image_points)} "
            f"view(s), need {min_views}; not found in: {', '.join(failed) or '-'}. Check "
            "--pattern (inner corners, columns x rows) and take sharper, fully visible views")
    dropped: dict[str, float] = {}
    while True:
        rms, k, d, rvecs, tvecs = cv2.calibrateCamera(object_points, image_points, size, None,
                                                      None)
        errors = _view_errors(object_points, image_points, k, d, rvecs, tvecs)
        worst = int(np.argmax(errors))
        median = float(np.median(errors))
        if (len(errors) > min_views and errors[worst] > OUTLIER_VIEW_FACTOR * median
                and errors[worst] > OUTLIER_VIEW_MIN_PX):
            dropped[used[worst]] = errors[worst]
            for seq in (object_points, image_points, used):
                del seq[worst]
            continue
        break
    report = CalibrationReport(dict(zip(used, errors)), dropped, failed)
    if rms > max_rms_px and not force:
        ranked = sorted(report.view_rms_px.items(), key=lambda kv: -kv[1])[:3]
        raise CalibrationError(
            f"calibration rms reprojection error {rms:.3f} px is above the bound {max_rms_px:g} "
            f"px (worst views: {', '.join(f'{n} {e:.2f} px' for n, e in ranked)}; dropped as "
            f"outliers: {', '.join(dropped) or '-'}). Retake blurred or moving views, check "
            "--square-mm and that the board is flat, or pass force to keep it")
    calib = CameraCalibration(np.asarray(k), np.asarray(d).ravel(), size, float(rms),
                              len(image_points), (cols, rows), float(square_mm))
    calib.report = report
    return calib


def calibrate_from_folder(folder: str | Path, pattern_size: tuple[int, int] = (9, 6),
                          square_mm: float = 25.0, max_rms_px: float = MAX_RMS_PX,
                          force: bool = False) -> CameraCalibration:
    """``calibrate_camera`` over every image file in ``folder`` (sorted by name)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise CalibrationError(f"calibration image folder {folder} does not exist")
    paths = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not paths:
        raise CalibrationError(f"no images ({', '.join(IMAGE_SUFFIXES)}) in {folder}")
    images = []
    for p in paths:
        img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise CalibrationError(f"cannot read image {p}; is it a valid image file?")
        images.append(img)
    return calibrate_camera(images, pattern_size, square_mm, names=[p.name for p in paths],
                            max_rms_px=max_rms_px, force=force)
