"""Hardware-loop compute per 1080p frame, and vision accuracy against the simulator's truth.

Run:  .venv/bin/python benchmarks/deploy_loop.py [--seed 0] [--max-steps 0] [--no-record]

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
around each robot's last pose, ``LoopConfig.robot_window_mm``, with a full-frame search for a
robot not found there), and the full-frame search every frame at 1.0 and 0.5 px/mm.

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
# name: (top-view scale [px/mm], LoopConfig.robot_window_mm; 0 = full-frame search every frame)
SETUPS = {"top view 1.0 px/mm, robot windows 200 mm (default)": (1.0, 200.0),
          "top view 1.0 px/mm, full frame": (1.0, 0.0),
          "top view 0.5 px/mm, full frame": (0.5, 0.0)}


def machine() -> str:
    return f"{_common.machine()}, pinned to 1 core, OpenCV {cv2.__version__}"


def stats(values) -> dict[str, float]:
    v = np.asarray(values, dtype=np.float64)
    return {"median": float(np.median(v)), "p90": float(np.quantile(v, 0.9)),
            "max": float(v.max()), "n": int(v.size)}


def mission(seed: int, px_per_mm: float, window_mm: float, max_steps: int) -> dict:
    from mrt_deploy.loop import LoopConfig
    from mrt_deploy.replay import pose_errors
    from mrt_deploy.runlog import read_log
    from mrt_deploy.sil import run_sil

    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        run = run_sil(seed=seed, out_dir=out, disturbance=True, camera_width_px=1920,
                      render_px_per_mm=1.0, top_view_px_per_mm=px_per_mm,
                      loop=LoopConfig(video=False, max_steps=max_steps, robot_window_mm=window_mm))
        wall = time.perf_counter() - t0
        log = read_log(run.result.log_path)
    steps = log.steps[1:]  # step 0 reuses the start-up frame (no capture / vision time)
    lat = {s: [st["lat_ms"][s] for st in steps] for s in ("vision", "policy", "send")}
    compute = [a + b + c for a, b, c in zip(lat["vision"], lat["policy"], lat["send"])]
    cpu = [st["lat_ms"]["compute_cpu"] for st in steps]
    return {"success": run.result.success, "reason": None if run.result.reason is None
            else str(run.result.reason), "steps": run.result.steps, "wall_s": wall,
            "vision_full_frames": log.end.get("vision_full_frames"),
            "compute_ms": stats(compute), "compute_cpu_ms": stats(cpu), **{f"{k}_ms": stats(v) for k, v in lat.items()},
            "vision_error": pose_errors(log)}


def vision_split(px_per_mm: float, window_mm: float, frames: int = 30) -> dict:
    from mrt_deploy.loop import RobotsOnly
    from mrt_deploy.sil import SimBridge, SimCamera, scaled_camera, short_scenario
    from mrt_deploy.vision import ArenaHomography, Detector, load_config
    from mrt_envs.dynamics import DisturbanceConfig, RobotConfig

    config = load_config(None, {"top_view": {"px_per_mm": px_per_mm}})
    camera = scaled_camera(1920)
    bridge = SimBridge()
    cam = SimCamera(short_scenario(), bridge, config=config, camera=camera, robot=RobotConfig(),
                    disturbance=DisturbanceConfig())
    images = [cam.render() for _ in range(frames)]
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


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seed", type=int, default=0, help="mission scenario seed (default 0)")
    p.add_argument("--max-steps", type=int, default=0, help="cut each mission (0: whole)")
    p.add_argument("--no-record", action="store_true", help="do not rewrite RESULTS.md")
    args = p.parse_args()
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    cv2.setNumThreads(1)
    torch.set_num_threads(1)
    record = {"machine": machine(), "seed": args.seed, "load_before": os.getloadavg()[0],
              "setups": {}}
    for name, (px, window_mm) in SETUPS.items():
        print(f"{name}: SIL mission seed {args.seed} at 1080p ...", flush=True)
        r = mission(args.seed, px, window_mm, args.max_steps)
        r["vision_split"] = vision_split(px, window_mm)
        record["setups"][name] = r
        c, e = r["compute_ms"], r["vision_error"]
        print(f"  {r['steps']} steps ({r['vision_full_frames']} searched in the full frame), success "
              f"{r['success']}; compute median {c['median']:.1f} "
              f"ms p90 {c['p90']:.1f} ms, CPU time median {r['compute_cpu_ms']['median']:.1f} "
              f"ms p90 {r['compute_cpu_ms']['p90']:.1f} ms (vision {r['vision_ms']['median']:.1f}, policy "
              f"{r['policy_ms']['median']:.2f}, send {r['send_ms']['median']:.2f}); position "
              f"error median {e['position_mm']['median']:.2f} mm, heading "
              f"{e['heading_deg']['median']:.2f} deg", flush=True)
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
             f"(seed {record['seed']}, disturbance on, 1920 x 1080 synthetic webcam with "
             "distortion and noise). Loop compute = vision + policies + encoding/sending per "
             "frame (camera rendering excluded), as wall clock and as the CPU time of the same "
             "stages (thread time: it leaves out the waits for a core that other jobs hold); "
             "median and p90 over the mission's steps. Vision error = measured against true "
             "poses, all robots, all steps. Full-frame searches: the frames (after the start-up "
             "frame) in which a robot was not found in its window and the whole top view was "
             "searched.", "",
             "| set-up | steps | full-frame searches | success | compute median [ms] | compute p90 [ms] | "
             "CPU time median / p90 [ms] | vision / policy / send median [ms] | position error "
             "median [mm] | heading error median [deg] |", "|---|---:|---:|---|---:|---:|---|---|---:|---:|"]
    for name, r in record["setups"].items():
        c, e = r["compute_ms"], r["vision_error"]
        lines.append(
            f"| {name} | {r['steps']} | {r.get('vision_full_frames')} | {r['success']} | "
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
        for r in record["setups"].values()) + ".", "",
        "Vision stage split (CPU time, median of 30 frames): " + "; ".join(
            f"{n}: undistort + top-view remap {r['vision_split']['warp_cpu_ms']:.1f} ms, the "
            f"loop's per-frame vision (RobotsOnly) {r['vision_split']['robots_only_cpu_ms']:.1f}"
            f" ms, the full Detector.detect (+ obstacles, grid; start-up frame only) "
            f"{r['vision_split']['detect_cpu_ms']:.1f} ms (top view "
            f"{r['vision_split']['top_view_px'][0]} x {r['vision_split']['top_view_px'][1]} px)"
            for n, r in record["setups"].items()) + "."]
    _common.write_section("deploy", lines)


if __name__ == "__main__":
    main()
