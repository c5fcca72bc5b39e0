"""The hardware loop's stop paths, policies and run log, with a scripted detector and a
recording link (no camera, no serial port): every path must end with zero speeds to every car
and a closed log that says why."""

import json
import math
import time

import numpy as np
import pytest
import torch

from mrt_deploy import protocol
from mrt_deploy.link import _LinkBase
from mrt_deploy.loop import (
    END_OF_VIDEO,
    CameraFrame,
    DeployLoop,
    EndOfStream,
    LoopConfig,
    latency_summary,
)
from mrt_deploy.policies import Policies, PolicyLoadError, make_policy
from mrt_deploy.runlog import RunLog, read_log
from mrt_deploy.safety import (
    BAD_COMMAND,
    CAMERA_TIMEOUT,
    EXCEPTION,
    INTERRUPTED,
    OUT_OF_ARENA,
    ROBOT_LOST,
    TOO_CLOSE,
)
from mrt_deploy.vision import Detections, RobotPose, load_config, view_for
from mrt_envs.dynamics import RobotConfig

LOADING, DELIVERY = (725.0, 625.0), (1225.0, 625.0)
START = {0: (450.0, 400.0, 0.0), 1: (500.0, 880.0, 1.0), 2: (1000.0, 900.0, 3.0)}


class RecordingLink(_LinkBase):
    """Keeps every byte written; ``frames()`` decodes them with the real protocol."""

    def __init__(self, robot_ids=(0, 1, 2)):
        super().__init__(robot_ids, 1e6, 400.0, time.monotonic, time.sleep)
        self.data = bytearray()

    def _write(self, data: bytes) -> None:
        self.data += data

    def _close(self) -> None:
        pass

    def frames(self):
        return protocol.Decoder().feed(bytes(self.data))


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


class ScriptedCamera:
    """Frame k carries the index k; ``event(k)`` may return 'none', raise, or end the video."""

    fps = 10.0

    def __init__(self, clock, frames=50, event=None):
        self.clock, self.frames, self.event, self.k = clock, frames, event or (lambda k: None), 0

    def read(self):
        self.clock.t += 0.1
        if self.k >= self.frames:
            raise EndOfStream("video file test.avi ended")
        what = self.event(self.k)
        if what == "none":
            return None
        self.k += 1
        image = np.zeros((4, 4, 3), np.uint8)
        image[0, 0, 0] = self.k % 256  # a live camera's frames differ (sensor noise)
        if what == "frozen":
            image = self.frozen_image  # the stalled stream: the same image again
        self.frozen_image = image
        return CameraFrame(image, self.clock.t, self.k - 1)

    def close(self):
        pass


class ScriptedDetector:
    """Detections from ``poses(k)`` -> {robot_id: (x, y, theta)} for frame index k."""

    def __init__(self, poses):
        self.config = load_config()
        self.view = view_for(self.config)
        self.poses = poses
        self.k = 0  # index of the frame being looked at (set by run_loop's camera)

    def detect(self, image):
        robots = {rid: RobotPose(*p) for rid, p in self.poses(self.k).items()}
        grid = np.zeros(self.config.grid_shape, np.int8)
        missing = [s.robot_id for s in self.config.robots if s.robot_id not in robots]
        return Detections(robots, [], grid, None, missing)


def run_loop(tmp_path, poses=lambda k: START, event=None, frames=50, policies=None, **cfg):
    clock = Clock()
    camera = ScriptedCamera(clock, frames, event)
    detector = ScriptedDetector(poses)
    read = camera.read

    def tracked_read():  # let the detector know which frame it is looking at
        frame = read()
        if frame is not None:
            detector.k = frame.index
        return frame

    camera.read = tracked_read
    link = RecordingLink()
    loop = DeployLoop(camera, detector, link, loading_xy=LOADING, delivery_xy=DELIVERY,
                      policies=policies, config=LoopConfig(video=False, **cfg),
                      out_dir=tmp_path, clock=clock,
                      robot_detector=lambda image, start: detector.detect(image))
    return loop, link


def assert_all_stopped(link):
    """The last frames on the wire: a broadcast stop and a zero frame for every car."""
    tail = link.frames()[-4:]
    assert [f.robot_id for f in tail] == [protocol.BROADCAST_ID, 0, 1, 2]
    assert all(f.is_stop() for f in tail)
    assert link.closed


