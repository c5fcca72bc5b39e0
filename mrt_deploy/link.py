"""Host side of the radio link: wheel-speed frames to the bridge micro:bit over USB serial.

``SerialLink`` opens the port with pyserial, rate-limits frames (a token bucket of
``max_frames_per_s``), clamps speeds to ``max_wheel_speed_mm_s``, reconnects with exponential
backoff when the board is unplugged, and stops every car when used as a context manager.
``DryRunLink`` has the same interface and prints each frame instead of sending it.

The bridge reports back (``protocol.encode_status``: an acknowledgement of the frames it got
and a 100 ms heartbeat). ``SerialLink.health()`` reads those reports and says what is wrong:
no status at all (a dead line, or a bridge with other firmware), frames that the bridge never
acknowledged (bytes lost on the way: the cars' watchdog stops them), a bridge that speaks
another protocol version (a ``LinkError``). After ``stop_all`` the link waits briefly for the
bridge to acknowledge the stop frames (``stop_confirmation``), so the host knows the cars
stopped: by the stop frames, or because the bridge put nothing on the radio for longer than the
cars' 300 ms watchdog.

The frames the host writes carry no byte 0xA5, the start byte of protocol version 1 (the id
byte of robot 165 aside; ``_LinkBase._encode``): a car still running version-1 firmware finds
no frame in the new traffic and stays stopped, instead of reading a random command from one
0xA5 byte in 256.

When the port is gone for good (USB unplugged) ``send`` raises ``LinkError`` naming the port
after ``reconnect_timeout_s``; a later ``stop_all`` tries once more to open the port and send
the stop frames, and raises ``LinkError`` (naming the port) when it cannot.

Usage (the later hardware loop)::

    with SerialLink("/dev/ttyACM0", robot_ids=(0, 1, 2)) as link:
        link.send(0, left_mm_s=120.0, right_mm_s=80.0)
        link.send_many({1: (50, 50), 2: (0, 0)})
    # leaving the block sent zero speeds to every car and closed the port

One module, on purpose: ``SerialLink`` and ``DryRunLink`` are the two implementations of one
``_LinkBase`` interface and share its rate limit, clamping, encoding and stop logic.
"""

from __future__ import annotations

import abc
import collections
import numbers
import sys
import time
from collections.abc import Callable, Iterable, Mapping
from typing import TextIO

import serial

from mrt_deploy import protocol


class LinkError(RuntimeError):
    """The serial link cannot be opened or stays unreachable; the message says what to do."""


CAR_WATCHDOG_S = 0.3  # the car firmware's watchdog (firmware/car.py WATCHDOG_TIMEOUT_MS)


def _no_legacy_byte(speed_mm_s: float) -> int:
    """The whole mm/s nearest ``speed_mm_s`` whose int16 bytes are not 0xA5 (see _encode)."""
    v = int(round(speed_mm_s))
    while (v & 0xFF) == protocol.LEGACY_START_BYTE or ((v >> 8) & 0xFF) == protocol.LEGACY_START_BYTE:
        v += -1 if v > 0 else 1
    return v


