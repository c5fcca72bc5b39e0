"""Issue 11, part 1: marks above the floor (parallax), global mark pairing (convoys, side by
side, crossings), the camera pose, the mark-height config, and the geofence in the twin."""

import itertools
import json
import math

import numpy as np
import pytest

from mrt_deploy.vision import (
    ArenaHomography,
    ConfigError,
    Detector,
    HomographyError,
    RobotPose,
    SceneRenderer,
    SyntheticCamera,
    TopView,
    arena_corners_mm,
    assign_pairs,
    camera_effects,
    estimate_mark_height,
    load_config,
)
from mrt_deploy.vision.detect import PairCandidate
from mrt_deploy.vision.synthetic import sample_camera, sample_poses

from _vision_helpers import angle_error_deg, write_chessboard_views

VIEW = TopView(2000, 1200, 1.0, margin_mm=300)  # the rendered floor reaches past the markers


@pytest.fixture(scope="module")
def overhead(config):
    """A camera 2.2 m up, tilted 12 degrees, its renderer and detector (true intrinsics,
    homography from the empty arena)."""
    camera = SyntheticCamera.overhead(height_mm=2200.0, tilt_deg=12.0, tilt_toward_deg=60.0)
    scene = SceneRenderer(VIEW, camera, config)
    empty = scene.render({}, rng=np.random.default_rng(0))
    homography = ArenaHomography.from_markers(empty, camera.calibration, config)
    return camera, scene, Detector(config, camera.calibration, homography)


# -- geometry -------------------------------------------------------------------------------
def test_to_height_is_exact_for_a_pinhole_camera():
    """The docstring says exact: a point at height h projected by a pinhole camera onto the
    floor plane, moved back with ``to_height``, is the point (to float rounding)."""
    camera = SyntheticCamera.overhead(height_mm=2500.0, tilt_deg=15.0, tilt_toward_deg=200.0)
    view = TopView(2000, 1200, 1.0, 150, camera.position_mm)
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(-100, 2100, 50), rng.uniform(-100, 1300, 50)])
    for h in (0.0, 35.0, 60.0, 240.0):
        px = camera.project_undistorted(np.column_stack([pts, np.full(len(pts), h)]))
        floor = ArenaHomography(np.linalg.inv(camera.mm_to_undistorted_px), (1920, 1080)).to_mm(px)
        assert np.abs(view.to_height(floor, h) - pts).max() < 1e-6
    assert np.array_equal(TopView().to_height(pts, 60.0), pts)  # orthographic: unchanged
    with pytest.raises(ValueError, match="camera_mm"):
        TopView(camera_mm=(0.0, 0.0, -5.0))


def test_camera_pose_from_the_arena_markers(config, overhead):
    camera, _scene, detector = overhead
    assert np.allclose(detector.camera.position_mm, camera.position_mm, atol=15.0)
    assert detector.camera.rms_px < 0.5
    corners_px = camera.calibration.undistort_points(camera.mm_to_raw_px(arena_corners_mm(2000, 1200)))
    mirrored = ArenaHomography.from_points(corners_px[::-1], arena_corners_mm(2000, 1200),
                                           (1920, 1080))
    with pytest.raises(HomographyError, match="below the floor"):
        mirrored.camera_pose(camera.calibration)


# -- accuracy on frames with the marks at their height ---------------------------------------
def test_poses_of_raised_marks_within_the_issue_targets(config):
    """Cameras 1.9-2.9 m up, tilted up to 15 degrees, lens distortion, noise, blur, uneven light,
    white-balance shift and JPEG; marks 60 mm up on box cars. Target (issue 11): position
    error median <= 1 mm, p95 <= 3 mm, heading p95 <= 1 degree, detection >= 99.5 %. Before the
    parallax correction the median was ~20 mm."""
    rng = np.random.default_rng(11)
    pos, head, wanted, seen = [], [], 0, 0
    for _ in range(5):
        camera = sample_camera(rng)
        scene = SceneRenderer(VIEW, camera, config)
        empty = camera_effects(scene.render({}, rng=rng), np.random.default_rng(1))
        detector = Detector(config, camera.calibration,
                            ArenaHomography.from_markers(empty, camera.calibration, config))
        for _ in range(14):
            truth = sample_poses(rng, (0, 1, 2))
            frame = camera_effects(scene.render(truth, noise_std=3.0, blur_sigma_px=0.9, rng=rng),
                                   rng)
            det = detector.detect(frame)
            for rid, (x, y, theta) in truth.items():
                wanted += 1
                p = det.robots.get(rid)
                if p is None:
                    continue
                seen += 1
                pos.append(math.hypot(p.x_mm - x, p.y_mm - y))
                head.append(angle_error_deg(p.theta_rad, theta))
    pos, head = np.array(pos), np.array(head)
    figures = (np.median(pos), np.quantile(pos, 0.95), np.quantile(head, 0.95), seen / wanted)
    assert figures[0] <= 1.0 and figures[1] <= 3.0, figures
    assert figures[2] <= 1.0 and figures[3] >= 0.995, figures


