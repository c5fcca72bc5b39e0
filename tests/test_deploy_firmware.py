"""Bridge and car firmware logic against fake micro:bit radio/uart/i2c/clock objects."""

import pytest

from mrt_deploy import protocol
from mrt_deploy.firmware import bridge, car
from mrt_deploy.protocol import Decoder, Frame, encode, encode_stop_all


class FakeClock:
    """``utime`` stand-in: ticks_ms / ticks_diff / sleep_ms on a manual clock."""

    def __init__(self):
        self.now_ms = 1000

    def ticks_ms(self):
        return self.now_ms

    def ticks_diff(self, new, old):
        return new - old

    def sleep_ms(self, ms):
        self.now_ms += ms


class FakeRadio:
    def __init__(self):
        self.inbox = []
        self.sent = []

    def receive_bytes(self):
        return self.inbox.pop(0) if self.inbox else None

    def send_bytes(self, data):
        self.sent.append(bytes(data))


class FakeUart:
    def __init__(self):
        self.buffer = b""
        self.written = b""

    def write(self, data):
        self.written += bytes(data)

    def any(self):
        return len(self.buffer)

    def read(self):
        data, self.buffer = self.buffer, b""
        return data or None


class FakeI2C:
    """Records PCA9685 writes and keeps the duty of each channel."""

    def __init__(self):
        self.writes = []
        self.registers = {}

    def write(self, addr, buf):
        assert addr == car.PCA9685_ADDR
        self.writes.append(bytes(buf))
        for i, value in enumerate(buf[1:]):
            self.registers[buf[0] + i] = value

    def duty(self, channel):
        base = car.LED0_ON_L + 4 * channel
        return self.registers.get(base + 2, 0) | (self.registers.get(base + 3, 0) << 8)


class RecordingMotors:
    def __init__(self):
        self.calls = []

    def set_speeds(self, left, right):
        self.calls.append((left, right))

    def stop(self):
        self.calls.append("stop")


def make_car(robot_id=1):
    clock, radio, motors = FakeClock(), FakeRadio(), RecordingMotors()
    return car.CarController(robot_id, radio, motors, clock), clock, radio, motors


def test_car_obeys_own_id_and_broadcast_only():
    ctl, _clock, radio, motors = make_car(robot_id=1)
    radio.inbox += [encode(2, 500, 500, 0) + encode(1, 120, -80, 1), encode_stop_all(2)]
    ctl.step()
    assert motors.calls == ["stop", (120, -80), "stop"]
    assert ctl.commands == 2 and not ctl.moving


def test_car_ignores_garbage_packets():
    ctl, _clock, radio, motors = make_car(robot_id=0)
    radio.inbox += [b"\x00\xfd\x13garbage", encode(0, 50, 60, 3)]
    ctl.step()
    assert motors.calls[-1] == (50, 60)
    assert ctl.decoder.bad_bytes > 0


def test_watchdog_stops_after_300_ms_without_valid_command():
    ctl, clock, radio, motors = make_car(robot_id=0)
    radio.inbox.append(encode(0, 100, 100, 0))
    ctl.step()
    assert ctl.moving
    clock.now_ms += 200
    radio.inbox.append(encode(0, 100, 90, 1))  # refreshed at t = 200 ms
    ctl.step()
    clock.now_ms += 299
    radio.inbox.append(encode(5, 0, 0, 2) + b"\xfdnoise")  # other car + garbage: no refresh
    ctl.step()
    assert ctl.moving and motors.calls[-1] == (100, 90)
    clock.now_ms += 1
    ctl.step()
    assert not ctl.moving and motors.calls[-1] == "stop" and ctl.watchdog_stops == 1
    clock.now_ms += 1000
    ctl.step()
    assert ctl.watchdog_stops == 1  # already stopped: no repeated stops


def test_yahboom_motor_driver_registers():
    i2c, clock = FakeI2C(), FakeClock()
    motors = car.YahboomMotors(i2c, clock, max_speed_mm_s=300)
    # PCA9685 init: sleep, prescale for 50 Hz (121), wake, restart with auto-increment.
    assert i2c.writes[:4] == [bytes([0x00, 0x10]), bytes([0xFE, 121]), bytes([0x00, 0x00]),
                              bytes([0x00, 0xA1])]
    motors.set_speeds(300, -150)
    assert i2c.duty(car.LEFT_FORWARD_CH) == 4095 and i2c.duty(car.LEFT_BACKWARD_CH) == 0
    assert i2c.duty(car.RIGHT_FORWARD_CH) == 0
    assert i2c.duty(car.RIGHT_BACKWARD_CH) == int(350 + (4095 - 350) * 0.5)
    motors.set_speeds(1000, 0.2)  # clamps at full duty; below 1 mm/s is off
    assert i2c.duty(car.LEFT_FORWARD_CH) == 4095 and i2c.duty(car.RIGHT_FORWARD_CH) == 0
    motors.stop()
    assert all(i2c.duty(ch) == 0 for ch in (12, 13, 14, 15))


