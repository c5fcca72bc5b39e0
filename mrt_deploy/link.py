"""Host side of the radio link: wheel-speed frames to the bridge micro:bit over USB serial.

``SerialLink`` opens the port with pyserial, rate-limits frames (a token bucket of
``max_frames_per_s``), clamps speeds to ``max_wheel_speed_mm_s``, reconnects with exponential
backoff when the board is unplugged, and stops every car when used as a context manager.
``DryRunLink`` has the same interface and prints each frame instead of sending it.

Usage (the later hardware loop)::

    with SerialLink("/dev/ttyACM0", robot_ids=(0, 1, 2)) as link:
        link.send(0, left_mm_s=120.0, right_mm_s=80.0)
        link.send_many({1: (50, 50), 2: (0, 0)})
    # leaving the block sent zero speeds to every car and closed the port
"""

from __future__ import annotations

import abc
import sys
import time
from collections.abc import Callable, Iterable, Mapping
from typing import TextIO

import serial

from mrt_deploy import protocol


class LinkError(RuntimeError):
    """The serial link cannot be opened or stays unreachable; the message says what to do."""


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
        self.robot_ids = tuple(int(i) for i in robot_ids)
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

    # -- subclass hooks -------------------------------------------------------------------
    @abc.abstractmethod
    def _write(self, data: bytes) -> None:
        """Put ``data`` (one or more whole frames) on the wire."""

    def _close(self) -> None:
        pass

    # -- public API -----------------------------------------------------------------------
    def _next_seq(self) -> int:
        seq = self._seq
        self._seq = (self._seq + 1) & 0xFF
        return seq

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
        frame = protocol.encode(int(robot_id), self._clamp(left_mm_s, "left_mm_s"),
                                self._clamp(right_mm_s, "right_mm_s"), self._next_seq())
        self._bucket.acquire()
        self._write(frame)
        self.frames_sent += 1
        return frame

    def send_many(self, speeds: Mapping[int, tuple[float, float]]) -> None:
        """``{robot_id: (left_mm_s, right_mm_s)}`` -> one frame per robot."""
        for robot_id, (left, right) in speeds.items():
            self.send(robot_id, left, right)

    def stop_all(self) -> None:
        """Zero speeds to every car: a broadcast stop, then one zero frame per known robot.

        Not rate-limited (stopping must never wait); sent twice because a radio packet can be
        lost. The car watchdog (300 ms) is the last line behind this.
        """
        if self.closed:
            return
        for _ in range(2):
            frames = [protocol.encode_stop_all(self._next_seq())]
            frames += [protocol.encode(rid, 0, 0, self._next_seq()) for rid in self.robot_ids]
            self._write(b"".join(frames))
            self.frames_sent += len(frames)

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
    """Frames to the bridge micro:bit over a serial port.

    Args:
        port: device path, e.g. ``/dev/ttyACM0`` (Linux), ``COM3`` (Windows).
        robot_ids: the cars that ``stop_all`` addresses individually (besides the broadcast).
        baudrate: must match the bridge firmware (115200).
        max_frames_per_s: rate limit over all robots [frames/s].
        max_wheel_speed_mm_s: speeds are clamped to +- this [mm/s].
        reconnect_timeout_s: how long a write keeps retrying after the port vanished [s].
        backoff_start_s, backoff_max_s: retry delay, doubling from start up to max [s].
        serial_factory: builds the port object (``serial.Serial`` signature); tests inject fakes.
    """

    def __init__(self, port: str, robot_ids: Iterable[int] = (0, 1, 2), *,
                 baudrate: int = 115200, max_frames_per_s: float = 100.0,
                 max_wheel_speed_mm_s: float = 400.0, reconnect_timeout_s: float = 5.0,
                 backoff_start_s: float = 0.05, backoff_max_s: float = 1.0,
                 serial_factory: Callable[..., serial.Serial] = serial.Serial,
                 clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep):
        super().__init__(robot_ids, max_frames_per_s, max_wheel_speed_mm_s, clock, sleep)
        self.port = port
        self.baudrate = baudrate
        self.reconnect_timeout_s = reconnect_timeout_s
        self.backoff_start_s = backoff_start_s
        self.backoff_max_s = backoff_max_s
        self._factory = serial_factory
        self._clock = clock
        self._sleep = sleep
        self.reconnects = 0
        self._serial = None
        try:
            self._serial = self._open()
        except (serial.SerialException, OSError) as err:
            raise LinkError(
                f"cannot open serial port {port!r}: {err}. Plug in the bridge micro:bit and "
                "pick its port (list them with `python -m serial.tools.list_ports`), or use "
                "--dry-run to print frames instead"
            ) from err

    def _open(self):
        return self._factory(self.port, baudrate=self.baudrate, timeout=0, write_timeout=1.0)

    def _reconnect(self, first_error: Exception) -> None:
        try:
            self._serial.close()
        except (serial.SerialException, OSError):
            pass
        self._serial = None
        deadline = self._clock() + self.reconnect_timeout_s
        delay = self.backoff_start_s
        last_error: Exception = first_error
        while True:
            try:
                self._serial = self._open()
                self.reconnects += 1
                return
            except (serial.SerialException, OSError) as err:
                last_error = err
            if self._clock() + delay > deadline:
                raise LinkError(
                    f"serial port {self.port!r} is gone and did not come back within "
                    f"{self.reconnect_timeout_s} s (last error: {last_error}); check the USB "
                    "cable of the bridge micro:bit"
                ) from last_error
            self._sleep(delay)
            delay = min(self.backoff_max_s, delay * 2)

    def _write(self, data: bytes) -> None:
        while True:
            try:
                if self._serial is None:
                    raise serial.SerialException("port not open")
                self._serial.write(data)
                self._serial.flush()
                return
            except (serial.SerialException, OSError) as err:
                self._reconnect(err)  # raises LinkError when the port stays gone

    def _close(self) -> None:
        if self._serial is not None:
            try:
                self._serial.close()
            except (serial.SerialException, OSError):
                pass
            self._serial = None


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