def test_raised_marks_with_calibrated_intrinsics(config):
    """As the issue measured it: the intrinsics from `calibrate_camera` on chessboard views of
    the same camera (not the true ones); the camera pose and the correction still hold."""
    from mrt_deploy.vision import ChessboardRenderer, calibrate_camera
    from mrt_deploy.vision.synthetic import sample_board_poses

    rng = np.random.default_rng(21)
    camera = sample_camera(rng)
    boards = ChessboardRenderer(camera.calibration, (9, 6), 40.0, supersample=1)
    calib = calibrate_camera([boards.render(r, t, rng=rng)
                              for r, t in sample_board_poses(rng, camera.calibration)], (9, 6), 40.0)
    scene = SceneRenderer(VIEW, camera, config)
    empty = camera_effects(scene.render({}, rng=rng), rng)
    detector = Detector(config, calib, ArenaHomography.from_markers(empty, calib, config))
    assert np.allclose(detector.camera.position_mm, camera.position_mm, atol=15.0)
    pos = []
    for _ in range(10):
        truth = sample_poses(rng, (0, 1, 2))
        det = detector.detect(camera_effects(scene.render(truth, noise_std=3.0, rng=rng), rng))
        assert det.missing == []
        pos += [math.hypot(det.robots[r].x_mm - x, det.robots[r].y_mm - y)
                for r, (x, y, _t) in truth.items()]
    assert np.median(pos) <= 1.0 and np.quantile(pos, 0.95) <= 3.0, pos


def test_aruco_marker_on_the_top_plate_is_corrected(overhead):
    camera, _scene, _detector = overhead
    aruco = load_config(overrides={"robot_detector": "aruco"})
    scene = SceneRenderer(VIEW, camera, aruco)
    detector = Detector(aruco, camera.calibration, ArenaHomography.from_markers(
        scene.render({}, rng=np.random.default_rng(0)), camera.calibration, aruco))
    truth = {0: (150.0, 150.0, 0.4), 1: (1850.0, 1050.0, 2.5), 2: (1000.0, 1100.0, -1.0)}
    det = detector.detect(scene.render(truth, style="aruco", rng=np.random.default_rng(2)))
    for rid, (x, y, theta) in truth.items():
        p = det.robots[rid]
        assert math.hypot(p.x_mm - x, p.y_mm - y) < 2.0, (rid, p)
        assert angle_error_deg(p.theta_rad, theta) < 1.5, (rid, p)


def test_estimate_mark_height_from_known_floor_points(overhead):
    _camera, scene, detector = overhead
    truth = {0: (150.0, 150.0, 0.3), 1: (1850.0, 150.0, 2.0), 2: (200.0, 1050.0, -0.5)}
    heights = estimate_mark_height(detector, scene.render(truth, rng=np.random.default_rng(3)),
                                   {r: (x, y) for r, (x, y, _t) in truth.items()})
    assert sorted(heights) == [0, 1, 2]
    for h in heights.values():
        assert h == pytest.approx(60.0, abs=3.0)


