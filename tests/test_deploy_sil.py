"""Software in the loop: the real loop, vision, protocol bytes over a pty and the simulator's
cars with the disturbance; and ``mrt-deploy run / sim / replay`` end to end."""

import json

import cv2
import pytest

from mrt_deploy import cli, protocol
from mrt_deploy.link import SerialLink
from mrt_deploy.replay import pose_errors, replay
from mrt_deploy.runlog import read_log
from mrt_deploy.sil import SimBridge, SimCamera, run_sil, scaled_camera, short_scenario
from mrt_deploy.vision import RobotPose, load_config
from mrt_envs.dynamics import DisturbanceConfig, RobotConfig

SMALL = {"camera_width_px": 960, "render_px_per_mm": 0.5, "top_view_px_per_mm": 0.5}


def test_bridge_decodes_serial_link_bytes_over_a_pty():
    bridge = SimBridge((0, 1, 2))
    try:
        link = SerialLink(bridge.port, (0, 1, 2), max_frames_per_s=1e6)
        link.send_many({0: (120.0, -80.0), 2: (10.4, 300.0)})
        assert bridge.poll(0.0) == {0: (120.0, -80.0), 1: (0.0, 0.0), 2: (10.0, 300.0)}
        assert bridge.poll(0.2)[0] == (120.0, -80.0)
        assert bridge.poll(0.31)[0] == (0.0, 0.0)  # the car watchdog
        link.send(1, 50.0, 50.0)
        link.stop_all()
        link.close()
        assert bridge.poll(0.4) == {0: (0.0, 0.0), 1: (0.0, 0.0), 2: (0.0, 0.0)}
        assert [f.robot_id for f in bridge.frames[-4:]] == [protocol.BROADCAST_ID, 0, 1, 2]
        assert bridge.decoder.bad_bytes == 0
    finally:
        bridge.close()


