"""benchmarks/missions.py: the per-row summary, its table, argument errors, one real mission."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import missions  # noqa: E402


def _run(seed, success, max_abs=None, phase=None, obstacle=60.0):
    return {"seed": seed, "success": success, "phase": phase, "steps": 300 + seed, "max_abs_mm": max_abs,
            "mean_abs_mm": None if max_abs is None else max_abs / 10, "min_wall_mm": 50.0 + seed, "min_obstacle_mm": obstacle,
            "turned": int(seed == 2), "planner_queries": 5, "planner_fallbacks": int(seed == 3)}


def test_summary_counts_failures_by_phase_and_takes_errors_over_the_successes_only():
    runs = [_run(1, True, 10.0), _run(2, True, 30.0), _run(3, False, 500.0, "FORMATION"),
            _run(4, False, None, "FOLLOW_TO_LOADING", obstacle=None), _run(5, True, 20.0, obstacle=0.5)]
    s = missions.summary(runs)
    assert (s["missions"], s["succeeded"]) == (5, 3)
    assert s["failed"] == {"FORMATION": [3], "FOLLOW_TO_LOADING": [4]}
    assert (s["max_abs_median_mm"], s["max_abs_worst_mm"], s["max_abs_p90_mm"]) == (20.0, 30.0, 30.0)  # not the failure's 500
    assert s["mean_abs_median_mm"] == 2.0 and s["steps_median"] == 302
    assert s["min_wall_mm"] == 51.0 and s["min_obstacle_mm"] == 0.5  # clearances over every mission
    assert s["turned_missions"] == 1  # the missions with a clearance turn, failed or not
    assert (s["planner_fallbacks"], s["planner_queries"]) == (1, 25)  # a learned planner's, over every mission
    assert missions.summary([{k: v for k, v in r.items() if k != "turned"} for r in runs])["turned_missions"] is None
    lo, hi = s["wilson95"]
    assert lo < 0.6 < hi
    rec = {"seeds": [1, 5], "leader": "core", "machine": "m", "commit": "c",
           "rows": [{"controllers": "bundled", "disturbance": True, "runs": runs, "summary": s}]}
    table = "\n".join(missions.tables([rec]))
    assert "| bundled | yes | 3/5 [" in table and "| FORMATION: 3; FOLLOW_TO_LOADING: 4 |" in table
    assert "| 20.0 / 30.0 / 30.0 | 2.00 | 51.0 / 0.5 | 1 | 1 / 25 | 302 |" in table and "--seeds 1-5 --leader core" in table


@pytest.mark.parametrize("argv, message", [
    (["--seeds", "9-3"], "give A-B"), (["--seeds", "x"], "give A-B"),
    (["--controllers", "vmas"], "unknown ['vmas']"), (["--leader", "fast"], "invalid choice"),
])
def test_bad_arguments_are_refused_with_the_reason(argv, message, capsys):
    with pytest.raises(SystemExit) as e:
        missions.main(argv)
    assert e.value.code == 2 and message in capsys.readouterr().err


def test_one_classical_mission_each_way_runs_and_prints_its_table(capsys, tmp_path, monkeypatch):
    monkeypatch.setattr(missions, "OUT", tmp_path / "missions")
    assert missions.main(["--seeds", "3-3", "--controllers", "classical", "--no-record"]) == 0
    out = capsys.readouterr().out
    assert "| classical | no | 1/1 [" in out and "| classical | yes | 1/1 [" in out
    assert not (tmp_path / "missions").exists()  # --no-record writes nothing
    with pytest.raises(SystemExit):
        missions.main(["--tables"])  # nothing saved there yet
    (tmp_path / "missions").mkdir()
    rec = missions.run([3], ["classical"], "core")
    assert rec["rows"][0]["summary"]["succeeded"] == 1 and rec["leader"] == "core"
    assert rec["rows"][0]["summary"]["planner_fallbacks"] is None  # A* has none to count
    json.dumps(rec)  # what is saved is plain JSON


def test_a_learned_planners_fallbacks_are_counted_per_mission():
    class Planner:  # counts like mrt_deploy.policies.LearnedGridPlanner; A*'s paths, one "fallback" in three
        def __init__(self):
            from mrt_envs.mission import AStarPlanner

            self.astar, self.queries, self.fallbacks, self.events = AStarPlanner(), 0, 0, []

        def plan(self, free, start, goal):
            self.queries += 1
            self.fallbacks += self.queries % 3 == 0
            return self.astar.plan(free, start, goal)

    planner = Planner()
    run = missions.one_mission(3, False, {"planner": planner}, None)
    assert run["success"] and run["planner_queries"] == planner.queries >= 5  # probe, 3 robots, group
    assert run["planner_fallbacks"] == planner.queries // 3
