"""benchmarks/thesis_tracking.py's training curves (thesis figs. 4.x layout), from saved rows."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import thesis_tracking  # noqa: E402


def test_a_table_curve_is_drawn_from_the_rows_that_kept_their_returns(tmp_path, monkeypatch):
    monkeypatch.setattr(thesis_tracking, "HERE", tmp_path)
    (tmp_path / "results").mkdir()
    row = {"episode_returns": [float(i % 7) for i in range(40)], "frames": 4000, "cpu_s": 60.0}
    assert thesis_tracking.plot_table_curves("4.4", {"pathfollow_ddpg": {"frames": 1, "cpu_s": 1.0}}) is None
    out = thesis_tracking.plot_table_curves("4.4", {"pathfollow_ppo": row, "pathfollow_sac": row})
    assert out == tmp_path / "results" / "thesis_tracking_table4_4.png"
    assert out.stat().st_size > 1000
    assert thesis_tracking.plot_table_curves("4.6", {"pathfollow_ppo": row}) is None  # another table's row


def test_a_tuned_row_without_its_runs_figures_says_what_it_shows_instead():
    run = {"config": "pointfollow_residual_dist_smooth", "training": {"cpu_s": 571.2, "frames": 193728}}
    assert thesis_tracking.tuned_budget(run) == ("571", "193,728 frames")
    installed = {"config": "pointfollow_residual_dist_smooth", "training": {"best_at_frames": 120000}}
    assert thesis_tracking.tuned_budget(installed) == ("<= 570 (the preset's budget)", "best at 120,000 frames")
    assert thesis_tracking.tuned_budget({"config": "no_such_preset"}) == ("not recorded", "frames not recorded")


def test_the_thesis_tables_show_the_best_classical_controller_beside_the_thesis_kind():
    def row(name, success, err):
        return {"name": name, "test": {"success_rate": success, "err_mean_mm": err}}

    plain, pid, final = row("PurePursuit", 0.85, 3.67), row("HeadingPID", 0.83, 4.12), row("PurePursuit + final approach", 1.0, 3.04)
    assert thesis_tracking.pick_baselines([plain, pid, final]) == [plain, final]
    assert thesis_tracking.pick_baselines([final, pid]) == [final]  # the first is the best: one row
    assert thesis_tracking.pick_baselines([row("Kanayama", 1.0, 1.05), row("HeadingPID", 1.0, 2.26)])[0]["name"] == "Kanayama"


def test_a_row_says_whether_the_thesis_budget_or_the_seconds_ended_it():
    full = {"episodes": 507, "seconds_budget": 570.0}
    cut = {"episodes": 170, "seconds_budget": 60.0}
    assert thesis_tracking.budget_cell(full) == "507 ep (the thesis's 500; 570 s allowed)"
    assert thesis_tracking.budget_cell(cut) == "60 s (reduced), 170 ep"
