"""Camera calibration, homography and detection on synthetic frames with known ground truth."""

import json
import math

import cv2
import numpy as np
import pytest

from mrt_deploy.vision import (
    OBSTACLE,
    ArenaHomography,
    CalibrationError,
    CameraCalibration,
    CameraRenderer,
    ChessboardRenderer,
    ConfigError,
    Detector,
    HomographyError,
    Rect,
    SceneRenderer,
    SyntheticCamera,
    TopView,
    arena_corners_mm,
    calibrate_camera,
    load_config,
    occupancy_grid,
    render_top_view,
    tune,
)

from _vision_helpers import angle_error_deg

ROBOTS = {0: (480.0, 410.0, 0.3), 1: (1210.0, 690.0, -2.0), 2: (1710.0, 290.0, math.pi / 2)}
# Cell-aligned obstacles (so the expected grid is unambiguous) and one that is not.
OBSTACLES = [Rect(800, 200, 150, 100), Rect(300, 850, 100, 200), Rect(1420, 930, 130, 70)]
VIEW = TopView(2000, 1200, 1.0, margin_mm=150)
CHESSBOARD_POSES = [  # (rvec, tvec [mm]) of a 9x6 board with 40 mm squares
    ((0.3, 0.1, 0.05), (-160, -100, 520)), ((-0.3, 0.25, 0.0), (-250, -170, 560)),
    ((0.1, -0.35, 0.1), (-20, -20, 500)), ((0.4, 0.3, -0.1), (-300, -40, 600)),
    ((-0.2, -0.3, 0.2), (-60, -180, 550)), ((0.0, 0.0, 0.3), (-160, -150, 450)),
    ((0.35, -0.2, -0.2), (-40, -110, 560)), ((-0.4, 0.1, 0.1), (-200, -60, 520)),
    ((0.2, 0.4, 0.0), (-100, -200, 500)), ((-0.1, -0.1, -0.3), (-230, -100, 480)),
]


@pytest.fixture(scope="module")
def camera():
    return SyntheticCamera.looking_at_arena()


@pytest.fixture(scope="module")
def renderer(camera):
    return CameraRenderer(VIEW, camera)


@pytest.fixture(scope="module")
def scene(config, camera):
    """Frames with the cars as boxes, their marks on the top plate (``mark_height_mm``)."""
    return SceneRenderer(VIEW, camera, config)


@pytest.fixture(scope="module")
def hsv_frame(scene):
    return scene.render(ROBOTS, OBSTACLES, noise_std=3.0, rng=np.random.default_rng(0))


def expected_grid(config):
    return occupancy_grid(OBSTACLES, config.grid_shape, config.cell_mm, config.min_cell_overlap)


def small_camera():
    k = np.array([[600.0, 0, 319.5], [0, 600.0, 239.5], [0, 0, 1]])
    return CameraCalibration(k, np.array([-0.25, 0.08, 0.0005, -0.0004, 0.0]), (640, 480))


# -- calibration ----------------------------------------------------------------------------
def test_calibration_recovers_intrinsics_and_distortion():
    truth = small_camera()
    render = ChessboardRenderer(truth, (9, 6), 40.0)
    rng = np.random.default_rng(1)
    views = [render.render(r, t, rng=rng) for r, t in CHESSBOARD_POSES]
    calib = calibrate_camera(views, (9, 6), 40.0)
    assert calib.views >= 8 and calib.rms_px < 0.3
    k = calib.camera_matrix
    assert k[0, 0] == pytest.approx(600.0, rel=0.02) and k[1, 1] == pytest.approx(600.0, rel=0.02)
    assert abs(k[0, 2] - 319.5) < 3 and abs(k[1, 2] - 239.5) < 3
    assert calib.dist_coeffs[0] == pytest.approx(-0.25, abs=0.03)
    # The estimated model undistorts like the true one across the image (< 0.5 px).
    pts = np.array([[40, 40], [600, 40], [320, 240], [600, 440], [40, 440]], float)
    assert np.abs(calib.undistort_points(pts) - truth.undistort_points(pts)).max() < 0.5


