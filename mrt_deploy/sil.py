"""Software in the loop: the real ``DeployLoop`` against simulated cars, camera and bridge.

What is simulated, and what is the real code::

    | part        | in SIL                                                                 |
    |-------------|------------------------------------------------------------------------|
    | cars        | ``SimRobots``: wheel speeds -> twist_from_wheels -> disturbance         |
    |             | ``Actuation`` (gain, bias, delay, slip; ``DisturbanceConfig``) ->       |
    |             | ``step_pose`` (eq. 3.5), plus the cars' 300 ms command watchdog        |
    | camera      | ``SceneRenderer``: the floor (``render_top_view``, perspective + lens   |
    |             | distortion) and the cars as boxes with their marks on the top plate at |
    |             | ``mark_height_mm``, seen from a physical camera 2 m up, tilted 8 deg   |
    |             | (parallax, bodies hiding the floor), + blur + noise -> raw frames      |
    | bridge      | ``SimBridge``: a pseudo-terminal (``os.openpty``); the real bridge     |
    |             | firmware (``firmware/bridge.py``) reads the bytes the real             |
    |             | ``SerialLink`` wrote and reports back; each car's real firmware        |
    |             | (``firmware/car.py``, its watchdog included) drives the sim's wheels   |
    | real code   | ``DeployLoop`` (vision ``Detector`` with the homography found from the  |
    |             | ArUco corner markers of the empty arena, ``MissionSequencer``,          |
    |             | policies, ``SafetySupervisor``, ``guarded``, run log, video)            |

Time is the simulator's: one frame per control period ``RobotConfig.dt_s``; the loop and its
safety supervisor read the simulated clock, so a run is as fast as the CPU allows and the
same for a given seed. The camera intrinsics given to the detector are the synthetic
camera's true ones (a perfect calibration). The link waits (reconnect backoff, stop
confirmation) on the simulated clock too: ``SimCamera.sleep`` moves the cars meanwhile.

Faults (``run_sil(faults=...)``, ``mrt_deploy.faults``) are injected at a simulated time; the
run log gets a ``fault`` record for each, and the end record says when every car stood still
(``stood_still_s``, from the simulator's true poses, simulated on after the loop ended).

One module, on purpose: the simulated bridge, camera and cars are the parts of one twin that
``run_sil`` wires together on one simulated clock; none of them is used without the others.
"""

from __future__ import annotations

import math
import os
import select
import tty
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from mrt_deploy import protocol
from mrt_deploy.firmware.bridge import Bridge
from mrt_deploy.firmware.car import CarController
from mrt_deploy.link import SerialLink
from mrt_deploy.faults import Fault, FaultInjector
from mrt_deploy.link import LinkError
from mrt_deploy.loop import CameraFrame, DeployLoop, EndOfStream, LoopConfig, LoopResult, RobotsOnly
from mrt_deploy.policies import Policies
from mrt_deploy.vision import (
    ArenaHomography,
    Detector,
    Rect,
    SceneRenderer,
    SyntheticCamera,
    TopView,
    VisionConfig,
    load_config,
)
from mrt_envs.dynamics import DisturbanceConfig, RobotConfig, twist_from_wheels
from mrt_envs.mission import MissionConfig, MissionMap, MissionScenario, SimRobots, sample_scenario

NOISE_PAD_PX = 64
WATCHDOG_S = 0.3  # the car firmware stops a car that heard nothing for this long [s]


