"""Whole simulated missions over many seeds: success, formation line errors, clearances.

Run:  OMP_NUM_THREADS=1 .venv/bin/python benchmarks/missions.py [--seeds 300-499]
      [--controllers classical,bundled] [--leader mission|core] [--no-record] [--tables]

Each seed's mission (``mrt_envs.mission.run_mission`` on ``sample_scenario(seed)``, what
``mrt demo --seed S [--disturbance]`` runs), with and without the disturbance, for each set of
controllers:

- ``classical``: A*, pure pursuit, Kanayama (``mrt demo --classical``);
- ``bundled``: the shipped planner (A* fallback), path follower and point follower of the
  disturbance setting (``mrt demo``'s default).

``--leader core`` drives phase 4 with the core's leader (``LeaderConfig()``, 1.5 rad/s) instead
of the mission's (``mission_leader``, turn rate capped at cruise speed / farthest offset): the
ablation of that cap. Per row: success with its 95 % Wilson interval and the failed seeds by
phase; over the successful missions, the per-mission largest formation line error |e| (median,
90th percentile, worst) and mean |e| (median); the closest any robot centre came to an arena edge
and to an obstacle in any phase (the cars' body radius is 50 mm; phase 2's clearance rule keeps a
look-ahead a radius off, phase 4 has none); steps (median). The default seeds 300-499
are used by no other benchmark or test. Results: benchmarks/results/missions/<leader>.json, and
the section of benchmarks/RESULTS.md between the missions markers (every JSON there).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path
from typing import Any

import torch
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402
from _common import HERE  # noqa: E402

OUT = HERE / "results" / "missions"
CONTROLLERS = ("classical", "bundled")
LEADERS = ("mission", "core")


def controllers(name: str, disturbance: bool) -> dict[str, Any]:
    """`run_mission`'s policy keyword arguments for a set of controllers (classical: its defaults)."""
    if name == "classical":
        return {}
    from mrt_deploy.policies import make_policy

    return dict(planner=make_policy("planner", "bundled", planner_fallback="astar"),
                path_follower=make_policy("path_follower", "bundled", disturbance=disturbance),
                point_follower=make_policy("point_follower", "bundled", disturbance=disturbance))


def one_mission(seed: int, disturbance: bool, policies: dict[str, Any], leader) -> dict[str, Any]:
    from mrt_envs.mission import run_mission, sample_scenario

    scenario = sample_scenario(seed)
    planner = policies.get("planner")  # a learned one counts its queries and its A* fallbacks
    before = (planner.queries, planner.fallbacks) if hasattr(planner, "fallbacks") else None
    r = run_mission(seed, disturbance=disturbance, scenario=scenario, leader=leader, **policies)
    m = r.metrics()
    line = m["formation_line_error_mm"]
    return {"seed": seed, "success": bool(r.success), "phase": None if r.success else str(r.failure).split(":")[0],
            "steps": int(r.steps), "max_abs_mm": line.get("max_abs"), "mean_abs_mm": line.get("mean_abs"),
            "min_wall_mm": m["safety"]["min_wall_distance_mm"], "min_obstacle_mm": m["safety"]["min_obstacle_distance_mm"],
            "turned": sum("turning along it" in e.message for e in r.events),
            "planner_queries": None if before is None else planner.queries - before[0],
            "planner_fallbacks": None if before is None else planner.fallbacks - before[1]}


def summary(runs: list[dict[str, Any]]) -> dict[str, Any]:
    from mrt_train.common import wilson_interval

    ok = [r for r in runs if r["success"]]
    k, n = len(ok), len(runs)
    failed: dict[str, list[int]] = {}
    for r in runs:
        if not r["success"]:
            failed.setdefault(r["phase"], []).append(r["seed"])
    worst = sorted(r["max_abs_mm"] for r in ok if r["max_abs_mm"] is not None)
    obst = [r["min_obstacle_mm"] for r in runs if r["min_obstacle_mm"] is not None]
    return {
        "missions": n, "succeeded": k, "wilson95": list(wilson_interval(k, n)), "failed": failed,
        "max_abs_median_mm": statistics.median(worst) if worst else None,
        "max_abs_p90_mm": worst[min(len(worst) - 1, int(0.9 * len(worst)))] if worst else None,
        "max_abs_worst_mm": worst[-1] if worst else None,
        "mean_abs_median_mm": statistics.median(r["mean_abs_mm"] for r in ok) if ok else None,
        "min_wall_mm": min(r["min_wall_mm"] for r in runs),
        "min_obstacle_mm": min(obst) if obst else None,
        "steps_median": statistics.median(r["steps"] for r in ok) if ok else None,
        # missions in which phase 2 turned a robot the clearance rule held (`clear_turn`); records
        # from before it have no count
        "turned_missions": sum(r["turned"] > 0 for r in runs) if all("turned" in r for r in runs) else None,
        # a learned planner's A* fallbacks over its queries (every path it was asked for), None for A*
        "planner_fallbacks": _total(runs, "planner_fallbacks"), "planner_queries": _total(runs, "planner_queries"),
    }


def _total(runs: list[dict[str, Any]], key: str) -> int | None:
    values = [r.get(key) for r in runs]
    return None if any(v is None for v in values) else int(sum(values))


def run(seeds: list[int], names: list[str], leader_name: str) -> dict[str, Any]:
    from mrt_envs.core.drive import LeaderConfig

    leader = LeaderConfig() if leader_name == "core" else None  # None: the sequencer's mission_leader
    record: dict[str, Any] = {"machine": _common.machine(), "commit": _common.git_commit(), "leader": leader_name,
                              "seeds": [seeds[0], seeds[-1]], "rows": []}
    with tqdm(total=2 * len(names) * len(seeds), unit="mission") as bar:
        for name in names:
            for disturbance in (False, True):
                policies = controllers(name, disturbance)
                bar.set_description(f"{name}{' + disturbance' if disturbance else ''}")
                runs = []
                for seed in seeds:
                    runs.append(one_mission(seed, disturbance, policies, leader))
                    bar.update()
                record["rows"].append({"controllers": name, "disturbance": disturbance, "runs": runs,
                                       "summary": summary(runs)})
    return record