def test_car_with_real_driver_stops_motors_on_watchdog():
    i2c, clock, radio = FakeI2C(), FakeClock(), FakeRadio()
    ctl = car.CarController(2, radio, car.YahboomMotors(i2c, clock), clock)
    radio.inbox.append(encode(2, 200, 200, 0))
    ctl.step()
    assert i2c.duty(car.LEFT_FORWARD_CH) > 0 and i2c.duty(car.RIGHT_FORWARD_CH) > 0
    clock.now_ms += car.WATCHDOG_TIMEOUT_MS
    ctl.step()
    assert all(i2c.duty(ch) == 0 for ch in (12, 13, 14, 15))


@pytest.mark.parametrize("bad", [255, -1, True, False, 1.0, "1", None])
def test_car_rejects_broadcast_bool_and_non_integer_ids(bad):
    """``robot_id=True`` used to be accepted as robot 1."""
    with pytest.raises(ValueError, match="robot_id must be an int in 0..254"):
        car.CarController(bad, FakeRadio(), RecordingMotors(), FakeClock())


def test_bridge_forwards_only_valid_frames_in_packets_of_five():
    uart, radio = FakeUart(), FakeRadio()
    b = bridge.Bridge(uart, radio)
    frames = [encode(i % 3, 10 * i, -10 * i, i) for i in range(6)]
    uart.buffer = b"\x01\x02garbage" + b"".join(frames[:3]) + b"\xfd\x05" + b"".join(frames[3:])
    assert b.step() == 6
    assert [len(p) for p in radio.sent] == [60, 12] and bridge.FRAMES_PER_PACKET == 5
    received = Decoder().feed(b"".join(radio.sent))
    assert received == [Frame(i % 3, 10 * i, -10 * i, i) for i in range(6)]
    assert b.decoder.bad_bytes > 0
    assert b.step() == 0 and len(radio.sent) == 2  # nothing new on the line


def test_bridge_then_car_end_to_end():
    uart, air = FakeUart(), FakeRadio()
    b = bridge.Bridge(uart, air)
    ctl, _clock, car_radio, motors = make_car(robot_id=0)
    uart.buffer = encode(0, 77, 66, 0)
    b.step()
    car_radio.inbox += air.sent
    ctl.step()
    assert motors.calls[-1] == (77, 66)


def test_read_robot_id_from_file(tmp_path):
    (tmp_path / "robot_id.txt").write_text("2\n")
    assert car.read_robot_id(str(tmp_path / "robot_id.txt")) == 2
    assert car.read_robot_id(str(tmp_path / "missing.txt"), default=5) == 5


# -- issue 11 ---------------------------------------------------------------------------------
class StreamingRadio(FakeRadio):
    """A radio that always has a packet waiting (other cars' frames); each read takes 1 ms."""

    def __init__(self, clock, packet):
        super().__init__()
        self.clock, self.packet, self.reads = clock, packet, 0

    def receive_bytes(self):
        self.reads += 1
        if self.reads > 2000:  # the stream ends after 2 s (the old firmware's stop time)
            return None
        self.clock.now_ms += 1
        if self.inbox:
            return self.inbox.pop(0)
        return self.packet


class StampedMotors(RecordingMotors):
    def __init__(self, clock):
        super().__init__()
        self.clock, self.stopped_at_ms = clock, []

    def stop(self):
        super().stop()
        self.stopped_at_ms.append(self.clock.now_ms)


def test_watchdog_fires_at_300_ms_whatever_arrives():
    """A steady stream of other cars' frames used to keep the car in its read loop: the stop
    came at 2,000 ms instead of 300 ms."""
    clock = FakeClock()
    other = b"".join(encode(rid, 200, 200, 0) for rid in (2, 3, 4, 5, 6))
    radio = StreamingRadio(clock, other)
    motors = StampedMotors(clock)
    ctl = car.CarController(1, radio, motors, clock)
    radio.inbox.append(encode(1, 150, 150, 0))
    t0 = clock.now_ms + 1  # the command is read 1 ms from now
    for _ in range(2000):
        if not ctl.moving and ctl.commands:
            break
        ctl.step()
    assert ctl.commands == 1 and not ctl.moving and ctl.watchdog_stops == 1
    assert motors.stopped_at_ms[-1] - t0 == car.WATCHDOG_TIMEOUT_MS == 300


