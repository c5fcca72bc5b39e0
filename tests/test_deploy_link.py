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


class FlakyPort:
    """A serial factory of `FakeSerial`s that counts its opens (`opens`); open k (k = 1, 2, ...)
    raises SerialException(message) where `fails(k)`: the device not back (yet)."""

    def __init__(self, fails, message="could not open port {port}"):
        self.opens, self.fails, self.message = 0, fails, message

    def __call__(self, port, **kwargs):
        self.opens += 1
        if self.fails(self.opens):
            raise serial.SerialException(self.message.format(port=port))
        return FakeSerial(port, **kwargs)


@pytest.fixture
def fake_time():
    """A `FakeTime` at 0 s, and `FakeSerial`'s log emptied, no write failing."""
    FakeSerial.log, FakeSerial.fail_writes = [], 0
    return FakeTime()


def test_rate_limit_spaces_frames(fake_time):
    t = fake_time
    link = SerialLink("fake", robot_ids=(0, 1), max_frames_per_s=50, serial_factory=FakeSerial,
                      clock=t.clock, sleep=t.sleep)
    for i in range(12):
        link.send(i % 2, 10, 10)
    # burst of 2 (one per robot), then one frame per 20 ms: 10 more frames need 200 ms
    assert t.now == pytest.approx(10 / 50, rel=1e-6)
    assert len(Decoder().feed(FakeSerial.log[0].data)) == 12


def test_reconnects_after_unplug_with_backoff(fake_time):
    t = fake_time
    FakeSerial.fail_writes = 1
    # the first two reopen attempts (opens 2 and 3): the device is not back yet
    flaky_factory = FlakyPort(lambda k: 2 <= k <= 3)
    link = SerialLink("fake", robot_ids=(0,), serial_factory=flaky_factory, clock=t.clock,
                      sleep=t.sleep, backoff_start_s=0.1)
    link.send(0, 42, 43)
    assert link.reconnects == 1 and t.sleeps == [0.1, 0.2]
    assert Decoder().feed(FakeSerial.log[-1].data) == [Frame(0, 42, 43, 0)]


def test_gives_up_when_port_stays_gone(fake_time):
    t = fake_time
    FakeSerial.fail_writes = 1
    link = SerialLink("fake", robot_ids=(0,), serial_factory=FlakyPort(lambda k: k > 1, "gone"),
                      clock=t.clock, sleep=t.sleep, reconnect_timeout_s=1.0)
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


# -- issue 11: the bridge's reports, and a port that is gone for good ------------------------
from mrt_deploy import protocol  # noqa: E402
from mrt_deploy.firmware import bridge as bridge_fw  # noqa: E402


class WireToBridge:
    """A serial port whose other end is the real bridge firmware (``firmware/bridge.py``) on a
    fake clock; ``drop`` makes the line lose every byte the host writes."""

    def __init__(self, t, port="wire", **kwargs):
        self.t, self.port, self.drop, self.to_bridge, self.to_host = t, port, False, b"", b""
        self.radio = []
        wire = self

        class Uart:
            def any(self):
                return len(wire.to_bridge)

            def read(self):
                data, wire.to_bridge = wire.to_bridge, b""
                return data

            def write(self, data):
                wire.to_host += bytes(data)

        class Radio:
            def send_bytes(self, data):
                wire.radio.append((wire.t.now, bytes(data)))

        class Clock:
            def ticks_ms(self):
                return int(round(wire.t.now * 1000))

            def ticks_diff(self, a, b):
                return a - b

        self.bridge = bridge_fw.Bridge(Uart(), Radio(), Clock())

    def write(self, data):
        if not self.drop:
            self.to_bridge += data
        self.bridge.step()

    def read(self, n):
        self.bridge.step()
        data, self.to_host = self.to_host[:n], self.to_host[n:]
        return data

    def flush(self):
        pass

    def close(self):
        pass


class BridgeClock(FakeTime):
    """Sleeping lets the bridge run (its heartbeat)."""

    wire = None

    def sleep(self, s):
        super().sleep(s)
        if self.wire is not None:
            self.wire.bridge.step()


