"""benchmarks/thesis_planning.py: the thesis's best-moving-average rule and the table layout."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.thesis_planning import THESIS, best_moving_average, section_lines  # noqa: E402


def test_best_moving_average_is_the_thesis_rule():
    returns = [0.0] * 100 + [10.0] * 100 + [0.0] * 50
    best, episode, window = best_moving_average(returns)
    assert best == pytest.approx(10.0) and (episode, window) == (200, 100)  # the window of episodes 101-200
    assert best_moving_average([1.0, 3.0, 2.0], window=100) == (2.0, 3, 3)  # fewer episodes: all of them
    assert best_moving_average([]) == (None, None, 0)


def test_tables_hold_the_thesis_rows_beside_ours():
    test = {"reward_mean": -100.0, "reward_max": 0.0, "reward_min": -3000.0, "success_rate": 0.5, "optimality_gap": 97.0,
            "optimal_return_mean": -3.0}
    row = {"best_ma": -50.0, "best_ma_episode": 7, "ma_window": 7, "cpu_s": 61.0, "frames": 900, "test": test,
           "thesis_budget_cpu_days": 12.5}
    planner = {**test, "reward_mean": -2.5, "success_rate": 1.0, "optimality_gap": 0.2, "frames": 524288}
    record = {"machine": "m", "commit": "c", "load_before": 1.0, "load_after": 2.0, "cpu_budget": 60.0, "episodes": 100,
              "rows": {"astar25": row}, "reference": {"astar": {**test, "success_rate": 1.0},
                                                      "gridpath_best_loop_free": planner}, "reference_commit": "d"}
    text = "\n".join(section_lines(record))
    for table in THESIS:
        assert f"Table {table}" in text
    assert "| DDQN, 25 % A* | thesis | -5.81 | 9033 | 98,791 s |" in text
    ours = [line for line in text.splitlines() if line.startswith("| DDQN, 25 % A* | ours")]
    assert ours == [ours[0]] and "-50.00 (7)" in ours[0] and "50 %" in ours[0] and "12 CPU-days" in ours[0]
    assert text.count("| A* (optimal) | same maps |") == 3
    loop_free = [line for line in text.splitlines() if line.startswith("| gridpath_best, loop-free decoding")]
    assert len(loop_free) == 3 and "| -2.50 |" in loop_free[0] and "| 100 % | 0.20 |" in loop_free[0]
    assert "benchmarks/planner.py), greedy" not in text and "gridpath_best: d)" in text  # the greedy row was not measured; its commit
    assert "| DDQN, ResNet50, 0 % A* | ours" not in text  # not measured: the thesis row only
    with pytest.raises(KeyError):
        section_lines({"rows": {}})
