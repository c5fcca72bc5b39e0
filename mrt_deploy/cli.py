"""``mrt-deploy``: camera set-up, detection and radio-link tools for the real robots.

Subcommands::

    mrt-deploy calibrate FOLDER --pattern 9x6 --square-mm 25 --out calib.json
    mrt-deploy homography FRAME --calibration calib.json --out homography.json   # ArUco corners
    mrt-deploy homography FRAME --calibration calib.json --points 212,140 1702,118 1751,957 180,990
    mrt-deploy tune FRAME [--config vision.json] [--calibration C --homography H] --out tune.png
    mrt-deploy detect FRAME_OR_VIDEO --calibration C [--homography H] [--out annotated.png|DIR]
    mrt-deploy drive --port /dev/ttyACM0 --robot 0 --left 100 --right 100 --seconds 1
    mrt-deploy stop --port /dev/ttyACM0
    mrt-deploy run --camera 0 --port /dev/ttyACM0 --calibration C --homography H
                   --loading 700,600 --delivery 1500,600 [--planner astar|bundled|checkpoint:PATH]
                   [--path-follower purepursuit|bundled|checkpoint:PATH]
                   [--point-follower kanayama|bundled|checkpoint:PATH] [--planner-fallback none|astar]
                   [--planner-decoding greedy|loop_free|mirrored|mirrored_loop_free]
                   [--out DIR]
    mrt-deploy sim [--seed 0 | --short] [--disturbance] [--camera-width 1920] --out out/sil
                   [--fault usb-unplug@4s --fault camera-freeze@3s --fault link-drop@5s
                    --fault robot-hidden:1@2s --fault policy-nan@1s]
    mrt-deploy replay out/sil/run.jsonl [--out DIR] [--no-video]

A checkpoint is an mrt_train ``.torchrl`` file (``runs/checkpoints/<preset>/best.torchrl``) of the
role's env: GridPath for the planner, PathFollow for the path follower, PointFollow for the
point follower (``mrt_deploy.policies``); ``bundled`` is the role's policy shipped in
``mrt_deploy/bundled/`` (for ``run`` and ``sim --disturbance`` the followers trained with the
disturbance), ``bundled:NAME`` a named bundle (``python -m mrt_deploy.bundle --list``).

Exit status: 0 success, 2 bad input or unreachable hardware (one line on stderr says what to
fix; a missing, empty or malformed file is bad input, never a traceback); ``run`` and ``sim``
return 1 when the run stopped before the mission succeeded (the cars are stopped, the last line
on stderr and the log say why), or when a learned planner found no path and no
``--planner-fallback`` was given, or when the link to the bridge failed mid-run (the stop
frames were tried; the cars stop by their 300 ms watchdog). ``sim`` also writes the figures of ``replay`` beside the log,
unless the run stopped before its first control step.

Adding a subcommand: write a function
``add_<name>_command(subparsers)`` that calls ``subparsers.add_parser(...)``, adds its
arguments and ``set_defaults(handler=fn)`` where ``fn(args) -> int``; then append it to
``COMMANDS`` below. Handlers raise ``CliError`` (or the vision/link errors listed in
``USER_ERRORS``) for bad input; ``main`` prints the message and returns 2.

One module for every subcommand, on purpose: each is a thin ``add_<name>_command`` / ``_cmd_<name>`` pair
over code that lives elsewhere, and they share the argument types and the user-error handling above.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import cv2
import numpy as np

from mrt_deploy.link import DryRunLink, LinkError, SerialLink
from mrt_deploy.safety import guarded
from mrt_deploy.vision import (
    ArenaHomography,
    CalibrationError,
    CameraCalibration,
    ConfigError,
    Detector,
    HomographyError,
    annotate,
    arena_corners_mm,
    calibrate_from_folder,
    load_config,
    tune,
)
from mrt_deploy.vision.calibration import MAX_RMS_PX
from mrt_train.config import DECODING_HELP, DECODINGS

VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v")


class CliError(ValueError):
    """Bad command-line input; main() prints it and exits with status 2."""


USER_ERRORS = (CliError, CalibrationError, ConfigError, HomographyError, LinkError)


# -- argument parsing helpers ---------------------------------------------------------------
def _pattern(text: str) -> tuple[int, int]:
    try:
        cols, rows = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--pattern must be COLSxROWS inner corners, e.g. 9x6; got {text!r}") from None
    if cols < 2 or rows < 2:
        raise argparse.ArgumentTypeError(f"--pattern needs at least 2x2 inner corners, got {text}")
    return cols, rows


def _point(text: str) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"a point is X,Y (e.g. 212.5,140); got {text!r}") from None
    return x, y


def _seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 0 <= value < 2**63:
        raise argparse.ArgumentTypeError(f"a seed is an integer in 0..2**63-1, got {text!r}")
    return value


def _finite(text: str, positive: bool = False) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value) or (positive and value <= 0):
        raise argparse.ArgumentTypeError(f"expected a finite number{' > 0' if positive else ''}, got {text!r}")
    return value


def _positive(text: str) -> float:
    return _finite(text, positive=True)


def _robot_id(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 0 <= value <= 254:
        raise argparse.ArgumentTypeError(f"a robot id is an integer in 0..254 (255 is the "
                                         f"broadcast id), got {text!r}")
    return value


def _ids(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"robot ids are comma-separated ints, got {text!r}") from None


def _read_image(path: str) -> np.ndarray:
    p = Path(path)
    if not p.is_file():
        raise CliError(f"image {p} does not exist")
    image = cv2.imread(str(p), cv2.IMREAD_COLOR)
    if image is None:
        raise CliError(f"cannot read {p} as an image (png/jpg/bmp/tif)")
    return image


def _load_calibration(path: str | None, frame: np.ndarray) -> CameraCalibration:
    if path is None:
        h, w = frame.shape[:2]
        print("warning: no --calibration given; assuming an undistorted camera", file=sys.stderr)
        return CameraCalibration.ideal((w, h))
    return CameraCalibration.load(path)


def _write_image(path: Path, image: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        written = cv2.imwrite(str(path), image)
    except cv2.error:  # no encoder for the suffix
        written = False
    if not written:
        raise CliError(f"could not write {path}; use a .png/.jpg path in a writable folder")


# -- calibrate ------------------------------------------------------------------------------
def add_calibrate_command(sub) -> None:
    p = sub.add_parser("calibrate", help="camera intrinsics + distortion from chessboard images")
    p.add_argument("folder", help="folder of chessboard photos (png/jpg), one camera resolution")
    p.add_argument("--pattern", type=_pattern, default=(9, 6),
                   help="inner corners COLSxROWS of the chessboard (default 9x6)")
    p.add_argument("--square-mm", type=float, default=25.0, help="square side [mm] (default 25)")
    p.add_argument("--out", required=True, help="output calibration JSON file")
    p.add_argument("--max-rms-px", type=float, default=MAX_RMS_PX,
                   help=f"refuse a calibration whose rms reprojection error is above this "
                        f"(default {MAX_RMS_PX} px)")
    p.add_argument("--force", action="store_true", help="save it even above --max-rms-px")
    p.set_defaults(handler=_cmd_calibrate)


def _cmd_calibrate(args) -> int:
    calib = calibrate_from_folder(args.folder, args.pattern, args.square_mm,
                                  max_rms_px=args.max_rms_px, force=args.force)
    calib.save(args.out)
    k, report = calib.camera_matrix, calib.report
    for name, rms in report.view_rms_px.items():
        print(f"  {name}: rms {rms:.3f} px")
    for name, rms in report.dropped.items():
        print(f"  {name}: dropped (rms {rms:.3f} px, an outlier)")
    print(f"calibrated from {calib.views} views: fx={k[0, 0]:.1f} fy={k[1, 1]:.1f} "
          f"cx={k[0, 2]:.1f} cy={k[1, 2]:.1f} px, rms reprojection {calib.rms_px:.3f} px "
          f"{'(above --max-rms-px, forced) ' if calib.rms_px > args.max_rms_px else ''}"
          f"-> {args.out}")
    return 0


# -- homography -----------------------------------------------------------------------------
def add_homography_command(sub) -> None:
    p = sub.add_parser("homography", help="floor homography from ArUco corner markers or points")
    p.add_argument("frame", help="a camera frame (raw, as captured) showing the arena")
    p.add_argument("--calibration", help="camera calibration JSON (omit: no undistortion)")
    p.add_argument("--config", help="vision config JSON (marker ids/positions; default built in)")
    p.add_argument("--points", type=_point, nargs=4, metavar="X,Y",
                   help="raw-frame pixels of the arena corners top-left, top-right, "
                        "bottom-right, bottom-left (instead of finding the ArUco markers)")
    p.add_argument("--arena-points-mm", type=_point, nargs=4, metavar="X,Y",
                   help="arena positions [mm] of the four --points (default: the arena corners)")
    p.add_argument("--out", required=True, help="output homography JSON file")
    p.add_argument("--preview", help="also write the rectified top view to this image")
    p.set_defaults(handler=_cmd_homography)


def _cmd_homography(args) -> int:
    frame = _read_image(args.frame)
    config = load_config(args.config)
    calib = _load_calibration(args.calibration, frame)
    calib.check_frame(frame, f"frame {args.frame}")
    if args.points:
        arena = (np.array(args.arena_points_mm) if args.arena_points_mm
                 else arena_corners_mm(config.arena_w_mm, config.arena_h_mm))
        h, w = frame.shape[:2]
        homography = ArenaHomography.from_points(calib.undistort_points(args.points), arena, (w, h))
        how = "given points"
    else:
        if args.arena_points_mm:
            raise CliError("--arena-points-mm needs --points")
        homography = ArenaHomography.from_markers(frame, calib, config)
        how = f"ArUco corner markers {list(config.corner_ids)}"
    homography.save(args.out)
    print(f"homography from {how} -> {args.out}")
    if args.preview:
        detector = Detector(config, calib, homography)
        _write_image(Path(args.preview), detector.warper.warp(frame))
        print(f"top view -> {args.preview}")
    return 0


# -- tune -----------------------------------------------------------------------------------
def add_tune_command(sub) -> None:
    p = sub.add_parser("tune", help="annotated PNG of what each HSV range picks up")
    p.add_argument("frame", help="a saved camera frame or top view")
    p.add_argument("--config", help="vision config JSON (default built in)")
    p.add_argument("--calibration", help="with --homography: tune on the rectified top view")
    p.add_argument("--homography", help="homography JSON (needs --calibration)")
    p.add_argument("--out", required=True, help="output PNG")
    p.set_defaults(handler=_cmd_tune)


def _cmd_tune(args) -> int:
    image = _read_image(args.frame)
    config = load_config(args.config)
    if (args.calibration is None) != (args.homography is None):
        raise CliError("--calibration and --homography go together (or leave both out to tune "
                       "on the frame as it is)")
    if args.homography:
        detector = Detector(config, CameraCalibration.load(args.calibration),
                            ArenaHomography.load(args.homography))
        image = detector.warper.warp(image)
    summary = tune(image, config, args.out)
    for name, s in summary.items():
        print(f"{name:>10}: {int(s['blobs'])} blobs, {100 * s['fraction']:.2f}% of pixels")
    print(f"-> {args.out}")
    return 0


# -- detect ---------------------------------------------------------------------------------
def add_detect_command(sub) -> None:
    p = sub.add_parser("detect", help="robot poses, obstacles and grid from a frame or video")
    p.add_argument("input", help="camera frame (png/jpg) or video file")
    p.add_argument("--calibration", help="camera calibration JSON (omit: no undistortion)")
    p.add_argument("--homography", help="homography JSON (omit: find the ArUco corner markers "
                                        "in the first frame)")
    p.add_argument("--config", help="vision config JSON (default built in)")
    p.add_argument("--out", help="annotated image (single frame) or folder (video)")
    p.add_argument("--max-frames", type=int, default=0, help="video: stop after N frames (0: all)")
    p.add_argument("--grid", action="store_true", help="also print the occupancy grid")
    p.set_defaults(handler=_cmd_detect)


def _frames(path: str):
    p = Path(path)
    if not p.is_file():
        raise CliError(f"input {p} does not exist")
    if p.suffix.lower() not in VIDEO_SUFFIXES:
        yield _read_image(path)
        return
    cap = cv2.VideoCapture(str(p))
    if not cap.isOpened():
        raise CliError(f"cannot open video {p}")
    try:
        while True:
            ok, frame = cap.read()
            if not ok:
                return
            yield frame
    finally:
        cap.release()


def _cmd_detect(args) -> int:
    config = load_config(args.config)
    is_video = Path(args.input).suffix.lower() in VIDEO_SUFFIXES
    detector = None
    for index, frame in enumerate(_frames(args.input)):
        if args.max_frames and index >= args.max_frames:
            break
        if detector is None:
            calib = _load_calibration(args.calibration, frame)
            calib.check_frame(frame, f"{args.input}")
            homography = (ArenaHomography.load(args.homography) if args.homography
                          else ArenaHomography.from_markers(frame, calib, config))
            detector = Detector(config, calib, homography)
        t0 = time.perf_counter()
        det = detector.detect(frame)
        dt_ms = (time.perf_counter() - t0) * 1000.0
        record = {
            "frame": index,
            "robots": {str(rid): {"x_mm": round(p.x_mm, 1), "y_mm": round(p.y_mm, 1),
                                  "theta_rad": round(p.theta_rad, 4)}
                       for rid, p in sorted(det.robots.items())},
            "missing": det.missing,
            "obstacles_mm": [[round(v, 1) for v in r] for r in det.obstacles],
            "detect_ms": round(dt_ms, 1),
        }
        if args.grid:
            record["grid"] = det.grid.tolist()
        print(json.dumps(record))
        if args.out:
            image = annotate(det.top_view, detector.view, det, config.cell_mm)
            out = Path(args.out) / f"{index:06d}.png" if is_video else Path(args.out)
            _write_image(out, image)
    if detector is None:
        raise CliError(f"no frames in {args.input}")
    return 0


# -- radio link -----------------------------------------------------------------------------
def _link(args, robot_ids: Sequence[int]):
    if args.dry_run:
        return DryRunLink(robot_ids)
    if not args.port:
        raise CliError("give --port (the bridge micro:bit, e.g. /dev/ttyACM0) or --dry-run")
    return SerialLink(args.port, robot_ids, baudrate=args.baudrate,
                      confirm_stop=args.command in ("drive", "stop"))


def _stop_confirmed(link) -> str:
    """How the bridge confirmed the last stop_all (its status reports), for the summary line."""
    confirmation = getattr(link, "stop_confirmation", None)
    if not isinstance(link, SerialLink):
        return "all cars stopped"
    if confirmation is None:
        print("warning: the bridge did not confirm the stop within "
              f"{link.stop_confirm_timeout_s} s (old bridge firmware, or a dead link?); every car "
              "stops by its watchdog 300 ms after the last frame it heard", file=sys.stderr)
        return "stop not confirmed by the bridge"
    by, _t = confirmation
    return ("the bridge acknowledged the stop" if by == "acknowledged" else
            "the bridge put nothing on the radio for longer than the cars' 300 ms watchdog")


def _add_link_arguments(p) -> None:
    p.add_argument("--port", help="serial port of the bridge micro:bit, e.g. /dev/ttyACM0")
    p.add_argument("--baudrate", type=int, default=115200)
    p.add_argument("--dry-run", action="store_true", help="print frames instead of sending")


def add_drive_command(sub) -> None:
    p = sub.add_parser("drive", help="drive one car at fixed wheel speeds, then stop all")
    _add_link_arguments(p)
    p.add_argument("--robot", type=_robot_id, required=True, help="robot id (0..254)")
    p.add_argument("--left", type=_finite, required=True, help="left wheel speed [mm/s]")
    p.add_argument("--right", type=_finite, required=True, help="right wheel speed [mm/s]")
    p.add_argument("--seconds", type=float, default=1.0, help="how long [s] (default 1)")
    p.add_argument("--rate-hz", type=float, default=20.0, help="command rate [Hz] (default 20)")
    p.set_defaults(handler=_cmd_drive)


def _cmd_drive(args) -> int:
    if args.seconds < 0 or args.rate_hz <= 0:
        raise CliError("--seconds must be >= 0 and --rate-hz > 0")
    link = _link(args, (args.robot,))
    with guarded(link) as guard:
        end = time.monotonic() + args.seconds
        while time.monotonic() < end:
            link.send(args.robot, args.left, args.right)
            time.sleep(1.0 / args.rate_hz)
    if guard.reason is not None:
        print(f"stopped: {guard.reason}", file=sys.stderr)
    print(f"sent {link.frames_sent} frames; all cars stopped ({_stop_confirmed(link)})")
    return 0


def add_stop_command(sub) -> None:
    p = sub.add_parser("stop", help="send zero speeds to every car")
    _add_link_arguments(p)
    p.add_argument("--robots", type=_ids, default=(0, 1, 2),
                   help="robot ids to address besides the broadcast (default 0,1,2)")
    p.set_defaults(handler=_cmd_stop)


def _cmd_stop(args) -> int:
    link = _link(args, args.robots)
    try:
        link.stop_all()
    finally:
        link.close()
    print(f"stop sent to all cars (broadcast + robots {list(args.robots)}; "
          f"{_stop_confirmed(link)})")
    return 0


# -- run / sim / replay ---------------------------------------------------------------------
def _policy_arguments(p) -> None:
    p.add_argument("--planner", default="astar", help="astar | bundled[:NAME] | checkpoint:PATH (default astar)")
    p.add_argument("--path-follower", default="purepursuit",
                   help="purepursuit | bundled[:NAME] | checkpoint:PATH (default purepursuit); bundled = the "
                        "policy shipped in mrt_deploy/bundled/, trained with the disturbance for `run` and "
                        "`sim --disturbance`")
    p.add_argument("--point-follower", default="kanayama",
                   help="kanayama | bundled[:NAME] | checkpoint:PATH (default kanayama)")
    p.add_argument("--planner-fallback", choices=("none", "astar"), default="none",
                   help="a learned planner (--planner checkpoint:PATH) that does not reach the goal: "
                        "none = stop with an error before anything moves, astar = plan that query "
                        "with A* and log an event (default none)")
    p.add_argument("--planner-decoding", choices=DECODINGS, default=None, help=DECODING_HELP + "; default: the one a bundled planner names (the shipped "
                        "planner: loop_free), else greedy")


def _loop_arguments(p) -> None:
    p.add_argument("--max-steps", type=int, default=0, help="stop after N control steps (0: none)")
    p.add_argument("--min-separation-mm", type=float, default=100.0,
                   help="stop when two robot centres come closer [mm] (default 100)")
    p.add_argument("--no-video", action="store_true", help="do not write the run video")
    p.add_argument("--camera-frozen-s", type=float, default=0.2,
                   help="stop when the camera delivers the same image (byte for byte) for this "
                        "long [s] (a stalled stream; default 0.2, 0: off)")


def _loop_config(args):
    from mrt_deploy.loop import LoopConfig

    if args.max_steps < 0 or args.min_separation_mm < 0:
        raise CliError("--max-steps and --min-separation-mm must be >= 0")
    if not (math.isfinite(args.camera_frozen_s) and args.camera_frozen_s >= 0):
        raise CliError(f"--camera-frozen-s must be a finite number >= 0 (0: off), got "
                       f"{args.camera_frozen_s}")
    return LoopConfig(min_separation_mm=args.min_separation_mm, max_steps=args.max_steps,
                      video=not args.no_video, camera_frozen_s=args.camera_frozen_s)


def _policies(args, robot, disturbance: bool):
    """The role policies of ``args`` (``disturbance``: ``bundled`` means the followers trained with it)."""
    from mrt_deploy.policies import Policies, PolicyLoadError

    try:
        return Policies.from_specs(args.planner, args.path_follower, args.point_follower, robot,
                                   planner_fallback=args.planner_fallback, disturbance=disturbance,
                                   planner_decoding=args.planner_decoding)
    except PolicyLoadError as err:
        raise CliError(str(err)) from err


def _report(result) -> int:
    """The run's summary on stdout; 0 when the mission succeeded, else 1 (see ``_stopped``)."""
    why = "mission finished" if result.reason is None else f"stopped: {result.reason}"
    state = "success" if result.success else f"no success ({result.failure or why})"
    print(f"{why}; {result.steps} steps; {state}; all cars stopped")
    for stage, s in result.latency_ms.items():
        print(f"  {stage:>11}: median {s['median']:.1f} ms, p90 {s['p90']:.1f} ms")
    print(f"log -> {result.log_path}" + (f", video -> {result.video_path}"
                                         if result.video_path else ""))
    return 0 if result.success else 1