def _robot_id(value, name: str) -> int:
    """An integer robot id (numpy integers too); a bool or a float is refused, not cast."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{name}: a robot id is an int in 0..254, got {value!r}")
    return int(value)


class _TokenBucket:
    """At most ``rate_per_s`` events per second on average, bursts up to ``burst``."""

    def __init__(self, rate_per_s: float, burst: int, clock: Callable[[], float],
                 sleep: Callable[[float], None]):
        if rate_per_s <= 0:
            raise ValueError(f"max_frames_per_s must be > 0, got {rate_per_s}")
        self.rate_per_s = rate_per_s
        self.burst = max(1, burst)
        self.tokens = float(self.burst)
        self.clock = clock
        self.sleep = sleep
        self.last_s = clock()

    def acquire(self) -> None:
        while True:
            now = self.clock()
            self.tokens = min(self.burst, self.tokens + (now - self.last_s) * self.rate_per_s)
            self.last_s = now
            if self.tokens >= 1.0 - 1e-9:  # tolerance: float sums after an exact sleep
                self.tokens = max(0.0, self.tokens - 1.0)
                return
            self.sleep((1.0 - self.tokens) / self.rate_per_s)


class _LinkBase(abc.ABC):
    """Sequence numbers, clamping, rate limit and all-stop; subclasses provide ``_write``."""

    def __init__(self, robot_ids: Iterable[int], max_frames_per_s: float,
                 max_wheel_speed_mm_s: float, clock: Callable[[], float],
                 sleep: Callable[[float], None]):
        self.robot_ids = tuple(_robot_id(i, "robot_ids") for i in robot_ids)
        for rid in self.robot_ids:
            if not 0 <= rid < protocol.BROADCAST_ID:
                raise ValueError(f"robot id {rid} is outside 0..254 (255 is the broadcast id)")
        if max_wheel_speed_mm_s <= 0:
            raise ValueError(f"max_wheel_speed_mm_s must be > 0, got {max_wheel_speed_mm_s}")
        self.max_wheel_speed_mm_s = float(max_wheel_speed_mm_s)
        self._bucket = _TokenBucket(max_frames_per_s, max(1, len(self.robot_ids)), clock, sleep)
        self._seq = 0
        self.frames_sent = 0
        self.closed = False
        self.stop_sent_s: float | None = None  # when stop_all last wrote its frames (clock)
        self.stop_confirmation: tuple[str, float] | None = None  # see SerialLink

    # -- subclass hooks -------------------------------------------------------------------
    @abc.abstractmethod
    def _write(self, data: bytes) -> None:
        """Put ``data`` (one or more whole frames) on the wire."""

    def _close(self) -> None:
        pass

    def _sent(self, seq: int) -> None:
        """Hook: frame ``seq`` went on the wire."""

    # -- public API -----------------------------------------------------------------------
    def health(self) -> str | None:
        """What is wrong with the link now (None: nothing known to be wrong)."""
        return None

    def _next_seq(self) -> int:
        seq = self._seq
        self._seq = (self._seq + 1) & 0xFF
        return seq

    def _encode(self, robot_id: int, left_mm_s: float, right_mm_s: float) -> tuple[int, bytes]:
        """(seq, frame) with no byte 0xA5, the start byte of protocol version 1 (except the id
        byte of robot 165 = 0xA5 itself): a car still on version-1 firmware finds no frame
        start in this traffic, so it never reads a command from it (it stays stopped). A speed
        with a 0xA5 byte moves 1 mm/s towards zero; a sequence number whose frame has one is
        skipped (the CRC bytes change with it)."""
        left, right = _no_legacy_byte(left_mm_s), _no_legacy_byte(right_mm_s)
        allowed = 1 if robot_id == protocol.LEGACY_START_BYTE else 0
        for _ in range(256):
            seq = self._next_seq()
            frame = protocol.encode(robot_id, left, right, seq)
            if frame.count(protocol.LEGACY_START_BYTE) == allowed:
                break
        return seq, frame

    def _clamp(self, speed_mm_s: float, name: str) -> float:
        speed = float(speed_mm_s)
        if speed != speed or speed in (float("inf"), float("-inf")):
            raise ValueError(f"{name} is {speed}; the policy produced a non-finite wheel speed")
        return max(-self.max_wheel_speed_mm_s, min(self.max_wheel_speed_mm_s, speed))

    def send(self, robot_id: int, left_mm_s: float, right_mm_s: float) -> bytes:
        """Send one wheel-speed command (rate-limited; blocks until the bucket allows it).

        Speeds are clamped to +-``max_wheel_speed_mm_s``; NaN or inf raises ValueError.
        Returns the frame bytes written.
        """
        if self.closed:
            raise LinkError("the link is closed; open a new one")
        seq, frame = self._encode(_robot_id(robot_id, "robot_id"),
                                  self._clamp(left_mm_s, "left_mm_s"),
                                  self._clamp(right_mm_s, "right_mm_s"))
        self._bucket.acquire()
        self._write(frame)
        self._sent(seq)
        self.frames_sent += 1
        return frame

    def send_many(self, speeds: Mapping[int, tuple[float, float]]) -> None:
        """``{robot_id: (left_mm_s, right_mm_s)}`` -> one frame per robot."""
        for robot_id, (left, right) in speeds.items():
            self.send(robot_id, left, right)

    def stop_all(self) -> None:
        """Zero speeds to every car: a broadcast stop, then one zero frame per known robot.

        Not rate-limited (the stop frames never wait for the token bucket); sent twice, in one
        write, because a radio packet can be lost. The car watchdog (300 ms) is the last line
        behind this. Raises LinkError when the frames cannot be written (the port is gone).
        ``SerialLink`` then waits up to ``stop_confirm_timeout_s`` for the bridge to confirm.
        """
        if self.closed:
            return
        seqs = []
        frames = []
        for _ in range(2):
            for rid in (protocol.BROADCAST_ID, *self.robot_ids):
                seq, frame = self._encode(rid, 0, 0)
                seqs.append(seq)
                frames.append(frame)
        self._write_stop(b"".join(frames))
        for seq in seqs:
            self._sent(seq)
        self.frames_sent += len(frames)
        self.stop_sent_s = self._now()
        self._confirm_stop(seqs[-1])

    def _write_stop(self, data: bytes) -> None:
        self._write(data)

    def _now(self) -> float:
        return self._bucket.clock()

    def _confirm_stop(self, last_seq: int) -> None:
        """Hook: wait for the bridge to confirm the stop (SerialLink)."""

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self._close()

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            self.stop_all()
        finally:
            self.close()


class SerialLink(_LinkBase):
    """Frames to the bridge micro:bit over a serial port, and the bridge's reports back.

    Args:
        port: device path, e.g. ``/dev/ttyACM0`` (Linux), ``COM3`` (Windows).
        robot_ids: the cars that ``stop_all`` addresses individually (besides the broadcast).
        baudrate: must match the bridge firmware (115200).
        max_frames_per_s: rate limit over all robots [frames/s].
        max_wheel_speed_mm_s: speeds are clamped to +- this [mm/s].
        reconnect_timeout_s: how long a write keeps retrying after the port vanished [s].
        backoff_start_s, backoff_max_s: retry delay, doubling from start up to max [s].
        status_timeout_s: ``health`` reports a problem when the bridge sent no status for this
            long (none since opening included) [s]; None: do not expect reports.
        ack_timeout_s: ``health`` reports a problem when a frame sent this long ago is still
            not acknowledged by the bridge [s] (bytes lost on the line).
        stop_confirm_timeout_s: how long ``stop_all`` waits for the bridge to confirm the stop
            [s]; it waits only once the bridge has reported at least once, unless
            ``confirm_stop`` is True (``mrt-deploy stop`` / ``drive``: wait even for a bridge
            that has not reported yet).
        serial_factory: builds the port object (``serial.Serial`` signature); tests inject fakes.
        clock, sleep: time source and sleep [s] (the simulator's in SIL).
    """

    def __init__(self, port: str, robot_ids: Iterable[int] = (0, 1, 2), *,
                 baudrate: int = 115200, max_frames_per_s: float = 100.0,
                 max_wheel_speed_mm_s: float = 400.0, reconnect_timeout_s: float = 5.0,
                 backoff_start_s: float = 0.05, backoff_max_s: float = 1.0,
                 status_timeout_s: float | None = 1.0, ack_timeout_s: float = 0.3,
                 stop_confirm_timeout_s: float = 0.5, confirm_stop: bool = False,
                 serial_factory: Callable[..., serial.Serial] = serial.Serial,
                 clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep):
        super().__init__(robot_ids, max_frames_per_s, max_wheel_speed_mm_s, clock, sleep)
        self.port = port
        self.baudrate = baudrate
        self.reconnect_timeout_s = reconnect_timeout_s
        self.backoff_start_s = backoff_start_s
        self.backoff_max_s = backoff_max_s
        self.status_timeout_s = status_timeout_s
        self.ack_timeout_s = ack_timeout_s
        self.stop_confirm_timeout_s = stop_confirm_timeout_s
        self.confirm_stop = bool(confirm_stop)
        self._factory = serial_factory
        self._clock = clock
        self._sleep = sleep
        self.reconnects = 0
        self.gone: LinkError | None = None  # set when the port stayed away
        self._serial = None
        self._decoder = protocol.Decoder(accept=(protocol.MSG_STATUS,))
        self._unacked: collections.deque[tuple[int, float]] = collections.deque()
        self.statuses = 0
        self.last_status: protocol.Status | None = None
        self.last_status_s: float | None = None
        self.acked_s: float | None = None  # when the bridge last acknowledged a frame
        try:
            self._serial = self._open()
        except (serial.SerialException, OSError) as err:
            raise LinkError(
                f"cannot open serial port {port!r}: {err}. Plug in the bridge micro:bit and "
                "pick its port (list them with `python -m serial.tools.list_ports`), or use "
                "--dry-run to print frames instead"
            ) from err
        self.opened_s = clock()

    def _open(self):
        return self._factory(self.port, baudrate=self.baudrate, timeout=0, write_timeout=1.0)

    def _drop_port(self) -> None:
        if self._serial is not None:
            try:
                self._serial.close()
            except (serial.SerialException, OSError):
                pass
        self._serial = None

    def _gone(self, seconds: float, last_error: Exception) -> LinkError:
        self.gone = LinkError(
            f"serial port {self.port!r} is gone and did not come back within {seconds} s "
            f"(last error: {last_error}); check the USB cable of the bridge micro:bit")
        return self.gone

    def _write(self, data: bytes) -> None:
        """Write, reopening the port when it fails (at once, then with a doubling backoff);
        LinkError when the port stays unusable (cannot be opened, or opened but every write
        fails) for ``reconnect_timeout_s``."""
        if self.gone is not None:
            raise LinkError(str(self.gone))
        deadline = None
        delay = self.backoff_start_s
        while True:
            try:
                if self._serial is None:
                    self._serial = self._open()
                    self.reconnects += 1
                self._serial.write(data)
                self._serial.flush()
                return
            except (serial.SerialException, OSError) as err:
                last_error = err
                self._drop_port()
            now = self._clock()
            if deadline is None:
                deadline = now + self.reconnect_timeout_s
                continue  # reopen at once
            if now + delay > deadline:
                raise self._gone(self.reconnect_timeout_s, last_error) from last_error
            self._sleep(delay)
            delay = min(self.backoff_max_s, delay * 2)

    def _write_stop(self, data: bytes) -> None:
        """One quick try when the port is known to be gone: open it, write, or raise."""
        if self.gone is None:
            try:
                self._write(data)
                return
            except LinkError:
                pass
        try:
            if self._serial is None:
                self._serial = self._open()
            self._serial.write(data)
            self._serial.flush()
        except (serial.SerialException, OSError) as err:
            self._drop_port()
            raise LinkError(
                f"could not send the stop frames: serial port {self.port!r} is gone ({err}); "
                f"every car stops by its watchdog {CAR_WATCHDOG_S * 1000:.0f} ms after the last "
                "frame it heard. Check the USB cable of the bridge micro:bit") from err

    def _close(self) -> None:
        self._drop_port()

    # -- the bridge's reports -------------------------------------------------------------
    def _sent(self, seq: int) -> None:
        self._unacked.append((seq, self._clock()))
        while len(self._unacked) > 128:  # seq wraps at 256: keep well within one turn
            self._unacked.popleft()

    def poll(self) -> list[protocol.Status]:
        """Read and decode what the bridge sent (without waiting: the port is opened with
        ``timeout=0``). Raises LinkError for a bridge
        of another protocol version, or one that refused the host's frames as such."""
        if self._serial is None or self.closed:
            return []
        read = getattr(self._serial, "read", None)
        if read is None:
            return []
        data = b""
        try:
            while True:
                chunk = read(4096)
                if not chunk:
                    break
                data += chunk
        except (serial.SerialException, OSError):
            return []  # the next write finds out and reconnects
        if not data:
            return []
        before = self._decoder.foreign_versions
        statuses = self._decoder.feed(data)
        if self._decoder.foreign_versions != before:
            raise LinkError(
                f"the bridge on {self.port!r} speaks protocol version "
                f"{self._decoder.last_foreign_version}, this host version {protocol.VERSION}: "
                "flash it with mrt_deploy/firmware/bridge.py and protocol.py of this version")
        now = self._clock()
        for st in statuses:
            if st.foreign_version():
                raise LinkError(
                    f"the bridge on {self.port!r} refused frames of another protocol version "
                    f"(this host sends version {protocol.VERSION}): flash the bridge and the cars "
                    "with this version's firmware")
            self.statuses += 1
            self.last_status, self.last_status_s = st, now
            for k, (seq, _t) in enumerate(self._unacked):
                if seq == st.ack_seq:
                    for _ in range(k + 1):
                        self._unacked.popleft()
                    self.acked_s = now
                    break
        return statuses

    def health(self) -> str | None:
        """None, or what is wrong: no status from the bridge for ``status_timeout_s``, or a
        frame unacknowledged for ``ack_timeout_s``. Raises LinkError (see ``poll``)."""
        if self.status_timeout_s is None or self.closed:
            return None
        self.poll()
        now = self._clock()
        if self.last_status_s is None:
            if now - self.opened_s > self.status_timeout_s:
                return (f"no status from the bridge on {self.port!r} within "
                        f"{self.status_timeout_s} s of opening: is it running this version's "
                        f"bridge firmware (protocol version {protocol.VERSION})?")
            return None
        if now - self.last_status_s > self.status_timeout_s:
            return (f"the bridge on {self.port!r} sent no status for "
                    f"{now - self.last_status_s:.2f} s (limit {self.status_timeout_s} s)")
        if self._unacked and now - self._unacked[0][1] > self.ack_timeout_s:
            return (f"the bridge on {self.port!r} acknowledged none of the frames sent in the "
                    f"last {now - self._unacked[0][1]:.2f} s (limit {self.ack_timeout_s} s): "
                    "bytes are lost on the line; the cars' watchdog stops them")
        return None

    def _confirm_stop(self, last_seq: int) -> None:
        """Wait for the bridge to acknowledge ``last_seq`` (the stop reached the radio), or
        to report that it put nothing on the radio for longer than the cars' watchdog."""
        self.stop_confirmation = None
        if self.status_timeout_s is None or (self.statuses == 0 and not self.confirm_stop):
            return  # a bridge that never reported: nothing to wait for
        deadline = self._clock() + self.stop_confirm_timeout_s
        while True:
            try:
                statuses = self.poll()
            except LinkError:
                return
            now = self._clock()
            for st in statuses:
                if st.ack_seq == last_seq:
                    self.stop_confirmation = ("acknowledged", now)
                    return
                if st.silent_ms >= CAR_WATCHDOG_S * 1000:
                    self.stop_confirmation = ("watchdog", now)
                    return
            if now >= deadline:
                return
            self._sleep(0.01)


class DryRunLink(_LinkBase):
    """Prints one line per frame (``robot=0 left=120 right=80 seq=3 bytes=a5...``)."""

    def __init__(self, robot_ids: Iterable[int] = (0, 1, 2), *, stream: TextIO | None = None,
                 max_frames_per_s: float = 100.0, max_wheel_speed_mm_s: float = 400.0,
                 clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep):
        super().__init__(robot_ids, max_frames_per_s, max_wheel_speed_mm_s, clock, sleep)
        self.stream = stream if stream is not None else sys.stdout
        self._decoder = protocol.Decoder()

    def _write(self, data: bytes) -> None:
        for f in self._decoder.feed(data):
            target = "all" if f.is_broadcast() else str(f.robot_id)
            raw = protocol.encode(f.robot_id, f.left_mm_s, f.right_mm_s, f.seq).hex()
            print(f"robot={target} left={f.left_mm_s} right={f.right_mm_s} seq={f.seq} "
                  f"bytes={raw}", file=self.stream)
        self.stream.flush()
