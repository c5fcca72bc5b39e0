"""ArUco markers (``cv2.aruco.ArucoDetector``, OpenCV >= 4.7 API): detection and geometry."""

from __future__ import annotations

import cv2
import numpy as np


def aruco_dictionary(name: str) -> cv2.aruco.Dictionary:
    """``cv2.aruco.getPredefinedDictionary`` by name, e.g. ``"DICT_4X4_50"``."""
    from mrt_deploy.vision.config import ConfigError

    value = getattr(cv2.aruco, name, None) if str(name).startswith("DICT_") else None
    if not isinstance(value, int):
        names = sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_"))
        raise ConfigError(f"unknown ArUco dictionary {name!r}; use one of {', '.join(names)}")
    return cv2.aruco.getPredefinedDictionary(value)


def make_detector(dictionary_name: str) -> cv2.aruco.ArucoDetector:
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    return cv2.aruco.ArucoDetector(aruco_dictionary(dictionary_name), params)


def detect_markers(detector: cv2.aruco.ArucoDetector, image: np.ndarray) -> dict[int, np.ndarray]:
    """``{marker_id: corners (4, 2) px}``, corners in the marker's own order: top-left,
    top-right, bottom-right, bottom-left. A duplicated id keeps its first detection."""
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    corners, ids, _rejected = detector.detectMarkers(gray)
    found: dict[int, np.ndarray] = {}
    if ids is None:
        return found
    for marker_id, c in zip(ids.ravel().tolist(), corners):
        found.setdefault(int(marker_id), np.asarray(c, dtype=np.float64).reshape(4, 2))
    return found


def marker_center(corners: np.ndarray) -> np.ndarray:
    """Intersection of the diagonals: the projected centre, exact under perspective."""
    p0, p1, p2, p3 = np.asarray(corners, dtype=np.float64).reshape(4, 2)
    d1, d2 = p2 - p0, p3 - p1
    a = np.array([d1, -d2]).T
    try:
        t = np.linalg.solve(a, p1 - p0)[0]
    except np.linalg.LinAlgError:
        return (p0 + p1 + p2 + p3) / 4.0
    return p0 + t * d1


def marker_heading(corners: np.ndarray) -> float:
    """Direction [rad] from the bottom edge midpoint to the top edge midpoint (image axes:
    x right, y down, angle from +x toward +y): where the printed top side points."""
    p0, p1, p2, p3 = np.asarray(corners, dtype=np.float64).reshape(4, 2)
    d = (p0 + p1) / 2.0 - (p3 + p2) / 2.0
    return float(np.arctan2(d[1], d[0]))
