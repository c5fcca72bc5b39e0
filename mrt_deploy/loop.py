"""The hardware loop: camera frame -> poses -> the simulation's MissionSequencer -> radio link.

One control period per camera frame (thesis 3.5)::

    | stage   | what                                                                 |
    |---------|----------------------------------------------------------------------|
    | capture | wait for and read the next frame (``FrameSource.read``)              |
    | vision  | undistort + top view + robot poses (``TopViewWarper``, the config's  |
    |         | robot detector; obstacles only in the start-up frame; later frames  |
    |         | warp and search only a window around each robot, ``RobotsOnly``)    |
    | policy  | ``MissionSequencer.update(poses)`` -> (v, w) per robot               |
    | send    | ``wheels_from_twist`` + saturation + 12-byte frames to the bridge    |
    | log     | one JSON line (``mrt_deploy.runlog``)                                |
    | video   | annotated top view into the run video (off: ``video=False``)         |

Each stage is timed per step (wall clock [ms], in the step record, plus ``compute_cpu``: the
CPU time of vision + policy + send, which excludes waiting for a busy core; its log and video times are those of
the step before, which is still being written when the record is made) and summarised in the
end record.

The mission map is built once, from the first frame in which every robot is seen (the full
``Detector.detect``, obstacles included; later frames look for the robots only): the
detected occupancy grid -> ``MissionMap.from_occupancy`` (the sequencer's own constructor,
robot inflation as ``MapConfig.inflate_cells``). A robot that the camera misses in a frame
keeps its last good pose for the sequencer; the ``SafetySupervisor`` stops the run if it stays
missing. Every way out of ``DeployLoop.run`` (mission done, a safety stop, the video file
ended, the camera lost, Ctrl-C, an exception) goes through ``guarded(link)``, so zero speeds
reach every car before the link closes, and then the log gets its end record and closes. A
link that is gone for good (USB unplugged) ends ``run`` with the link's ``LinkError`` (naming
the port) after the stop frames were tried, the log closed with its end record
(``error``); the end record also says when the stop frames were sent and how the bridge
confirmed them (``stop_sent_s``, ``stop_confirmation``).

One module, on purpose: the stages above are the steps of one control period of one ``DeployLoop``
and share its state (last poses, timers, log, video); the camera source and the robots-only detector
are its inputs and stay beside it.
"""

from __future__ import annotations

import math
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np
import torch

from mrt_deploy.policies import Policies
from mrt_deploy.runlog import RunLog
from mrt_deploy.safety import CAMERA_TIMEOUT, LINK_LOST, FrozenImage, SafetySupervisor, StopReason, guarded
from mrt_deploy.vision import (OBSTACLE, Detections, Detector, Rect, RobotPose, TopView, TopViewWarper, annotate,
                               detect_robots_hsv)
from mrt_envs.dynamics import RobotConfig, saturate_wheels, wheels_from_twist
from mrt_envs.geometry import cells_to_mm, mm_to_cells
from mrt_envs.maps import MapConfig
from mrt_envs.mission import MissionConfig, MissionMap, MissionSequencer

STAGES = ("capture", "vision", "policy", "send", "log", "video")

# Stop kinds added by the loop (beside those of mrt_deploy.safety)
END_OF_VIDEO = "end_of_video"
STARTUP = "startup"
MAX_STEPS = "max_steps"


class CameraError(RuntimeError):
    """The camera (index, URL or video file) cannot be opened or delivers no frame."""


class EndOfStream(Exception):
    """A video file has no more frames."""


@dataclass
class CameraFrame:
    image: np.ndarray
    t_s: float  # capture time on the loop's clock [s]
    index: int
    truth: dict[int, tuple[float, float, float]] | None = None  # SIL: the simulator's poses


class FrameSource(Protocol):
    """``read()`` -> the next frame, None when none came (camera hiccup), or raises EndOfStream."""

    fps: float

    def read(self) -> CameraFrame | None: ...

    def close(self) -> None: ...