def assert_log_closed(tmp_path, kind):
    run = read_log(tmp_path / "run.jsonl")
    assert run.end is not None, "the log has no end record"
    assert run.end["reason_kind"] == kind, run.end
    if run.steps:
        assert set(run.end["latency_ms"]) >= {"vision", "policy", "send"}
    return run


def test_video_end_stops_cars_and_closes_log(tmp_path):
    loop, link = run_loop(tmp_path, frames=6)
    result = loop.run()
    assert result.reason.kind == END_OF_VIDEO and not result.success
    moving = [f for f in link.frames()[:-8] if not f.is_stop()]
    assert moving, "no wheel command was sent before the stop"
    assert_all_stopped(link)
    run = assert_log_closed(tmp_path, END_OF_VIDEO)
    assert len(run.steps) == 6 and run.header["policies"]["planner"] == "astar"
    s = run.steps[1]
    assert s["phase"] == "FOLLOW_TO_LOADING" and len(s["wheels"]) == 3
    assert set(s["lat_ms"]) == {"capture", "vision", "policy", "send", "log", "video",
                                "compute_cpu"}
    v, w = s["cmd"][0]
    left, right = s["wheels"][0]
    assert left == pytest.approx(v + 0.5 * w * 90.0, abs=1e-2)  # wheels_from_twist, L = 90 mm
    assert right == pytest.approx(v - 0.5 * w * 90.0, abs=1e-2)


def test_ctrl_c_stops_cars(tmp_path):
    def event(k):
        if k == 3:
            raise KeyboardInterrupt

    loop, link = run_loop(tmp_path, event=event)
    assert loop.run().reason.kind == INTERRUPTED
    assert_all_stopped(link)
    assert_log_closed(tmp_path, INTERRUPTED)


def test_exception_stops_cars_then_propagates(tmp_path):
    def event(k):
        if k == 3:
            raise RuntimeError("camera driver crashed")

    loop, link = run_loop(tmp_path, event=event)
    with pytest.raises(RuntimeError, match="camera driver crashed"):
        loop.run()
    assert_all_stopped(link)
    run = assert_log_closed(tmp_path, EXCEPTION)
    assert "camera driver crashed" in run.end["reason"]


def test_camera_loss_stops_cars(tmp_path):
    loop, link = run_loop(tmp_path, event=lambda k: "none" if k >= 4 else None)
    assert loop.run().reason.kind == CAMERA_TIMEOUT
    assert_all_stopped(link)
    assert_log_closed(tmp_path, CAMERA_TIMEOUT)


def test_robot_leaving_arena_stops_cars(tmp_path):
    def poses(k):
        return {**START, 0: (80.0 - 20.0 * k, 400.0, math.pi)}

    loop, link = run_loop(tmp_path, poses=poses)
    result = loop.run()
    assert result.reason.kind == OUT_OF_ARENA and result.reason.robot_ids == (0,)
    assert_all_stopped(link)
    assert_log_closed(tmp_path, OUT_OF_ARENA)


def test_robots_too_close_stop_cars(tmp_path):
    def poses(k):  # robot 1 is suddenly seen 86 mm from robot 0
        return START if k < 3 else {**START, 1: (520.0, 450.0, 1.0)}

    loop, link = run_loop(tmp_path, poses=poses)
    assert loop.run().reason.kind == TOO_CLOSE
    assert_all_stopped(link)
    assert_log_closed(tmp_path, TOO_CLOSE)


def test_lost_robot_stops_cars(tmp_path):
    def poses(k):
        return START if k < 3 else {0: START[0], 1: START[1]}

    loop, link = run_loop(tmp_path, poses=poses)
    result = loop.run()
    assert result.reason.kind == ROBOT_LOST and result.reason.robot_ids == (2,)
    run = assert_log_closed(tmp_path, ROBOT_LOST)
    assert run.steps[4]["held"] == [False, False, True]  # the last good pose stood in
    assert_all_stopped(link)