def bridged_link(**kwargs):
    t = BridgeClock()
    wire = WireToBridge(t)
    t.wire = wire
    link = SerialLink("wire", robot_ids=(0, 1), serial_factory=lambda port, **kw: wire,
                      clock=t.clock, sleep=t.sleep, **kwargs)
    return link, wire, t


def test_health_is_fine_while_the_bridge_acknowledges():
    link, wire, t = bridged_link()
    for _ in range(20):
        t.now += 0.1
        link.send_many({0: (100, 100), 1: (50, 50)})
        assert link.health() is None
    assert link.statuses >= 20 and link.acked_s == pytest.approx(t.now)
    assert len(wire.radio) == 40  # the bridge runs after every write here: one frame a packet


def test_lost_bytes_are_noticed_through_missing_acknowledgements_and_the_stop_confirmed():
    """The line drops every byte from 1.0 s: the bridge's heartbeat goes on, its
    acknowledgements stop; the host reports it within ack_timeout_s and, after stop_all,
    knows the cars stood still because the bridge put nothing on the radio for 300 ms."""
    link, wire, t = bridged_link(ack_timeout_s=0.3)
    problem, at = None, None
    for k in range(30):
        t.now = 0.1 * (k + 1)
        if t.now >= 1.0 - 1e-9:
            wire.drop = True
        link.send_many({0: (100, 100), 1: (50, 50)})
        problem = link.health()
        if problem:
            at = t.now
            break
    assert problem and "acknowledged none" in problem and "'wire'" in problem
    assert 1.3 - 1e-6 < at <= 1.4 + 1e-6
    link.stop_all()
    kind, when = link.stop_confirmation
    assert kind == "watchdog" and when - wire.radio[-1][0] >= 0.3 - 1e-9
    wire.drop = False
    link.stop_all()
    assert link.stop_confirmation[0] == "acknowledged"
    stops = Decoder().feed(b"".join(p for _, p in wire.radio[-2:]))
    assert stops[-3:] == [Frame(BROADCAST_ID, 0, 0, stops[-3].seq), Frame(0, 0, 0, stops[-2].seq),
                          Frame(1, 0, 0, stops[-1].seq)]


def test_no_status_from_the_bridge_is_a_problem(fake_time):
    t = fake_time
    link = SerialLink("silent", robot_ids=(0,), serial_factory=FakeSerial, clock=t.clock,
                      sleep=t.sleep, status_timeout_s=1.0)
    assert link.health() is None
    t.now = 1.01
    assert "no status from the bridge on 'silent'" in link.health()


def test_a_bridge_of_another_protocol_version_is_a_loud_link_error():
    link, wire, t = bridged_link()
    wire.to_host = protocol.encode_status(0, 0, 0, 0, 0, version=3)
    with pytest.raises(LinkError, match="speaks protocol version 3"):
        link.health()
    link2, wire2, _ = bridged_link()
    wire2.to_bridge = protocol.encode(0, 10, 10, 0, version=3)  # a newer host's frame
    wire2.bridge.step()
    with pytest.raises(LinkError, match="refused frames of another protocol version"):
        link2.health()


def test_unplugged_for_good_ends_in_link_errors_naming_the_port_not_attribute_error(fake_time):
    """USB pulled mid-run: the send gives up with a LinkError naming the port, and stop_all
    (the loop's way out) tries once more, then raises a LinkError naming the port; it used
    to die with AttributeError: 'NoneType' object has no attribute 'close'."""
    t = fake_time
    FakeSerial.fail_writes = 1
    factory = FlakyPort(lambda k: k > 1, "[Errno 2] could not open port {port}")
    link = SerialLink("/dev/ttyACM7", robot_ids=(0,), serial_factory=factory, clock=t.clock,
                      sleep=t.sleep, reconnect_timeout_s=1.0)
    with pytest.raises(LinkError, match="/dev/ttyACM7"):
        link.send(0, 1, 1)
    tries = factory.opens
    with pytest.raises(LinkError, match="could not send the stop frames: serial port "
                                        "'/dev/ttyACM7' is gone"):
        link.stop_all()
    assert factory.opens == tries + 1  # it did try to reopen the port for the stop frames
    link.close()
    assert link.closed


