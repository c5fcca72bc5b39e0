"""Helpers shared by the vision test files (test_deploy_vision*.py, test_deploy_cli.py); their
`config` fixture is in conftest.py."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from mrt_deploy.vision import CameraCalibration, ChessboardRenderer

# (rvec, tvec [mm]) of the six views `write_chessboard_views` writes
BOARD_POSES = [((0.3, 0.1, 0.0), (-150, -100, 600)), ((-0.3, 0.2, 0.1), (-200, -150, 650)),
               ((0.1, -0.3, -0.1), (-100, -50, 550)), ((0.35, 0.3, 0.2), (-250, -60, 700)),
               ((-0.2, -0.3, -0.2), (-80, -160, 600)), ((0.0, 0.0, 0.3), (-150, -120, 520))]


def angle_error_deg(a: float, b: float) -> float:
    """|a - b| [deg] for angles a, b [rad], wrapped: 0 to 180."""
    return abs(math.degrees((a - b + math.pi) % (2 * math.pi) - math.pi))


def write_chessboard_views(folder: Path) -> CameraCalibration:
    """Six views `view0.png` ... `view5.png` of a 7x5 chessboard with 50 mm squares, written into
    `folder` (made here), as a 640 x 480 camera (focal 500 px, barrel distortion) sees them;
    returns that camera's true calibration."""
    k = np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]])
    truth = CameraCalibration(k, np.array([-0.2, 0.05, 0, 0, 0]), (640, 480))
    render = ChessboardRenderer(truth, (7, 5), 50.0, supersample=1)
    folder.mkdir()
    rng = np.random.default_rng(0)
    for i, (r, t) in enumerate(BOARD_POSES):
        cv2.imwrite(str(folder / f"view{i}.png"), render.render(r, t, rng=rng))
    return truth
