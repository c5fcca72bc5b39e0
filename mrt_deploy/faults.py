"""Faults injected into the SIL twin: ``mrt-deploy sim --fault KIND[:ROBOT]@SECONDS``.

Each fault starts at a simulated time and lasts to the end of the run::

    | spec               | what happens from that time on                                   |
    |--------------------|------------------------------------------------------------------|
    | usb-unplug@4s      | the bridge's USB serial is gone: every write and reopen fails    |
    | camera-freeze@3s   | the camera repeats the last image before 3 s, fresh timestamps   |
    | link-drop@5s       | the line silently loses every byte from the host to the bridge   |
    | robot-hidden:1@2s  | robot 1 is hidden from the camera (not drawn in the SIL frames)  |
    |                    | and never reported by the vision                                 |
    | policy-nan@1s      | the path and point followers output NaN                          |

What the loop must do, and does (tests/test_deploy_faults.py): usb-unplug ends the run with a
``LinkError`` naming the port after the stop frames were tried (the cars stop by their 300 ms
watchdog); camera-freeze stops the cars (``camera_frozen``); link-drop stops them when the
bridge's acknowledgements stop (``link_lost``; the bridge's heartbeat says when the cars'
watchdog had stopped them); robot-hidden stops them (``robot_lost``); policy-nan stops them
before a NaN is sent (``bad_command``). The run log gets a ``fault`` record when a fault
starts acting (``at_s`` as given, ``t_s`` when it first acted, the control step), and its end
record says when every car stood still (``stood_still_s``, true poses).
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import serial
import torch

KINDS = ("usb-unplug", "camera-freeze", "link-drop", "robot-hidden", "policy-nan")
_SPEC = re.compile(r"^(?P<kind>[a-z-]+)(?::(?P<robot>[^@]*))?@(?P<at>[^@]*?)(?P<unit>s?)$")


class FaultSpecError(ValueError):
    """A ``--fault`` spec that cannot be parsed; the message says what a spec looks like."""


@dataclass(frozen=True)
class Fault:
    kind: str
    at_s: float
    robot_id: int | None = None

    def __str__(self) -> str:
        robot = "" if self.robot_id is None else f":{self.robot_id}"
        return f"{self.kind}{robot}@{self.at_s:g}s"


def parse_fault(text: str, robot_ids: Sequence[int] | None = None) -> Fault:
    """``"robot-hidden:1@2s"`` -> ``Fault("robot-hidden", 2.0, 1)``; FaultSpecError otherwise."""
    usage = ("a fault is KIND@SECONDS (robot-hidden:ROBOT@SECONDS), KIND one of "
             + ", ".join(KINDS) + ", e.g. --fault usb-unplug@4s --fault robot-hidden:1@2s")
    m = _SPEC.match(str(text).strip())
    if not m:
        raise FaultSpecError(f"--fault {text!r}: {usage}")
    kind = m["kind"]
    if kind not in KINDS:
        raise FaultSpecError(f"--fault {text!r}: unknown fault {kind!r}; {usage}")
    try:
        at_s = float(m["at"])
    except ValueError:
        at_s = math.nan
    if not math.isfinite(at_s) or at_s < 0:
        raise FaultSpecError(f"--fault {text!r}: the time must be a finite number of seconds "
                             f">= 0 (e.g. @2.5s); {usage}")
    robot = m["robot"]
    if kind == "robot-hidden":
        if robot is None or not robot.strip().isdigit():
            raise FaultSpecError(f"--fault {text!r}: robot-hidden needs the robot id, e.g. "
                                 "robot-hidden:1@2s")
        rid = int(robot)
        if robot_ids is not None and rid not in robot_ids:
            raise FaultSpecError(f"--fault {text!r}: there is no robot {rid} (robots "
                                 f"{list(robot_ids)})")
        return Fault(kind, at_s, rid)
    if robot is not None:
        raise FaultSpecError(f"--fault {text!r}: only robot-hidden takes a robot id; {usage}")
    return Fault(kind, at_s)


class _FaultySerial:
    """pyserial port whose cable is pulled by the injector's usb-unplug fault."""

    def __init__(self, inner, injector: FaultInjector) -> None:
        self.inner, self.injector = inner, injector

    def _check(self) -> None:
        if self.injector.active("usb-unplug"):
            raise serial.SerialException("write failed: [Errno 5] Input/output error")

    def write(self, data):
        self._check()
        return self.inner.write(data)

    def read(self, n=1):
        self._check()
        return self.inner.read(n)

    def flush(self):
        self._check()
        return self.inner.flush()

    def close(self):
        return self.inner.close()