def _stopped(command: str, result) -> None:
    """The one line on stderr, last, of a run that ended without the mission's success."""
    why = (f"the loop stopped the cars after {result.steps} steps: {result.reason}"
           if result.reason is not None else f"the mission failed: {result.failure}")
    print(f"mrt-deploy {command}: {why} (all cars stopped; log {result.log_path})",
          file=sys.stderr)


def add_run_command(sub) -> None:
    p = sub.add_parser("run", help="run the transport mission on the real robots")
    p.add_argument("--camera", required=True, help="webcam index (0), stream URL or video file")
    _add_link_arguments(p)
    p.add_argument("--calibration", help="camera calibration JSON (omit: undistorted camera)")
    p.add_argument("--homography", help="homography JSON (omit: ArUco corners of frame 1)")
    p.add_argument("--config", help="vision config JSON (default built in)")
    _policy_arguments(p)
    p.add_argument("--loading", type=_point, required=True, metavar="X,Y",
                   help="loading point [mm], world frame (x right, y down)")
    p.add_argument("--delivery", type=_point, required=True, metavar="X,Y",
                   help="delivery point [mm]")
    p.add_argument("--fps", type=float, default=10.0,
                   help="camera rate to request [Hz]; the control period is 1/fps (default 10, "
                        "the simulator's 0.1 s); a video file uses its own rate")
    p.add_argument("--out", default="out/deploy", help="folder for run.jsonl and run.avi")
    _loop_arguments(p)
    p.set_defaults(handler=_cmd_run)


