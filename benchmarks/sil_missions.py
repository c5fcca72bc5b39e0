"""SIL mission success over many seeds, beside ``mrt demo``'s simulated mission on the same seeds.

Run:  .venv/bin/python benchmarks/sil_missions.py [--seeds 100] [--first-seed 200]
      [--camera-width 1920] [--no-record]

For each seed, four missions on the scenario ``sample_scenario(seed)`` draws (A*, pure pursuit,
Kanayama, the PID leader):

- SIL, without and with the disturbance: what ``mrt-deploy sim --seed S [--disturbance]
  --no-video`` runs (``mrt_deploy.sil.run_sil``: the hardware loop, its vision on synthetic
  1080p frames, its safety supervisor, the pty bridge);
- ``mrt demo --seed S [--disturbance]``'s mission (``mrt_envs.mission.run_mission``), which
  measures poses with noise instead of a camera and has no safety supervisor; its success holds
  the true poses to the loop's stop rules (``mrt_envs.mission.safety_rules``). Its row also says,
  computed here independently, how many of its missions the hardware loop's supervisor would have
  accepted: no two robot centres closer than ``LoopConfig.min_separation_mm`` and every centre
  inside the arena.

Per row: success rate with its 95 % Wilson score interval, failures by kind (the loop's stop
kind, ``mission_failed`` for the sequencer's own failure), steps of the successful missions.
Results go to benchmarks/results/sil_missions.json and the section of benchmarks/RESULTS.md
between the sil-missions markers. CPU-heavy (a 1080p mission takes ~5-15 s): run it alone.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import tempfile
from collections import Counter
from pathlib import Path

import cv2
import torch
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402
from _common import HERE  # noqa: E402

from mrt_deploy.loop import LoopConfig  # noqa: E402
from mrt_deploy.sil import run_sil  # noqa: E402
from mrt_envs.dynamics import RobotConfig  # noqa: E402
from mrt_envs.mission import run_mission  # noqa: E402

GOAL_SUCCESS = 1.0  # every seeded mission (issue 13)
ROWS = ("SIL", "SIL, disturbance", "mrt demo", "mrt demo, disturbance")


def wilson(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a success rate (exact enough at 0 % and 100 %)."""
    if n == 0:
        return math.nan, math.nan
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def sil_mission(seed: int, disturbance: bool, camera_width_px: int) -> dict:
    """One ``mrt-deploy sim --seed S --no-video [--disturbance] --camera-width W`` mission."""
    with tempfile.TemporaryDirectory() as out:
        run = run_sil(None, seed=seed, out_dir=out, disturbance=disturbance,
                      camera_width_px=camera_width_px,
                      render_px_per_mm=1.0 if camera_width_px > 1000 else 0.5,
                      loop=LoopConfig(video=False))
    r = run.result
    kind = None if r.success else (r.reason.kind if r.reason is not None else "mission_failed")
    return {"seed": seed, "success": r.success, "steps": r.steps, "kind": kind,
            "why": None if r.success else str(r.reason or r.failure)}


def demo_mission(seed: int, disturbance: bool, loop: LoopConfig, robot: RobotConfig) -> dict:
    """``mrt demo --seed S [--disturbance]``'s mission, and whether the loop's supervisor would
    have let it finish (the same separation and arena rules, on the true poses)."""
    r = run_mission(seed, disturbance=disturbance, robot=robot)
    xy = r.poses[..., :2]
    d = torch.cdist(xy, xy) + torch.eye(xy.shape[1]) * 1e9
    min_sep = float(d.min())
    m = loop.arena_margin_mm
    inside = bool(((xy[..., 0] >= -m) & (xy[..., 0] <= 2000 + m)
                   & (xy[..., 1] >= -m) & (xy[..., 1] <= 1200 + m)).all())
    accepted = r.success and min_sep >= loop.min_separation_mm and inside
    kind = None
    if not r.success:
        kind = "mission_failed"
    elif min_sep < loop.min_separation_mm:
        kind = "too_close"
    elif not inside:
        kind = "out_of_arena"
    return {"seed": seed, "success": r.success, "accepted": accepted, "steps": r.steps,
            "kind": kind, "min_separation_mm": round(min_sep, 1), "inside_arena": inside,
            "why": r.failure}