def test_nan_policy_output_stops_cars_before_sending(tmp_path):
    nan_follower = lambda obs: torch.full((*obs.shape[:-1], 2), math.nan)  # noqa: E731
    policies = Policies.from_specs()
    policies.path_follower = nan_follower
    loop, link = run_loop(tmp_path, policies=policies)
    result = loop.run()
    assert result.reason.kind == BAD_COMMAND
    assert all(f.is_stop() for f in link.frames()), "a NaN command went on the wire"
    assert_all_stopped(link)
    assert_log_closed(tmp_path, BAD_COMMAND)


def test_robots_not_seen_at_start_send_nothing_but_stops(tmp_path):
    loop, link = run_loop(tmp_path, poses=lambda k: {0: START[0]}, startup_timeout_s=0.5)
    result = loop.run()
    assert result.reason.kind == "startup" and "[1, 2]" in str(result.reason)
    assert all(f.is_stop() for f in link.frames())
    assert_all_stopped(link)
    assert_log_closed(tmp_path, "startup")


# -- policies -------------------------------------------------------------------------------
def test_classical_policies_and_bad_names():
    p = Policies.from_specs(robot=RobotConfig())
    assert type(p.planner).__name__ == "AStarPlanner"
    assert type(p.path_follower).__name__ == "PurePursuit"
    assert type(p.point_follower).__name__ == "Kanayama"
    with pytest.raises(PolicyLoadError, match="astar"):
        make_policy("planner", "dijkstra")


def _mlp_files(tmp_path, role="path_follower", hidden=(16,), obs_dim=7, **meta):
    net = torch.nn.Sequential(torch.nn.Linear(obs_dim, hidden[0]), torch.nn.ReLU(),
                              torch.nn.Linear(hidden[0], 2))
    path = tmp_path / "policy.pt"
    torch.save({"policy": net.state_dict(), "frames": 10}, path)
    metadata = {"format": "mrt-policy", "version": 1, "role": role, "loader": "mlp_state_dict",
                "obs_mode": "extended", "obs_dim": obs_dim, "act_dim": 2, "hidden": list(hidden),
                "activation": "relu", "squash": "tanh", "action_scale": [200.0, 2.0],
                "state_dict_key": "policy", **meta}
    (tmp_path / "policy.json").write_text(json.dumps(metadata))
    return path


def test_checkpoint_policy_loads_and_runs(tmp_path):
    policy = make_policy("path_follower", f"checkpoint:{_mlp_files(tmp_path)}")
    out = policy(torch.zeros(3, 7))
    assert out.shape == (3, 2) and bool((out[:, 0].abs() <= 200).all())


def test_checkpoint_errors_name_the_file(tmp_path):
    with pytest.raises(PolicyLoadError, match="does not exist"):
        make_policy("path_follower", f"checkpoint:{tmp_path / 'nope.pt'}")
    bare = tmp_path / "bare.pt"
    torch.save({"policy": {"0.weight": torch.zeros(2, 7)}, "frames": 5}, bare)
    with pytest.raises(PolicyLoadError, match="neither an mrt_train checkpoint") as err:
        make_policy("path_follower", f"checkpoint:{bare}")
    assert str(bare) in str(err.value)
    path = _mlp_files(tmp_path)
    with pytest.raises(PolicyLoadError, match="point_follower"):
        make_policy("point_follower", f"checkpoint:{path}")
    with pytest.raises(PolicyLoadError, match="planner"):
        make_policy("planner", f"checkpoint:{_mlp_files(tmp_path, role='planner')}")
    path = _mlp_files(tmp_path, obs_dim=5)
    with pytest.raises(PolicyLoadError, match="obs_dim=5"):
        make_policy("path_follower", f"checkpoint:{path}")
    path = _mlp_files(tmp_path, hidden=(16,))
    meta = json.loads((tmp_path / "policy.json").read_text())
    meta["hidden"] = [32]
    (tmp_path / "policy.json").write_text(json.dumps(meta))
    with pytest.raises(PolicyLoadError, match="does not match") as err:
        make_policy("path_follower", f"checkpoint:{path}")
    assert "policy.pt" in str(err.value)