def test_mark_height_in_the_config(tmp_path):
    cfg = load_config(overrides={"marks": {"height_mm": 45}})
    assert {s.mark_height_mm for s in cfg.robots} == {45.0}
    cfg = load_config(overrides={"robots": [{"id": 0, "front": "red", "back": "blue",
                                             "mark_height_mm": 80},
                                            {"id": 1, "front": "green", "back": "blue"}]})
    assert cfg.robot(0).mark_height_mm == 80.0 and cfg.robot(1).mark_height_mm == 60.0
    user = tmp_path / "vision.json"
    for bad, where in [(-1, "robots[0].mark_height_mm"), (True, "robots[0].mark_height_mm"),
                       ("60", "robots[0].mark_height_mm"), (900, "robots[0].mark_height_mm")]:
        user.write_text(json.dumps({"robots": [{"id": 0, "front": "red", "back": "blue",
                                                "mark_height_mm": bad}]}))
        with pytest.raises(ConfigError, match=rf"{str(user)}.*{where.replace('[', '.').replace(']', '.')}"):
            load_config(user)
    with pytest.raises(ConfigError, match="marks.height_mm"):
        load_config(overrides={"marks": {"height_mm": float("nan")}})


def test_detector_refuses_marks_as_high_as_the_camera(overhead):
    camera, _scene, detector = overhead
    tall = load_config(overrides={"marks": {"height_mm": 500}})
    low = SyntheticCamera.overhead(height_mm=900.0, tilt_deg=0.0, fit_margin_mm=600)
    homography = ArenaHomography.from_points(
        low.calibration.undistort_points(low.mm_to_raw_px(arena_corners_mm(2000, 1200))),
        arena_corners_mm(2000, 1200), low.image_size)
    with pytest.raises(ValueError, match="robot 0: mark_height_mm 500"):
        Detector(tall, low.calibration, homography)


# -- global pairing -------------------------------------------------------------------------
def _brute_force(candidates):
    by_robot = {}
    for c in candidates:
        by_robot.setdefault(c.robot_id, []).append(c)
    best = (0, 0.0)
    for choice in itertools.product(*[[None, *v] for v in by_robot.values()]):
        picked = [c for c in choice if c is not None]
        keys = [k for c in picked for k in (c.front, c.back)]
        if len(keys) == len(set(keys)):
            count, cost = len(picked), sum(c.cost for c in picked)
            if count > best[0] or (count == best[0] and cost < best[1]):
                best = (count, cost)
    return best


def test_assign_pairs_is_exact():
    """The docstring says exact: the same count and cost as trying every combination."""
    rng = np.random.default_rng(5)
    pose = RobotPose(0.0, 0.0, 0.0)
    for _ in range(300):
        cands = []
        for rid in range(int(rng.integers(1, 5))):
            for _k in range(int(rng.integers(0, 4))):
                cands.append(PairCandidate(float(rng.uniform(0, 3)), rid,
                                           (f"f{rid}", int(rng.integers(0, 2))),
                                           ("blue", int(rng.integers(0, 4))), pose))
        got = assign_pairs(cands)
        count, cost = _brute_force(cands)
        assert len(got) == count
        assert sum(c.cost for c in got.values()) == pytest.approx(cost)
        keys = [k for c in got.values() for k in (c.front, c.back)]
        assert len(keys) == len(set(keys))


def _line(x0, y0, theta, gaps, length=130.0):
    """Cars 0, 1, 2 nose to tail along ``theta``, car 0 in front, ``gaps`` between bodies."""
    d = np.array([math.cos(theta), math.sin(theta)])
    out, at = {}, np.array([x0, y0])
    for rid, gap in zip((0, 1, 2), (0.0, *gaps)):
        at = at - d * (length + gap) if rid else at
        out[rid] = (float(at[0]), float(at[1]), theta)
    return out


CONVOYS = [_line(1300, 600, 0.0, (6, 8)), _line(700, 300, math.pi, (10, 7)),
           _line(1000, 300, math.pi / 2, (6, 6)), _line(1500, 900, -2.4, (9, 10)),
           _line(600, 950, 0.7, (8, 6)), _line(1750, 500, 3.0, (7, 9))]
SIDE_BY_SIDE = [{0: (800, 600, 0.0), 1: (800, 708, 0.0), 2: (800, 816, 0.0)},
                {0: (1200, 300, 1.2), 1: (1100, 340, 1.2 + math.pi), 2: (1500, 900, 0.0)}]
CROSSINGS = [{0: (1000, 600, 0.0), 1: (1000, 718, -math.pi / 2), 2: (1300, 900, 2.0)},
             {0: (700, 500, math.pi / 4), 1: (800, 400, 3 * math.pi / 4), 2: (600, 620, -math.pi / 4)}]