def _cmd_run(args) -> int:
    from mrt_deploy.loop import CameraError, DeployLoop, OpenCvCamera
    from mrt_deploy.policies import PlanningError
    from mrt_envs.dynamics import RobotConfig

    if args.fps <= 0:
        raise CliError("--fps must be > 0")
    loop_cfg = _loop_config(args)
    config = load_config(args.config)
    calib = CameraCalibration.load(args.calibration) if args.calibration else None
    homography = ArenaHomography.load(args.homography) if args.homography else None
    try:
        camera = OpenCvCamera(args.camera, args.fps)
    except CameraError as err:
        raise CliError(str(err)) from err
    try:
        robot = RobotConfig(dt_s=1.0 / camera.fps)
        policies = _policies(args, robot, disturbance=True)  # the real rig's wheels, delay and slip
        first = camera.peek()
        if calib is None:
            calib = _load_calibration(None, first)
        calib.check_frame(first, f"camera {args.camera}")
        if homography is None:
            homography = ArenaHomography.from_markers(first, calib, config)
        detector = Detector(config, calib, homography)
        link = _link(args, [s.robot_id for s in config.robots])
    except BaseException:
        camera.close()
        raise
    try:
        loop = DeployLoop(camera, detector, link, loading_xy=args.loading,
                          delivery_xy=args.delivery, policies=policies, robot=robot,
                          config=loop_cfg, out_dir=args.out,
                          source_info={"kind": "camera", "camera": args.camera,
                                       "fps": camera.fps, "port": args.port,
                                       "dry_run": bool(args.dry_run)})
        result = loop.run()
    except PlanningError as err:  # before anything moved; the cars were stopped anyway
        print(f"mrt-deploy run: {err}", file=sys.stderr)
        return 1
    except LinkError as err:  # the port went away mid-run; the stop frames were tried
        print(f"mrt-deploy run: the link failed: {err} (log {loop.log.path if loop.log else args.out})",
              file=sys.stderr)
        return 1
    except ValueError as err:  # e.g. a loading point on an obstacle (the cars were stopped)
        if isinstance(err, USER_ERRORS):
            raise
        raise CliError(str(err)) from err
    finally:
        camera.close()
    status = _report(result)
    if status:
        _stopped("run", result)
    return status