class OpenCvCamera:
    """A webcam index (``0``), a stream URL (``rtsp://...``) or a video file, via OpenCV.

    Opening checks that one frame can be read, so a wrong camera fails before anything moves.
    ``fps`` is requested from a live camera; the loop's period is the rate frames arrive at.
    """

    def __init__(self, source: str, fps: float | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.source, self.clock, self.index = str(source), clock, 0
        text = self.source
        self.is_file = Path(text).is_file()
        if text.isdigit():
            target: int | str = int(text)
        elif self.is_file or "://" in text:
            target = text
        else:
            raise CameraError(f"camera {text!r} is neither a camera index (0, 1, ...), a URL "
                              "(rtsp://..., http://...) nor an existing video file")
        self.cap = cv2.VideoCapture(target)
        if not self.cap.isOpened():
            raise CameraError(f"cannot open camera {text!r}; check the index/URL/file "
                              "(`v4l2-ctl --list-devices` lists the webcams)")
        if fps and not self.is_file:
            self.cap.set(cv2.CAP_PROP_FPS, float(fps))
        reported = float(self.cap.get(cv2.CAP_PROP_FPS) or 0.0)
        self.fps = float(fps) if fps and not self.is_file else (reported if reported > 0 else 10.0)
        ok, first = self.cap.read()
        if not ok or first is None:
            self.cap.release()
            raise CameraError(f"camera {text!r} opened but delivered no frame")
        self._pending: np.ndarray | None = first

    def peek(self) -> np.ndarray:
        """The first frame (read while opening); it is also the first one ``read`` returns."""
        if self._pending is None:
            raise CameraError("peek() is only available before the first read()")
        return self._pending

    def read(self) -> CameraFrame | None:
        if self._pending is not None:
            image, self._pending = self._pending, None
        else:
            ok, image = self.cap.read()
            if not ok or image is None:
                if self.is_file:
                    raise EndOfStream(f"video file {self.source} ended")
                return None
        self.index += 1
        return CameraFrame(image, self.clock(), self.index - 1)

    def close(self) -> None:
        self.cap.release()


@dataclass
class LoopConfig:
    """Safety and bookkeeping of the hardware loop.

    Attributes:
        min_separation_mm: two robot centres closer than this stop the run [mm]; the default
            is two body radii (``RobotConfig.radius_mm``), the simulator's collision distance.
        arena_margin_mm: a robot centre may be this far outside the arena [mm].
        camera_timeout_s: no frame for this long stops the run [s].
        lost_robot_timeout_s: a robot unseen this long stops the run [s].
        startup_timeout_s: every robot must be seen within this time of the start [s].
        max_steps: stop after this many control steps (0: until the mission ends).
        video: write the annotated run video.
        video_width_px: its width [px] (height from the top view's aspect ratio).
        retry_sleep_s: pause after a failed camera read [s].
        camera_frozen_s: the same image (byte for byte) for this long stops the run [s]
            (``safety.FrozenImage``; 0: off, e.g. for a noise-free synthetic camera).
        robot_window_mm: side of the square of the top view searched around each robot's last
            pose in every frame (``RobotsOnly``); a robot not found whole in it is searched in
            the whole top view at 0.2 px/mm, then in a window at full scale where it was seen. 200 mm leaves ~45 mm of travel per frame beyond the 70 mm mark pair
            and the marks' radius (a car at 200 mm/s moves 20 mm per 0.1 s frame). 0: search
            the full frame every frame.
    """

    min_separation_mm: float = 100.0
    arena_margin_mm: float = 0.0
    camera_timeout_s: float = 0.5
    lost_robot_timeout_s: float = 0.5
    startup_timeout_s: float = 5.0
    max_steps: int = 0
    video: bool = True
    video_width_px: int = 1000
    retry_sleep_s: float = 0.005
    robot_window_mm: float = 200.0
    camera_frozen_s: float = 0.2


@dataclass
class LoopResult:
    reason: StopReason | None  # why the run ended (None: the mission finished by itself)
    success: bool
    failure: str | None
    steps: int
    log_path: Path
    video_path: Path | None
    latency_ms: dict[str, dict[str, float]] = field(default_factory=dict)


def latency_summary(samples: dict[str, list[float]]) -> dict[str, dict[str, float]]:
    """{stage: {median, p90, max}} [ms]."""
    out = {}
    for stage, values in samples.items():
        if values:
            ordered = sorted(values)
            out[stage] = {"median": statistics.median(ordered),
                          "p90": ordered[min(len(ordered) - 1, int(0.9 * len(ordered)))],
                          "max": ordered[-1]}
    return out


COARSE_AGREE_MM = 15.0  # a windowed pose this close to the coarse one (and heading) is kept
COARSE_AGREE_RAD = math.radians(20.0)


def _agree(a: RobotPose, b: RobotPose) -> bool:
    turn = abs((a.theta_rad - b.theta_rad + math.pi) % (2 * math.pi) - math.pi)
    return (math.hypot(a.x_mm - b.x_mm, a.y_mm - b.y_mm) <= COARSE_AGREE_MM
            and turn <= COARSE_AGREE_RAD)


class RobotsOnly:
    """Per-frame vision after the start: the robots only (the map is fixed at the start), with
    the same top view and robot detector as ``Detector.detect`` and the start-up frame's
    obstacles and grid.

    HSV detector, ``window_mm > 0``: each robot is looked for in a ``window_mm`` square of the
    top view around its last seen pose (``Detector.robots_near``: only those windows are warped,
    a few percent of the frame; all windowed robots assigned at once). A robot not found there
    whole (moved too far, hidden, marks at the window's edge) is looked for in the whole top
    view warped at ``coarse_px_per_mm`` (``Detector.robots_coarse``, every robot assigned
    together with the last poses as prior); where that finds it, the windows are searched
    again in the same frame with its window at the coarse pose (and the window of any robot
    whose windowed pose the coarse search contradicts by more than COARSE_AGREE_MM /
    COARSE_AGREE_RAD, e.g. one paired with its neighbour's mark; the other windows' blobs
    reused), so every robot's pose comes from one assignment over the union of all windows'
    marks: a blob serves one robot only, and every pose is a full-scale one. Never the full
    top view at full scale: such a frame costs the windows plus about 1/25 of a full-frame
    search (0.2 px/mm: 460 x 300 px for the default top view; its detection rate on random
    cameras is in benchmarks/RESULTS.md, deploy section). A robot found by neither stays
    missing (the loop holds its last pose and the ``SafetySupervisor``'s ``robot_lost``
    timeout stops the cars). ``window_mm = 0``: the full top view every frame (with the last
    poses as prior). The windowed frames carry no
    ``top_view`` (None); the run video warps its own. ArUco detector: always the full raw frame.

    Statistics: ``full_frames`` (frames searched in the full top view at full scale),
    ``fallback_frames`` (frames that needed the coarse search), ``searched`` (what the last
    frame warped: ``("window", (u0, v0, u1, v1))``, ``("coarse", (w, h, px_per_mm))``,
    ``("full", (w, h, px_per_mm))``).
    """

    def __init__(self, detector: Detector, window_mm: float = 0.0,
                 coarse_px_per_mm: float = 0.2) -> None:
        self.detector = detector
        self.window_mm = float(window_mm)
        self.coarse_px_per_mm = float(coarse_px_per_mm)
        self.last: dict[int, RobotPose] = {}
        self.full_frames = 0  # frames searched in the full top view at full scale
        self.fallback_frames = 0  # frames with a robot not found in its window (coarse search)
        self.searched: list[tuple[str, tuple]] = []
        if self.window_mm > 0 and detector.config.robot_detector != "aruco":
            detector.coarse_view(self.coarse_px_per_mm)  # its lookup table, before the first frame

    def __call__(self, image: np.ndarray, start: Detections) -> Detections:
        d = self.detector
        wanted = [s.robot_id for s in d.config.robots]
        top = None
        self.searched = searched = []
        if d.config.robot_detector == "aruco":
            robots = d.robots_aruco(image)
        else:
            if not self.last:
                self.last = dict(start.robots)
            if self.window_mm <= 0:
                self.full_frames += 1
                top = d.warper.warp(image)
                searched.append(("full", (*d.view.size_px, d.view.px_per_mm)))
                robots = detect_robots_hsv(top, d.view, d.config, last=self.last)
            else:
                cache: dict = {}
                robots = d.robots_near(image, self.last, self.window_mm, cache, searched)
                lost = [rid for rid in wanted if rid not in robots]
                if lost:
                    self.fallback_frames += 1
                    coarse = d.robots_coarse(image, {**self.last, **robots},
                                             self.coarse_px_per_mm, searched)
                    # windows at the coarse poses of the lost robots and of those whose windowed
                    # pose the whole view contradicts (e.g. paired with a neighbour's mark)
                    moved = {rid: p for rid, p in coarse.items()
                             if rid not in robots or not _agree(robots[rid], p)}
                    if any(rid in moved for rid in lost):  # one assignment over every window
                        robots = d.robots_near(image, {**self.last, **moved}, self.window_mm,
                                               cache, searched)
            self.last.update(robots)
        missing = [rid for rid in wanted if rid not in robots]
        return Detections(robots, start.obstacles, start.grid, top, missing)


def box_cells(box: Rect, cell_mm: float, rows: int, cols: int) -> tuple[int, int, int, int]:
    """The grid cells an obstacle box [mm] covers, as (row, col, rows, cols) clipped to the
    ``rows`` x ``cols`` grid (nothing left: rows or cols <= 0). They run from the cell holding its
    near corner (``mrt_envs.geometry.mm_to_cells``) to the cell holding its far corner, a far edge
    on a cell boundary staying out of the next cell: the ceiling, ``-mm_to_cells(-far)``."""
    near = torch.tensor((box.x_mm, box.y_mm), dtype=torch.float64)
    far = near + torch.tensor((box.w_mm, box.h_mm), dtype=torch.float64)
    r0, c0 = mm_to_cells(near, cell_mm).clamp(min=0).tolist()
    r1, c1 = (-mm_to_cells(-far, cell_mm)).tolist()
    r1, c1 = min(rows, r1), min(cols, c1)
    return r0, c0, r1 - r0, c1 - c0


def path_points_mm(path: Sequence[tuple[int, int]], cell_mm: float) -> np.ndarray:
    """A planned path's cells (row, col) -> their centres (x, y) [mm], [n, 2] float64
    (``mrt_envs.geometry.cells_to_mm``)."""
    return cells_to_mm(torch.tensor(path, dtype=torch.float64).reshape(-1, 2), cell_mm).numpy()


def arena_from_detections(det: Detections, cell_mm: float, robot: RobotConfig) -> MissionMap:
    """The sequencer's planning grids from the camera's occupancy grid and obstacle boxes (in
    cells for drawing; in mm for phase 2's clearance rule: the boxes rounded out to whole cells
    stand up to a cell closer to the planned paths than the grid the paths were planned on, and
    the rule stopped robots on their own paths: issue 13's SIL missions of seeds 200 / 206 / 209)."""
    rows, cols = det.grid.shape
    rects = [cells for cells in (box_cells(r, cell_mm, rows, cols) for r in det.obstacles)
             if cells[2] > 0 and cells[3] > 0]
    obstacles = torch.tensor(rects, dtype=torch.long).reshape(-1, 4)
    return MissionMap.from_occupancy(det.grid == OBSTACLE, robot=robot,
                                     robot_inflate_cells=MapConfig().inflate_cells,
                                     obstacles=obstacles,
                                     obstacles_mm=torch.tensor([(r.x_mm, r.y_mm, r.x_mm + r.w_mm, r.y_mm + r.h_mm)
                                                                for r in det.obstacles]).reshape(-1, 4))


class DeployLoop:
    """Runs one mission on the robots seen by ``source`` (see the module docstring).

    Args:
        source: the camera (``OpenCvCamera``, or ``sil.SimCamera``).
        detector: vision for this camera set-up.
        link: ``SerialLink`` / ``DryRunLink`` (anything with send_many, stop_all, close).
        loading_xy, delivery_xy: the mission's points [mm].
        policies: the three role policies (``Policies.from_specs``).
        robot, mission: the sequencer's configs; ``robot.dt_s`` should be the frame period.
        config: ``LoopConfig``.
        out_dir: receives ``run.jsonl`` and ``run.avi``.
        clock: the time source [s] that stamps the frames (the simulator's clock in SIL).
        source_info: logged in the header (what the camera was).
        robot_detector: ``(frame, start_detections) -> Detections`` for the frames after the
            start (default ``RobotsOnly(detector)``).
    """

    def __init__(self, source: FrameSource, detector: Detector, link, *,
                 loading_xy: Sequence[float], delivery_xy: Sequence[float],
                 policies: Policies | None = None, robot: RobotConfig | None = None,
                 mission: MissionConfig | None = None, config: LoopConfig | None = None,
                 out_dir: str | Path = "out/deploy", clock: Callable[[], float] = time.monotonic,
                 source_info: dict | None = None,
                 robot_detector: Callable[[np.ndarray, Detections], Detections] | None = None
                 ) -> None:
        self.source, self.detector, self.link = source, detector, link
        self.loading_xy = (float(loading_xy[0]), float(loading_xy[1]))
        self.delivery_xy = (float(delivery_xy[0]), float(delivery_xy[1]))
        self.robot = robot or RobotConfig()
        self.policies = policies or Policies.from_specs(robot=self.robot)
        self.mission = mission or MissionConfig()
        self.cfg = config or LoopConfig()
        self.out_dir = Path(out_dir)
        self.clock = clock
        self.source_info = source_info or {}
        self.robot_detector = robot_detector or RobotsOnly(detector, self.cfg.robot_window_mm)
        self._video_view: TopView | None = None
        self._video_warper: TopViewWarper | None = None
        self.robot_ids = tuple(s.robot_id for s in detector.config.robots)
        self.policies.check_robots(len(self.robot_ids))
        self.seq: MissionSequencer | None = None
        self.log: RunLog | None = None
        self.video: cv2.VideoWriter | None = None
        self.video_path: Path | None = None
        self.latency: dict[str, list[float]] = {s: [] for s in (*STAGES, "compute_cpu")}
        self.steps = 0
        self._events_logged = 0
        self._last = np.zeros((len(self.robot_ids), 3), np.float32)
        self._notes: list[tuple[str, dict]] = []
        self.after_stop: Callable[[DeployLoop], dict] | None = None  # extra end-record fields
        self.result: LoopResult | None = None
        self.frozen = FrozenImage(self.cfg.camera_frozen_s) if self.cfg.camera_frozen_s > 0 else None

    def note(self, record_type: str, **fields) -> None:
        """Add a record to the run log (e.g. an injected fault), written with the next step
        (or the end record) so that it follows the header."""
        self._notes.append((record_type, fields))

    def _write_notes(self) -> None:
        if self.log is None or self.log.closed or self.log.records == 0:
            return
        for record_type, fields in self._notes:
            self.log.write(record_type, **fields)
        self._notes.clear()

    def _check_link(self, guard) -> None:
        health = getattr(self.link, "health", None)
        problem = health() if health is not None else None
        if problem:
            guard.check(StopReason(LINK_LOST, problem))
    # -- stages
    def _read(self, guard, supervisor: SafetySupervisor | None) -> CameraFrame:
        """Next frame; a video end or a camera silent past its timeout leaves the guarded block."""
        start = self.clock()
        while True:
            try:
                frame = self.source.read()
            except EndOfStream as end:
                guard.check(StopReason(END_OF_VIDEO, str(end)))
            if frame is not None:
                return frame
            if supervisor is not None:
                guard.check(supervisor.check({}, {}, None))
            elif self.clock() - start > self.cfg.camera_timeout_s:
                guard.check(StopReason(CAMERA_TIMEOUT, "the camera delivered no frame for "
                                       f"{self.cfg.camera_timeout_s} s"))
            time.sleep(self.cfg.retry_sleep_s)

    def _poses(self, det: Detections) -> tuple[np.ndarray, list[bool]]:
        held = []
        for i, rid in enumerate(self.robot_ids):
            p = det.robots.get(rid)
            if p is None:
                held.append(True)
            else:
                self._last[i] = (p.x_mm, p.y_mm, p.theta_rad)
                held.append(False)
        return self._last.copy(), held

    def _wheels(self, commands: torch.Tensor) -> dict[int, tuple[float, float]]:
        vl, vr = wheels_from_twist(commands[:, 0], commands[:, 1], self.robot.wheel_base_mm)
        vl, vr = saturate_wheels(vl, vr, self.robot.wheel_max_mm_s)
        return {rid: (float(vl[i]), float(vr[i])) for i, rid in enumerate(self.robot_ids)}

    def _startup(self, guard) -> tuple[CameraFrame, Detections]:
        """Frames until every robot is seen; nothing is sent meanwhile."""
        start = self.clock()
        while True:
            frame = self._read(guard, None)
            det = self.detector.detect(frame.image)
            if not det.missing:
                return frame, det
            if self.clock() - start > self.cfg.startup_timeout_s:
                guard.check(StopReason(STARTUP, f"robots {det.missing} not seen within "
                                       f"{self.cfg.startup_timeout_s} s of the start; check "
                                       "the marks and `mrt-deploy tune`"))

    def _open_outputs(self, det: Detections) -> None:
        self.out_dir.mkdir(parents=True, exist_ok=True)
        seq = self.seq
        self.log.header(
            robot_ids=list(self.robot_ids), dt_s=self.robot.dt_s,
            loading_xy_mm=list(seq.loading), delivery_xy_mm=list(seq.delivery),
            occupancy=(det.grid == OBSTACLE).astype(int).tolist(),
            obstacles_mm=[list(r) for r in det.obstacles], obstacle_cells=seq.arena.obstacles,
            offsets_mm=seq.offsets, goals=seq.goals, formation_heading=seq.formation_heading,
            group_clearance_mm=seq.arena.group_clearance_mm, robot=asdict(self.robot),
            policies=self.policies.specs, source=self.source_info,
            started_utc=datetime.now(timezone.utc).isoformat(timespec="seconds"))
        if self.cfg.video:
            size = self.video_size
            self.video_path = self.out_dir / "run.avi"
            fps = float(getattr(self.source, "fps", 10.0) or 10.0)
            self.video = cv2.VideoWriter(str(self.video_path), cv2.VideoWriter_fourcc(*"MJPG"),
                                         fps, size)
            if not self.video.isOpened():
                self.video, self.video_path = None, None

    def _log_events(self) -> None:
        for e in self.seq.events[self._events_logged:]:
            self.log.write("event", step=e.step, phase=e.phase, message=e.message)
        # (a learned planner's fallbacks are among them: "planner: ...", moved there by the sequencer)
        self._events_logged = len(self.seq.events)

    def _draw(self, det: Detections, image: np.ndarray, commands: torch.Tensor) -> np.ndarray:
        if det.top_view is not None:
            view, top = self.detector.view, det.top_view
        else:  # a windowed frame: warp the frame at the video's own (smaller) scale
            if self._video_warper is None:
                v = self.detector.view
                self._video_view = TopView(v.arena_w_mm, v.arena_h_mm,
                                           self.video_size[0] / (v.arena_w_mm + 2 * v.margin_mm),
                                           v.margin_mm)
                w = self.detector.warper
                self._video_warper = TopViewWarper(w.calibration, w.homography, self._video_view)
            view, top = self._video_view, self._video_warper.warp(image)
        img = annotate(top, view, det, self.detector.config.cell_mm)
        seq = self.seq
        thick = max(1, int(round(2 * view.px_per_mm)))
        cell = self.detector.config.cell_mm
        for path in seq.paths:
            pts = view.mm_to_px(path_points_mm(path, cell))
            cv2.polylines(img, [pts.astype(np.int32)], False, (0, 160, 255), thick)
        for g in seq.goals.numpy():
            cv2.circle(img, tuple(view.mm_to_px(g[:2]).astype(int)), int(12 * view.px_per_mm),
                       (0, 255, 0), thick)
        refs, leader = seq.references, seq.leader_pose
        if refs is not None:
            for p in refs.numpy():
                cv2.drawMarker(img, tuple(view.mm_to_px(p).astype(int)), (255, 255, 0),
                               cv2.MARKER_CROSS, int(20 * view.px_per_mm), thick)
        if leader is not None:
            cv2.drawMarker(img, tuple(view.mm_to_px(leader[:2].numpy()).astype(int)),
                           (255, 0, 255), cv2.MARKER_DIAMOND, int(24 * view.px_per_mm), thick)
        text = f"step {self.steps}  {seq.phase.name}  " + "  ".join(
            f"{rid}: v={float(c[0]):.0f} w={float(c[1]):.2f}"
            for rid, c in zip(self.robot_ids, commands))
        scale = max(0.5, view.px_per_mm)
        cv2.putText(img, text, (10, int(30 * scale)), cv2.FONT_HERSHEY_SIMPLEX, 0.7 * scale,
                    (0, 0, 0), max(1, int(2 * scale)), cv2.LINE_AA)
        w, h = self.video_size
        return cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)

    @property
    def video_size(self) -> tuple[int, int]:
        w, h = self.detector.view.size_px
        width = int(self.cfg.video_width_px) // 2 * 2
        return width, int(round(h * width / w)) // 2 * 2

    # -- the run
    def run(self) -> LoopResult:
        self.log = RunLog(self.out_dir / "run.jsonl")
        guard = None
        error: BaseException | None = None
        try:
            with guarded(self.link) as guard:
                self._run(guard)
        except BaseException as err:
            error = err
            raise
        finally:
            reason = guard.reason if guard is not None else None
            seq = self.seq
            lat = latency_summary(self.latency)
            if self.log.records == 0:  # stopped before the header (startup)
                self.log.header(robot_ids=list(self.robot_ids), dt_s=self.robot.dt_s,
                                policies=self.policies.specs, source=self.source_info)
            if seq is not None:
                self._log_events()
            extra = {}
            if self.after_stop is not None:
                try:  # the end record is written whatever the hook does
                    extra = dict(self.after_stop(self) or {})
                except Exception as err:  # noqa: BLE001
                    extra = {"after_stop_error": f"{type(err).__name__}: {err}"}
            self._write_notes()
            confirmation = getattr(self.link, "stop_confirmation", None)
            self.log.write(
                "end", reason=None if reason is None else str(reason),
                error=None if error is None else f"{type(error).__name__}: {error}",
                stop_sent_s=getattr(self.link, "stop_sent_s", None),
                stop_confirmation=None if confirmation is None else {
                    "by": confirmation[0], "t_s": confirmation[1]},
                reason_kind=None if reason is None else reason.kind,
                success=bool(seq is not None and seq.success),
                failure=None if seq is None else seq.failure, steps=self.steps,
                paths=[] if seq is None else seq.paths,
                group_path=[] if seq is None else seq.group_path,
                phases={} if seq is None else {p.name: {"start_step": r.start_step,
                                                        "end_step": r.end_step,
                                                        "compute_s": r.compute_s}
                                               for p, r in seq.phases.items()},
                frames_sent=getattr(self.link, "frames_sent", None), latency_ms=lat,
                vision_full_frames=getattr(self.robot_detector, "full_frames", None),
                vision_fallback_frames=getattr(self.robot_detector, "fallback_frames", None),
                **extra)
            self.log.close()
            if self.video is not None:
                self.video.release()
            self.result = LoopResult(reason, bool(seq is not None and seq.success),
                                     None if seq is None else seq.failure, self.steps,
                                     self.log.path, self.video_path, lat)
        return self.result

    def _run(self, guard) -> None:
        frame, det = self._startup(guard)
        start_det = det
        arena = arena_from_detections(det, self.detector.config.cell_mm, self.robot)
        p = self.policies
        self.seq = MissionSequencer(arena, self.loading_xy, self.delivery_xy,
                                    planner=p.planner, path_follower=p.path_follower,
                                    point_follower=p.point_follower, robot=self.robot,
                                    config=self.mission)
        self._open_outputs(det)
        c = self.cfg
        supervisor = SafetySupervisor(
            self.robot_ids, arena_w_mm=self.detector.config.arena_w_mm,
            arena_h_mm=self.detector.config.arena_h_mm, arena_margin_mm=c.arena_margin_mm,
            min_separation_mm=c.min_separation_mm, camera_timeout_s=c.camera_timeout_s,
            lost_robot_timeout_s=c.lost_robot_timeout_s, clock=self.clock)
        lat = {s: 0.0 for s in (*STAGES, "compute_cpu")}
        first = True
        if self.frozen is not None:
            self.frozen.check(frame.image, frame.t_s)
        while not self.seq.done:
            if c.max_steps and self.steps >= c.max_steps:
                guard.check(StopReason(MAX_STEPS, f"stopped after {c.max_steps} steps"))
            t0 = time.perf_counter()
            self._write_notes()
            fallback = None  # whether the frame needed the vision's fallback search (RobotsOnly)
            if not first:
                frame = self._read(guard, supervisor)
                if self.frozen is not None:
                    guard.check(self.frozen.check(frame.image, frame.t_s))
                self._check_link(guard)
                before = getattr(self.robot_detector, "fallback_frames", None)
                t1, c1 = time.perf_counter(), time.thread_time()
                det = self.robot_detector(frame.image, start_det)
                if before is not None:
                    fallback = self.robot_detector.fallback_frames != before
            else:  # the startup frame is the first control frame
                t1, c1 = time.perf_counter(), time.thread_time()
            first = False
            t2 = time.perf_counter()
            poses, held = self._poses(det)
            commands = self.seq.update(poses)
            t3 = time.perf_counter()
            wheels = self._wheels(commands)
            seen = {rid: (None if held[i] else tuple(float(v) for v in poses[i]))
                    for i, rid in enumerate(self.robot_ids)}
            guard.check(supervisor.check(seen, wheels, frame.t_s))
            if not self.seq.done:
                self.link.send_many(wheels)
            t4, c4 = time.perf_counter(), time.thread_time()
            lat.update(capture=(t1 - t0) * 1e3, vision=(t2 - t1) * 1e3, policy=(t3 - t2) * 1e3,
                       send=(t4 - t3) * 1e3, compute_cpu=(c4 - c1) * 1e3)
            self._log_events()
            leader, refs = self.seq.leader_pose, self.seq.references
            self.log.write("step", k=self.steps, frame=frame.index, t_s=frame.t_s,
                           phase=self.seq.phase.name,
                           poses=[None if h else poses[i] for i, h in enumerate(held)],
                           held=held, cmd=commands, wheels=[wheels[r] for r in self.robot_ids],
                           lat_ms=dict(lat), vision_fallback=fallback, leader=leader, refs=refs,
                           truth=None if frame.truth is None
                           else [frame.truth[r] for r in self.robot_ids])
            t5 = time.perf_counter()
            lat["log"] = (t5 - t4) * 1e3
            if self.video is not None:
                self.video.write(self._draw(det, frame.image, commands))
            lat["video"] = (time.perf_counter() - t5) * 1e3
            for s, v in lat.items():
                self.latency[s].append(v)
            self.steps += 1