def test_sil_mission_completes_with_disturbance(tmp_path):
    run = run_sil(short_scenario(), out_dir=tmp_path, disturbance=True, **SMALL)
    r = run.result
    assert r.reason is None and r.success, (r.reason, r.failure)
    assert 100 < r.steps < 400
    moving = [f for f in run.bridge.frames if not f.is_stop()]
    assert len(moving) > 3 * 50, "the cars were not driven over the pty"
    tail = run.bridge.frames[-4:]
    assert [f.robot_id for f in tail] == [protocol.BROADCAST_ID, 0, 1, 2]
    assert all(f.is_stop() for f in tail)
    log = read_log(r.log_path)
    assert log.end["success"] and log.end["frames_sent"] == len(run.bridge.frames)
    assert [e["message"] for e in log.events][-1].startswith("leader at the delivery point")
    err = pose_errors(log)
    assert err["position_mm"]["median"] < 5.0 and err["heading_deg"]["median"] < 3.0, err
    assert r.video_path is not None and r.video_path.stat().st_size > 0
    cap = cv2.VideoCapture(str(r.video_path))
    assert cap.read()[0]
    cap.release()
    files = replay(r.log_path, tmp_path / "replay", video=False)
    metrics = json.loads(files["metrics"].read_text())
    assert metrics["success"] and files["phases"].stat().st_size > 0
    assert metrics["vision_vs_truth"]["samples"] == 3 * r.steps


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """An 8-frame video of the short scenario's start, and the true calibration file."""
    folder = tmp_path_factory.mktemp("video")
    config, robot = load_config(), RobotConfig()
    camera = scaled_camera(960)
    bridge = SimBridge()
    cam = SimCamera(short_scenario(), bridge, config=config, camera=camera, robot=robot,
                    disturbance=DisturbanceConfig(), render_px_per_mm=0.5)
    frame = cam.render()
    bridge.close()
    writer = cv2.VideoWriter(str(folder / "clip.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 10,
                             camera.image_size)
    for k in range(8):  # the cars stand still; the sensor noise differs from frame to frame
        writer.write(frame if k == 0 else cam.render())  # (8 identical frames: a frozen camera)
    writer.release()
    camera.calibration.save(folder / "calib.json")
    return folder


def _run_args(folder, out, *extra):
    return ["run", "--camera", str(folder / "clip.avi"), "--calibration",
            str(folder / "calib.json"), "--loading", "725,625", "--delivery", "1225,625",
            "--out", str(out), *extra]


def test_cli_run_video_end_stops_cars_over_serial(recorded, tmp_path, capsys):
    bridge = SimBridge()
    try:
        rc = cli.main(_run_args(recorded, tmp_path, "--port", bridge.port))
        bridge.poll(0.0)
    finally:
        bridge.close()
    assert rc == 1  # stopped before the mission's end
    out = capsys.readouterr().out
    assert "end_of_video" in out and "all cars stopped" in out
    assert any(not f.is_stop() for f in bridge.frames), "no wheel command reached the bridge"
    assert all(f.is_stop() for f in bridge.frames[-4:])
    log = read_log(tmp_path / "run.jsonl")
    assert log.end["reason_kind"] == "end_of_video" and len(log.steps) == 8
    assert log.steps[0]["poses"][0] == pytest.approx([450.0, 400.0, 0.0], abs=5.0)
    assert (tmp_path / "run.avi").stat().st_size > 0


def test_cli_run_bad_port_or_camera_fails_before_anything_moves(recorded, tmp_path, capsys):
    assert cli.main(_run_args(recorded, tmp_path, "--port", str(tmp_path / "ttyNONE"))) == 2
    assert "ttyNONE" in capsys.readouterr().err
    assert cli.main(_run_args(recorded, tmp_path)) == 2  # neither --port nor --dry-run
    assert "--port" in capsys.readouterr().err
    args = _run_args(recorded, tmp_path, "--dry-run")
    args[2] = str(tmp_path / "missing.avi")
    assert cli.main(args) == 2
    assert "missing.avi" in capsys.readouterr().err
    assert not (tmp_path / "run.jsonl").exists(), "a run started despite the bad input"


def test_cli_run_corrupt_calibration_names_the_file(recorded, tmp_path, capsys):
    bad = tmp_path / "calib.json"
    bad.write_text("{not json")
    args = _run_args(recorded, tmp_path, "--dry-run")
    args[4] = str(bad)
    assert cli.main(args) == 2
    assert str(bad) in capsys.readouterr().err
    args[4] = str(tmp_path / "absent.json")
    assert cli.main(args) == 2
    assert "absent.json" in capsys.readouterr().err


def test_cli_run_bad_policy_spec(recorded, tmp_path, capsys):
    assert cli.main(_run_args(recorded, tmp_path, "--dry-run", "--point-follower",
                              f"checkpoint:{tmp_path / 'p.pt'}")) == 2
    assert "p.pt" in capsys.readouterr().err


def test_cli_sim_then_replay(tmp_path, capsys):
    rc = cli.main(["sim", "--short", "--disturbance", "--camera-width", "960",
                   "--top-view-px-per-mm", "0.5", "--max-steps", "15", "--no-video",
                   "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert rc == 1 and "max_steps" in out and "vision vs truth" in out
    assert cli.main(["replay", str(tmp_path / "run.jsonl"), "--no-video"]) == 0
    assert (tmp_path / "phases.png").stat().st_size > 0
    assert cli.main(["replay", str(tmp_path / "nothing.jsonl")]) == 2
    assert "nothing.jsonl" in capsys.readouterr().err


def test_replay_plans_on_the_group_grid_the_run_logged(tmp_path, capsys):
    """The log's header keeps the group grid's clearance; a log without it (written before the
    shared footprint rule, when the mission planned with none) replays on the grid it ran on."""
    import dataclasses
    import json

    from mrt_deploy.replay import result_from_log
    from mrt_deploy.runlog import read_log
    from mrt_envs.maps import GROUP_CLEARANCE_MM

    assert cli.main(["sim", "--short", "--camera-width", "960", "--top-view-px-per-mm", "0.5",
                     "--max-steps", "15", "--no-video", "--out", str(tmp_path)]) == 1
    capsys.readouterr()
    run = read_log(tmp_path / "run.jsonl")
    assert run.header["group_clearance_mm"] == GROUP_CLEARANCE_MM
    now = result_from_log(run).arena
    old = result_from_log(dataclasses.replace(run, header={k: v for k, v in run.header.items()
                                                          if k != "group_clearance_mm"})).arena
    assert now.group_clearance_mm == GROUP_CLEARANCE_MM and old.group_clearance_mm == 0.0
    assert (old.free_group | ~now.free_group).all() and old.free_group.sum() > now.free_group.sum()
    json.dumps(run.header)  # the header stays plain JSON


def test_robots_only_vision_matches_the_full_detector(recorded):
    from mrt_deploy.loop import RobotsOnly
    from mrt_deploy.vision import ArenaHomography, CameraCalibration, Detector

    cap = cv2.VideoCapture(str(recorded / "clip.avi"))
    frame = cap.read()[1]
    cap.release()
    config = load_config()
    calib = CameraCalibration.load(recorded / "calib.json")
    detector = Detector(config, calib, ArenaHomography.from_markers(frame, calib, config))
    full = detector.detect(frame)
    fast = RobotsOnly(detector)(frame, full)
    assert fast.robots == full.robots and fast.missing == full.missing == []
    assert fast.obstacles == full.obstacles and len(full.obstacles) == 1

    # windows around the last poses: the same poses (up to float rounding), without a full warp
    windowed = RobotsOnly(detector, window_mm=200.0)
    near = windowed(frame, full)
    assert near.top_view is None and windowed.full_frames == 0 and near.missing == []
    for rid, pose in full.robots.items():
        assert near.robots[rid] == pytest.approx(pose, abs=1e-9)
    # a robot far from its last pose (moved while unseen): found again by the coarse search of
    # the whole top view, its pose then from a full-scale window (the same pixels as detect's)
    moved = RobotPose(full.robots[1].x_mm + 300.0, full.robots[1].y_mm, 0.0)
    windowed.last[1] = moved
    again = windowed(frame, full)
    assert windowed.full_frames == 0 and windowed.fallback_frames == 1
    assert again.top_view is None and "coarse" in [kind for kind, _ in windowed.searched]
    assert again.robots[1] == pytest.approx(full.robots[1], abs=1e-9)
    assert windowed.last[1] == again.robots[1]
    # a window cutting a mark is not trusted: the full frame decides
    shifted = RobotPose(full.robots[0].x_mm + 70.0, full.robots[0].y_mm, 0.0)
    assert 0 not in detector.robots_near(frame, {0: shifted}, 200.0)
