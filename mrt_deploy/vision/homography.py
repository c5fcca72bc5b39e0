"""Floor-plane homography: undistorted camera pixels -> arena millimetres (thesis fig. 3.24).

Found from four reference points with known arena positions: the centres of four ArUco
markers (``from_markers``, ids and positions from the vision config) or four image points
given by hand (``from_points``, default: the arena corners top-left, top-right, bottom-right,
bottom-left). Saved as JSON:

    {"format": "mrt-arena-homography", "version": 1, "image_size": [w, h],
     "matrix_px_to_mm": [[...], [...], [...]], "image_points_px": [...], "arena_points_mm": [...]}

``ArenaHomography.camera_pose`` recovers where the camera is (``cv2.solvePnP`` on the same
reference points with the calibration's intrinsics): the detector needs its position to correct
the parallax of marks above the floor (``TopView.to_height``).

``TopViewWarper`` turns a raw frame into the rectified top view in one ``cv2.remap``
(undistortion and homography folded into one lookup table, built once); ``warp_window`` warps
only a rectangle of it (the hardware loop's per-frame robot search).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from mrt_deploy.vision.calibration import CameraCalibration
from mrt_deploy.vision.config import VisionConfig
from mrt_deploy.vision.geometry import TopView, apply_homography
from mrt_deploy.vision.markers import detect_markers, make_detector, marker_center

FORMAT = "mrt-arena-homography"


class HomographyError(ValueError):
    """Reference points missing/degenerate or a homography file unusable; says how to fix it."""


@dataclass(frozen=True)
class CameraPose:
    """Where the camera is: ``rvec``/``tvec`` map arena points (x, y, z; z into the floor) to
    camera coordinates (OpenCV); ``position_mm`` = (x, y, height above the floor) of the optical
    centre; ``rms_px``: reprojection error of the reference points under the fitted pose (a
    large value means the points and the calibration do not belong to one camera)."""

    rvec: np.ndarray
    tvec: np.ndarray
    position_mm: tuple[float, float, float]
    rms_px: float


def arena_corners_mm(w_mm: float, h_mm: float) -> np.ndarray:
    """Top-left, top-right, bottom-right, bottom-left corners of the arena [mm]."""
    return np.array([[0.0, 0.0], [w_mm, 0.0], [w_mm, h_mm], [0.0, h_mm]])


@dataclass
class ArenaHomography:
    matrix_px_to_mm: np.ndarray  # (3, 3): undistorted px -> arena mm
    image_size: tuple[int, int]  # (width, height) of the camera frames [px]
    image_points_px: np.ndarray | None = None  # (4, 2) undistorted px used to fit it
    arena_points_mm: np.ndarray | None = None  # (4, 2) arena mm used to fit it

    @classmethod
    def from_points(cls, image_points_px, arena_points_mm, image_size: tuple[int, int]
                    ) -> ArenaHomography:
        """Fit from >= 4 correspondences (undistorted px, arena mm)."""
        src = np.asarray(image_points_px, dtype=np.float64).reshape(-1, 2)
        dst = np.asarray(arena_points_mm, dtype=np.float64).reshape(-1, 2)
        if len(src) < 4 or len(src) != len(dst):
            raise HomographyError(f"need at least 4 matching point pairs, got {len(src)} image "
                                  f"and {len(dst)} arena points")
        # Degenerate layouts (three collinear points) make the fit meaningless.
        if abs(cv2.contourArea(src[:4].astype(np.float32))) < 100.0:
            raise HomographyError(f"image points {src.tolist()} are (nearly) collinear or "
                                  "repeated; give four points spanning the arena")
        matrix, _ = cv2.findHomography(src, dst, 0)
        if matrix is None or not np.all(np.isfinite(matrix)):
            raise HomographyError(f"no homography fits image points {src.tolist()}")
        return cls(matrix, (int(image_size[0]), int(image_size[1])), src, dst)

    @classmethod
    def from_markers(cls, frame: np.ndarray, calibration: CameraCalibration,
                     config: VisionConfig) -> ArenaHomography:
        """Find the four corner markers (config ``aruco``) in a raw frame and fit."""
        calibration.check_frame(frame)
        found = detect_markers(make_detector(config.aruco_dictionary), frame)
        missing = [i for i in config.corner_ids if i not in found]
        if missing:
            raise HomographyError(
                f"corner marker(s) {missing} of {list(config.corner_ids)} "
                f"({config.aruco_dictionary}) not found; found ids {sorted(found)}. Make all four "
                "corner markers visible and well lit, or give --points instead")
        # Centres as the diagonals' intersection of the undistorted corners (exact under
        # perspective; the raw corners' diagonals are bent by the lens).
        centers = np.array([marker_center(calibration.undistort_points(found[i]))
                            for i in config.corner_ids])
        h, w = frame.shape[:2]
        return cls.from_points(centers, np.array(config.corner_centers_mm), (w, h))

    def reference_points(self) -> tuple[np.ndarray, np.ndarray]:
        """(undistorted px, arena mm) of the points the homography was fitted to; a file without
        them gives four image points a quarter in from the frame's corners and their arena
        positions under its matrix."""
        if self.image_points_px is not None and self.arena_points_mm is not None:
            return (np.asarray(self.image_points_px, np.float64).reshape(-1, 2),
                    np.asarray(self.arena_points_mm, np.float64).reshape(-1, 2))
        w, h = self.image_size
        px = np.array([[0.25 * w, 0.25 * h], [0.75 * w, 0.25 * h], [0.75 * w, 0.75 * h],
                       [0.25 * w, 0.75 * h]])
        return px, self.to_mm(px)

    def camera_pose(self, calibration: CameraCalibration) -> CameraPose:
        """Camera extrinsics from the reference points and the intrinsics (``cv2.solvePnP``:
        IPPE for the planar points, then Levenberg-Marquardt refinement).

        World frame: arena x right, y down, z = x cross y (into the floor); the camera centre
        ``position_mm`` has the height above the floor as its third value (positive).
        Raises HomographyError when no camera above the floor fits (points in mirrored order)."""
        image_px, arena_mm = self.reference_points()
        obj = np.column_stack([arena_mm, np.zeros(len(arena_mm))]).astype(np.float64)
        img = image_px.astype(np.float64).reshape(-1, 1, 2)
        k = np.asarray(calibration.camera_matrix, np.float64)
        ok, rvec, tvec = cv2.solvePnP(obj, img, k, None, flags=cv2.SOLVEPNP_IPPE)
        if not ok:
            raise HomographyError(f"no camera pose fits the reference points {image_px.tolist()}")
        rvec, tvec = cv2.solvePnPRefineLM(obj, img, k, None, rvec, tvec)
        r, _ = cv2.Rodrigues(rvec)
        centre = (-r.T @ tvec).ravel()
        proj, _ = cv2.projectPoints(obj, rvec, tvec, k, None)
        rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - image_px) ** 2, axis=1))))
        if not centre[2] < 0:
            raise HomographyError(
                f"the camera pose fitted to the reference points lies below the floor "
                f"({-centre[2]:.0f} mm); the image points are in mirrored order (give them as "
                "top-left, top-right, bottom-right, bottom-left)")
        return CameraPose(rvec.ravel(), tvec.ravel(), (float(centre[0]), float(centre[1]),
                                                        float(-centre[2])), rms)

    def to_mm(self, undistorted_px) -> np.ndarray:
        return apply_homography(self.matrix_px_to_mm, undistorted_px)

    def to_px(self, points_mm) -> np.ndarray:
        return apply_homography(np.linalg.inv(self.matrix_px_to_mm), points_mm)

    # -- files ----------------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        data = {"format": FORMAT, "version": 1, "image_size": list(self.image_size),
                "matrix_px_to_mm": self.matrix_px_to_mm.tolist()}
        if self.image_points_px is not None:
            data["image_points_px"] = np.asarray(self.image_points_px).tolist()
            data["arena_points_mm"] = np.asarray(self.arena_points_mm).tolist()
        path.write_text(json.dumps(data, indent=2))
        return path

    @classmethod
    def load(cls, path: str | Path) -> ArenaHomography:
        path = Path(path)
        if not path.is_file():
            raise HomographyError(f"homography file {path} does not exist; create it with "
                                  "`mrt-deploy homography FRAME --out FILE`")
        try:
            raw = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            raise HomographyError(f"homography file {path} is not valid JSON ({err}); recreate "
                                  "it with `mrt-deploy homography`") from err
        if not isinstance(raw, dict) or raw.get("format") != FORMAT:
            raise HomographyError(f"{path} is not a homography file (expected \"format\": "
                                  f"\"{FORMAT}\"); recreate it with `mrt-deploy homography`")
        try:
            m = np.array(raw["matrix_px_to_mm"], dtype=np.float64)
            w, h = (int(v) for v in raw["image_size"])
        except (KeyError, TypeError, ValueError) as err:
            raise HomographyError(f"homography file {path} lacks or garbles field {err}; needs "
                                  "matrix_px_to_mm (3x3) and image_size [w, h]") from err
        if m.shape != (3, 3) or not np.all(np.isfinite(m)) or abs(np.linalg.det(m)) < 1e-12:
            raise HomographyError(f"homography file {path}: matrix_px_to_mm must be a finite, "
                                  "invertible 3x3 matrix")
        pts = raw.get("image_points_px")
        arena = raw.get("arena_points_mm")
        return cls(m, (w, h), None if pts is None else np.array(pts),
                   None if arena is None else np.array(arena))


class TopViewWarper:
    """Raw camera frame -> rectified top view (``TopView`` geometry) with one remap."""

    def __init__(self, calibration: CameraCalibration, homography: ArenaHomography,
                 view: TopView):
        if tuple(calibration.image_size) != tuple(homography.image_size):
            raise HomographyError(
                f"calibration is for {calibration.image_size} px frames but the homography for "
                f"{homography.image_size}; redo the homography with this calibration")
        self.calibration = calibration
        self.homography = homography
        self.view = view
        w, h = view.size_px
        uu, vv = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        mm = view.px_to_mm(np.stack([uu.ravel(), vv.ravel()], axis=1))
        raw = calibration.distort_points(homography.to_px(mm))
        map_x = raw[:, 0].reshape(h, w).astype(np.float32)
        map_y = raw[:, 1].reshape(h, w).astype(np.float32)
        self._map1, self._map2 = cv2.convertMaps(map_x, map_y, cv2.CV_16SC2)

    def warp(self, frame: np.ndarray, interpolation: int = cv2.INTER_LINEAR) -> np.ndarray:
        """The whole top view (``interpolation``: cv2.INTER_NEAREST for a coarse search)."""
        self.calibration.check_frame(frame)
        return cv2.remap(frame, self._map1, self._map2, interpolation,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    def warp_window(self, frame: np.ndarray, u0: int, v0: int, u1: int, v1: int) -> np.ndarray:
        """Top-view pixels [v0:v1, u0:u1] only: the same lookup table, sliced, so every pixel
        equals the one ``warp`` gives (the per-frame robot search warps a few such windows)."""
        self.calibration.check_frame(frame)
        return cv2.remap(frame, self._map1[v0:v1, u0:u1], self._map2[v0:v1, u0:u1],
                         cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    def raw_px_to_mm(self, raw_px) -> np.ndarray:
        """Raw (distorted) frame pixels -> arena mm."""
        return self.homography.to_mm(self.calibration.undistort_points(raw_px))