@pytest.mark.parametrize("truth", CONVOYS + SIDE_BY_SIDE + CROSSINGS)
def test_cars_close_together_are_paired_right(overhead, truth):
    """Nose to tail with 6-10 mm between bodies (every car shares the back colour: the greedy
    pairing took the car in front's back mark for the rear car's), side by side and crossing:
    the full-frame search and the windowed search (around last poses 15 mm off) both find
    every car where it is."""
    _camera, scene, detector = overhead
    frame = scene.render(truth, noise_std=3.0, rng=np.random.default_rng(7))
    full = detector.detect(frame).robots
    last = {r: RobotPose(x + 12.0, y - 9.0, t + 0.1) for r, (x, y, t) in truth.items()}
    near = detector.robots_near(frame, last, 200.0)
    for found in (full, near):
        assert sorted(found) == [0, 1, 2], found
        for rid, (x, y, theta) in truth.items():
            p = found[rid]
            assert math.hypot(p.x_mm - x, p.y_mm - y) < 2.0, (rid, p, truth[rid])
            assert angle_error_deg(p.theta_rad, theta) < 1.5, (rid, p, truth[rid])


def test_windowed_search_with_the_front_car_hidden(overhead, config):
    """Convoy, the front car's front mark covered: the rear car still takes its own back mark
    (the last pose rules out the pair with the other car's back mark, heading reversed)."""
    _camera, _scene, detector = overhead
    truth = _line(1300, 600, 0.0, (7, 8))
    hidden = load_config(overrides={"hsv_ranges": {"red": {"lower": [0, 255, 255],
                                                           "upper": [0, 255, 255]}}})
    scene = SceneRenderer(VIEW, _camera, config)  # red drawn as usual, no longer seen as red
    frame = scene.render(truth, noise_std=2.0, rng=np.random.default_rng(8))
    det = Detector(hidden, detector.warper.calibration, detector.warper.homography)
    last = {r: RobotPose(x, y, t) for r, (x, y, t) in truth.items()}
    near = det.robots_near(frame, last, 200.0)
    assert 0 not in near and sorted(near) == [1, 2]
    for rid in (1, 2):
        x, y, theta = truth[rid]
        assert math.hypot(near[rid].x_mm - x, near[rid].y_mm - y) < 2.0
        assert angle_error_deg(near[rid].theta_rad, theta) < 1.5


def _searched_px(searched):
    """Top-view pixels warped for what ``RobotsOnly.searched`` lists."""
    total = 0
    for kind, box in searched:
        total += (box[2] - box[0]) * (box[3] - box[1]) if kind == "window" else box[0] * box[1]
    return total


def test_lost_car_in_a_convoy_is_found_again_without_sharing_a_mark(overhead):
    """Car 0 ahead of car 1 (10 mm between bodies): car 1's front mark is 70 mm from car 0's
    back mark as from its own. Car 1's last pose is stale (on the pair made of its front mark
    and car 0's back mark), car 0's is 400 mm off (it moved while unseen): car 1's window pairs
    it with car 0's back mark, car 0 is not in its window. The fallback finds car 0 again, and
    one assignment over every window gives each car its own marks (the former full-frame
    search without last poses, merged as {**full, **windowed}, gave car 0's back mark to both
    cars, car 1 70 mm off and reversed); no full-scale search of the whole top view."""
    from mrt_deploy.loop import RobotsOnly

    _camera, scene, detector = overhead
    cx, cy, _ = detector.camera.position_mm
    truth = _line(cx + 150.0, cy, 0.0, (10, 8))
    frame = scene.render(truth, noise_std=2.0, rng=np.random.default_rng(9))
    start = detector.detect(frame)
    assert sorted(start.robots) == [0, 1, 2]
    x1, y1, _ = truth[1]
    stale = {0: RobotPose(truth[0][0], truth[0][1] + 400.0, 0.0),
             1: RobotPose(x1 + 70.0, y1, math.pi),  # car 1's front mark + car 0's back mark
             2: RobotPose(*truth[2])}
    assert sorted(detector.robots_near(frame, stale, 200.0)) == [1, 2]  # car 0 lost
    assert detector.robots_near(frame, stale, 200.0)[1].x_mm == pytest.approx(x1 + 70.0, abs=3.0)

    vision = RobotsOnly(detector, window_mm=200.0)
    vision.last = dict(stale)
    found = vision(frame, start)
    assert found.missing == [] and sorted(found.robots) == [0, 1, 2]
    for rid, (x, y, theta) in truth.items():
        p = found.robots[rid]
        assert math.hypot(p.x_mm - x, p.y_mm - y) < 2.0, (rid, p, truth[rid])
        assert angle_error_deg(p.theta_rad, theta) < 1.5, (rid, p, truth[rid])
    marks = [(p.x_mm + k * 35.0 * math.cos(p.theta_rad), p.y_mm + k * 35.0 * math.sin(p.theta_rad))
             for p in found.robots.values() for k in (1, -1)]  # each car's front and back mark
    assert min(math.dist(a, b) for a, b in itertools.combinations(marks, 2)) > 40.0  # none shared
    assert vision.fallback_frames == 1 and vision.full_frames == 0
    assert "full" not in [kind for kind, _ in vision.searched]


