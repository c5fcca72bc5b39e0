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
    | bridge      | ``SimBridge``: a pseudo-terminal (``os.openpty``); the real            |
    |             | ``protocol.Decoder`` reads the bytes the real ``SerialLink`` wrote      |
    | real code   | ``DeployLoop`` (vision ``Detector`` with the homography found from the  |
    |             | ArUco corner markers of the empty arena, ``MissionSequencer``,          |
    |             | policies, ``SafetySupervisor``, ``guarded``, run log, video)            |

Time is the simulator's: one frame per control period ``RobotConfig.dt_s``; the loop and its
safety supervisor read the simulated clock, so a run is as fast as the CPU allows and the
same for a given seed. The camera intrinsics given to the detector are the synthetic
camera's true ones (a perfect calibration).
"""

from __future__ import annotations

import math
import os
import select
import tty
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from mrt_deploy import protocol
from mrt_deploy.link import SerialLink
from mrt_deploy.loop import CameraFrame, DeployLoop, EndOfStream, LoopConfig, LoopResult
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
from mrt_envs.geometry import CELL_MM
from mrt_envs.mission import MissionConfig, MissionMap, MissionScenario, SimRobots, sample_scenario

NOISE_PAD_PX = 64
WATCHDOG_S = 0.3  # the car firmware stops a car that heard nothing for this long [s]


class SimBridge:
    """The bridge micro:bit and the cars' radios: decodes what the host writes to a pty.

    ``port`` is the pty's slave path, for ``SerialLink``. ``poll(now_s)`` reads what arrived,
    and returns each car's wheel speeds [mm/s] (broadcast frames address every car; a car that
    heard nothing for ``watchdog_s`` stops). ``frames`` keeps every decoded frame.
    """

    def __init__(self, robot_ids=(0, 1, 2), watchdog_s: float = WATCHDOG_S) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)  # no newline translation or echo: the frames are binary
        os.set_blocking(self.master, False)
        self.port = os.ttyname(self.slave)
        self.robot_ids = tuple(robot_ids)
        self.watchdog_s = watchdog_s
        self.decoder = protocol.Decoder()
        self.frames: list[protocol.Frame] = []
        self.wheels = {rid: (0.0, 0.0) for rid in self.robot_ids}
        self._heard_s = {rid: -math.inf for rid in self.robot_ids}

    def poll(self, now_s: float) -> dict[int, tuple[float, float]]:
        while select.select([self.master], [], [], 0)[0]:
            try:
                data = os.read(self.master, 4096)
            except (BlockingIOError, OSError):
                break
            if not data:
                break
            for f in self.decoder.feed(data):
                self.frames.append(f)
                targets = self.robot_ids if f.is_broadcast() else (f.robot_id,)
                for rid in targets:
                    if rid in self.wheels:
                        self.wheels[rid] = (float(f.left_mm_s), float(f.right_mm_s))
                        self._heard_s[rid] = now_s
        for rid in self.robot_ids:
            if now_s - self._heard_s[rid] > self.watchdog_s:
                self.wheels[rid] = (0.0, 0.0)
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
    """The scenario's obstacle rectangles (row, col, h, w cells) in mm."""
    return [Rect(c * CELL_MM, r * CELL_MM, w * CELL_MM, h * CELL_MM)
            for r, c, h, w in arena.obstacles.tolist()]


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
        self.index = 0
        self.max_frames = max_frames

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
        self.t_s += self.robot.dt_s

    def render(self) -> np.ndarray:
        frame = self.renderer.render(self.truth(), self.obstacles, noise_std=0.0)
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
        frame = CameraFrame(self.render(), self.t_s, self.index, self.truth())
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


def run_sil(scenario: MissionScenario | None = None, *, seed: int = 0,
            out_dir: str | Path = "out/sil", disturbance: bool | DisturbanceConfig = True,
            camera_width_px: int = 1920, render_px_per_mm: float = 1.0,
            top_view_px_per_mm: float | None = None, policies: Policies | None = None,
            robot: RobotConfig | None = None, mission: MissionConfig | None = None,
            loop: LoopConfig | None = None, config: VisionConfig | None = None,
            noise_std: float = 2.0, max_frames: int = 100_000) -> SilRun:
    """One mission in SIL (``scenario`` or ``sample_scenario(seed)``); see the module docstring.

    ``camera_width_px`` scales the synthetic webcam (1920: 1080p); ``top_view_px_per_mm``
    overrides the detector's top-view scale (vision config ``top_view.px_per_mm``).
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
        calib = camera.calibration
        # the homography of the set-up, fitted on a frame of the arena before the cars are put
        # in (a car standing at a corner hides part of a corner marker)
        homography = ArenaHomography.from_markers(cam.empty_frame(), calib, config)
        detector = Detector(config, calib, homography)
        link = SerialLink(bridge.port, [s.robot_id for s in config.robots],
                          max_frames_per_s=1e6)
        deploy = DeployLoop(
            cam, detector, link, loading_xy=scen.loading_xy, delivery_xy=scen.delivery_xy,
            policies=policies or Policies.from_specs(robot=robot), robot=robot, mission=mission,
            config=loop, out_dir=out_dir, clock=cam.clock,
            source_info={"kind": "sil", "seed": seed, "camera_px": list(camera.image_size),
                         "disturbance": DisturbanceConfig.coerce(disturbance).enabled,
                         "starts": scen.starts, "obstacles_mm": cam.obstacles})
        result = deploy.run()
        bridge.poll(cam.t_s)  # collect the stop frames sent on the way out
    finally:
        bridge.close()
    return SilRun(result, cam, bridge, scen)
