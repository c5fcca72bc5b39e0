"""Stop rules for the hardware loop, and a context that always leaves the cars stopped.

``SafetySupervisor.check(...)`` is pure logic (no camera, no serial): it returns a
``StopReason`` or ``None`` for one control step. ``FrozenImage.check(image, t_s)`` stops a
camera that keeps delivering the same image with fresh timestamps (a stalled driver or
capture card: the timestamps say all is well while the cars drive blind). ``guarded(link)``
wraps the loop: on a stop reason, Ctrl-C, or any exception it sends zero speeds to every car
and closes the link.

Typical loop (the lead's ``run``)::

    supervisor = SafetySupervisor(robot_ids=(0, 1, 2))
    with guarded(link) as guard:
        while True:
            poses, frame_time_s = camera_step()
            commands = policy(poses)
            guard.check(supervisor.check(poses, commands, frame_time_s))
            link.send_many(commands)
    print(guard.reason)   # why it stopped (None only if the body returned normally)
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass

import numpy as np

# Stop kinds (StopReason.kind)
OUT_OF_ARENA = "out_of_arena"
TOO_CLOSE = "too_close"
BAD_COMMAND = "bad_command"
CAMERA_TIMEOUT = "camera_timeout"
ROBOT_LOST = "robot_lost"
INTERRUPTED = "interrupted"
EXCEPTION = "exception"
CAMERA_FROZEN = "camera_frozen"
LINK_LOST = "link_lost"


@dataclass(frozen=True)
class StopReason:
    kind: str
    message: str
    robot_ids: tuple[int, ...] = ()

    def __str__(self) -> str:
        return f"{self.kind}: {self.message}"


class SafetyStop(Exception):
    """Raised by ``Guard.check`` to leave the ``guarded`` block; carries the reason."""

    def __init__(self, reason: StopReason):
        super().__init__(str(reason))
        self.reason = reason


Pose = tuple[float, float, float]  # x [mm], y [mm], theta [rad]


class SafetySupervisor:
    """Decides whether the cars must stop now.

    Args:
        robot_ids: robots that must be seen (their poses are expected every step).
        arena_w_mm, arena_h_mm: arena size; poses use x right, y down from the top-left corner.
        arena_margin_mm: a robot centre may stray this far outside the arena before stopping.
        min_separation_mm: two robot centres closer than this stop everything.
        camera_timeout_s: no new camera frame for longer than this stops everything.
        lost_robot_timeout_s: a robot missing from the detections for longer than this stops
            everything (None disables the rule).
        clock: time source [s], the same one that stamps the camera frames.
    """

    def __init__(self, robot_ids: Iterable[int] = (0, 1, 2), *, arena_w_mm: float = 2000.0,
                 arena_h_mm: float = 1200.0, arena_margin_mm: float = 0.0,
                 min_separation_mm: float = 150.0, camera_timeout_s: float = 0.5,
                 lost_robot_timeout_s: float | None = 0.5,
                 clock: Callable[[], float] = time.monotonic):
        if min_separation_mm < 0 or camera_timeout_s <= 0:
            raise ValueError("min_separation_mm must be >= 0 and camera_timeout_s > 0, got "
                             f"{min_separation_mm} and {camera_timeout_s}")
        self.robot_ids = tuple(robot_ids)
        self.arena_w_mm = arena_w_mm
        self.arena_h_mm = arena_h_mm
        self.arena_margin_mm = arena_margin_mm
        self.min_separation_mm = min_separation_mm
        self.camera_timeout_s = camera_timeout_s
        self.lost_robot_timeout_s = lost_robot_timeout_s
        self.clock = clock
        start = clock()
        self._last_seen_s = {rid: start for rid in self.robot_ids}
        self._last_frame_s = start

    def check(self, poses: Mapping[int, Pose | None],
              commands: Mapping[int, tuple[float, float]],
              frame_time_s: float | None, now_s: float | None = None) -> StopReason | None:
        """One step. ``poses``: ``{robot_id: (x_mm, y_mm, theta_rad) or None}`` from the
        latest frame; ``commands``: ``{robot_id: (left_mm_s, right_mm_s)}`` about to be sent;
        ``frame_time_s``: timestamp of the latest camera frame (None: none yet)."""
        now = self.clock() if now_s is None else now_s
        for rid, speeds in commands.items():
            if not all(math.isfinite(float(v)) for v in speeds):
                return StopReason(BAD_COMMAND, f"robot {rid}: policy output {tuple(speeds)} is "
                                  "not finite (NaN/inf)", (rid,))
        if frame_time_s is not None:
            self._last_frame_s = max(self._last_frame_s, frame_time_s)
        age_s = now - self._last_frame_s
        if age_s > self.camera_timeout_s:
            return StopReason(CAMERA_TIMEOUT, f"no camera frame for {age_s:.2f} s "
                              f"(limit {self.camera_timeout_s} s)")
        seen = {rid: p for rid, p in poses.items() if p is not None}
        for rid, (x, y, theta) in seen.items():
            if not all(math.isfinite(v) for v in (x, y, theta)):
                return StopReason(BAD_COMMAND, f"robot {rid}: pose {(x, y, theta)} is not finite",
                                  (rid,))
            self._last_seen_s[rid] = now
            m = self.arena_margin_mm
            if not (-m <= x <= self.arena_w_mm + m and -m <= y <= self.arena_h_mm + m):
                return StopReason(OUT_OF_ARENA, f"robot {rid} at ({x:.0f}, {y:.0f}) mm left the "
                                  f"{self.arena_w_mm:.0f} x {self.arena_h_mm:.0f} mm arena", (rid,))
        ids = sorted(seen)
        for i, a in enumerate(ids):
            for b in ids[i + 1:]:
                d = math.hypot(seen[a][0] - seen[b][0], seen[a][1] - seen[b][1])
                if d < self.min_separation_mm:
                    return StopReason(TOO_CLOSE, f"robots {a} and {b} are {d:.0f} mm apart "
                                      f"(minimum {self.min_separation_mm:.0f} mm)", (a, b))
        if self.lost_robot_timeout_s is not None:
            for rid, last in self._last_seen_s.items():
                if now - last > self.lost_robot_timeout_s:
                    return StopReason(ROBOT_LOST, f"robot {rid} not detected for "
                                      f"{now - last:.2f} s", (rid,))
        return None


class FrozenImage:
    """Stops a stalled image stream: the same image, byte for byte, for ``timeout_s``.

    A live camera's sensor noise changes every pixel from frame to frame, so two frames whose
    pixels on a ``stride`` grid (every 4th row and column: 1/16 of the pixels, 0.1 ms for a
    1080p frame) are all equal are the same image delivered again. ``check(image, t_s)``
    returns a ``StopReason`` (``camera_frozen``) once the image has not changed for
    ``timeout_s`` of frame time (default 0.2 s: the third identical frame at 10 fps).
    """

    def __init__(self, timeout_s: float = 0.2, stride: int = 4) -> None:
        if not timeout_s > 0 or int(stride) < 1:
            raise ValueError(f"timeout_s must be > 0 and stride >= 1, got {timeout_s} and {stride}")
        self.timeout_s, self.stride = float(timeout_s), int(stride)
        self._prev: np.ndarray | None = None
        self._prev_t: float | None = None
        self.since_s: float | None = None  # frame time of the first of the identical images
        self.repeats = 0

    def check(self, image: np.ndarray, t_s: float) -> StopReason | None:
        sample = np.ascontiguousarray(image[::self.stride, ::self.stride])
        prev = self._prev
        if prev is not None and prev.shape == sample.shape and np.array_equal(prev, sample):
            if self.since_s is None:
                self.since_s = self._prev_t
            self.repeats += 1
        else:
            self.since_s, self.repeats = None, 0
        self._prev, self._prev_t = sample, t_s
        if self.since_s is not None and t_s - self.since_s >= self.timeout_s - 1e-9:
            return StopReason(CAMERA_FROZEN, f"the camera delivered the same image {self.repeats} "
                              f"times over {t_s - self.since_s:.2f} s (limit {self.timeout_s} s): "
                              "a stalled image stream with fresh timestamps")
        return None


class Guard:
    """Handle yielded by ``guarded``; ``reason`` tells why the block ended."""

    def __init__(self) -> None:
        self.reason: StopReason | None = None

    def check(self, reason: StopReason | None) -> None:
        """Leave the ``guarded`` block (cars stopped) if ``reason`` is not None."""
        if reason is not None:
            raise SafetyStop(reason)


@contextlib.contextmanager
def guarded(link) -> Iterator[Guard]:
    """Run a block with the cars' safety net.

    Whatever ends the block (normal return, ``Guard.check`` with a reason, Ctrl-C, any
    exception) the link sends zero speeds to every car (``link.stop_all()``) and closes.
    A ``SafetyStop`` and a ``KeyboardInterrupt`` end the block quietly (see ``guard.reason``);
    any other exception is re-raised after the cars are stopped.
    """
    guard = Guard()
    try:
        yield guard
    except SafetyStop as stop:
        guard.reason = stop.reason
    except KeyboardInterrupt:
        guard.reason = StopReason(INTERRUPTED, "Ctrl-C")
    except BaseException as err:
        guard.reason = StopReason(EXCEPTION, f"{type(err).__name__}: {err}")
        raise
    finally:
        try:
            link.stop_all()
        finally:
            link.close()
