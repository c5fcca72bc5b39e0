"""Camera side of the deployment: calibration, homography, detection, synthetic frames.

Pipeline (thesis section 3.5): raw webcam frame -> undistort (``CameraCalibration``) ->
floor homography to a top view (``ArenaHomography``, ``TopViewWarper``) -> HSV-range or ArUco
detection of robots, HSV detection of obstacles -> 24 x 40 occupancy grid (``Detector``). The
robots' marks lie ``mark_height_mm`` above the floor: the detector moves them there from where
their rays meet the floor, with the camera position ``ArenaHomography.camera_pose`` recovers
(``TopView.to_height``). ``SceneRenderer`` draws frames with the cars as boxes and their marks at
that height, for the tests and the SIL twin.
"""

from mrt_deploy.vision.calibration import (
    CalibrationError,
    CalibrationReport,
    CameraCalibration,
    calibrate_camera,
    calibrate_from_folder,
    find_chessboard,
)
from mrt_deploy.vision.config import (
    DEFAULT_CONFIG_PATH,
    ConfigError,
    HsvRange,
    RobotSpec,
    VisionConfig,
    load_config,
)
from mrt_deploy.vision.detect import (
    FREE,
    OBSTACLE,
    Detections,
    Detector,
    Rect,
    RobotPose,
    annotate,
    assign_pairs,
    detect_obstacles,
    detect_robots_hsv,
    estimate_mark_height,
    find_blobs,
    hsv_mask,
    occupancy_grid,
    pair_candidates,
    robot_poses_from_markers,
    tune,
    view_for,
)
from mrt_deploy.vision.geometry import TopView, apply_homography
from mrt_deploy.vision.homography import (
    ArenaHomography,
    CameraPose,
    HomographyError,
    TopViewWarper,
    arena_corners_mm,
)
from mrt_deploy.vision.synthetic import (
    CameraRenderer,
    ChessboardRenderer,
    SceneRenderer,
    SyntheticCamera,
    camera_effects,
    render_chessboard_view,
    render_top_view,
    warp_to_camera,
)

__all__ = [
    "DEFAULT_CONFIG_PATH", "FREE", "OBSTACLE", "ArenaHomography", "CalibrationError",
    "CalibrationReport",
    "CameraCalibration", "CameraPose", "CameraRenderer", "SceneRenderer", "assign_pairs",
    "camera_effects", "estimate_mark_height", "pair_candidates", "ChessboardRenderer", "ConfigError", "Detections", "Detector",
    "HomographyError", "HsvRange", "Rect", "RobotPose", "RobotSpec", "SyntheticCamera",
    "TopView", "TopViewWarper", "VisionConfig", "annotate", "apply_homography",
    "arena_corners_mm", "calibrate_camera", "calibrate_from_folder", "detect_obstacles",
    "detect_robots_hsv", "find_blobs", "find_chessboard", "hsv_mask", "load_config",
    "occupancy_grid", "render_chessboard_view", "render_top_view", "robot_poses_from_markers",
    "tune", "view_for", "warp_to_camera",
]
