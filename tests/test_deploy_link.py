"""Host serial link (mrt_deploy/link.py) through a pseudo-terminal, plus fakes for unplugging."""

import io
import os
import pty
import select
import termios
import tty

import pytest
import serial

from mrt_deploy import cli
from mrt_deploy.link import DryRunLink, LinkError, SerialLink
from mrt_deploy.protocol import BROADCAST_ID, Decoder, Frame, encode


@pytest.fixture
def pty_port():
    """(slave device path, master fd): the link writes to the path, the test reads the fd."""
    master, slave = pty.openpty()
    tty.setraw(slave)  # binary-safe: no newline translation or echo on the line
    attrs = termios.tcgetattr(slave)
    attrs[3] &= ~termios.ECHO
    termios.tcsetattr(slave, termios.TCSANOW, attrs)
    path = os.ttyname(slave)
    yield path, master, slave
    os.close(master)
    os.close(slave)


def read_all(master, timeout_s=0.5):
    data = b""
    while True:
        ready, _, _ = select.select([master], [], [], timeout_s)
        if not ready:
            return data
        chunk = os.read(master, 4096)
        if not chunk:
            return data
        data += chunk
        timeout_s = 0.05


def test_frames_arrive_and_garbage_is_counted(pty_port):
    path, master, slave = pty_port
    garbage = b"\x00\x01\x02hello\xff"
    with SerialLink(path, robot_ids=(0, 1)) as link:
        link.send(0, 120.4, -80.0)
        os.write(slave, garbage)  # noise on the line between frames
        link.send_many({1: (55, 66)})
        decoder = Decoder()
        frames = decoder.feed(read_all(master))
        assert frames == [Frame(0, 120, -80, 0), Frame(1, 55, 66, 1)]
        assert decoder.bad_bytes == len(garbage) and decoder.bad_checksums == 0
    # leaving the block stopped every car: broadcast + per robot, twice
    stops = decoder.feed(read_all(master))
    assert stops and all(f.is_stop() for f in stops)
    assert {f.robot_id for f in stops} == {BROADCAST_ID, 0, 1}
    assert link.closed


def test_speeds_are_clamped_and_nan_rejected(pty_port):
    path, master, _slave = pty_port
    link = SerialLink(path, robot_ids=(0,), max_wheel_speed_mm_s=300)
    link.send(0, 1000, -1000)
    with pytest.raises(ValueError, match="non-finite"):
        link.send(0, float("nan"), 0)
    link.close()
    assert Decoder().feed(read_all(master)) == [Frame(0, 300, -300, 0)]


class FakeTime:
    def __init__(self):
        self.now = 0.0
        self.sleeps = []

    def clock(self):
        return self.now

    def sleep(self, s):
        self.sleeps.append(s)
        self.now += s


class FakeSerial:
    """Records writes; ``fail_writes`` writes raise SerialException (cable pulled)."""

    log: list = []
    fail_writes = 0

    def __init__(self, port, **kwargs):
        self.port = port
        self.data = b""
        FakeSerial.log.append(self)

    def write(self, data):
        if FakeSerial.fail_writes > 0:
            FakeSerial.fail_writes -= 1
            raise serial.SerialException("device reports readiness to read but returned no data")
        self.data += data

    def flush(self):
        pass

    def close(self):
        pass


def test_rate_limit_spaces_frames():
    t = FakeTime()
    FakeSerial.log, FakeSerial.fail_writes = [], 0
    link = SerialLink("fake", robot_ids=(0, 1), max_frames_per_s=50, serial_factory=FakeSerial,
                      clock=t.clock, sleep=t.sleep)
    for i in range(12):
        link.send(i % 2, 10, 10)
    # burst of 2 (one per robot), then one frame per 20 ms: 10 more frames need 200 ms
    assert t.now == pytest.approx(10 / 50, rel=1e-6)
    assert len(Decoder().feed(FakeSerial.log[0].data)) == 12


def test_reconnects_after_unplug_with_backoff():
    t = FakeTime()
    FakeSerial.log, FakeSerial.fail_writes = [], 1

    opens = {"n": 0}

    def flaky_factory(port, **kwargs):
        opens["n"] += 1
        if 2 <= opens["n"] <= 3:  # first two reopen attempts: the device is not back yet
            raise serial.SerialException(f"could not open port {port}")
        return FakeSerial(port, **kwargs)

    link = SerialLink("fake", robot_ids=(0,), serial_factory=flaky_factory, clock=t.clock,
                      sleep=t.sleep, backoff_start_s=0.1)
    link.send(0, 42, 43)
    assert link.reconnects == 1 and t.sleeps == [0.1, 0.2]
    assert Decoder().feed(FakeSerial.log[-1].data) == [Frame(0, 42, 43, 0)]


def test_gives_up_when_port_stays_gone():
    t = FakeTime()
    FakeSerial.log, FakeSerial.fail_writes = [], 1
    opens = {"n": 0}

    def factory(port, **kwargs):
        opens["n"] += 1
        if opens["n"] > 1:
            raise serial.SerialException("gone")
        return FakeSerial(port, **kwargs)

    link = SerialLink("fake", robot_ids=(0,), serial_factory=factory, clock=t.clock,
                      sleep=t.sleep, reconnect_timeout_s=1.0)
    with pytest.raises(LinkError, match="did not come back within 1.0 s"):
        link.send(0, 1, 1)
    assert t.now <= 1.0


def test_missing_port_is_a_clear_error_and_cli_exit_2(capsys):
    with pytest.raises(LinkError, match="/dev/mrt-no-such-port"):
        SerialLink("/dev/mrt-no-such-port")
    assert cli.main(["stop", "--port", "/dev/mrt-no-such-port"]) == 2
    err = capsys.readouterr().err
    assert "cannot open serial port '/dev/mrt-no-such-port'" in err and "--dry-run" in err


def test_dry_run_prints_frames():
    out = io.StringIO()
    with DryRunLink(robot_ids=(3,), stream=out) as link:
        link.send(3, 100, -100)
    lines = out.getvalue().splitlines()
    assert lines[0] == f"robot=3 left=100 right=-100 seq=0 bytes={encode(3, 100, -100, 0).hex()}"
    assert "robot=all left=0 right=0" in lines[1] and "robot=3 left=0 right=0" in lines[2]
    assert len(lines) == 5  # command + 2 x (broadcast stop + robot 3 stop)


def test_closed_link_refuses_to_send():
    link = DryRunLink(stream=io.StringIO())
    link.close()
    with pytest.raises(LinkError, match="closed"):
        link.send(0, 1, 1)