def summary(runs: list[dict], key: str = "success") -> dict:
    n, k = len(runs), sum(bool(r[key]) for r in runs)
    lo, hi = wilson(k, n)
    steps = [r["steps"] for r in runs if r["success"]]
    return {"seeds": n, "successes": k, "rate": k / n if n else math.nan, "wilson95": [lo, hi],
            "failures_by_kind": dict(Counter(r["kind"] for r in runs if r["kind"])),
            "failed_seeds": [r["seed"] for r in runs if not r[key]],
            "steps": ({"median": statistics.median(steps), "min": min(steps), "max": max(steps)}
                      if steps else None)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=100, help="number of seeds (default 100)")
    p.add_argument("--first-seed", type=int, default=200, help="first seed (default 200)")
    p.add_argument("--camera-width", type=int, default=1920,
                   help="synthetic webcam width [px], as `mrt-deploy sim --camera-width`")
    p.add_argument("--no-record", action="store_true", help="do not rewrite RESULTS.md")
    p.add_argument("--from-json", action="store_true",
                   help="only rewrite RESULTS.md from benchmarks/results/sil_missions.json (a run "
                        "cut short keeps the seeds it finished)")
    args = p.parse_args()
    if args.seeds < 1:
        p.error("--seeds must be >= 1")
    out = HERE / "results" / "sil_missions.json"
    if args.from_json:
        finish(json.loads(out.read_text()), out, record_md=True)
        return
    cv2.setNumThreads(1)
    torch.set_num_threads(1)
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    loop, robot = LoopConfig(), RobotConfig()
    record = {"machine": f"{_common.machine()}, OpenCV {cv2.__version__}",
              "commit": _common.git_commit(), "load_before": _common.load_average(),
              "camera_px": [args.camera_width, args.camera_width * 9 // 16],
              "seeds": [seeds[0], seeds[-1]], "runs": {row: [] for row in ROWS}}
    out.parent.mkdir(exist_ok=True)
    with tqdm(total=4 * len(seeds), unit="mission") as bar:
        for seed in seeds:
            for row, disturbance in (("SIL", False), ("SIL, disturbance", True)):
                bar.set_description(f"seed {seed} {row}")
                record["runs"][row].append(sil_mission(seed, disturbance, args.camera_width))
                bar.update()
            for row, disturbance in (("mrt demo", False), ("mrt demo, disturbance", True)):
                record["runs"][row].append(demo_mission(seed, disturbance, loop, robot))
                bar.update()
            record["load_after"] = _common.load_average()
            out.write_text(json.dumps(record, indent=2))  # a run cut short keeps its seeds
    finish(record, out, record_md=not args.no_record)


def finish(record: dict, out: Path, record_md: bool) -> None:
    """Summaries of the seeds every row finished; the JSON, and RESULTS.md if ``record_md``."""
    done = min(len(runs) for runs in record["runs"].values())
    record["runs"] = {row: runs[:done] for row, runs in record["runs"].items()}
    record["seeds_done"] = done
    record["summary"] = {row: summary(runs) for row, runs in record["runs"].items()}
    for row in ("mrt demo", "mrt demo, disturbance"):
        record["summary"][row]["accepted"] = summary(record["runs"][row], "accepted")
    for row, s in record["summary"].items():
        lo, hi = s["wilson95"]
        print(f"{row}: {s['successes']}/{s['seeds']} ({100 * s['rate']:.0f} %, 95 % interval "
              f"{100 * lo:.0f}-{100 * hi:.0f} %), failures {s['failures_by_kind']} "
              f"{s['failed_seeds']}")
    out.write_text(json.dumps(record, indent=2))
    print(f"-> {out}")
    if record_md:
        write_results_md(record)
        print(f"updated {HERE / 'RESULTS.md'}")


def _rate(s: dict) -> str:
    lo, hi = s["wilson95"]
    return f"{s['successes']}/{s['seeds']} = {100 * s['rate']:.0f} % ({100 * lo:.0f}-{100 * hi:.0f} %)"


def _kinds(s: dict) -> str:
    return ", ".join(f"{k} {v}" for k, v in sorted(s["failures_by_kind"].items())) or "none"


def write_results_md(record: dict) -> None:
    w, h = record["camera_px"]
    lines = ["## SIL missions (`benchmarks/sil_missions.py`)", "",
             f"Machine: {record['machine']}; commit {record['commit']}; 1-minute load average "
             f"{record['load_before']:.1f} before, {record['load_after']:.1f} after. Seeds "
             f"{record['seeds'][0]}-{record['seeds'][0] + record['seeds_done'] - 1}"
             + ("" if record["seeds_done"] == record["seeds"][1] - record["seeds"][0] + 1
                else f" (cut short: {record['seeds_done']} of "
                     f"{record['seeds'][1] - record['seeds'][0] + 1} seeds)")
             + ", the default scenario of each seed, A*, "
             "pure pursuit, Kanayama (the mission's, `mrt_envs.mission.mission_kanayama`). SIL = `mrt-deploy sim --seed S --no-video "
             f"[--disturbance]` ({w} x {h} synthetic webcam); mrt demo = `mrt demo --seed S "
             "[--disturbance]`'s simulated mission on the same scenario, which has no safety "
             "supervisor but counts a mission that broke the loop's stop rules as failed; "
             "'accepted' checks it here: its successes in which no two robot centres came "
             "closer than the loop's 100 mm and no centre left the arena, the rules under which "
             "the SIL loop stops the cars. Success rates with their 95 % Wilson score interval; "
             "steps of the successful missions (median, min-max).", "",
             "| mission | success (95 % interval) | failures by kind | failed seeds | steps "
             "median (min-max) | accepted by the loop's supervisor |",
             "|---|---|---|---|---|---|"]
    for row, s in record["summary"].items():
        st = s["steps"]
        steps = f"{st['median']:g} ({st['min']}-{st['max']})" if st else "-"
        # demo rows: the kinds and seeds of the missions the supervisor would have stopped
        acc = _rate(s["accepted"]) if "accepted" in s else "-"
        failed = s["accepted"]["failed_seeds"] if "accepted" in s else s["failed_seeds"]
        kinds = _kinds(s)
        lines.append(f"| {row} | {_rate(s)} | {kinds} | {', '.join(map(str, failed)) or '-'} | "
                     f"{steps} | {acc} |")
    goal = [f"{row}: {'met' if s['rate'] >= GOAL_SUCCESS else 'NOT met'}"
            for row, s in record["summary"].items() if row.startswith("SIL")]
    lines += ["", f"Goal: SIL mission success 100 % of >= 100 seeds, with and without the "
              f"disturbance ({'; '.join(goal)}; {record['summary']['SIL']['seeds']} seeds)."]
    _common.write_section("sil-missions", lines)


if __name__ == "__main__":
    main()