def test_calibration_json_round_trip_and_undistort(tmp_path):
    calib = small_camera()
    path = calib.save(tmp_path / "calib.json")
    loaded = CameraCalibration.load(path)
    np.testing.assert_allclose(loaded.camera_matrix, calib.camera_matrix)
    np.testing.assert_allclose(loaded.dist_coeffs, calib.dist_coeffs)
    assert loaded.image_size == (640, 480)
    # A dot rendered at a distorted position lands at its undistorted position.
    undist = np.array([[80.0, 70.0]])
    raw = calib.distort_points(undist)[0]
    img = np.zeros((480, 640), np.uint8)
    cv2.circle(img, (int(round(raw[0] * 16)), int(round(raw[1] * 16))), 3 * 16, 255, -1,
               cv2.LINE_AA, 4)
    m = cv2.moments(loaded.undistort(img))
    assert np.hypot(m["m10"] / m["m00"] - 80.0, m["m01"] / m["m00"] - 70.0) < 0.5


def test_calibration_too_few_views_names_the_failures():
    blank = [np.full((480, 640), 128, np.uint8)] * 3
    with pytest.raises(CalibrationError, match=r"found in only 0 view.*not found in: a.png, b.png"):
        calibrate_camera(blank, names=["a.png", "b.png", "c.png"])


@pytest.mark.parametrize("content, word", [
    (None, "does not exist"),
    ("{not json", "not valid JSON"),
    (json.dumps({"format": "something-else"}), "not a camera calibration file"),
    (json.dumps({"format": "mrt-camera-calibration", "image_size": [640, 480]}),
     "camera_matrix"),
    (json.dumps({"format": "mrt-camera-calibration", "image_size": [640, 480],
                 "camera_matrix": [[1, 0], [0, 1]], "dist_coeffs": [0, 0, 0, 0, 0]}), "3x3"),
])
def test_calibration_load_errors_name_the_file(tmp_path, content, word):
    path = tmp_path / "calib.json"
    if content is not None:
        path.write_text(content)
    with pytest.raises(CalibrationError, match=word) as info:
        CameraCalibration.load(path)
    assert str(path) in str(info.value)


# -- homography + detection -----------------------------------------------------------------
def test_hsv_pipeline_recovers_poses_obstacles_and_grid(config, camera, hsv_frame):
    homography = ArenaHomography.from_markers(hsv_frame, camera.calibration, config)
    det = Detector(config, camera.calibration, homography).detect(hsv_frame)
    assert sorted(det.robots) == [0, 1, 2] and det.missing == []
    for rid, (x, y, theta) in ROBOTS.items():
        pose = det.robots[rid]
        assert math.hypot(pose.x_mm - x, pose.y_mm - y) < 3.0, (rid, pose)
        assert angle_error_deg(pose.theta_rad, theta) < 2.0, (rid, pose)
    assert det.grid.dtype == np.int8 and det.grid.shape == (24, 40)
    np.testing.assert_array_equal(det.grid, expected_grid(config))
    assert int((det.grid == OBSTACLE).sum()) == 6 + 8 + 6
    found = sorted(det.obstacles)
    for got, want in zip(found, sorted(OBSTACLES)):
        assert np.abs(np.array(got) - np.array(want)).max() < 3.0


@pytest.mark.parametrize("heading", [k * math.pi / 2 for k in range(-1, 3)])
def test_robots_at_the_arena_edge_are_seen_at_every_heading(config, camera, renderer, scene,
                                                            heading):
    """A robot whose centre is on an edge cell (25 mm inside the arena, where the planners let it
    stand) has its marks up to 55 mm beyond the edge: the top view must reach that far (issue 13:
    seeds 206 and 212 were not seen at start-up, 209 was lost, with the top view cut at the edge)."""
    robots = {0: (25.0, 600.0, heading), 1: (1000.0, 25.0, heading + 2.0),
              2: (1975.0, 1175.0, heading - 2.0)}
    empty = renderer.render(render_top_view(VIEW, config, {}), rng=np.random.default_rng(1))
    homography = ArenaHomography.from_markers(empty, camera.calibration, config)
    frame = scene.render(robots, noise_std=2.0, rng=np.random.default_rng(1))  # 2 may hide a marker
    det = Detector(config, camera.calibration, homography).detect(frame)
    assert det.missing == []
    for rid, (x, y, theta) in robots.items():
        pose = det.robots[rid]
        assert math.hypot(pose.x_mm - x, pose.y_mm - y) < 3.0, (rid, pose)
        assert angle_error_deg(pose.theta_rad, theta) < 2.0, (rid, pose)