def test_car_refuses_a_frame_of_another_protocol_version_and_stops():
    ctl, _clock, radio, motors = make_car(robot_id=1)
    radio.inbox.append(encode(1, 100, 100, 0))
    ctl.step()
    assert ctl.moving and ctl.refused_version is None
    radio.inbox.append(encode(1, 200, 200, 1, version=3))  # a newer host
    ctl.step()
    assert not ctl.moving and motors.calls[-1] == "stop" and ctl.refused_version == 3
    assert ctl.commands == 1  # the foreign frame drove nothing


def test_bridge_never_forwards_garbage():
    """Its docstring promises so: 2 MB of random bytes (the CRC-8 bridge forwarded 2 garbage
    frames per MB) reach the radio as nothing at all."""
    import random

    uart, radio = FakeUart(), FakeRadio()
    b = bridge.Bridge(uart, radio)
    data = random.Random(7).randbytes(2_000_000)
    for k in range(0, len(data), 512):
        uart.buffer = data[k:k + 512]
        b.step()
    assert radio.sent == [] and b.packets_sent == 0 and b.decoder.frames == 0
    assert b.decoder.bad_bytes + b.decoder.pending() == len(data)


def test_bridge_does_not_forward_other_versions_and_reports_them():
    uart, radio = FakeUart(), FakeRadio()
    b = bridge.Bridge(uart, radio)
    uart.buffer = encode(0, 100, 100, 0, version=3)
    b.step()
    assert radio.sent == []
    (status,) = Decoder(accept=(protocol.MSG_STATUS,)).feed(uart.written)
    assert status.foreign_version()


def test_bridge_acknowledges_frames_and_sends_a_heartbeat():
    clock, uart, radio = FakeClock(), FakeUart(), FakeRadio()
    b = bridge.Bridge(uart, radio, clock)
    statuses = Decoder(accept=(protocol.MSG_STATUS,))
    uart.buffer = encode(0, 10, 10, 41) + encode(1, 10, 10, 42)
    b.step()
    (ack,) = statuses.feed(uart.written)
    assert ack.ack_seq == 42 and ack.frames_in == 2 and ack.silent_ms == 0
    uart.written = b""
    for _ in range(35):  # 350 ms without anything from the host
        clock.now_ms += 10
        b.step()
    beats = statuses.feed(uart.written)
    assert len(beats) == 3 and [s.silent_ms for s in beats] == [100, 200, 300]
    assert all(s.ack_seq == 42 for s in beats)


def _legacy_frames(n):
    """Protocol version 1 as the old host wrote it: 0xA5, id, l, l, r, r, seq, CRC-8."""
    out = b""
    for seq in range(n):
        body = bytes([1, 100, 0, 100, 0, seq])
        out += bytes([0xA5]) + body + bytes([protocol._crc8(body)])
    return out


def test_old_host_and_old_bridge_are_refused_loudly():
    """The reverse of the version check: this firmware sees the unversioned v1 frames of an
    old host (bridge) or old bridge (car), drives nothing, and says so."""
    uart, radio = FakeUart(), FakeRadio()
    b = bridge.Bridge(uart, radio)
    uart.buffer = _legacy_frames(4)
    b.step()
    assert radio.sent == [] and b.legacy_host
    ctl, _clock, car_radio, motors = make_car(robot_id=1)
    car_radio.inbox.append(encode(1, 50, 50, 0))
    ctl.step()
    car_radio.inbox.append(_legacy_frames(4))
    ctl.step()
    assert ctl.refused_version == 1 and not ctl.moving and ctl.commands == 1
    assert protocol._crc8(b"123456789") == 0xF4  # CRC-8/SMBUS check value (the v1 checksum)


def test_random_bytes_do_not_look_like_an_old_host():
    import random

    data = random.Random(8).randbytes(1_000_000)
    assert not protocol.looks_like_legacy(data)
    assert protocol.looks_like_legacy(b"\x00" + _legacy_frames(2) + b"\x01")
    assert not protocol.looks_like_legacy(_legacy_frames(1))