# -- run log --------------------------------------------------------------------------------
def test_run_log_round_trip_nan_and_truncation(tmp_path):
    path = tmp_path / "run.jsonl"
    with RunLog(path) as log:
        log.header(robot_ids=[0])
        log.write("step", k=0, cmd=[[math.nan, 1.23456789]], poses=np.array([[1.0, 2.0, 0.5]]))
    with path.open("a") as f:
        f.write('{"type": "step", "k": 1, "cm')  # killed mid-line
    run = read_log(path)
    assert run.steps[0]["cmd"] == [[None, 1.2346]] and run.steps[0]["poses"] == [[1.0, 2.0, 0.5]]
    assert len(run.steps) == 1 and run.end is None


def test_latency_summary():
    s = latency_summary({"vision": [float(v) for v in range(1, 11)], "policy": []})
    assert s["vision"]["median"] == 5.5 and s["vision"]["p90"] == 10.0 and "policy" not in s


# -- issue 11: a loop that always stops the robots ------------------------------------------
import serial  # noqa: E402

from mrt_deploy.link import LinkError, SerialLink  # noqa: E402
from mrt_deploy.safety import CAMERA_FROZEN, LINK_LOST  # noqa: E402


def test_frozen_camera_stops_cars(tmp_path):
    """The same image with fresh timestamps from frame 5: stopped at the third identical
    frame (0.2 s), the cars used to drive on blind while the host saw them standing still."""
    loop, link = run_loop(tmp_path, event=lambda k: "frozen" if k >= 5 else None)
    result = loop.run()
    assert result.reason.kind == CAMERA_FROZEN and "same image" in str(result.reason)
    assert result.steps == 6  # frames 0..5 were steps; 5 and 6 repeat frame 4: stop at 6
    assert_all_stopped(link)
    assert_log_closed(tmp_path, CAMERA_FROZEN)


def test_frozen_image_check_directly():
    from mrt_deploy.safety import FrozenImage

    f = FrozenImage(0.2)
    rng = np.random.default_rng(0)
    live = [rng.integers(0, 255, (48, 64, 3), dtype=np.uint8) for _ in range(3)]
    assert all(f.check(img, 0.1 * k) is None for k, img in enumerate(live))
    assert f.check(live[2], 0.3) is None and f.check(live[2].copy(), 0.4) is not None
    assert f.check(live[0], 0.5) is None  # a new image resets it
    with pytest.raises(ValueError, match="timeout_s"):
        FrozenImage(0)


class FlakySerial:
    """A serial port that is unplugged for good once ``unplug`` is set: writes fail, and so
    does every reopen; records what reached it."""

    unplugged = False
    opens = 0
    data = bytearray()

    def __init__(self, port, **kwargs):
        FlakySerial.opens += 1
        if FlakySerial.unplugged:
            raise serial.SerialException(f"[Errno 2] could not open port {port}: No such file")

    def write(self, data):
        if FlakySerial.unplugged:
            raise serial.SerialException("write failed: [Errno 5] Input/output error")
        FlakySerial.data += data

    def flush(self):
        pass

    def close(self):
        pass


def test_usb_unplugged_mid_run_ends_with_link_error_naming_the_port_and_log_saved(tmp_path):
    """It used to end with AttributeError: 'NoneType' object has no attribute 'close'."""
    FlakySerial.unplugged, FlakySerial.opens, FlakySerial.data = False, 0, bytearray()
    clock = Clock()
    camera = ScriptedCamera(clock, 50)

    def event(k):
        if k == 4:
            FlakySerial.unplugged = True

    camera.event = event
    detector = ScriptedDetector(lambda k: START)
    link = SerialLink("/dev/ttyACM3", (0, 1, 2), serial_factory=FlakySerial, clock=clock,
                      sleep=lambda s: setattr(clock, "t", clock.t + s), reconnect_timeout_s=0.5,
                      max_frames_per_s=1e6, status_timeout_s=None)
    loop = DeployLoop(camera, detector, link, loading_xy=LOADING, delivery_xy=DELIVERY,
                      config=LoopConfig(video=False), out_dir=tmp_path, clock=clock,
                      robot_detector=lambda image, start: detector.detect(image))
    with pytest.raises(LinkError, match="/dev/ttyACM3") as err:
        loop.run()
    assert "stop frames" in str(err.value)
    opens_before_stop = FlakySerial.opens
    assert opens_before_stop >= 3  # the reconnects, then one more try for the stop frames
    assert link.closed
    run = read_log(tmp_path / "run.jsonl")
    assert run.end is not None and run.end["reason_kind"] == "exception"
    assert "LinkError" in run.end["error"] and "/dev/ttyACM3" in run.end["error"]
    assert len(run.steps) == 4