class _PtyUart:
    """The bridge's USB serial as ``microbit.uart``: the master side of the pty."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self.drop = False  # link-drop fault: every byte from the host is lost
        self.dropped = 0

    def any(self) -> bool:
        return bool(select.select([self.fd], [], [], 0)[0])

    def read(self) -> bytes | None:
        data = b""
        while select.select([self.fd], [], [], 0)[0]:
            try:
                chunk = os.read(self.fd, 4096)
            except (BlockingIOError, OSError):
                break
            if not chunk:
                break
            data += chunk
        if self.drop:
            self.dropped += len(data)
            return None
        return data or None

    def write(self, data: bytes) -> None:
        try:
            os.write(self.fd, data)
        except (BlockingIOError, OSError):
            pass  # nobody reads (the host is gone): the bytes are lost, as on a real line


class _SimTicks:
    """``utime`` for the firmware: milliseconds of the simulated clock."""

    def __init__(self) -> None:
        self.now_s = 0.0

    def ticks_ms(self) -> int:
        return int(round(self.now_s * 1000.0))

    def ticks_diff(self, new: int, old: int) -> int:
        return new - old

    def sleep_ms(self, ms: int) -> None:
        pass


class _Air:
    """The radio: every packet the bridge sends reaches every car's queue."""

    def __init__(self, n: int) -> None:
        self.queues: list[list[bytes]] = [[] for _ in range(n)]
        self.packets: list[bytes] = []

    def send_bytes(self, data: bytes) -> None:
        self.packets.append(bytes(data))
        for q in self.queues:
            q.append(bytes(data))


class _CarRadio:
    def __init__(self, queue: list[bytes]) -> None:
        self.queue = queue

    def receive_bytes(self) -> bytes | None:
        return self.queue.pop(0) if self.queue else None


class _Wheels:
    """The car firmware's motors: the wheel speeds it set [mm/s]."""

    def __init__(self) -> None:
        self.speeds = (0.0, 0.0)

    def set_speeds(self, left, right) -> None:
        self.speeds = (float(left), float(right))

    def stop(self) -> None:
        self.speeds = (0.0, 0.0)


class SimBridge:
    """The bridge micro:bit and the cars: their real firmware on a pty and a simulated radio.

    ``port`` is the pty's slave path, for ``SerialLink``. ``poll(now_s)`` runs the bridge
    firmware on what arrived (it forwards valid frames to the radio and writes its status
    back to the host), then every car's firmware on the radio packets (a car that heard
    nothing for its 300 ms watchdog stops), and returns each car's wheel speeds [mm/s].
    ``frames`` keeps every frame put on the radio; ``decoder`` is the bridge's.
    """

    def __init__(self, robot_ids=(0, 1, 2), watchdog_s: float = WATCHDOG_S) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)  # no newline translation or echo: the frames are binary
        os.set_blocking(self.master, False)
        self.port = os.ttyname(self.slave)
        self.robot_ids = tuple(robot_ids)
        self.watchdog_s = watchdog_s
        self.ticks = _SimTicks()
        self.uart = _PtyUart(self.master)
        self.air = _Air(len(self.robot_ids))
        self.bridge = Bridge(self.uart, self.air, self.ticks)
        self.decoder = self.bridge.decoder
        self._air_decoder = protocol.Decoder()
        self.frames: list[protocol.Frame] = []
        self._motors = {rid: _Wheels() for rid in self.robot_ids}
        self.cars = {rid: CarController(rid, _CarRadio(self.air.queues[i]), self._motors[rid],
                                        self.ticks, timeout_ms=int(round(watchdog_s * 1000)))
                     for i, rid in enumerate(self.robot_ids)}
        self.wheels = {rid: (0.0, 0.0) for rid in self.robot_ids}
        self.drop_from_s: float | None = None  # link-drop fault: the line loses the host's bytes
        self.on_drop: Callable[[float], object] | None = None

    def poll(self, now_s: float) -> dict[int, tuple[float, float]]:
        self.ticks.now_s = now_s
        if self.drop_from_s is not None and now_s >= self.drop_from_s - 1e-9:
            self.uart.drop = True
            if self.on_drop is not None:
                self.on_drop(now_s)
        sent = len(self.air.packets)
        self.bridge.step()
        for packet in self.air.packets[sent:]:
            self.frames += self._air_decoder.feed(packet)
        for rid, car in self.cars.items():
            while car.radio.queue:
                car.step()
            car.step()  # the watchdog
            self.wheels[rid] = self._motors[rid].speeds
        return dict(self.wheels)

    def close(self) -> None:
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass


def scaled_camera(width_px: int = 1920) -> SyntheticCamera:
    """The twin's webcam at ``width_px`` (16:9): ``SyntheticCamera.overhead``, 2 m above the
    floor, tilted 8 degrees, barrel distortion, the focal length that fits the arena and 150 mm
    around it into 97 % of the frame (same view at every resolution; at 960 px the corner
    markers are about 30 px wide, near the smallest ArUco finds)."""
    s = width_px / 1920.0
    return SyntheticCamera.overhead(height_mm=2000.0, tilt_deg=8.0, fill=0.97,
                                    image_size=(int(round(1920 * s)), int(round(1080 * s))))


def obstacle_rects_mm(arena: MissionMap) -> list[Rect]:
    """The scenario's obstacle rectangles in mm (`MissionMap.obstacle_rects_mm`)."""
    return [Rect(x0, y0, x1 - x0, y1 - y0) for x0, y0, x1, y1 in arena.obstacle_rects_mm().tolist()]


class SimCamera:
    """Frames of the simulated cars; each ``read`` first moves them by what the bridge heard."""

    def __init__(self, scenario: MissionScenario, bridge: SimBridge, *, config: VisionConfig,
                 camera: SyntheticCamera, robot: RobotConfig, disturbance: DisturbanceConfig,
                 seed: int = 0, noise_std: float = 2.0, render_px_per_mm: float = 1.0,
                 max_frames: int = 100_000) -> None:
        self.bridge, self.config, self.camera, self.robot = bridge, config, camera, robot
        self.robot_ids = tuple(s.robot_id for s in config.robots)
        self.obstacles = obstacle_rects_mm(scenario.arena)
        self.view = TopView(config.arena_w_mm, config.arena_h_mm, render_px_per_mm, 300.0)
        self.renderer = SceneRenderer(self.view, camera, config)
        gen = torch.Generator().manual_seed(int(seed) + 1)
        self.sim = SimRobots(scenario.starts, robot, disturbance, gen)
        self.rng = np.random.default_rng(seed)
        self.noise_std = noise_std
        w, h = camera.image_size
        # Sensor noise: windows of one pre-drawn noise field at random offsets per frame
        # (drawing 6 M normals per 1080p frame would cost more than the whole vision step).
        self._noise = np.round(self.rng.standard_normal(
            (h + NOISE_PAD_PX, w + NOISE_PAD_PX, 3), dtype=np.float32) * noise_std).astype(np.int16)
        self.fps = 1.0 / robot.dt_s
        self.t_s = 0.0
        self.history: list[tuple[float, torch.Tensor]] = [(0.0, self.sim.pose.clone())]
        self._sleep_debt_s = 0.0
        self._steps = 0
        self.index = 0
        self.max_frames = max_frames
        # simulated time -> the robots left out of the frame (the robot-hidden fault), or None
        self.hide: Callable[[float], set[int]] | None = None

    def clock(self) -> float:
        return self.t_s

    def truth(self) -> dict[int, tuple[float, float, float]]:
        return {rid: tuple(float(v) for v in self.sim.pose[i])
                for i, rid in enumerate(self.robot_ids)}

    def step(self) -> None:
        """Move the cars one period with the wheel speeds the bridge holds now."""
        wheels = self.bridge.poll(self.t_s)
        vl = torch.tensor([wheels[r][0] for r in self.robot_ids])
        vr = torch.tensor([wheels[r][1] for r in self.robot_ids])
        v, w = twist_from_wheels(vl, vr, self.robot.wheel_base_mm)
        self.sim.apply(torch.stack((v, w), dim=1))
        self._steps += 1
        self.t_s = round(self._steps * self.robot.dt_s, 9)  # k * dt, not a sum of rounding errors
        self.history.append((self.t_s, self.sim.pose.clone()))

    def sleep(self, seconds: float) -> None:
        """The host waits ``seconds`` (the link's backoff): the world moves on meanwhile."""
        self._sleep_debt_s += max(0.0, float(seconds))
        while self._sleep_debt_s >= self.robot.dt_s - 1e-12:
            self._sleep_debt_s -= self.robot.dt_s
            self.step()

    def stood_still_s(self, eps_mm: float = 0.01, eps_rad: float = 1e-4) -> dict[int, float]:
        """Per car, the simulated time from which it did not move any more (true poses)."""
        out = {}
        for i, rid in enumerate(self.robot_ids):
            still = self.history[0][0]
            for (t0, p0), (_t1, p1) in zip(self.history, self.history[1:]):
                d = p1[i] - p0[i]
                if float(torch.hypot(d[0], d[1])) > eps_mm or abs(float(d[2])) > eps_rad:
                    still = _t1
            out[rid] = still
        return out

    def run_until_still(self, max_s: float = 5.0, settle_steps: int = 3) -> dict[int, float]:
        """Simulate on without commands until no car moved for ``settle_steps`` periods (at
        most ``max_s``); returns ``stood_still_s()``."""
        end = self.t_s + max_s
        while self.t_s < end:
            self.step()
            tail = self.history[-(settle_steps + 1):]
            if len(tail) == settle_steps + 1 and all(
                    float((b[1] - a[1])[:, :2].abs().max()) <= 0.01
                    and float((b[1] - a[1])[:, 2].abs().max()) <= 1e-4
                    for a, b in zip(tail, tail[1:])):
                break
        return self.stood_still_s()

    def render(self, hidden: Iterable[int] = ()) -> np.ndarray:
        """The frame of the cars where they are now, those in ``hidden`` left out."""
        gone = set(hidden)
        poses = {r: p for r, p in self.truth().items() if r not in gone}
        frame = self.renderer.render(poses, self.obstacles, noise_std=0.0)
        if self.noise_std <= 0:
            return frame
        dy, dx = (int(v) for v in self.rng.integers(0, NOISE_PAD_PX, 2))
        h, w = frame.shape[:2]
        return cv2.add(frame, self._noise[dy:dy + h, dx:dx + w], dtype=cv2.CV_8U)

    def empty_frame(self) -> np.ndarray:
        """The arena without the cars (for the set-up's homography), noise-free."""
        return self.renderer.render({}, self.obstacles, noise_std=0.0)

    def read(self) -> CameraFrame | None:
        if self.index >= self.max_frames:
            raise EndOfStream(f"the simulated camera stops after {self.max_frames} frames")
        if self.index > 0:
            self.step()
        hidden = self.hide(self.t_s) if self.hide is not None else ()
        frame = CameraFrame(self.render(hidden), self.t_s, self.index, self.truth())
        self.index += 1
        return frame

    def close(self) -> None:
        pass