def test_fallback_search_of_a_1080p_frame_is_not_a_full_frame_search(overhead, monkeypatch):
    """A car hidden from the camera (not drawn) in a 1920 x 1080 frame: each frame searches the
    robots' windows and the whole top view at 0.2 px/mm, never the full 1 px/mm top view
    (warping it is most of a full-frame search's cost); under a tenth of its pixels in all.
    The hidden car stays missing (the loop's robot_lost timeout is for it), the others are
    found where they are, frame after frame."""
    from mrt_deploy.loop import RobotsOnly

    camera, scene, detector = overhead
    assert tuple(camera.image_size) == (1920, 1080)
    truth = {0: (600.0, 400.0, 0.3), 1: (1300.0, 700.0, 2.0), 2: (900.0, 900.0, -1.0)}
    start = detector.detect(scene.render(truth, noise_std=2.0, rng=np.random.default_rng(3)))
    assert sorted(start.robots) == [0, 1, 2]
    full_px = detector.view.size_px[0] * detector.view.size_px[1]
    vision = RobotsOnly(detector, window_mm=200.0)
    monkeypatch.setattr(detector.warper, "warp", lambda *_a, **_k: pytest.fail("full warp"))
    for k in range(3):
        seen = {r: p for r, p in truth.items() if r != 1}
        found = vision(scene.render(seen, noise_std=2.0, rng=np.random.default_rng(10 + k)), start)
        assert found.missing == [1] and sorted(found.robots) == [0, 2] and found.top_view is None
        for rid in (0, 2):
            x, y, _ = truth[rid]
            assert math.hypot(found.robots[rid].x_mm - x, found.robots[rid].y_mm - y) < 2.0
        kinds = [kind for kind, _ in vision.searched]
        assert "full" not in kinds and kinds.count("coarse") == 1
        assert all(box[2] - box[0] <= 201 and box[3] - box[1] <= 201
                   for kind, box in vision.searched if kind == "window")
        assert [box[2] for kind, box in vision.searched if kind == "coarse"] == [0.2]
        assert _searched_px(vision.searched) < 0.1 * full_px, vision.searched
    assert vision.fallback_frames == 3 and vision.full_frames == 0


def test_convoy_blobs_that_fool_a_greedy_pairing(config):
    """Three cars nose to tail, 130 mm bodies, 10 mm gaps: a rear car's front mark lies 70 mm
    from the back mark of the car ahead, as far as from its own. With 1 mm of noise on the marks
    the wrong pairs are the closest to 70 mm, so the former greedy rule (closest pairs first)
    takes them and loses the front car; the assignment keeps all three right."""
    from mrt_deploy.vision.detect import Blob, pair_candidates

    contour = np.zeros((1, 1, 2), np.int32)
    centres = [600.0, 460.0, 320.0]  # x of cars 0, 1, 2 (heading +x), y = 500
    fronts = {0: "red", 1: "green", 2: "yellow"}
    noise = {0: (1.0, -0.5), 1: (0.5, -1.0), 2: (0.5, 0.0)}  # (front dx, back dx) [mm]
    blobs = {c: [] for c in ("red", "green", "yellow", "blue")}
    for rid, x in enumerate(centres):
        blobs[fronts[rid]].append(Blob(x + 35 + noise[rid][0], 500.0, 1250.0, contour))
        blobs["blue"].append(Blob(x - 35 + noise[rid][1], 500.0, 1250.0, contour))
    cands = pair_candidates(blobs, TopView(), config, config.robots)
    greedy, used = {}, set()
    for c in sorted(cands, key=lambda c: c.cost):
        if c.robot_id not in greedy and c.front not in used and c.back not in used:
            used.update((c.front, c.back))
            greedy[c.robot_id] = c
    assert len(greedy) < 3  # the case the greedy rule got wrong
    got = assign_pairs(cands)
    assert sorted(got) == [0, 1, 2]
    for rid, x in enumerate(centres):
        assert abs(got[rid].pose.x_mm - x) < 1.5 and abs(got[rid].pose.theta_rad) < 0.05


