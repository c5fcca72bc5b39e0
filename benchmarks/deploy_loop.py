"""Hardware-loop compute per 1080p frame, and vision accuracy against the simulator's truth.

Run:  .venv/bin/python benchmarks/deploy_loop.py [--seed 0] [--max-steps 0] [--no-record]
          [--accuracy-cameras 10] [--accuracy-frames 30] [--close-cases 40] [--skip-missions]

Pinned to one CPU core (``os.sched_setaffinity``; OpenCV and torch at one thread). For each
vision set-up it runs one whole software-in-the-loop mission (``mrt_deploy.sil.run_sil``,
disturbance on, seeded scenario, 1920 x 1080 synthetic webcam with lens distortion,
perspective and noise) and reads the per-step stage latencies from the run log:

- loop compute = vision (undistort + top view + detection) + policy (MissionSequencer
  update with the classical policies) + send (wheels_from_twist, saturation, frame encoding
  and the write to the pty); frame rendering (the simulated camera) is not counted;
- vision error = vision-measured poses against the simulator's true poses at the frame's
  instant (every robot, every step).

Set-ups: the default (1.0 px/mm top view; each frame warps and searches only a 200 mm window
around each robot's last pose, ``LoopConfig.robot_window_mm``; a robot not found there is looked
for in the whole top view at 0.2 px/mm, then in a full-scale window at the pose found there),
the same with robot 1 hidden from the camera (not drawn) 3 frames of every 10 (0.3 s, below the
0.5 s ``robot_lost`` timeout), which forces that fallback search in those frames (and in the
frames that find the car again), and the full-frame search every frame at 1.0 and 0.5 px/mm.
Fallback frames: the steps whose record says ``vision_fallback``; their loop compute (CPU time)
against the 10 ms budget.

Marks at their height: the twin renders the cars as boxes with their marks on a 60 mm top plate
(``SceneRenderer``). Two further parts measure the vision alone on such frames:

- accuracy: random overhead cameras (``synthetic.sample_camera``: 1.9-2.9 m up, tilted up to
  15 degrees any way, barrel distortion), 3 cars at random poses per frame, sensor noise, blur,
  uneven light, white-balance shift and JPEG (``camera_effects``); the homography from an empty
  frame of the same camera, the true intrinsics (and, for HSV, the intrinsics calibrated from
  12 chessboard views of that camera); position / heading error against the truth
  and the detection rate, with the parallax correction and without it (the same top views
  searched as if the marks lay on the floor), HSV and ArUco robot detectors, and (HSV) the
  loop's coarse fallback search alone (``Detector.robots_coarse``, the whole top view at 0.2
  px/mm, no last poses: what it finds is where the loop then searches a full-scale window);
- close cars: convoys (3 cars nose to tail, 6-10 mm between bodies, random place and
  heading), side-by-side pairs (8-20 mm apart) and crossings (one car's nose beside another's
  side): a case passes when every car is found within 3 mm and 2 degrees, full frame and
  windowed search (last poses 15 mm / 6 degrees off), with the global assignment and with the
  former greedy pairing (closest mark distance first).

A second line splits the vision stage (CPU time of ``TopViewWarper.warp``, one remap of the whole
top view, of the loop's per-frame vision ``RobotsOnly``, and of the whole ``Detector.detect``)
over 30 frames. Results go to
benchmarks/results/deploy_loop.json and the section of benchmarks/RESULTS.md between the
deploy markers.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402
from _common import HERE  # noqa: E402

GOAL_COMPUTE_MS = 10.0
GOAL_POSITION_MM = 5.0
GOAL_HEADING_DEG = 3.0
HIDDEN_ROBOT = 1
HIDDEN_FRAMES = (5, 6, 7)  # of every 10 frames (0.1 s each): 0.3 s unseen, then seen again
# name: (top-view scale [px/mm], LoopConfig.robot_window_mm (0 = full-frame search every
# frame), robot 1 hidden in HIDDEN_FRAMES of every 10)
SETUPS = {"top view 1.0 px/mm, robot windows 200 mm (default)": (1.0, 200.0, False),
          "default, robot 1 hidden 0.3 s of every 1 s (fallback searches)": (1.0, 200.0, True),
          "top view 1.0 px/mm, full frame": (1.0, 0.0, False),
          "top view 0.5 px/mm, full frame": (0.5, 0.0, False)}


def hide_robot(t_s: float, dt_s: float = 0.1) -> set[int]:
    """``run_sil(hide=...)``: robot 1 left out of the frames HIDDEN_FRAMES of every 10."""
    return {HIDDEN_ROBOT} if int(round(t_s / dt_s)) % 10 in HIDDEN_FRAMES else set()


def machine() -> str:
    return f"{_common.machine()}, pinned to 1 core, OpenCV {cv2.__version__}"


def stats(values) -> dict[str, float]:
    v = np.asarray(values, dtype=np.float64)
    return {"median": float(np.median(v)), "p90": float(np.quantile(v, 0.9)),
            "max": float(v.max()), "n": int(v.size)}


def mission(seed: int, px_per_mm: float, window_mm: float, max_steps: int,
            hidden: bool = False) -> dict:
    from mrt_deploy.loop import LoopConfig
    from mrt_deploy.replay import pose_errors
    from mrt_deploy.runlog import read_log
    from mrt_deploy.sil import run_sil

    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        run = run_sil(seed=seed, out_dir=out, disturbance=True, camera_width_px=1920,
                      render_px_per_mm=1.0, top_view_px_per_mm=px_per_mm,
                      loop=LoopConfig(video=False, max_steps=max_steps, robot_window_mm=window_mm),
                      hide=hide_robot if hidden else None)
        wall = time.perf_counter() - t0
        log = read_log(run.result.log_path)
    steps = log.steps[1:]  # step 0 reuses the start-up frame (no capture / vision time)
    lat = {s: [st["lat_ms"][s] for st in steps] for s in ("vision", "policy", "send")}
    compute = [a + b + c for a, b, c in zip(lat["vision"], lat["policy"], lat["send"])]
    cpu = [st["lat_ms"]["compute_cpu"] for st in steps]
    fb = [i for i, st in enumerate(steps) if st.get("vision_fallback")]
    fallback = None if not fb else {
        "frames": len(fb), "compute_cpu_ms": stats([cpu[i] for i in fb]),
        "compute_ms": stats([compute[i] for i in fb]),
        "vision_ms": stats([lat["vision"][i] for i in fb])}
    return {"success": run.result.success, "reason": None if run.result.reason is None
            else str(run.result.reason), "steps": run.result.steps, "wall_s": wall,
            "vision_full_frames": log.end.get("vision_full_frames"),
            "vision_fallback_frames": log.end.get("vision_fallback_frames"), "fallback": fallback,
            "hidden_steps": sum(1 for st in steps if st["held"][HIDDEN_ROBOT]),
            "compute_ms": stats(compute), "compute_cpu_ms": stats(cpu), **{f"{k}_ms": stats(v) for k, v in lat.items()},
            "vision_error": pose_errors(log)}


def vision_split(px_per_mm: float, window_mm: float, frames: int = 30,
                 hidden: bool = False) -> dict:
    """CPU time of the vision stage's parts over ``frames`` frames (``hidden``: robot 1 not
    drawn after the first frame, so that every ``RobotsOnly`` call is a fallback search)."""
    from mrt_deploy.loop import RobotsOnly
    from mrt_deploy.sil import SimBridge, SimCamera, scaled_camera, short_scenario
    from mrt_deploy.vision import ArenaHomography, Detector, load_config
    from mrt_envs.dynamics import DisturbanceConfig, RobotConfig

    config = load_config(None, {"top_view": {"px_per_mm": px_per_mm}})
    camera = scaled_camera(1920)
    bridge = SimBridge()
    cam = SimCamera(short_scenario(), bridge, config=config, camera=camera, robot=RobotConfig(),
                    disturbance=DisturbanceConfig())
    images = [cam.render({HIDDEN_ROBOT} if hidden and i else ()) for i in range(frames)]
    bridge.close()
    det = Detector(config, camera.calibration,
                   ArenaHomography.from_markers(images[0], camera.calibration, config))
    robots_only = RobotsOnly(det, window_mm)
    start = det.detect(images[0])
    warp, robots, full = [], [], []
    for img in images:
        t0 = time.thread_time()
        det.warper.warp(img)
        t1 = time.thread_time()
        robots_only(img, start)
        t2 = time.thread_time()
        det.detect(img)
        t3 = time.thread_time()
        warp.append((t1 - t0) * 1e3)
        robots.append((t2 - t1) * 1e3)
        full.append((t3 - t2) * 1e3)
    return {"warp_cpu_ms": statistics.median(warp), "robots_only_cpu_ms": statistics.median(robots),
            "detect_cpu_ms": statistics.median(full), "top_view_px": list(det.view.size_px)}


def _angle_deg(a: float, b: float) -> float:
    return abs(float(np.degrees((a - b + np.pi) % (2 * np.pi) - np.pi)))


def _error_stats(pos, head, wanted, seen) -> dict:
    p, h = np.asarray(pos, float), np.asarray(head, float)
    return {"samples": int(p.size), "detection_rate": seen / max(1, wanted), "wanted": wanted,
            "seen": seen, "position_mm": {"median": float(np.median(p)),
                                          "p95": float(np.quantile(p, 0.95)), "max": float(p.max())},
            "heading_deg": {"median": float(np.median(h)), "p95": float(np.quantile(h, 0.95)),
                            "max": float(h.max())}}


CALIBRATED = "corrected, intrinsics from a chessboard calibration"
COARSE = "corrected, whole top view at 0.2 px/mm (the loop's fallback search, before its full-scale window)"


def raised_marks_accuracy(cameras: int, frames: int, seed: int = 11) -> dict:
    """Vision error on frames with the marks at their height (see the module docstring)."""
    from mrt_deploy.vision import (ArenaHomography, Detector, SceneRenderer, TopView,
                                   camera_effects, detect_robots_hsv, load_config)
    from mrt_deploy.vision.detect import robot_poses_from_markers, view_for
    from mrt_deploy.vision import ChessboardRenderer, calibrate_camera
    from mrt_deploy.vision.synthetic import sample_board_poses, sample_camera, sample_poses

    rng = np.random.default_rng(seed)
    view = TopView(2000, 1200, 1.0, 300.0)
    out = {}
    for style in ("hsv", "aruco"):
        config = load_config(overrides={"robot_detector": style})
        acc = {"corrected": ([], [], 0, 0), "floor (no parallax correction)": ([], [], 0, 0)}
        if style == "hsv":
            acc[CALIBRATED] = ([], [], 0, 0)
            acc[COARSE] = ([], [], 0, 0)
        calib_rms = []
        heights, cam_err = [], []
        t_detect = []
        for _ in range(cameras):
            camera = sample_camera(rng)
            scene = SceneRenderer(view, camera, config)
            empty = camera_effects(scene.render({}, rng=rng), rng)
            det = Detector(config, camera.calibration,
                           ArenaHomography.from_markers(empty, camera.calibration, config))
            flat = view_for(config)
            if style == "hsv":  # the intrinsics as mrt-deploy calibrate finds them
                boards = ChessboardRenderer(camera.calibration, (9, 6), 40.0, supersample=1)
                calib = calibrate_camera([boards.render(r, t, rng=rng) for r, t in
                                          sample_board_poses(rng, camera.calibration)], (9, 6), 40.0)
                calib_rms.append(calib.rms_px)
                det_cal = Detector(config, calib,
                                   ArenaHomography.from_markers(empty, calib, config))
            heights.append(camera.position_mm[2])
            cam_err.append(float(np.linalg.norm(np.subtract(det.camera.position_mm,
                                                            camera.position_mm))))
            for _ in range(frames):
                truth = sample_poses(rng, (0, 1, 2))
                frame = camera_effects(scene.render(truth, style=style, noise_std=3.0,
                                                    blur_sigma_px=0.9, rng=rng), rng)
                t0 = time.thread_time()
                if style == "hsv":
                    top = det.warper.warp(frame)
                    found = {"corrected": detect_robots_hsv(top, det.view, config)}
                    t_detect.append((time.thread_time() - t0) * 1e3)
                    found["floor (no parallax correction)"] = detect_robots_hsv(top, flat, config)
                    found[CALIBRATED] = det_cal.detect(frame).robots
                    found[COARSE] = det.robots_coarse(frame, None, 0.2)
                else:
                    floor_mm = det._aruco_floor(frame)
                    found = {"corrected": robot_poses_from_markers(floor_mm, config, det.view)}
                    t_detect.append((time.thread_time() - t0) * 1e3)
                    found["floor (no parallax correction)"] = robot_poses_from_markers(floor_mm,
                                                                                       config)
                for name, poses in found.items():
                    pos, head, wanted, seen = acc[name]
                    for rid, (x, y, th) in truth.items():
                        wanted += 1
                        q = poses.get(rid)
                        if q is not None:
                            seen += 1
                            pos.append(float(np.hypot(q.x_mm - x, q.y_mm - y)))
                            head.append(_angle_deg(q.theta_rad, th))
                    acc[name] = (pos, head, wanted, seen)
        out[style] = {name: _error_stats(*v) for name, v in acc.items()}
        out[style]["camera_heights_mm"] = [float(min(heights)), float(max(heights))]
        out[style]["camera_position_error_mm"] = {"median": float(np.median(cam_err)),
                                                  "max": float(np.max(cam_err))}
        out[style]["robot_search_cpu_ms_median"] = float(np.median(t_detect))
        if calib_rms:
            out[style]["calibration_rms_px"] = [float(min(calib_rms)), float(max(calib_rms))]
    out["cameras"], out["frames_per_camera"] = cameras, frames
    return out


def _greedy(cands):
    used, chosen = set(), {}
    for c in sorted(cands, key=lambda c: c.cost):
        if c.robot_id in chosen or c.front in used or c.back in used:
            continue
        used.update((c.front, c.back))
        chosen[c.robot_id] = c
    return chosen


def close_cars(cases: int, seed: int = 12) -> dict:
    """Convoys, side-by-side pairs and crossings (see the module docstring)."""
    import mrt_deploy.vision.detect as detect_mod
    from mrt_deploy.vision import (ArenaHomography, Detector, RobotPose, SceneRenderer,
                                   SyntheticCamera, TopView, load_config)

    rng = np.random.default_rng(seed)
    config = load_config()
    camera = SyntheticCamera.overhead(height_mm=2200.0, tilt_deg=12.0, tilt_toward_deg=60.0)
    scene = SceneRenderer(TopView(2000, 1200, 1.0, 300.0), camera, config)
    det = Detector(config, camera.calibration, ArenaHomography.from_markers(
        scene.render({}, rng=rng), camera.calibration, config))
    length, width = 130.0, 100.0

    def convoy():
        th = rng.uniform(-np.pi, np.pi)
        d = np.array([np.cos(th), np.sin(th)])
        at = np.array([rng.uniform(500, 1500), rng.uniform(400, 800)]) + d * 140
        out = {}
        for rid in range(3):
            out[rid] = (float(at[0]), float(at[1]), float(th))
            at = at - d * (length + rng.uniform(6, 10))
        return out

    def side_by_side():
        th = rng.uniform(-np.pi, np.pi)
        n = np.array([-np.sin(th), np.cos(th)])
        c = np.array([rng.uniform(400, 1600), rng.uniform(350, 850)])
        gap = width + rng.uniform(8, 20)
        flip = float(rng.integers(0, 2)) * np.pi  # the neighbour faces the same or the other way
        other = c + n * gap
        third = c - n * (gap + rng.uniform(0, 5))
        return {0: (float(c[0]), float(c[1]), float(th)),
                1: (float(other[0]), float(other[1]), float(th + flip)),
                2: (float(third[0]), float(third[1]), float(th))}

    def crossing():
        th = rng.uniform(-np.pi, np.pi)
        d = np.array([np.cos(th), np.sin(th)])
        n = np.array([-d[1], d[0]])
        c = np.array([rng.uniform(400, 1600), rng.uniform(350, 850)])
        # car 1 points at car 0's side, its nose 8-20 mm from it; car 2 follows car 1
        c1 = c + n * (width / 2 + rng.uniform(8, 20) + length / 2)
        c2 = c1 + n * (length + rng.uniform(6, 10))
        return {0: (float(c[0]), float(c[1]), float(th)),
                1: (float(c1[0]), float(c1[1]), float(th - np.pi / 2)),
                2: (float(c2[0]), float(c2[1]), float(th - np.pi / 2))}

    def ok(found, truth):
        return all(rid in found and np.hypot(found[rid].x_mm - x, found[rid].y_mm - y) < 3.0
                   and _angle_deg(found[rid].theta_rad, th) < 2.0
                   for rid, (x, y, th) in truth.items())

    results = {}
    real = detect_mod.assign_pairs
    for name, make in (("convoy", convoy), ("side by side", side_by_side), ("crossing", crossing)):
        tally = {k: 0 for k in ("full", "windowed", "full_greedy", "windowed_greedy")}
        for _ in range(cases):
            truth = make()
            frame = scene.render(truth, noise_std=3.0, rng=rng)
            last = {r: RobotPose(x + rng.uniform(-15, 15), y + rng.uniform(-15, 15),
                                 th + np.radians(rng.uniform(-6, 6)))
                    for r, (x, y, th) in truth.items()}
            for suffix, assign in (("", real), ("_greedy", _greedy)):
                detect_mod.assign_pairs = assign
                try:
                    tally["full" + suffix] += ok(det.detect(frame).robots, truth)
                    tally["windowed" + suffix] += ok(det.robots_near(frame, last, 200.0), truth)
                finally:
                    detect_mod.assign_pairs = real
        results[name] = {"cases": cases, **tally}
    return results


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seed", type=int, default=0, help="mission scenario seed (default 0)")
    p.add_argument("--max-steps", type=int, default=0, help="cut each mission (0: whole)")
    p.add_argument("--no-record", action="store_true", help="do not rewrite RESULTS.md")
    p.add_argument("--accuracy-cameras", type=int, default=10,
                   help="random cameras of the raised-marks accuracy part (default 10)")
    p.add_argument("--accuracy-frames", type=int, default=30,
                   help="frames per camera (3 cars each; default 30)")
    p.add_argument("--close-cases", type=int, default=40,
                   help="convoy / side-by-side / crossing cases each (default 40)")
    p.add_argument("--skip-missions", action="store_true",
                   help="only the vision parts (no SIL missions; RESULTS.md is not rewritten)")
    args = p.parse_args()
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    cv2.setNumThreads(1)
    torch.set_num_threads(1)
    record = {"machine": machine(), "seed": args.seed, "load_before": os.getloadavg()[0],
              "setups": {}}
    print(f"raised marks: {args.accuracy_cameras} random cameras x {args.accuracy_frames} "
          "frames x 3 cars ...", flush=True)
    record["raised_marks"] = acc = raised_marks_accuracy(args.accuracy_cameras,
                                                         args.accuracy_frames)
    for style in ("hsv", "aruco"):
        for name in ("corrected", CALIBRATED, COARSE, "floor (no parallax correction)"):
            if name not in acc[style]:
                continue
            e = acc[style][name]
            print(f"  {style} {name}: position median {e['position_mm']['median']:.2f} p95 "
                  f"{e['position_mm']['p95']:.2f} max {e['position_mm']['max']:.2f} mm, heading "
                  f"p95 {e['heading_deg']['p95']:.2f} deg, detected {e['seen']}/{e['wanted']} "
                  f"({100 * e['detection_rate']:.2f} %)", flush=True)
    print(f"close cars: {args.close_cases} cases each ...", flush=True)
    record["close_cars"] = close = close_cars(args.close_cases)
    for name, r in close.items():
        print(f"  {name}: all cars right in {r['full']}/{r['cases']} full frame, "
              f"{r['windowed']}/{r['cases']} windowed (greedy pairing: {r['full_greedy']}, "
              f"{r['windowed_greedy']})", flush=True)
    if args.skip_missions:
        out = HERE / "results" / "deploy_loop_vision.json"
        out.parent.mkdir(exist_ok=True)
        out.write_text(json.dumps(record, indent=2))
        print(f"-> {out}")
        return
    for name, (px, window_mm, hidden) in SETUPS.items():
        print(f"{name}: SIL mission seed {args.seed} at 1080p ...", flush=True)
        r = mission(args.seed, px, window_mm, args.max_steps, hidden)
        r["vision_split"] = vision_split(px, window_mm, hidden=hidden)
        record["setups"][name] = r
        c, e = r["compute_ms"], r["vision_error"]
        print(f"  {r['steps']} steps ({r['vision_full_frames']} searched in the full frame), success "
              f"{r['success']}; compute median {c['median']:.1f} "
              f"ms p90 {c['p90']:.1f} ms, CPU time median {r['compute_cpu_ms']['median']:.1f} "
              f"ms p90 {r['compute_cpu_ms']['p90']:.1f} ms (vision {r['vision_ms']['median']:.1f}, policy "
              f"{r['policy_ms']['median']:.2f}, send {r['send_ms']['median']:.2f}); position "
              f"error median {e['position_mm']['median']:.2f} mm, heading "
              f"{e['heading_deg']['median']:.2f} deg", flush=True)
        if r["fallback"]:
            f = r["fallback"]
            print(f"  {f['frames']} fallback frames (a robot not in its window): CPU time median "
                  f"{f['compute_cpu_ms']['median']:.1f} ms p90 {f['compute_cpu_ms']['p90']:.1f} ms "
                  f"max {f['compute_cpu_ms']['max']:.1f} ms (budget {GOAL_COMPUTE_MS:g} ms); wall "
                  f"median {f['compute_ms']['median']:.1f} ms p90 {f['compute_ms']['p90']:.1f} ms",
                  flush=True)
    record["load_after"] = os.getloadavg()[0]
    out = HERE / "results" / "deploy_loop.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(record, indent=2))
    print(f"-> {out}")
    if not args.no_record:
        write_results_md(record)
        print(f"updated {HERE / 'RESULTS.md'}")


def _goal(value: float, goal: float) -> str:
    return f"<= {goal:g} ({'met' if value <= goal else 'NOT met'})"


def write_results_md(record: dict) -> None:
    lines = ["## Hardware loop (`benchmarks/deploy_loop.py`)", "",
             f"Machine: {record['machine']}; 1-minute load average {record['load_before']:.1f} "
             f"before, {record['load_after']:.1f} after (a shared machine: other jobs ran beside "
             "this one, so the wall-clock times are upper bounds). One SIL mission per row "
             f"(seed {record['seed']}, disturbance on, 1920 x 1080 synthetic webcam 2 m up, "
             "tilted 8 deg, with distortion and noise; the cars as boxes, their marks on a "
             "60 mm top plate, seen with their parallax). Loop compute = vision + policies + encoding/sending per "
             "frame (camera rendering excluded), as wall clock and as the CPU time of the same "
             "stages (thread time: it leaves out the waits for a core that other jobs hold); "
             "median and p90 over the mission's steps. Vision error = measured against true "
             "poses, all robots, all steps (a hidden robot's held pose left out). Full-frame "
             "searches: the frames (after the start-up frame) in which the whole top view was "
             "searched at full scale; fallback searches: the frames in which a robot was not "
             "found in its window and the whole top view was searched at 0.2 px/mm (then a "
             "full-scale window where that found it).", "",
             "| set-up | steps | full-frame searches | fallback searches | success | compute median [ms] | compute p90 [ms] | "
             "CPU time median / p90 [ms] | vision / policy / send median [ms] | position error "
             "median [mm] | heading error median [deg] |", "|---|---:|---:|---:|---|---:|---:|---|---|---:|---:|"]
    for name, r in record["setups"].items():
        c, e = r["compute_ms"], r["vision_error"]
        lines.append(
            f"| {name} | {r['steps']} | {r.get('vision_full_frames')} | "
            f"{r.get('vision_fallback_frames')} | {r['success']} | "
            f"{c['median']:.1f} | {c['p90']:.1f} | "
            f"{r['compute_cpu_ms']['median']:.1f} / {r['compute_cpu_ms']['p90']:.1f} | "
            f"{r['vision_ms']['median']:.1f} / {r['policy_ms']['median']:.2f} / "
            f"{r['send_ms']['median']:.2f} | {e['position_mm']['median']:.2f} | "
            f"{e['heading_deg']['median']:.2f} |")
    lines += ["", "Goals: compute per 1080p frame, wall-clock median " + ", ".join(
        f"{n}: {_goal(r['compute_ms']['median'], GOAL_COMPUTE_MS)}"
        for n, r in record["setups"].items()) + "; CPU-time median " + ", ".join(
        f"{n}: {_goal(r['compute_cpu_ms']['median'], GOAL_COMPUTE_MS)}"
        for n, r in record["setups"].items()) + "; position error " + ", ".join(
        _goal(r["vision_error"]["position_mm"]["median"], GOAL_POSITION_MM)
        for r in record["setups"].values()) + "; heading error " + ", ".join(
        _goal(r["vision_error"]["heading_deg"]["median"], GOAL_HEADING_DEG)
        for r in record["setups"].values()) + ".", ""]
    fallbacks = {n: r["fallback"] for n, r in record["setups"].items() if r.get("fallback")}
    if fallbacks:
        lines += ["Fallback frames alone (a robot not in its window: the 0.2 px/mm search of the "
                  "whole top view ran; the frames with robot 1 hidden and those that found it "
                  "again), loop compute per frame against the " + f"{GOAL_COMPUTE_MS:g} ms budget: " +
                  "; ".join(
                      f"{n}: {f['frames']} frames, CPU time median {f['compute_cpu_ms']['median']:.1f}"
                      f" / p90 {f['compute_cpu_ms']['p90']:.1f} / max {f['compute_cpu_ms']['max']:.1f}"
                      f" ms (median {_goal(f['compute_cpu_ms']['median'], GOAL_COMPUTE_MS)}, p90 "
                      f"{_goal(f['compute_cpu_ms']['p90'], GOAL_COMPUTE_MS)}), wall clock median "
                      f"{f['compute_ms']['median']:.1f} / p90 {f['compute_ms']['p90']:.1f} ms, "
                      f"vision wall median {f['vision_ms']['median']:.1f} ms"
                      for n, f in fallbacks.items()) + ".", ""]
    lines += [
        "Vision stage split (CPU time, median of 30 frames): " + "; ".join(
            f"{n}: undistort + top-view remap {r['vision_split']['warp_cpu_ms']:.1f} ms, the "
            f"loop's per-frame vision (RobotsOnly) {r['vision_split']['robots_only_cpu_ms']:.1f}"
            f" ms, the full Detector.detect (+ obstacles, grid; start-up frame only) "
            f"{r['vision_split']['detect_cpu_ms']:.1f} ms (top view "
            f"{r['vision_split']['top_view_px'][0]} x {r['vision_split']['top_view_px'][1]} px)"
            for n, r in record["setups"].items()) + "."]
    acc = record.get("raised_marks")
    if acc:
        lines += ["", f"Marks at their height (60 mm top plate), vision alone: {acc['cameras']} random "
                  f"overhead cameras per detector ({acc['hsv']['camera_heights_mm'][0]:.0f}-"
                  f"{acc['hsv']['camera_heights_mm'][1]:.0f} mm up, tilted up to 15 deg, barrel "
                  f"distortion), {acc['frames_per_camera']} frames each with 3 cars at random poses, "
                  "noise, blur, uneven light, white-balance shift, JPEG; homography from an empty "
                  "frame, the true intrinsics, or (HSV) those `calibrate_camera` found from 12 "
                  "chessboard views of the same camera (rms "
                  f"{acc['hsv'].get('calibration_rms_px', [0, 0])[0]:.3f}-"
                  f"{acc['hsv'].get('calibration_rms_px', [0, 0])[1]:.3f} px). 'floor' = the same "
                  "top views searched as if the marks lay on the floor (the pipeline before the "
                  "parallax correction).", "",
                  "| detector | poses | position median [mm] | p95 [mm] | max [mm] | heading p95 "
                  "[deg] | detected |", "|---|---|---:|---:|---:|---:|---:|"]
        for style in ("hsv", "aruco"):
            for name in ("corrected", CALIBRATED, COARSE, "floor (no parallax correction)"):
                if name not in acc[style]:
                    continue
                e = acc[style][name]
                lines.append(f"| {style} | {name} | {e['position_mm']['median']:.2f} | "
                             f"{e['position_mm']['p95']:.2f} | {e['position_mm']['max']:.2f} | "
                             f"{e['heading_deg']['p95']:.2f} | {e['seen']}/{e['wanted']} "
                             f"({100 * e['detection_rate']:.2f} %) |")
        h = acc["hsv"]["corrected"]
        lines += ["", "Targets (issue 11, HSV, corrected): position median "
                  f"{_goal(h['position_mm']['median'], 1.0)}, p95 {_goal(h['position_mm']['p95'], 3.0)}, "
                  f"heading p95 {_goal(h['heading_deg']['p95'], 1.0)}, detection "
                  f"{100 * h['detection_rate']:.2f} % (>= 99.5: "
                  f"{'met' if h['detection_rate'] >= 0.995 else 'NOT met'}). Camera position from "
                  f"solvePnP: error median {acc['hsv']['camera_position_error_mm']['median']:.1f} mm, max "
                  f"{acc['hsv']['camera_position_error_mm']['max']:.1f} mm."]
    close = record.get("close_cars")
    if close:
        lines += ["", "Cars close together (one camera 2.2 m up, tilted 12 deg): cases in which every "
                  "car was found within 3 mm and 2 deg; convoy = 3 cars nose to tail with 6-10 mm "
                  "between bodies, side by side = 8-20 mm apart (same or opposite heading), crossing "
                  "= a car's nose 8-20 mm from another's side (a third car behind it). Windowed = "
                  "200 mm windows around last poses up to 15 mm / 6 deg off.", "",
                  "| case | full frame | windowed | full frame, former greedy pairing | windowed, "
                  "former greedy pairing |", "|---|---:|---:|---:|---:|"]
        for name, r in close.items():
            n = r["cases"]
            lines.append(f"| {name} | {r['full']}/{n} | {r['windowed']}/{n} | {r['full_greedy']}/{n} "
                         f"| {r['windowed_greedy']}/{n} |")
    _common.write_section("deploy", lines)


if __name__ == "__main__":
    main()