def test_guarded_block_ends_with_link_error_when_the_port_is_gone(fake_time):
    from mrt_deploy.safety import guarded

    t = fake_time
    FakeSerial.fail_writes = 10 ** 6
    link = SerialLink("/dev/ttyACM9", robot_ids=(0,), serial_factory=FakeSerial, clock=t.clock,
                      sleep=t.sleep, reconnect_timeout_s=0.5)
    with pytest.raises(LinkError, match="/dev/ttyACM9"):
        with guarded(link):
            link.send(0, 5, 5)
    assert link.closed


@pytest.mark.parametrize("bad", [True, 1.0, "1", None])
def test_link_refuses_bool_and_non_integer_robot_ids(bad):
    """int(True) == 1: the link used to cast robot ids, so True drove robot 1."""
    with pytest.raises(ValueError, match="robot_ids: a robot id is an int"):
        DryRunLink(robot_ids=(0, bad), stream=io.StringIO())
    link = DryRunLink(robot_ids=(0, 1), stream=io.StringIO())
    with pytest.raises(ValueError, match="robot_id: a robot id is an int"):
        link.send(bad, 10, 10)
    assert link.frames_sent == 0
    import numpy as np

    link.send(np.int64(1), 10, 10)  # numpy integers are integers
    assert link.frames_sent == 1


def test_stop_frames_never_wait_for_the_rate_limit(fake_time):
    t = fake_time
    link = SerialLink("fake", robot_ids=(0, 1, 2), max_frames_per_s=1, serial_factory=FakeSerial,
                      clock=t.clock, sleep=t.sleep, status_timeout_s=None)
    for rid in (0, 1, 2):
        link.send(rid, 10, 10)  # the bucket (burst 3) is empty now
    link.stop_all()
    assert t.sleeps == [] and link.frames_sent == 3 + 8
    assert len(Decoder().feed(FakeSerial.log[0].data)) == 11


def test_traffic_has_no_v1_start_byte_so_an_old_car_never_reads_a_command():
    """An old car (protocol v1: 0xA5 + CRC-8) would read a command at about 1 in 256 of the
    0xA5 bytes in the new traffic; the host leaves none in it (a speed with a 0xA5 byte moves
    towards zero, sequence numbers are skipped), so the old car hears no frame start at all."""
    import random

    rng = random.Random(4)
    link = DryRunLink(robot_ids=(0, 1, 2), stream=io.StringIO(), max_wheel_speed_mm_s=32767,
                      max_frames_per_s=1e9)
    written = []
    link._write = written.append
    # int16 speeds with a 0xA5 byte -> the nearest towards zero without one
    moved = {165: 164, -91: -90, 421: 420, -23131: -23040, 0: 0, 200: 200}
    wanted = []
    for _ in range(5000):
        right = rng.choice(list(moved))
        left = rng.randrange(-400, 401)
        link.send(rng.randrange(3), left, right)
        wanted.append((left, moved[right]))
    link.stop_all()
    data = b"".join(written)
    assert protocol.LEGACY_START_BYTE not in data
    frames = Decoder().feed(data)
    assert len(frames) == 5008 and all(f.is_stop() for f in frames[-8:])
    for f, (left, right) in zip(frames, wanted):
        assert f.right_mm_s == right
        assert f.left_mm_s == left or (abs(f.left_mm_s - left) == 1 and left & 0xFF == 0xA5)
    steps = [(b.seq - a.seq) % 256 for a, b in zip(frames, frames[1:])]
    assert min(steps) >= 1 and max(steps) > 1  # sequence numbers skipped, never repeated
    one = DryRunLink(robot_ids=(165,), stream=io.StringIO())
    frame = one.send(165, 10, 10)
    assert frame.count(protocol.LEGACY_START_BYTE) == 1  # robot 165's own id byte
