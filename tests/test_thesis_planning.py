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


def _full_row(ratio, mean):
    test = {"reward_mean": mean, "reward_max": -0.4, "reward_min": -9.0, "success_rate": 1.0, "optimality_gap": 0.3,
            "optimal_return_mean": -2.2, "seed": 700000, "returns": [mean] * 4, "optimal_returns": [-2.2] * 4}
    training = {"command": f"mrt-train experiment=gridpath_best demo.ratio={ratio}", "cpu_s": 1500.0, "wall_s": 1620.0,
                "timing": "GNU time -v of the whole mrt-train command", "frames": 983040,
                "evaluations": [{"frames": 131072, "reward_mean": -40.0}, {"frames": 262144, "reward_mean": -3.0}]}
    return {"ratio": ratio, "seed": 0, "training": training, "episodes": 30000, "best_ma": -1.5, "best_ma_episode": 29000,
            "ma_window": 100, "ma_curve": [[100, -900.0], [15000, -3.0], [30000, -1.6]], "best_frames": 786432,
            "commit": "abc1234", "test": {"greedy": test, "loop_free": {**test, "reward_mean": mean + 1}}}


def test_full_quality_rows_sit_in_table_4_3_with_both_decodings_and_their_commands():
    record = {"machine": "m", "commit": "c", "load_before": 1.0, "load_after": 2.0, "cpu_budget": 60.0, "episodes": 100,
              "rows": {}, "reference": {}, "reference_commit": "d",
              "full_quality": {"0.75_s0": _full_row(0.75, -4.0), "0.0_s0": _full_row(0.0, -3.0)}}
    text = "\n".join(section_lines(record))
    table_4_3 = text.split("**Table 4.3")[1]
    ours = [line for line in table_4_3.splitlines() if line.startswith("| gridpath_best, ")]
    assert [line.split(" | ")[0] for line in ours] == [  # ratio by ratio, greedy first
        "| gridpath_best, 0 % A* episodes, greedy", "| gridpath_best, 0 % A* episodes, loop-free decoding",
        "| gridpath_best, 75 % A* episodes, greedy", "| gridpath_best, 75 % A* episodes, loop-free decoding"]
    assert "| -1.50 (100) | 29000 | 25.0 CPU-min | 983,040 | -3.00 |" in ours[0] and "| -2.00 |" in ours[1]
    assert "gridpath_best, 0 % A* episodes" not in text.split("**Table 4.3")[0]  # table 4.3 only
    assert "75 % A*, seed 0: `mrt-train experiment=gridpath_best demo.ratio=0.75`, 25.0 CPU-min, 27.0 wall-min" in text
    assert "scored at commit abc1234" in text
    assert "benchmarks/results/thesis_planning_table4_3.png" in text


def test_full_quality_figure_is_drawn_per_ratio(tmp_path, monkeypatch):
    import benchmarks.thesis_planning as tp

    monkeypatch.setattr(tp, "FIGURE", tmp_path / "fig.png")
    assert tp.plot_full_quality({}, None) is None
    second = {**_full_row(0.25, -2.7), "seed": 1}
    out = tp.plot_full_quality({"0.25_s0": _full_row(0.25, -2.5), "0.5_s0": _full_row(0.5, -2.6), "0.25_s1": second},
                               {"optimal_return_mean": -2.2})
    assert out == tmp_path / "fig.png" and out.stat().st_size > 10_000
    import matplotlib.image

    assert matplotlib.image.imread(out).shape[1] == 2 * 360  # one column per ratio, its seeds overlaid


def test_full_quality_takes_gridpath_best_runs_of_the_thesis_ratios_only(tmp_path, monkeypatch):
    from omegaconf import OmegaConf

    import benchmarks.planner as planner
    import benchmarks.thesis_planning as tp
    from mrt_train.config import load_config

    config = OmegaConf.to_container(load_config(planner.PRESET), resolve=True)
    best = tmp_path / "ckpt" / "best.torchrl"
    best.parent.mkdir()
    best.write_bytes(b"x")
    monkeypatch.setattr(planner, "job_training", lambda job: ({"frames": 1}, best))
    monkeypatch.setattr(planner, "load_policy", lambda path: (OmegaConf.create(config), None, {"config": config}))
    config["optim"]["lr"] = 0.001
    with pytest.raises(SystemExit, match=r"with \['optim.lr=0.001'\]; give a job of mrt-train experiment=gridpath_best"):
        tp.full_quality_row(tmp_path, 10)
    config["optim"]["lr"], config["demo"]["ratio"] = 0.0005, 0.3
    with pytest.raises(SystemExit, match="demo.ratio=0.3; the thesis's ratios are 0.0, 0.25, 0.5, 0.75"):
        tp.full_quality_row(tmp_path, 10)
    config["demo"]["ratio"] = 0.75  # a thesis ratio, but only best.torchrl: no training state to read
    with pytest.raises(SystemExit, match="no rotated checkpoint in .*so no training returns"):
        tp.full_quality_row(tmp_path, 10)