# -- the geofence in the twin -----------------------------------------------------------------
@pytest.mark.parametrize("margin_mm", [None, 60])
def test_twin_car_leaving_the_arena_is_stopped_by_the_geofence(tmp_path, monkeypatch, margin_mm):
    """A car driving out through the left wall stays in the top view (default margin) until its
    centre crosses the wall, so the loop stops it with out_of_arena; with the former 60 mm
    margin its marks left the top view first and the run ended with robot_lost instead."""
    import torch

    from mrt_deploy.loop import LoopConfig
    from mrt_deploy.sil import run_sil
    from mrt_envs.mission import MissionMap, MissionScenario, MissionSequencer

    def drive_left(self, poses):
        out = torch.zeros((len(poses), 2))
        out[0, 0] = 150.0  # robot 0 straight ahead (it faces the wall) at 150 mm/s
        return out

    monkeypatch.setattr(MissionSequencer, "update", drive_left)
    starts = torch.tensor([[160.0, 600.0, math.pi], [900.0, 350.0, 0.0], [900.0, 850.0, 0.0]])
    scenario = MissionScenario(MissionMap.from_obstacles(torch.zeros((0, 4), dtype=torch.long)),
                               (725.0, 625.0), (1225.0, 625.0), starts)
    overrides = None if margin_mm is None else {"top_view": {"margin_mm": margin_mm}}
    cfg = load_config(overrides={"top_view": {"px_per_mm": 0.5}, **(overrides or {})})
    run = run_sil(scenario, out_dir=tmp_path, disturbance=False, camera_width_px=960,
                  render_px_per_mm=0.5, config=cfg, loop=LoopConfig(video=False, max_steps=60))
    reason = run.result.reason
    if margin_mm is None:
        assert reason is not None and reason.kind == "out_of_arena", reason
        assert reason.robot_ids == (0,)
        x_true = run.camera.truth()[0][0]
        assert -40.0 < x_true < 0.0  # stopped within a few frames of crossing the wall
    else:
        assert reason is not None and reason.kind == "robot_lost", reason


# -- calibration ----------------------------------------------------------------------------
BOARD_POSES = [((0.25, -0.2, 0.1), (-400, -250, 900)), ((-0.3, 0.3, 0.0), (-100, -300, 1000)),
               ((0.2, 0.35, -0.1), (200, 0, 950)), ((-0.35, -0.25, 0.2), (-600, 50, 1000)),
               ((0.1, 0.1, 0.4), (-200, -100, 800)), ((0.4, 0.0, -0.3), (100, -350, 1100)),
               ((-0.1, 0.4, 0.1), (-700, -350, 1100)), ((0.3, 0.3, 0.0), (250, 150, 1000))]


@pytest.fixture(scope="module")
def board_views():
    from mrt_deploy.vision import ChessboardRenderer

    camera = SyntheticCamera.looking_at_arena()
    render = ChessboardRenderer(camera.calibration, (9, 6), 40.0, supersample=1)
    rng = np.random.default_rng(2)
    return camera, [render.render(r, t, rng=rng) for r, t in BOARD_POSES]


def _true_corners(camera, pose):
    import cv2

    board = np.zeros((54, 3))
    board[:, :2] = np.mgrid[0:9, 0:6].T.reshape(-1, 2) * 40.0
    px, _ = cv2.projectPoints(board, np.array(pose[0], float), np.array(pose[1], float),
                              camera.camera_matrix, camera.dist_coeffs)
    return px.reshape(-1, 2)


