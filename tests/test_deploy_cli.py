"""mrt-deploy subcommands end to end on synthetic files (calibrate, homography, tune, detect)."""

import json
import math

import cv2
import numpy as np
import pytest

from mrt_deploy import cli
from mrt_deploy.vision import (
    CameraCalibration,
    Rect,
    SceneRenderer,
    SyntheticCamera,
    TopView,
    arena_corners_mm,
    load_config,
)

from _vision_helpers import angle_error_deg, write_chessboard_views

ROBOTS = {0: (600.0, 500.0, 0.5), 1: (1300.0, 800.0, 3.0), 2: (1500.0, 300.0, -1.2)}
OBSTACLES = [Rect(900, 400, 100, 150)]
VIEW = TopView(2000, 1200, 1.0, margin_mm=150)


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """A 1080p frame, its true calibration file, and a 2-frame video of the same scene."""
    folder = tmp_path_factory.mktemp("scene")
    camera = SyntheticCamera.looking_at_arena()
    # the cars as boxes, marks on their top plate (mark_height_mm)
    frame = SceneRenderer(VIEW, camera, load_config()).render(ROBOTS, OBSTACLES,
                                                             rng=np.random.default_rng(0))
    cv2.imwrite(str(folder / "frame.png"), frame)
    camera.calibration.save(folder / "calib.json")
    writer = cv2.VideoWriter(str(folder / "clip.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 10,
                             (1920, 1080))
    for _ in range(2):
        writer.write(frame)
    writer.release()
    return folder, camera


def check_poses(record, tol_mm=4.0, tol_deg=2.0):
    assert record["missing"] == []
    for rid, (x, y, theta) in ROBOTS.items():
        p = record["robots"][str(rid)]
        assert math.hypot(p["x_mm"] - x, p["y_mm"] - y) < tol_mm, (rid, p)
        assert angle_error_deg(p["theta_rad"], theta) < tol_deg, (rid, p)


def test_calibrate_command(tmp_path, capsys):
    images = tmp_path / "boards"
    write_chessboard_views(images)
    out = tmp_path / "calib.json"
    assert cli.main(["calibrate", str(images), "--pattern", "7x5", "--square-mm", "50",
                     "--out", str(out)]) == 0
    calib = CameraCalibration.load(out)
    assert calib.camera_matrix[0, 0] == pytest.approx(500.0, rel=0.03)
    assert calib.views == 6 and "calibrated from 6 views" in capsys.readouterr().out


def test_homography_markers_and_points_then_detect(scene, tmp_path, capsys):
    folder, camera = scene
    frame, calib = str(folder / "frame.png"), str(folder / "calib.json")
    h_markers = tmp_path / "h_markers.json"
    assert cli.main(["homography", frame, "--calibration", calib, "--out", str(h_markers),
                     "--preview", str(tmp_path / "top.png")]) == 0
    margin = load_config().margin_mm  # the top view reaches past the arena edge by this much
    assert cv2.imread(str(tmp_path / "top.png")).shape == (1200 + 2 * margin, 2000 + 2 * margin, 3)
    corners = camera.mm_to_raw_px(arena_corners_mm(2000, 1200))
    h_points = tmp_path / "h_points.json"
    assert cli.main(["homography", frame, "--calibration", calib, "--out", str(h_points),
                     "--points", *[f"{x:.2f},{y:.2f}" for x, y in corners]]) == 0
    capsys.readouterr()
    for h in (h_markers, h_points):
        annotated = tmp_path / f"annotated_{h.stem}.png"
        assert cli.main(["detect", frame, "--calibration", calib, "--homography", str(h),
                         "--out", str(annotated), "--grid"]) == 0
        record = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        check_poses(record)
        grid = np.array(record["grid"])
        assert grid.shape == (24, 40) and (grid == -1).sum() == 2 * 3
        assert cv2.imread(str(annotated)) is not None


def test_detect_video_finds_markers_itself(scene, tmp_path, capsys):
    folder, _camera = scene
    out = tmp_path / "frames"
    assert cli.main(["detect", str(folder / "clip.avi"), "--calibration",
                     str(folder / "calib.json"), "--out", str(out)]) == 0
    records = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [r["frame"] for r in records] == [0, 1]
    for r in records:
        check_poses(r, tol_mm=6.0, tol_deg=3.0)  # MJPG compression on top of the noise
    assert sorted(p.name for p in out.iterdir()) == ["000000.png", "000001.png"]


def test_tune_command(scene, tmp_path, capsys):
    folder, _ = scene
    out = tmp_path / "tune.png"
    assert cli.main(["tune", str(folder / "frame.png"), "--out", str(out)]) == 0
    assert cv2.imread(str(out)) is not None
    text = capsys.readouterr().out
    assert "magenta: 1 blobs" in text and "blue: 3 blobs" in text


@pytest.mark.parametrize("argv, message", [
    (["detect", "missing.png"], "input missing.png does not exist"),
    (["homography", "FRAME", "--calibration", "nope.json", "--out", "h.json"],
     "camera calibration nope.json does not exist"),
    (["tune", "FRAME", "--calibration", "CALIB", "--out", "t.png"],
     "--calibration and --homography go together"),
    (["drive", "--robot", "0", "--left", "1", "--right", "1"], "give --port"),
])
def test_bad_input_exits_2_with_message(scene, tmp_path, capsys, argv, message):
    folder, _ = scene
    argv = [a.replace("FRAME", str(folder / "frame.png")).replace("CALIB", str(folder / "calib.json"))
            for a in argv]
    assert cli.main(argv) == 2
    assert message in capsys.readouterr().err


def test_bad_pattern_is_an_argparse_error(capsys):
    with pytest.raises(SystemExit) as info:
        cli.main(["calibrate", "x", "--pattern", "9by6", "--out", "c.json"])
    assert info.value.code == 2 and "COLSxROWS" in capsys.readouterr().err


@pytest.mark.parametrize("argv", [
    ["sim", "--seed", "-1"], ["sim", "--seed", str(2**70)], ["sim", "--top-view-px-per-mm", "nan"],
    ["drive", "--robot", "999", "--left", "1", "--right", "1", "--dry-run"],
    ["drive", "--robot", "0", "--left", "nan", "--right", "1", "--dry-run"]])
def test_bad_numbers_are_argparse_errors(argv, capsys):
    with pytest.raises(SystemExit) as info:
        cli.main(argv)
    err = capsys.readouterr().err
    assert info.value.code == 2 and "Traceback" not in err and "error: argument --" in err


@pytest.mark.parametrize("content", ["", "{not json", "[1, 2]", '{"format": "other"}'])
@pytest.mark.parametrize("option", ["--config", "--calibration", "--homography", "replay"])
def test_bad_files_exit_2_with_one_line(scene, tmp_path, capsys, content, option):
    folder, _ = scene
    bad = tmp_path / "bad.json"
    bad.write_text(content)
    if option == "replay":
        argv = ["replay", str(bad), "--no-video"]
    else:
        argv = ["detect", str(folder / "frame.png"), "--calibration", str(folder / "calib.json"),
                option, str(bad)]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert "Traceback" not in err and len(lines) == 1 and str(bad) in lines[0], lines


def test_unwritable_output_exits_2(scene, tmp_path, capsys):
    folder, _ = scene
    assert cli.main(["tune", str(folder / "frame.png"), "--out", str(tmp_path)]) == 2
    assert str(tmp_path) in capsys.readouterr().err


# -- issue 11: sim --fault ---------------------------------------------------------------------
SIM = ["sim", "--short", "--camera-width", "960", "--top-view-px-per-mm", "0.5", "--no-video"]


@pytest.mark.parametrize("spec, word", [
    ("usb-pull@4s", "unknown fault 'usb-pull'"),
    ("camera-freeze", "KIND@SECONDS"),
    ("robot-hidden:9@1s", "there is no robot 9"),
    ("link-drop@-2s", "finite number of seconds"),
])
def test_sim_bad_fault_spec_exits_2_with_one_line(spec, word, tmp_path, capsys):
    assert cli.main([*SIM, "--out", str(tmp_path), "--fault", "policy-nan@1s",
                     "--fault", spec]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("mrt-deploy sim: error: --fault") and word in err[0]
    assert not (tmp_path / "run.jsonl").exists()  # refused before anything ran


def test_sim_usb_unplug_ends_with_one_line_and_exit_1(tmp_path, capsys):
    """The loop's LinkError is no traceback: one last line on stderr, exit 1, log closed."""
    assert cli.main([*SIM, "--out", str(tmp_path), "--fault", "usb-unplug@1s"]) == 1
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert "Traceback" not in err and lines[-1].startswith("mrt-deploy sim: the link failed")
    assert "is gone" in lines[-1] and str(tmp_path / "run.jsonl") in lines[-1]
    assert "every car stood still at 1.20 s" in out
    end = json.loads((tmp_path / "run.jsonl").read_text().splitlines()[-1])
    assert end["type"] == "end" and "LinkError" in end["error"]


def test_sim_policy_nan_reports_the_fault_and_the_stand_still_time(tmp_path, capsys):
    assert cli.main([*SIM, "--out", str(tmp_path), "--fault", "policy-nan@0.5s"]) == 1
    out, err = capsys.readouterr()
    assert "fault policy-nan@0.5s: acted at 0.50 s" in out
    assert "every car stood still at 0.50 s" in out
    assert err.strip().splitlines()[-1].startswith("mrt-deploy sim: the loop stopped the cars")
    assert "bad_command" in err


def test_run_link_gone_mid_run_exits_1_with_one_line(scene, tmp_path, capsys, monkeypatch):
    """`mrt-deploy run`: the USB cable pulled after the first frames: the loop's LinkError is
    one last line on stderr and exit 1 (the stop frames were tried), the log is closed. The
    loading point is 4 cells (the group grid's inflation) clear of the obstacle's cells."""
    import serial

    from mrt_deploy.link import SerialLink

    folder, _camera = scene
    state = {"writes": 0}

    class Pulled:
        def __init__(self, port, **kwargs):
            if state["writes"] >= 2:
                raise serial.SerialException(f"could not open port {port}")

        def write(self, data):
            state["writes"] += 1
            if state["writes"] > 2:
                raise serial.SerialException("write failed: [Errno 5] Input/output error")

        def flush(self):
            pass

        def close(self):
            pass

    monkeypatch.setattr(cli, "SerialLink", lambda port, ids, baudrate, **kw: SerialLink(
        port, ids, baudrate=baudrate, serial_factory=Pulled, reconnect_timeout_s=0.2,
        status_timeout_s=None, max_frames_per_s=1e6))
    rc = cli.main(["run", "--camera", str(folder / "clip.avi"), "--calibration",
                   str(folder / "calib.json"), "--loading", "525,625", "--delivery", "1225,625",
                   "--port", "/dev/ttyUSB5", "--no-video", "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert rc == 1 and "Traceback" not in err
    last = err.strip().splitlines()[-1]
    assert last.startswith("mrt-deploy run: the link failed") and "/dev/ttyUSB5" in last
    assert "could not send the stop frames" in last  # they were tried after the failure
    end = json.loads((tmp_path / "run.jsonl").read_text().splitlines()[-1])
    assert end["type"] == "end" and "LinkError" in end["error"]


def test_stop_says_whether_the_bridge_confirmed(capsys):
    """`mrt-deploy stop` against the real bridge firmware on a pty (SimBridge): running, it
    acknowledges the stop frames; not running (old firmware, dead line), a warning says so."""
    import threading
    import time

    from mrt_deploy.sil import SimBridge

    bridge = SimBridge((0, 1, 2))
    done = threading.Event()

    def run_bridge():
        t0 = time.monotonic()
        while not done.is_set():
            bridge.poll(time.monotonic() - t0)
            time.sleep(0.002)

    worker = threading.Thread(target=run_bridge)
    worker.start()
    try:
        assert cli.main(["stop", "--port", bridge.port]) == 0
    finally:
        done.set()
        worker.join()
    out = capsys.readouterr().out
    assert "the bridge acknowledged the stop" in out
    try:
        assert cli.main(["stop", "--port", bridge.port]) == 0  # nobody runs the bridge now
    finally:
        bridge.close()
    captured = capsys.readouterr()
    assert "stop not confirmed by the bridge" in captured.out
    assert "did not confirm the stop within 0.5 s" in captured.err


def test_camera_frozen_option_is_checked(capsys):
    assert cli.main([*SIM, "--camera-frozen-s", "-1"]) == 2
    assert "--camera-frozen-s must be a finite number >= 0" in capsys.readouterr().err