def test_pipeline_with_estimated_calibration(config, camera, hsv_frame):
    """Calibrate the 1080p camera from its own chessboard views, then detect."""
    render = ChessboardRenderer(camera.calibration, (9, 6), 40.0, supersample=1)
    rng = np.random.default_rng(2)
    poses = [((0.25, -0.2, 0.1), (-400, -250, 900)), ((-0.3, 0.3, 0.0), (-100, -300, 1000)),
             ((0.2, 0.35, -0.1), (200, 0, 950)), ((-0.35, -0.25, 0.2), (-600, 50, 1000)),
             ((0.1, 0.1, 0.4), (-200, -100, 800)), ((0.4, 0.0, -0.3), (100, -350, 1100)),
             ((-0.1, 0.4, 0.1), (-700, -350, 1100)), ((0.3, 0.3, 0.0), (250, 150, 1000))]
    calib = calibrate_camera([render.render(r, t, rng=rng) for r, t in poses], (9, 6), 40.0)
    assert calib.camera_matrix[0, 0] == pytest.approx(camera.camera_matrix[0, 0], rel=0.03)
    homography = ArenaHomography.from_markers(hsv_frame, calib, config)
    det = Detector(config, calib, homography).detect(hsv_frame)
    for rid, (x, y, theta) in ROBOTS.items():
        pose = det.robots[rid]
        assert math.hypot(pose.x_mm - x, pose.y_mm - y) < 6.0, (rid, pose)
        assert angle_error_deg(pose.theta_rad, theta) < 3.0, (rid, pose)
    np.testing.assert_array_equal(det.grid, expected_grid(config))


def test_aruco_robot_detector(config, camera, renderer):
    aruco_config = load_config(overrides={"robot_detector": "aruco"})
    frame = SceneRenderer(VIEW, camera, aruco_config).render(
        ROBOTS, OBSTACLES, style="aruco", noise_std=3.0, rng=np.random.default_rng(3))
    homography = ArenaHomography.from_markers(frame, camera.calibration, aruco_config)
    det = Detector(aruco_config, camera.calibration, homography).detect(frame)
    assert sorted(det.robots) == [0, 1, 2]
    for rid, (x, y, theta) in ROBOTS.items():
        pose = det.robots[rid]
        assert math.hypot(pose.x_mm - x, pose.y_mm - y) < 3.0, (rid, pose)
        assert angle_error_deg(pose.theta_rad, theta) < 2.0, (rid, pose)
    np.testing.assert_array_equal(det.grid, expected_grid(config))


def test_homography_from_points_matches_markers(config, camera, hsv_frame, tmp_path):
    corners_raw = camera.mm_to_raw_px(arena_corners_mm(2000, 1200))
    calib = camera.calibration
    by_points = ArenaHomography.from_points(calib.undistort_points(corners_raw),
                                            arena_corners_mm(2000, 1200), (1920, 1080))
    by_markers = ArenaHomography.from_markers(hsv_frame, calib, config)
    probe_mm = np.array([[100, 100], [1000, 600], [1900, 1100], [1500, 200]], float)
    probe_px = calib.undistort_points(camera.mm_to_raw_px(probe_mm))
    assert np.abs(by_points.to_mm(probe_px) - probe_mm).max() < 0.01
    assert np.abs(by_markers.to_mm(probe_px) - probe_mm).max() < 2.0
    loaded = ArenaHomography.load(by_markers.save(tmp_path / "h.json"))
    np.testing.assert_allclose(loaded.matrix_px_to_mm, by_markers.matrix_px_to_mm)