class _FaultyCamera:
    """The SIL camera with camera-freeze: the last image before the fault, again and again."""

    def __init__(self, camera, injector: FaultInjector) -> None:
        self.camera, self.injector = camera, injector
        self._last = None

    def __getattr__(self, name):
        return getattr(self.camera, name)

    def read(self):
        frame = self.camera.read()
        if frame is None:
            return None
        if self.injector.active("camera-freeze", frame.t_s) and self._last is not None:
            frame.image = self._last
        else:
            self._last = frame.image
        return frame


class _HidingDetector:
    """Per-frame vision with robot-hidden: the hidden robot is never found."""

    def __init__(self, inner, injector: FaultInjector) -> None:
        self.inner, self.injector = inner, injector

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def __call__(self, image, start):
        det = self.inner(image, start)
        fault = self.injector.active("robot-hidden")
        if fault is not None and fault.robot_id in det.robots:
            det.robots = {r: p for r, p in det.robots.items() if r != fault.robot_id}
            det.missing = sorted({*det.missing, fault.robot_id})
        return det


class FaultInjector:
    """Applies ``faults`` on the simulated ``clock`` (see the module docstring).

    Wrap the SIL parts with ``serial_factory``, ``camera``, ``detector``, ``policies`` and
    ``bridge``; ``attach(loop)`` makes the fault records go to the loop's run log.
    """

    def __init__(self, faults: Iterable[Fault], clock: Callable[[], float]) -> None:
        self.faults = tuple(faults)
        self.clock = clock
        self.fired: dict[Fault, float] = {}
        self._loop = None

    def attach(self, loop) -> None:
        self._loop = loop

    def active(self, kind: str, now_s: float | None = None) -> Fault | None:
        """The fault of ``kind`` acting at ``now_s`` (default: the clock), recorded once."""
        now = self.clock() if now_s is None else now_s
        for f in self.faults:
            if f.kind == kind and now >= f.at_s - 1e-9:
                if f not in self.fired:
                    self.fired[f] = now
                    if self._loop is not None:
                        self._loop.note("fault", fault=str(f), kind=f.kind, robot_id=f.robot_id,
                                        at_s=f.at_s, t_s=now, step=self._loop.steps)
                return f
        return None

    def serial_factory(self, port, **kwargs):
        if self.active("usb-unplug"):
            raise serial.SerialException(f"[Errno 2] could not open port {port}: "
                                         "No such file or directory")
        return _FaultySerial(serial.Serial(port, **kwargs), self)

    def camera(self, camera):
        hidden = [f for f in self.faults if f.kind == "robot-hidden"]
        if hidden and hasattr(camera, "hide"):  # the SIL camera leaves the car out of its frames
            camera.hide = lambda t_s: {f.robot_id for f in hidden if self.active(f.kind, t_s)}
        return _FaultyCamera(camera, self) if any(f.kind == "camera-freeze" for f in self.faults) \
            else camera

    def detector(self, robot_detector):
        return _HidingDetector(robot_detector, self) \
            if any(f.kind == "robot-hidden" for f in self.faults) else robot_detector

    def policies(self, policies):
        if not any(f.kind == "policy-nan" for f in self.faults):
            return policies
        for role in ("path_follower", "point_follower"):
            inner = getattr(policies, role)

            def nan_after(obs, inner=inner):
                out = inner(obs)
                if self.active("policy-nan"):
                    return torch.full_like(torch.as_tensor(out, dtype=torch.float32), math.nan)
                return out

            setattr(policies, role, nan_after)
        return policies

    def bridge(self, bridge) -> None:
        """link-drop: the bridge's serial input loses every byte from the fault on."""
        for f in self.faults:
            if f.kind == "link-drop":
                bridge.drop_from_s = f.at_s
                bridge.on_drop = lambda now, f=f: self.active("link-drop", now)

    def records(self) -> list[dict]:
        return [{"fault": str(f), "kind": f.kind, "robot_id": f.robot_id, "at_s": f.at_s,
                 "t_s": self.fired.get(f)} for f in self.faults]