def short_scenario() -> MissionScenario:
    """A compact mission (about 170 control steps): one obstacle, a 500 mm group path."""
    arena = MissionMap.from_obstacles(torch.tensor([[3, 26, 3, 3]]))
    starts = torch.tensor([[450.0, 400.0, 0.0], [500.0, 880.0, 1.0], [1000.0, 900.0, 3.0]])
    return MissionScenario(arena, (725.0, 625.0), (1225.0, 625.0), starts)


@dataclass
class SilRun:
    result: LoopResult
    camera: SimCamera
    bridge: SimBridge
    scenario: MissionScenario
    error: LinkError | None = None  # the loop's LinkError (e.g. usb-unplug), cars stopped
    stood_still_s: float | None = None  # when every car stood still (true poses)
    faults: list[dict] | None = None  # each injected fault and when it first acted


def run_sil(scenario: MissionScenario | None = None, *, seed: int = 0,
            out_dir: str | Path = "out/sil", disturbance: bool | DisturbanceConfig = True,
            camera_width_px: int = 1920, render_px_per_mm: float = 1.0,
            top_view_px_per_mm: float | None = None, policies: Policies | None = None,
            robot: RobotConfig | None = None, mission: MissionConfig | None = None,
            loop: LoopConfig | None = None, config: VisionConfig | None = None,
            noise_std: float = 2.0, max_frames: int = 100_000,
            faults: Sequence[Fault] = (),
            hide: Callable[[float], set[int]] | None = None) -> SilRun:
    """One mission in SIL (``scenario`` or ``sample_scenario(seed)``); see the module docstring.

    ``camera_width_px`` scales the synthetic webcam (1920: 1080p); ``top_view_px_per_mm``
    overrides the detector's top-view scale (vision config ``top_view.px_per_mm``).
    ``faults``: ``mrt_deploy.faults.Fault`` list to inject. ``hide``: simulated time [s] -> the
    robots left out of that frame (``SimCamera.hide``: occlusions, e.g. shorter than the loop's
    ``lost_robot_timeout_s`` for the vision's fallback search). A ``LinkError`` that ends the loop
    (the port gone) is returned in ``SilRun.error`` (the log is closed, the cars stopped by
    their watchdog); after the loop the cars are simulated on until they all stand still.
    """
    robot = robot or RobotConfig()
    mission = mission or MissionConfig()
    scen = scenario or sample_scenario(seed, robot=robot, config=mission)
    if config is None:
        overrides = ({"top_view": {"px_per_mm": top_view_px_per_mm}}
                     if top_view_px_per_mm is not None else None)
        config = load_config(None, overrides)
    camera = scaled_camera(camera_width_px)
    bridge = SimBridge(tuple(s.robot_id for s in config.robots))
    try:
        cam = SimCamera(scen, bridge, config=config, camera=camera, robot=robot,
                        disturbance=DisturbanceConfig.coerce(disturbance), seed=seed,
                        noise_std=noise_std, render_px_per_mm=render_px_per_mm,
                        max_frames=max_frames)
        cam.hide = hide
        calib = camera.calibration
        # the homography of the set-up, fitted on a frame of the arena before the cars are put
        # in (a car standing at a corner hides part of a corner marker)
        homography = ArenaHomography.from_markers(cam.empty_frame(), calib, config)
        detector = Detector(config, calib, homography)
        injector = FaultInjector(faults, cam.clock)
        injector.bridge(bridge)
        # the link waits on the simulated clock (its backoff and stop confirmation move the cars)
        link_kwargs = {"serial_factory": injector.serial_factory} if faults else {}
        link = SerialLink(bridge.port, [s.robot_id for s in config.robots],
                          max_frames_per_s=1e6, clock=cam.clock, sleep=cam.sleep,
                          reconnect_timeout_s=1.0, **link_kwargs)
        loop_cfg = loop or LoopConfig()
        deploy = DeployLoop(
            injector.camera(cam), detector, link, loading_xy=scen.loading_xy,
            delivery_xy=scen.delivery_xy,
            policies=injector.policies(policies or Policies.from_specs(robot=robot)), robot=robot,
            mission=mission, config=loop_cfg, out_dir=out_dir, clock=cam.clock,
            source_info={"kind": "sil", "seed": seed, "camera_px": list(camera.image_size),
                         "disturbance": DisturbanceConfig.coerce(disturbance).enabled,
                         "starts": scen.starts, "obstacles_mm": cam.obstacles,
                         "faults": [str(f) for f in faults]},
            robot_detector=injector.detector(RobotsOnly(detector, loop_cfg.robot_window_mm)))
        injector.attach(deploy)
        still: dict[int, float] = {}

        def after_stop(_loop) -> dict:
            still.update(cam.run_until_still())  # the cars after the loop: watchdog, delay
            return {"stood_still_s": max(still.values()),
                    "stood_still_per_robot_s": {str(r): t for r, t in still.items()},
                    "faults": injector.records()}

        deploy.after_stop = after_stop
        error = None
        try:
            result = deploy.run()
        except LinkError as err:
            error, result = err, deploy.result
        bridge.poll(cam.t_s)  # collect the stop frames sent on the way out
    finally:
        bridge.close()
    return SilRun(result, cam, bridge, scen, error, max(still.values()) if still else None,
                  injector.records())