def test_missing_corner_marker_is_reported(config, camera, renderer):
    top = render_top_view(VIEW, config, ROBOTS, OBSTACLES)
    w = int(VIEW.mm_to_px([300, 0])[0])
    top[:w, :w] = (185, 185, 180)  # paint over the top-left corner marker (id 0)
    frame = renderer.render(top, rng=np.random.default_rng(4))
    with pytest.raises(HomographyError, match=r"corner marker\(s\) \[0\].*found ids \[1, 2, 3\]"):
        ArenaHomography.from_markers(frame, camera.calibration, config)


def test_homography_rejects_degenerate_points():
    with pytest.raises(HomographyError, match="collinear"):
        ArenaHomography.from_points([[0, 0], [10, 10], [20, 20], [30, 30]],
                                    arena_corners_mm(2000, 1200), (640, 480))


def test_frame_size_mismatch_is_explained(config, camera):
    with pytest.raises(CalibrationError, match="1280x720 px but the camera calibration"):
        ArenaHomography.from_markers(np.zeros((720, 1280, 3), np.uint8), camera.calibration,
                                     config)


# -- grid, config, tune ---------------------------------------------------------------------
def test_occupancy_grid_overlap_threshold():
    # 52 mm wide strip: 2 mm into the next cell (4%) stays free at the 10% threshold
    grid = occupancy_grid([Rect(100, 100, 52, 50)], (24, 40), 50, 0.1)
    assert grid[2, 2] == OBSTACLE and grid[2, 3] == 0 and int((grid == OBSTACLE).sum()) == 1
    assert occupancy_grid([Rect(100, 100, 52, 50)], (24, 40), 50, 0.0)[2, 3] == OBSTACLE
    # rectangles reaching past the arena edge are clipped, not wrapped
    grid = occupancy_grid([Rect(1980, -30, 100, 60)], (24, 40), 50, 0.1)
    assert grid[0, 39] == OBSTACLE and int((grid == OBSTACLE).sum()) == 1


def test_config_partial_override_and_errors(tmp_path):
    user = tmp_path / "vision.json"
    user.write_text(json.dumps({"hsv_ranges": {"red": {"lower": [0, 50, 50],
                                                       "upper": [10, 255, 255]}},
                                "marks": {"separation_mm": 80}}))
    cfg = load_config(user)
    assert cfg.hsv["red"].lower == (0, 50, 50) and cfg.mark_separation_mm == 80
    assert cfg.hsv["blue"] == load_config().hsv["blue"] and cfg.grid_shape == (24, 40)
    cases = [
        ({"marks": {"separation": 80}}, "unknown key marks.'separation'"),
        ({"hsv_ranges": {"red": {"lower": [200, 0, 0], "upper": [10, 255, 255]}}},
         "hsv_ranges.red H = 200 is outside 0..179"),
        ({"robots": [{"id": 0, "front": "pink", "back": "blue"}]}, "colour 'pink'"),
        ({"aruco": {"dictionary": "DICT_NOPE"}}, "unknown ArUco dictionary"),
    ]
    for content, message in cases:
        user.write_text(json.dumps(content))
        with pytest.raises(ConfigError, match=message) as info:
            load_config(user)
        assert str(user) in str(info.value)
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(tmp_path / "nope.json")
    user.write_text("{")
    with pytest.raises(ConfigError, match="not valid JSON"):
        load_config(user)


def test_tune_writes_annotated_png(config, tmp_path):
    top = render_top_view(VIEW, config, ROBOTS, OBSTACLES)
    summary = tune(top, config, tmp_path / "tune.png")
    image = cv2.imread(str(tmp_path / "tune.png"))
    assert image is not None and image.shape[1] == 3 * 640
    assert summary["magenta"]["blobs"] == len(OBSTACLES)
    assert summary["blue"]["blobs"] == 3  # one back mark per robot
    assert summary["red"]["blobs"] == summary["green"]["blobs"] == summary["yellow"]["blobs"] == 1