def add_sim_command(sub) -> None:
    p = sub.add_parser("sim", help="software in the loop: the run loop on simulated cars, "
                                   "synthetic camera frames and a pseudo-terminal bridge")
    p.add_argument("--seed", type=_seed, default=0, help="mission scenario seed (default 0)")
    p.add_argument("--short", action="store_true",
                   help="the compact built-in scenario (~170 steps) instead of a seeded one")
    p.add_argument("--disturbance", action="store_true",
                   help="wheel gain/bias, delay and slip (DisturbanceConfig.default_on())")
    p.add_argument("--camera-width", type=int, default=1920,
                   help="synthetic webcam width [px], 16:9 (default 1920: 1080p)")
    p.add_argument("--top-view-px-per-mm", type=_positive,
                   help="detector top-view scale (default: the vision config's, 1.0)")
    p.add_argument("--out", default="out/sil", help="folder for the log, video and figures")
    p.add_argument("--fault", action="append", default=[], metavar="KIND[:ROBOT]@SECONDS",
                   help="inject a fault at a simulated time (repeatable): usb-unplug@4s, "
                        "camera-freeze@3s, link-drop@5s, robot-hidden:1@2s, policy-nan@1s "
                        "(mrt_deploy.faults); the log records when it acted and when every car "
                        "stood still")
    _policy_arguments(p)
    _loop_arguments(p)
    p.set_defaults(handler=_cmd_sim)


