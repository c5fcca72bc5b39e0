"""Pure pursuit turning round to a waypoint behind it, with and without the actuation delay.

Run:  .venv/bin/python benchmarks/turn_round.py [--robots 2000] [--no-record]

Mission seed 386 with the disturbance failed because its robot 1 started with its path straight
behind it: pure pursuit's turn in place, `turn_gain * heading_err` clamped to the bound, flips
from +bound to -bound at a heading error of +-pi, and behind the disturbance's one-period delay
(each period applies the turn chosen a period before) the robot turned back and forth across
+-pi for good. This measures it on many robots at once: each starts at the origin with a waypoint
1 m away and its heading within `--spread` rad of straight away from it, and runs the mission's
simulated cars (`mrt_envs.mission.SimRobots`: the core's actuation, with the disturbance: wheel
gains and biases, the delay, slip, the camera's pose and heading noise) and kinematics until its
true heading error is under `turn_in_place_rad` (pi / 3: it drives from there) or `--max-steps`
pass ("stuck").
Controllers: the plain `PurePursuit` (the PathFollow baseline) and the mission's
(`mrt_envs.mission.mission_pure_pursuit`: the turn tapered to a small one toward +w at +-pi).
Results: benchmarks/results/turn_round.json and the turn-round section of RESULTS.md.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402
from _common import HERE  # noqa: E402

OUT = HERE / "results" / "turn_round.json"


def turn_round(controller, n: int, disturbance: bool, seed: int, spread: float, max_steps: int) -> torch.Tensor:
    """[n] periods until each robot's true heading error is under `turn_in_place_rad`
    (`max_steps` + 1 where it never was)."""
    from mrt_envs.dynamics import DisturbanceConfig, RobotConfig, wrap_angle
    from mrt_envs.mission import SimRobots

    robot = RobotConfig()
    gen = torch.Generator().manual_seed(seed)
    waypoint = torch.tensor([1000.0, 0.0])
    heading = math.pi + spread * (2.0 * torch.rand(n, generator=gen) - 1.0)
    # the mission's simulated cars: the core's actuation (the disturbance when on) and kinematics
    cars = SimRobots(torch.stack((torch.zeros(n), torch.zeros(n), wrap_angle(heading)), dim=1), robot,
                     DisturbanceConfig(enabled=disturbance), gen)
    done = torch.full((n,), max_steps + 1)
    for t in range(max_steps + 1):
        d = waypoint - cars.pose[:, :2]
        true_err = wrap_angle(torch.atan2(d[:, 1], d[:, 0]) - cars.pose[:, 2])
        done = torch.where((done > max_steps) & (true_err.abs() < controller.turn_in_place_rad), t, done)
        if bool((done <= max_steps).all()):
            break
        seen = cars.measure()
        ds = waypoint - seen[:, :2]
        dist = torch.linalg.vector_norm(ds, dim=1)
        herr = wrap_angle(torch.atan2(ds[:, 1], ds[:, 0]) - seen[:, 2])
        obs = torch.zeros(n, 7)
        obs[:, 0], obs[:, 1], obs[:, 4], obs[:, 5] = dist, herr, dist + 100.0, herr
        cars.apply(controller(obs))
    return done


def summarise(periods: torch.Tensor, max_steps: int) -> dict:
    ok = periods[periods <= max_steps].float()
    return {"robots": int(periods.numel()), "stuck": int((periods > max_steps).sum()),
            "mean_periods": round(float(ok.mean()), 2), "median_periods": float(ok.median()),
            "p99_periods": round(float(ok.quantile(0.99)), 1), "worst_periods": int(ok.max())}


def tables(record: dict) -> list[str]:
    lines = ["## Turning round behind the delay (`benchmarks/turn_round.py`)", "",
             f"Machine: {record['machine']}; commit {record['commit']}. `.venv/bin/python benchmarks/turn_round.py "
             f"--robots {record['robots']}`. Robots starting with their waypoint within {record['spread']} rad of straight "
             f"behind; periods (0.1 s) until the true heading error is under pi / 3; 'stuck': not by {record['max_steps']} "
             f"periods. Seeds {', '.join(map(str, record['seeds']))}, {record['robots']} robots each, pooled.", "",
             "| controller | disturbance | stuck | periods mean / median / p99 / worst |", "|---|---|---:|---:|"]
    for row in record["rows"]:
        s = row["summary"]
        lines.append(f"| {row['controller']} | {'yes' if row['disturbance'] else 'no'} | {s['stuck']} / {s['robots']} | "
                     f"{s['mean_periods']} / {s['median_periods']:g} / {s['p99_periods']:g} / {s['worst_periods']} |")
    lines += ["", "The plain rule's long tail with the disturbance is robots turning back and forth across +-pi "
              "until slip or a wheel's bias breaks the cycle (mission seed 386's robot 1 did not within 14 s, and "
              "crept away on its wheel biases until it was 170 mm from its waypoint: the mission failed); the mission's tapered turn is continuous there. "
              "The taper's cost: near straight behind it turns slower than the bound, so without the disturbance "
              "(no delay, no noise), where the plain rule never cycles, it takes longer in the worst case.", ""]
    return lines


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robots", type=int, default=2000, help="robots per seed (default 2000)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="generator seeds (default 0 1 2)")
    p.add_argument("--spread", type=float, default=0.6, help="start headings within this of straight behind [rad]")
    p.add_argument("--max-steps", type=int, default=300, help="periods before a robot counts as stuck (default 300)")
    p.add_argument("--no-record", action="store_true", help="print only: no JSON, no RESULTS.md")
    a = p.parse_args(argv)
    if a.robots < 1 or a.max_steps < 1 or not 0.0 < a.spread <= math.pi:
        p.error("--robots and --max-steps must be >= 1 and --spread in (0, pi]")
    from mrt_envs.baselines import PurePursuit
    from mrt_envs.mission import mission_pure_pursuit

    torch.set_num_threads(1)
    record = {"machine": _common.machine(), "commit": _common.git_commit(), "robots": a.robots, "seeds": a.seeds,
              "spread": a.spread, "max_steps": a.max_steps, "rows": []}
    for name, ctrl in (("PurePursuit (plain, the PathFollow baseline)", PurePursuit()),
                       ("mission_pure_pursuit (tapered)", mission_pure_pursuit())):
        for disturbance in (False, True):
            periods = torch.cat([turn_round(ctrl, a.robots, disturbance, s, a.spread, a.max_steps) for s in a.seeds])
            record["rows"].append({"controller": name, "disturbance": disturbance, "summary": summarise(periods, a.max_steps)})
    for line in tables(record):
        print(line)
    if not a.no_record:
        OUT.parent.mkdir(parents=True, exist_ok=True)
        OUT.write_text(json.dumps(record, indent=1))
        _common.write_section("turn-round", tables(record))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
