"""SafetySupervisor rules and guarded(link): every stop path must put zero speeds on the wire.

The link is a real SerialLink on a pseudo-terminal; the test decodes what reached the line.
"""

import math
import os
import pty
import select
import tty

import pytest

from mrt_deploy import safety
from mrt_deploy.link import SerialLink
from mrt_deploy.protocol import BROADCAST_ID, Decoder
from mrt_deploy.safety import SafetySupervisor, StopReason, guarded

ROBOTS = (0, 1, 2)
SAFE_POSES = {0: (300.0, 300.0, 0.0), 1: (1000.0, 600.0, 1.0), 2: (1700.0, 900.0, -2.0)}
SAFE_COMMANDS = {0: (100.0, 100.0), 1: (50.0, 80.0), 2: (-40.0, 40.0)}


class ManualClock:
    def __init__(self):
        self.now_s = 100.0

    def __call__(self):
        return self.now_s


@pytest.fixture
def wire():
    master, slave = pty.openpty()
    tty.setraw(slave)
    yield os.ttyname(slave), master
    os.close(master)
    os.close(slave)


def read_frames(master):
    data = b""
    while select.select([master], [], [], 0.3)[0]:
        chunk = os.read(master, 4096)
        if not chunk:
            break
        data += chunk
    return Decoder().feed(data)


def assert_all_stopped(frames, after_index):
    """After the last command, zero speeds went to the broadcast id and every robot."""
    tail = frames[after_index:]
    assert tail, "no frames were sent after the commands"
    assert all(f.is_stop() for f in tail)
    assert {f.robot_id for f in tail} >= {BROADCAST_ID, *ROBOTS}


def run_loop(wire, step_poses, step_commands=None, camera_stalls_at=None, raise_in_step=None):
    """Control loop: per step check the supervisor, then send the commands. Returns
    (guard, frames on the wire, number of command frames sent before the stop, link)."""
    path, master = wire
    clock = ManualClock()
    # 0.52 s limits: off the 0.05 s step grid, so no step sits exactly on a limit
    sup = SafetySupervisor(ROBOTS, min_separation_mm=150, camera_timeout_s=0.52,
                           lost_robot_timeout_s=0.52, clock=clock)
    link = SerialLink(path, ROBOTS)
    with guarded(link) as guard:
        for step, poses in enumerate(step_poses):
            clock.now_s += 0.05
            commands = (step_commands or {}).get(step, SAFE_COMMANDS)
            if camera_stalls_at is None or step <= camera_stalls_at:
                frame_time = clock.now_s  # a fresh camera frame this step
            if raise_in_step and step == raise_in_step[0]:
                raise raise_in_step[1]
            guard.check(sup.check(poses, commands, frame_time))
            link.send_many(commands)
    frames = read_frames(master)
    return guard, frames, link.frames_sent, link


def commands_sent(frames):
    return next(i for i, f in enumerate(frames) if f.robot_id == BROADCAST_ID)


def test_normal_steps_pass_and_exit_stops_all(wire):
    guard, frames, _, link = run_loop(wire, [SAFE_POSES] * 3)
    assert guard.reason is None and link.closed
    n = commands_sent(frames)
    assert n == 9 and not frames[0].is_stop()
    assert_all_stopped(frames, n)


def test_robot_leaving_arena_stops(wire):
    out = {**SAFE_POSES, 2: (2050.0, 600.0, 0.0)}
    guard, frames, _, link = run_loop(wire, [SAFE_POSES, out, SAFE_POSES])
    assert guard.reason.kind == safety.OUT_OF_ARENA and guard.reason.robot_ids == (2,)
    assert commands_sent(frames) == 3  # only the first step's commands went out
    assert_all_stopped(frames, 3)
    assert link.closed


def test_robots_too_close_stop(wire):
    close = {**SAFE_POSES, 1: (400.0, 350.0, 0.0)}  # 112 mm from robot 0
    guard, frames, _, _ = run_loop(wire, [SAFE_POSES, SAFE_POSES, close])
    assert guard.reason.kind == safety.TOO_CLOSE and guard.reason.robot_ids == (0, 1)
    assert commands_sent(frames) == 6
    assert_all_stopped(frames, 6)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_policy_output_stops(wire, bad):
    guard, frames, _, _ = run_loop(wire, [SAFE_POSES] * 2,
                                   step_commands={1: {**SAFE_COMMANDS, 1: (bad, 10.0)}})
    assert guard.reason.kind == safety.BAD_COMMAND and guard.reason.robot_ids == (1,)
    assert commands_sent(frames) == 3
    assert_all_stopped(frames, 3)


def test_camera_silence_stops(wire):
    # last fresh frame at step 1 (t = 0.10 s); older than 0.52 s first at step 12 (t = 0.65 s)
    guard, frames, _, _ = run_loop(wire, [SAFE_POSES] * 20, camera_stalls_at=1)
    assert guard.reason.kind == safety.CAMERA_TIMEOUT
    assert commands_sent(frames) == 3 * 12
    assert_all_stopped(frames, 36)


def test_robot_lost_stops_after_timeout(wire):
    lost = {**SAFE_POSES, 1: None}
    guard, frames, _, _ = run_loop(wire, [SAFE_POSES] + [lost] * 12)
    assert guard.reason.kind == safety.ROBOT_LOST and guard.reason.robot_ids == (1,)
    # last seen at step 0 (t = 0.05 s); missing > 0.52 s first at step 11 (t = 0.60 s)
    assert commands_sent(frames) == 3 * 11
    assert_all_stopped(frames, 33)


def test_ctrl_c_stops_quietly(wire):
    guard, frames, _, link = run_loop(wire, [SAFE_POSES] * 5,
                                      raise_in_step=(2, KeyboardInterrupt()))
    assert guard.reason.kind == safety.INTERRUPTED and link.closed
    assert commands_sent(frames) == 6
    assert_all_stopped(frames, 6)


def test_any_exception_stops_then_propagates(wire):
    path, master = wire
    link = SerialLink(path, ROBOTS)
    with pytest.raises(ZeroDivisionError):
        with guarded(link):
            link.send(0, 100, 100)
            _ = 1 / 0
    frames = read_frames(master)
    assert not frames[0].is_stop()
    assert_all_stopped(frames, 1)
    assert link.closed


def test_supervisor_rules_directly():
    clock = ManualClock()
    sup = SafetySupervisor(ROBOTS, arena_margin_mm=20, clock=clock)
    assert sup.check(SAFE_POSES, SAFE_COMMANDS, clock.now_s) is None
    edge = {**SAFE_POSES, 0: (-15.0, 600.0, 0.0)}  # inside the 20 mm margin
    assert sup.check(edge, SAFE_COMMANDS, clock.now_s) is None
    reason = sup.check({**SAFE_POSES, 0: (math.nan, 0.0, 0.0)}, SAFE_COMMANDS, clock.now_s)
    assert isinstance(reason, StopReason) and reason.kind == safety.BAD_COMMAND
    clock.now_s += 0.6  # no new frame stamp: the last one is 0.6 s old
    assert sup.check(SAFE_POSES, SAFE_COMMANDS, None).kind == safety.CAMERA_TIMEOUT
    assert "no camera frame for 0.60 s" in str(sup.check(SAFE_POSES, SAFE_COMMANDS, None))