def _cmd_sim(args) -> int:
    from mrt_deploy.policies import PlanningError, PolicyLoadError
    from mrt_deploy.replay import pose_errors, replay
    from mrt_deploy.runlog import read_log
    from mrt_deploy.sil import run_sil, short_scenario
    from mrt_envs.dynamics import RobotConfig

    from mrt_deploy.faults import FaultSpecError, parse_fault

    if args.camera_width < 160:
        raise CliError("--camera-width must be at least 160 px")
    try:
        faults = [parse_fault(text, robot_ids=[s.robot_id for s in load_config(None).robots])
                  for text in args.fault]
    except FaultSpecError as err:
        raise CliError(str(err)) from err
    robot = RobotConfig()
    try:
        run = run_sil(short_scenario() if args.short else None, seed=args.seed, out_dir=args.out,
                      faults=faults,
                      disturbance=args.disturbance, camera_width_px=args.camera_width,
                      render_px_per_mm=1.0 if args.camera_width > 1000 else 0.5,
                      top_view_px_per_mm=args.top_view_px_per_mm,
                      policies=_policies(args, robot, args.disturbance), robot=robot,
                      loop=_loop_config(args))
    except PlanningError as err:
        print(f"mrt-deploy sim: {err}", file=sys.stderr)
        return 1
    except PolicyLoadError as err:  # e.g. a formation policy for another number of robots
        raise CliError(str(err)) from err
    if run.error is not None:  # the link died (usb-unplug): the loop tried the stop frames
        result = run.result
        print(f"stopped: {run.error}; {result.steps} steps; every car stood still at "
              f"{run.stood_still_s:.2f} s (simulated); log -> {result.log_path}")
        print(f"mrt-deploy sim: the link failed after {result.steps} steps: {run.error} "
              f"(every car stopped by its watchdog; log {result.log_path})", file=sys.stderr)
        return 1
    status = _report(run.result)
    for f in run.faults or []:
        acted = "never acted" if f["t_s"] is None else f"acted at {f['t_s']:.2f} s"
        print(f"fault {f['fault']}: {acted}")
    if run.stood_still_s is not None:
        print(f"every car stood still at {run.stood_still_s:.2f} s (simulated)")
    log = read_log(run.result.log_path)
    if log.steps:
        err = pose_errors(log)
        print(f"vision vs truth over {err['samples']} poses: position median "
              f"{err['position_mm']['median']:.2f} mm (p90 {err['position_mm']['p90']:.2f}), "
              f"heading median {err['heading_deg']['median']:.2f} deg "
              f"(p90 {err['heading_deg']['p90']:.2f})")
        files = replay(run.result.log_path, args.out, video=False)
        print("figures -> " + ", ".join(str(p) for p in files.values()))
    else:
        print("no control step was logged (the run stopped at start-up): no vision-vs-truth "
              "figures and no replay")
    print(f"bridge decoded {len(run.bridge.frames)} frames from the pty")
    if status:
        _stopped("sim", run.result)
    return status


