"""Camera intrinsics and lens distortion from chessboard views (thesis section 3.5, fig. 3.23).

``calibrate_camera`` runs ``cv2.findChessboardCorners`` + ``cv2.cornerSubPix`` on each view and
``cv2.calibrateCamera`` on all of them. The result saves to / loads from JSON (no pickle):

    {"format": "mrt-camera-calibration", "version": 1, "image_size": [w, h],
     "camera_matrix": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], "dist_coeffs": [k1, k2, p1, p2, k3],
     "rms_px": 0.2, "views": 12, "pattern_size": [9, 6], "square_mm": 25.0}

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


def find_chessboard(image: np.ndarray, pattern_size: tuple[int, int],
                    search_width_px: int = 960) -> np.ndarray | None:
    """Inner corners (N, 2) px refined to sub-pixel, or None when the board is not found.

    The board is searched for in a copy scaled down to ``search_width_px`` (the search is
    slow on 1080p frames), then the corners are refined on the full-resolution image."""
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    scale = min(1.0, search_width_px / float(gray.shape[1]))
    small = gray if scale == 1.0 else cv2.resize(gray, None, fx=scale, fy=scale,
                                                 interpolation=cv2.INTER_AREA)
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_FAST_CHECK
    found, corners = cv2.findChessboardCorners(small, tuple(pattern_size), flags=flags)
    if not found:
        return None
    if scale != 1.0:
        # Pixel centres: full-res coordinate = (small + 0.5) / scale - 0.5.
        corners = ((corners + 0.5) / scale - 0.5).astype(np.float32)
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-3)
    win = max(5, int(round(2.5 / scale)))
    corners = cv2.cornerSubPix(gray, corners, (win, win), (-1, -1), criteria)
    return corners.reshape(-1, 2).astype(np.float64)


def calibrate_camera(images: Iterable[np.ndarray], pattern_size: tuple[int, int] = (9, 6),
                     square_mm: float = 25.0, names: Sequence[str] | None = None,
                     min_views: int = 5) -> CameraCalibration:
    """Intrinsics + distortion from chessboard views.

    ``pattern_size`` is the number of *inner* corners (columns, rows); ``square_mm`` the side
    of one square. Views where the board is not found are skipped; fewer than ``min_views``
    usable views raise CalibrationError listing the ones that failed.
    """
    if square_mm <= 0:
        raise CalibrationError(f"square_mm must be > 0, got {square_mm}")
    cols, rows = pattern_size
    board = np.zeros((cols * rows, 3), np.float32)
    board[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square_mm
    object_points, image_points, failed = [], [], []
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
    if size is None:
        raise CalibrationError("no calibration images given")
    if len(image_points) < min_views:
        raise CalibrationError(
            f"chessboard with {cols}x{rows} inner corners found in only {len(image_points)} "
            f"view(s), need {min_views}; not found in: {', '.join(failed) or '-'}. Check "
            "--pattern (inner corners, columns x rows) and take sharper, fully visible views")
    rms, k, d, _rvecs, _tvecs = cv2.calibrateCamera(object_points, image_points, size, None, None)
    return CameraCalibration(np.asarray(k), np.asarray(d).ravel(), size, float(rms),
                             len(image_points), (cols, rows), float(square_mm))


def calibrate_from_folder(folder: str | Path, pattern_size: tuple[int, int] = (9, 6),
                          square_mm: float = 25.0) -> CameraCalibration:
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
    return calibrate_camera(images, pattern_size, square_mm, names=[p.name for p in paths])