def test_link_health_problem_stops_cars(tmp_path):
    loop, link = run_loop(tmp_path)
    link.health = lambda: "the bridge acknowledged nothing" if link.frames_sent > 20 else None
    result = loop.run()
    assert result.reason.kind == LINK_LOST and "acknowledged nothing" in str(result.reason)
    assert_all_stopped(link)
    assert_log_closed(tmp_path, LINK_LOST)


def test_notes_and_after_stop_fields_reach_the_log(tmp_path):
    loop, link = run_loop(tmp_path, frames=6)
    loop.note("fault", kind="camera-freeze", t_s=0.3)
    loop.after_stop = lambda lp: {"stood_still_s": 1.25}
    loop.run()
    run = read_log(tmp_path / "run.jsonl")
    lines = [json.loads(x) for x in (tmp_path / "run.jsonl").read_text().splitlines()]
    faults = [x for x in lines if x["type"] == "fault"]
    assert faults == [{"type": "fault", "kind": "camera-freeze", "t_s": 0.3}]
    assert lines[0]["type"] == "header" and run.end["stood_still_s"] == 1.25
    assert run.end["stop_sent_s"] is not None


def test_a_failing_after_stop_hook_still_leaves_the_end_record(tmp_path):
    loop, link = run_loop(tmp_path, frames=4)

    def hook(lp):
        raise RuntimeError("simulator broke")

    loop.after_stop = hook
    loop.run()
    run = read_log(tmp_path / "run.jsonl")
    assert run.end["reason_kind"] == END_OF_VIDEO
    assert run.end["after_stop_error"] == "RuntimeError: simulator broke"
    assert_all_stopped(link)


def test_obstacle_boxes_and_paths_convert_between_cells_and_mm():
    """The loop's cell <-> mm conversions (``arena_from_detections``' obstacle boxes, the video's
    planned paths): a box covers the cells from its near corner's to its far corner's, a far edge on
    a cell boundary staying out of the next cell, clipped to the grid; a path's cells become their
    centres (x = (col + 0.5) * cell, y = (row + 0.5) * cell); the clearance rule's boxes stay in mm."""
    from mrt_deploy.loop import arena_from_detections, box_cells, path_points_mm
    from mrt_deploy.vision import Rect

    assert box_cells(Rect(100.0, 50.0, 100.0, 75.0), 50.0, 24, 40) == (1, 2, 2, 2)  # far x on a boundary
    assert box_cells(Rect(101.0, 49.0, 100.0, 75.0), 50.0, 24, 40) == (0, 2, 3, 3)
    assert box_cells(Rect(-30.0, 1180.0, 80.0, 100.0), 50.0, 24, 40) == (23, 0, 1, 1)  # clipped to the grid
    assert box_cells(Rect(2100.0, 0.0, 50.0, 50.0), 50.0, 24, 40)[3] <= 0  # outside: no cells
    grid = np.zeros((24, 40), dtype=np.int8)
    det = Detections({}, [Rect(100.0, 50.0, 100.0, 75.0), Rect(2100.0, 0.0, 50.0, 50.0)], grid)
    arena = arena_from_detections(det, 50.0, RobotConfig())
    assert arena.obstacles.tolist() == [[1, 2, 2, 2]]
    # the clearance rule's boxes are the measured ones in mm, not the cells rounded out (a cell
    # closer to the paths: it stopped robots on their own paths in issue 13's SIL missions)
    assert arena.obstacle_rects_mm().tolist() == [[100.0, 50.0, 200.0, 125.0], [2100.0, 0.0, 2150.0, 50.0]]
    np.testing.assert_array_equal(path_points_mm([(1, 2), (3, 4)], 50.0), [[125.0, 75.0], [225.0, 175.0]])
    assert path_points_mm([], 50.0).shape == (0, 2)