def add_replay_command(sub) -> None:
    p = sub.add_parser("replay", help="re-render a run log: figures, video, metrics")
    p.add_argument("log", help="run log (DIR/run.jsonl of `run` or `sim`)")
    p.add_argument("--out", help="output folder (default: the log's folder)")
    p.add_argument("--no-video", action="store_true", help="figures and metrics only")
    p.add_argument("--truth", action="store_true", help="SIL logs: draw the simulator's poses")
    p.set_defaults(handler=_cmd_replay)


def _cmd_replay(args) -> int:
    from mrt_deploy.replay import replay
    from mrt_deploy.runlog import RunLogError

    try:
        files = replay(args.log, args.out, video=not args.no_video, use_truth=args.truth)
    except RunLogError as err:
        raise CliError(str(err)) from err
    for name, path in files.items():
        print(f"{name} -> {path}")
    return 0


# Subcommand builders, in --help order. The lead appends run / sim / replay here.
COMMANDS: list[Callable[[argparse._SubParsersAction], None]] = [
    add_calibrate_command, add_homography_command, add_tune_command, add_detect_command,
    add_drive_command, add_stop_command, add_run_command, add_sim_command, add_replay_command,
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mrt-deploy", description="Camera and radio-link tools for the real robots "
        "(Yahboom micro:bit cars, one top-view webcam).")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add in COMMANDS:
        add(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.handler(args))
    except USER_ERRORS as err:
        print(f"mrt-deploy {args.command}: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:  # an output path that is a folder, a read-only disk, ...
        print(f"mrt-deploy {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