def _mm(x: float | None, digits: int = 1) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def _fallbacks(s: dict[str, Any]) -> str:
    if s.get("planner_fallbacks") is None or not s.get("planner_queries"):
        return "-"
    return f"{s['planner_fallbacks']} / {s['planner_queries']}"


def tables(records: list[dict[str, Any]]) -> list[str]:
    lines = ["## Missions (`benchmarks/missions.py`)", "",
             "Whole simulated missions (`mrt_envs.mission.run_mission`, what `mrt demo --seed S [--disturbance]` runs), "
             "one per seed, with and without the disturbance: classical = A*, pure pursuit, Kanayama (`mrt demo "
             "--classical`); bundled = the shipped planner (A* fallback), path follower and point follower "
             "(`mrt demo`). Leader: mission = the mission's (`mission_leader`: turn rate capped at cruise speed / "
             "farthest offset, 0.67 rad/s), core = the core's `LeaderConfig()` (1.5 rad/s), the ablation. Over the "
             "successful missions: each mission's largest formation line error |e| (median, 90th percentile, worst "
             "over missions) and its mean |e| (median); clearances: the closest any robot centre came to an arena "
             "edge / an obstacle over all missions and phases (body radius 50 mm): phase 2's clearance rule "
             "(`mrt_envs.mission.follow.keep_clear`) keeps a robot's look-ahead a radius off both; phase 4 has no "
             "such rule, and a robot tracking its formation reference can come closer there (the group grid keeps "
             "the references the formation's clearance, 30 mm, plus a body radius off both). Turned: missions in "
             "which a robot that rule held 1 s turned along the edge or obstacle in its way "
             "(`mrt_envs.mission.follow.clear_turn`). A* fallbacks: the paths the learned planner did not find "
             "(it looped or stalled), which A* planned instead, over all the paths it was asked for (phase 1, "
             "re-plans, the group path and its heading probe). Success with its 95 % Wilson interval.", ""]
    for rec in records:
        a, b = rec["seeds"]
        lines += [f"Seeds {a}-{b}, leader {rec['leader']}; machine: {rec['machine']}; commit {rec['commit']}. "
                  f"`OMP_NUM_THREADS=1 .venv/bin/python benchmarks/missions.py --seeds {a}-{b} --leader {rec['leader']}`.", "",
                  "| controllers | disturbance | succeeded [95 % CI] | failed seeds by phase | max \\|e\\| median / p90 / worst [mm] "
                  "| mean \\|e\\| median [mm] | closest to an edge / an obstacle [mm] | turned | A* fallbacks | steps (median) |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for row in rec["rows"]:
            s = row["summary"]
            lo, hi = s["wilson95"]
            failed = "; ".join(f"{k}: {', '.join(map(str, v))}" for k, v in s["failed"].items()) or "-"
            lines.append(f"| {row['controllers']} | {'yes' if row['disturbance'] else 'no'} | {s['succeeded']}/{s['missions']} "
                         f"[{lo:.3f}, {hi:.3f}] | {failed} | {_mm(s['max_abs_median_mm'])} / {_mm(s['max_abs_p90_mm'])} / "
                         f"{_mm(s['max_abs_worst_mm'])} | {_mm(s['mean_abs_median_mm'], 2)} | {_mm(s['min_wall_mm'])} / "
                         f"{_mm(s['min_obstacle_mm'])} | {'-' if s.get('turned_missions') is None else s['turned_missions']} "
                         f"| {_fallbacks(s)} | {_mm(s['steps_median'], 0)} |")
        lines.append("")
    return lines


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="300-499", metavar="A-B", help="mission seeds A to B (default 300-499)")
    p.add_argument("--controllers", default=",".join(CONTROLLERS), help=f"comma-separated, of {', '.join(CONTROLLERS)}")
    p.add_argument("--leader", default="mission", choices=LEADERS, help="phase 4's leader (default: the mission's)")
    p.add_argument("--no-record", action="store_true", help="print only: no JSON, no RESULTS.md")
    p.add_argument("--tables", action="store_true", help="only rewrite RESULTS.md from the saved JSONs")
    a = p.parse_args(argv)
    if a.tables:
        saved = sorted(OUT.glob("*.json"))
        if not saved:
            p.error(f"--tables: no {OUT}/*.json yet; run without --tables first")
        _common.write_section("missions", tables([json.loads(f.read_text()) for f in saved]))
        return 0
    lo, sep, hi = a.seeds.partition("-")
    if not (sep and lo.isdigit() and hi.isdigit() and int(lo) <= int(hi)):
        p.error(f"--seeds {a.seeds!r}: give A-B with integers A <= B, e.g. 300-499")
    names = [n for n in a.controllers.split(",") if n]
    unknown = sorted(set(names) - set(CONTROLLERS))
    if unknown or not names:
        p.error(f"--controllers: unknown {unknown or names}; choose from {', '.join(CONTROLLERS)}")
    torch.set_num_threads(1)
    record = run(list(range(int(lo), int(hi) + 1)), names, a.leader)
    for line in tables([record]):
        print(line)
    if not a.no_record:
        OUT.mkdir(parents=True, exist_ok=True)
        (OUT / f"{a.leader}.json").write_text(json.dumps(record, indent=1))
        _common.write_section("missions", tables([json.loads(f.read_text()) for f in sorted(OUT.glob("*.json"))]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