def test_a_corner_the_downscaled_search_put_25_px_off_is_refined_back(board_views, monkeypatch):
    """Issue 11: the corner search runs on a 960 px downscale; one corner 25 px off there was
    kept (rms 0.90 px, fx +1.6 %). Refined at full resolution and checked against its
    neighbours, every corner lands within 0.3 px of the truth and the calibration is sound."""
    import cv2

    from mrt_deploy.vision import calibrate_camera, find_chessboard

    camera, views = board_views
    real = cv2.findChessboardCorners

    def one_corner_off(image, pattern, flags=None):
        found, corners = real(image, pattern, flags=flags)
        if found:
            corners = corners.reshape(-1, 1, 2).copy()
            corners[20, 0, 0] += 25.0 * image.shape[1] / 1920.0  # 25 full-resolution px
        return found, corners

    monkeypatch.setattr(cv2, "findChessboardCorners", one_corner_off)
    for view, pose in zip(views[:3], BOARD_POSES):
        got = find_chessboard(view, (9, 6))
        truth = _true_corners(camera, pose)
        err = np.linalg.norm(got[:, None, :] - truth[None], axis=2).min(axis=1)
        assert err.max() < 0.3, err.max()
    calib = calibrate_camera(views, (9, 6), 40.0)
    assert calib.rms_px < 0.3
    assert calib.camera_matrix[0, 0] == pytest.approx(camera.camera_matrix[0, 0], rel=0.005)
    # view 5 shows the board too obliquely for cv2.findChessboardCorners (also without the fault)
    assert set(calib.report.view_rms_px) == {f"image {i}" for i in range(len(views)) if i != 5}
    assert calib.report.not_found == ["image 5"]


def test_outlier_view_dropped_and_a_bad_calibration_refused(board_views):
    from mrt_deploy.vision import CalibrationError, ChessboardRenderer, calibrate_camera

    camera, views = board_views
    other = SyntheticCamera.looking_at_arena(focal_px=1250.0, dist_coeffs=(0.1, 0, 0, 0, 0))
    stranger = ChessboardRenderer(other.calibration, (9, 6), 40.0, supersample=1).render(
        (0.2, -0.1, 0.0), (-150, -100, 900), rng=np.random.default_rng(9))
    names = [f"v{i}.png" for i in range(len(views))] + ["other_camera.png"]
    calib = calibrate_camera([*views, stranger], (9, 6), 40.0, names=names)
    assert "other_camera.png" in calib.report.dropped
    assert calib.views == len(views) - 1 and calib.rms_px < 0.3  # view 5: board not found
    assert calib.to_json()["dropped_views_rms_px"] == calib.report.dropped
    with pytest.raises(CalibrationError, match=r"above the bound 0.01 px \(worst views: v"):
        calibrate_camera(views, (9, 6), 40.0, names=names[:-1], max_rms_px=0.01)
    forced = calibrate_camera(views, (9, 6), 40.0, max_rms_px=0.01, force=True)
    assert forced.rms_px > 0.01
    with pytest.raises(CalibrationError, match="max_rms_px"):
        calibrate_camera(views, (9, 6), 40.0, max_rms_px=0)


def test_cli_calibrate_refuses_above_the_bound_unless_forced(tmp_path, capsys):
    from mrt_deploy import cli

    folder = tmp_path / "boards"
    write_chessboard_views(folder)
    out = tmp_path / "calib.json"
    args = ["calibrate", str(folder), "--pattern", "7x5", "--square-mm", "50", "--out", str(out)]
    assert cli.main([*args, "--max-rms-px", "0.001"]) == 2
    err = capsys.readouterr().err
    assert "above the bound 0.001 px" in err and "view" in err and not out.exists()
    assert cli.main([*args, "--max-rms-px", "0.001", "--force"]) == 0
    printed = capsys.readouterr().out
    assert "view0.png: rms" in printed and "forced" in printed
    saved = json.loads(out.read_text())
    assert set(saved["view_rms_px"]) == {f"view{i}.png" for i in range(6)}
    assert cli.main(args) == 0 and "forced" not in capsys.readouterr().out
