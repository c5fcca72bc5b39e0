"""Tracking errors measured against the reference itself (issue 10, part 2).

PathFollow: the robot's distance to the reference path polyline (cross-track error), not to the
next waypoint; PointFollow: the distance to the moving reference point; the formation: the root
mean square of its line errors.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from mrt_envs import formation_v0
from mrt_envs.core.drive import polyline_distance, rms_line_error
from mrt_envs.envs.factories import path_follow_core
from mrt_envs.envs.motion import PathFollowEnv, PointFollowEnv

# an L-shaped path: (0, 0) -> (100, 0) -> (100, 100) [mm]
L_PATH = torch.tensor([[[0.0, 0.0], [100.0, 0.0], [100.0, 100.0]]])


@pytest.mark.parametrize("point, expected", [
    ((50.0, 0.0), 0.0),  # on the first segment
    ((100.0, 40.0), 0.0),  # on the second
    ((100.0, 0.0), 0.0),  # on the corner
    ((50.0, 7.0), 7.0),  # 7 mm off the first segment, perpendicular
    ((50.0, -12.5), 12.5),  # the other side
    ((93.0, 60.0), 7.0),  # 7 mm inside the second segment
    ((-30.0, 40.0), 50.0),  # before the start: the distance to the start vertex (3-4-5)
    ((100.0, 130.0), 30.0),  # past the end: the distance to the last vertex
    ((80.0, 10.0), 10.0),  # inside the corner: nearer to the first segment (10) than to the second (20)
])
def test_polyline_distance_is_the_cross_track_distance(point, expected):
    d = polyline_distance(torch.tensor([point]), L_PATH)
    assert d.shape == (1,)
    assert float(d[0]) == pytest.approx(expected, abs=1e-4)


def test_polyline_distance_ignores_vertices_past_the_count_and_handles_one_vertex():
    poly = torch.tensor([[[0.0, 0.0], [100.0, 0.0], [100.0, 100.0]]] * 2)
    pts = torch.tensor([[100.0, 50.0], [3.0, 4.0]])
    d = polyline_distance(pts, poly, torch.tensor([2, 1]))
    # row 0 only has its first segment: (100, 50) is 50 mm from its end; row 1 is the point (0, 0)
    assert d.tolist() == pytest.approx([50.0, 5.0])
    padded = torch.tensor([[[0.0, 0.0], [100.0, 0.0], [100.0, 0.0]]])  # goal-padded rows: a zero-length segment
    assert float(polyline_distance(torch.tensor([[100.0, 9.0]]), padded)[0]) == pytest.approx(9.0)


def _core_on_l_path():
    core = path_follow_core(2, max_steps=400)
    core.seed(0)
    core.reset()
    wp = torch.tensor([[[100.0, 0.0], [100.0, 100.0]]] * 2) + 300.0
    core.load(torch.arange(2), wp, torch.tensor([2, 2]), torch.tensor([[300.0, 300.0]] * 2))
    return core


def test_path_follow_core_cross_track_error_is_zero_on_the_path_and_d_off_it():
    core = _core_on_l_path()
    core.pose[:, :2] = torch.tensor([[350.0, 300.0], [400.0, 375.0]])  # on segment 1, on segment 2
    assert core.cross_track_errors().tolist() == pytest.approx([0.0, 0.0], abs=1e-4)
    core.pose[:, :2] = torch.tensor([[350.0, 300.0 + 17.0], [400.0 + 4.5, 375.0]])  # perpendicular offsets
    assert core.cross_track_errors().tolist() == pytest.approx([17.0, 4.5], abs=1e-4)
    # the distance to the current waypoint (what the robot aims at) is not the tracking error
    assert float(torch.hypot(*(core.target[0] - core.pose[0, :2]))) > 50.0


def test_path_follow_env_reports_cross_track_error_and_its_episode_statistics():
    env = PathFollowEnv(obs_mode="extended")
    _, info = env.reset(seed=3)
    assert info["cross_track_error_mm"] == pytest.approx(0.0, abs=1e-4)  # it starts on the path's first vertex
    errors = []
    done = False
    while not done:
        _, _, term, trunc, info = env.step(np.array([150.0, 0.0], dtype=np.float32))  # straight on: drifts off
        errors.append(info["cross_track_error_mm"])
        # a polyline through the current waypoint is never farther than that waypoint
        assert info["cross_track_error_mm"] <= info["distance_error_mm"] + 1e-3
        done = term or trunc
    assert max(errors) > 1.0  # driving straight does not follow an A* path with turns
    ep = info["episode_cross_track_error_mm"]
    assert ep["mean"] == pytest.approx(float(np.mean(errors)), rel=1e-6)
    assert ep["max"] == pytest.approx(max(errors), rel=1e-6)


def test_point_follow_error_is_the_distance_to_the_moving_reference():
    env = PointFollowEnv(obs_mode="extended")
    env.reset(seed=5)
    for _ in range(30):
        _, _, term, trunc, info = env.step(np.zeros(2, dtype=np.float32))  # stand still, the leader drives off
        c = env.core
        ref, pose = c.leader.pose[0, :2], c.pose[0, 0, :2]
        assert info["distance_error_mm"] == pytest.approx(float(torch.hypot(*(ref - pose))), rel=1e-5)
        if term or trunc:
            break
    assert info["distance_error_mm"] > 50.0  # the reference moved away from the robot


def test_rms_line_error():
    e = torch.tensor([[3.0, -4.0, 0.0], [0.0, 0.0, 0.0]])
    assert rms_line_error(e).tolist() == pytest.approx([math.sqrt(25.0 / 3.0), 0.0])
    assert rms_line_error(torch.zeros(2, 0)).tolist() == [0.0, 0.0]


def test_formation_env_reports_rms_line_error_and_its_episode_rms():
    env = formation_v0.parallel_env(obs_mode="extended", max_cycles=40)
    env.reset(seed=7)
    squares = []
    while env.agents:
        actions = {a: np.array([60.0, 0.3], dtype=np.float32) for a in env.agents}
        _, _, _, _, infos = env.step(actions)
        info = infos["robot_0"]
        lines = info["formation_errors_mm"]
        assert info["rms_line_error_mm"] == pytest.approx(float(np.sqrt(np.mean(lines ** 2))), rel=1e-4)
        squares.append(info["rms_line_error_mm"] ** 2)
    assert info["episode_rms_line_error_mm"] == pytest.approx(math.sqrt(np.mean(squares)), rel=1e-5)
    assert info["episode_rms_line_error_mm"] > 1.0  # the start noise (10 mm per robot) already breaks the triangle


def test_cross_track_weight_subtracts_the_cross_track_error_from_the_reward():
    plain, weighted = (path_follow_core(1, max_steps=400, cross_track_weight=w) for w in (0.0, 0.5))
    for core in (plain, weighted):
        core.seed(11)
        core.reset()
    action = torch.tensor([[150.0, 0.6]])  # an arc: leaves the path
    for _ in range(5):
        r0, *_ = plain.step(action)
        r1, *_ = weighted.step(action)
    xte = float(weighted.cross_track_errors()[0])
    assert xte > 1.0
    assert float(r0[0] - r1[0]) == pytest.approx(0.5 * xte, rel=1e-5)


def test_command_change_cost_subtracts_the_change_of_each_robots_command():
    from mrt_envs.formation_v0 import build_formation_core

    plain, costly = (build_formation_core(2, 3, None, None, 50, "cpu", {"command_change_cost": c})[0] for c in (0.0, 0.5))
    for core in (plain, costly):
        core.seed(3)
        core.reset()
    high = plain.high
    commands = [torch.tensor([100.0, 0.4]), torch.tensor([60.0, -0.2]), torch.tensor([60.0, -0.2])]
    previous = torch.zeros(2)
    for cmd in commands:
        action = cmd.expand(2, 3, 2).clone()
        r0, *_ = plain.step(action)
        r1, *_ = costly.step(action)
        change = float(((cmd - previous).abs() / high).sum())
        assert (r0 - r1).flatten().tolist() == pytest.approx([0.5 * change] * 6, abs=1e-5)
        previous = cmd
    assert change == 0.0  # the same command twice costs nothing
    with pytest.raises(ValueError, match="command_change_cost"):
        build_formation_core(1, 3, None, None, 50, "cpu", {"command_change_cost": -1.0})


@pytest.mark.parametrize("task", ["path", "point"])
def test_heading_pid_baseline_solves_its_task(task):
    from mrt_envs.baselines import HeadingPID
    from mrt_envs.envs.factories import point_follow_core

    make = path_follow_core if task == "path" else point_follow_core
    core = make(16, obs_mode="extended", max_steps=400)
    core.seed(1)
    core.reset()
    pid = HeadingPID(robot=core.robot, task=task)
    done = torch.zeros(16, dtype=torch.bool)
    success = torch.zeros(16, dtype=torch.bool)
    for _ in range(400):
        obs = core.observation()
        action = pid(obs).reshape(*obs.shape[:-1], 2)
        _, term, trunc, succ = core.step(action)
        success |= succ & ~done
        done |= term | trunc
        if bool(done.all()):
            break
    assert int(success.sum()) >= 15
    with pytest.raises(ValueError, match="task"):
        HeadingPID(task="orbit")


def test_pure_pursuits_final_approach_reaches_the_goal_where_the_plain_rule_spins_by_it():
    """PathFollow + disturbance: the plain rule spins in place a few mm from the goal (its bearing
    swings round with the slip and noise) and runs out of time short of the 2 mm tolerance; the
    final approach (forward or backing up, no turn in place) finishes the same episodes."""
    from mrt_envs.baselines import PurePursuit

    def run(controller):
        core = path_follow_core(48, obs_mode="extended", max_steps=400, disturbance=True)
        core.seed(4)
        core.reset()
        done = torch.zeros(48, dtype=torch.bool)
        success = torch.zeros(48, dtype=torch.bool)
        for _ in range(400):
            _, term, trunc, succ = core.step(controller(core.observation()))
            success |= succ & ~done
            done |= term | trunc
        return int(success.sum())

    plain, final = run(PurePursuit()), run(PurePursuit(final_approach_mm=30.0))
    assert final >= 47 and final > plain, (plain, final)
    # off the last waypoint's 30 mm, and with 0 (the default), the plain rule's commands
    obs = torch.tensor([[20.0, 2.5, 0.0, 0.0, 0.0, 0.0, 1.0],  # on the last waypoint, 20 mm, goal behind
                        [20.0, 2.5, 0.0, 0.0, 0.0, 0.0, 0.0],  # not the last waypoint
                        [40.0, 2.5, 0.0, 0.0, 0.0, 0.0, 1.0]])  # the last, 40 mm off
    a, b = PurePursuit(final_approach_mm=30.0)(obs), PurePursuit()(obs)
    assert torch.equal(a[1:], b[1:]) and float(b[0, 0]) == 0.0 and float(a[0, 0]) < 0.0  # it backs up to it
    for bad in (dict(final_approach_mm=-1.0), dict(final_approach_mm=math.inf), dict(final_speed_share=0.0),
                dict(final_speed_share=1.5)):
        with pytest.raises(ValueError, match=next(iter(bad))):
            PurePursuit(**bad)


def _trackers_module():
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import trackers

    return trackers


@pytest.mark.parametrize("task", ["pathfollow", "pointfollow_dist", "formation"])
def test_tracker_benchmark_scores_the_classical_controllers_on_shared_episodes(task, tmp_path):
    trackers = _trackers_module()
    info, raw = trackers.run_task(task, episodes=6, seed=123, best_dir=tmp_path, bundles=False)  # no learned policy
    assert "learned" not in info["controllers"]
    best = info["controllers"][info["best_classical"]]
    assert best["success_rate"] >= 5 / 6
    kind = trackers.TASKS[task][0]
    for name, r in raw.items():
        f = info["controllers"][name]
        assert 0.0 <= f["err_mean_mm"] <= f["err_max_mean_mm"] <= f["err_max_worst_mm"]
        assert f["err_mean_mm"] < 20.0  # every classical controller tracks within a few mm on average
        # the episode mean is the mean (formation: RMS) of the per-step trace up to the episode's end
        tr = r["trace"]
        steps = np.isfinite(tr).sum(axis=0)
        assert steps.tolist() == r["steps"].astype(int).tolist()
        per_ep = np.sqrt(np.nanmean(tr ** 2, axis=0)) if kind == "formation" else np.nanmean(tr, axis=0)
        assert per_ep == pytest.approx(r["err_mean"], rel=1e-4)
    lines = trackers.section_lines({"machine": "m", "commit": "c", "load_before": 1.0, "load_after": 1.0,
                                    "episodes": 6, "seed": 123, "tasks": {task: info}})
    assert any(info["best_classical"] + " (best classical)" in line for line in lines)
    assert any("no learned policy" in line for line in lines)
    # each controller's row ends with its mean command change a step (dv / dw), as measured
    f = info["controllers"][info["best_classical"]]
    row = next(line for line in lines if line.startswith(f"| {info['best_classical']} (best classical)"))
    assert f["command_dv_mm_s"] > 0 and row.endswith(f"| {f['command_dv_mm_s']:.1f} / {f['command_dw_rad_s']:.3f} |")


@pytest.mark.parametrize("preset", ["pathfollow_best", "pathfollow_best_dist", "pointfollow_best",
                                    "pointfollow_best_dist", "formation_best", "pointfollow_residual_dist", "pointfollow_residual",
                                    "formation_residual", "formation_residual_preview",
                                    "formation_residual_smooth", "pointfollow_residual_dist_smooth",
                                    "pointfollow_residual_smooth", "pointfollow_residual_settle",
                                    "pointfollow_residual_dist_smooth_settle", "formation_residual_smooth_settle"])
def test_tracker_presets_fit_ten_minutes_and_name_their_variant(preset):
    from mrt_train.config import available_presets, load_config

    assert preset in available_presets()
    cfg = load_config(preset)
    assert cfg.experiment.name == preset
    # issue 10: each trains in <= 10 minutes (wall clock, or CPU seconds of the training process)
    budget = cfg.collector.max_seconds or cfg.collector.max_cpu_seconds
    assert 0 < budget <= 600
    assert cfg.experiment.torch_threads == 1
    assert bool(cfg.env.kwargs.get("disturbance", False)) == ("_dist" in preset)
    assert cfg.env.kwargs.obs_mode == "extended"
    kw = cfg.env.kwargs
    assert len(cfg.env.obs_scale) == 7 + 2 * int(kw.get("preview_steps", 0)) + 2 * bool(kw.get("last_command", False))


def test_a_role_without_a_local_checkpoint_is_served_by_its_bundle(tmp_path, monkeypatch):
    from mrt_deploy import bundled

    trackers = _trackers_module()
    assert bundled.is_bundled("path_follower")
    follower, info = trackers.load_learned(tmp_path, "path_follower")
    assert info["checkpoint"] == str(bundled.policy_path("path_follower").relative_to(trackers.ROOT))
    assert info["config"] == "pathfollow_best"
    assert trackers.load_learned(tmp_path, "path_follower", bundles=False) is None
    monkeypatch.setattr(bundled, "BUNDLE_DIR", tmp_path / "nothing_shipped")
    assert trackers.load_learned(tmp_path, "path_follower") is None
    core = trackers.build_core("path", False, 2, 400)
    assert follower(core.observation()).shape == (2, 2)


def test_install_serves_a_role_with_a_checkpoint_and_says_where_it_came_from(tmp_path, capsys):
    import json

    from mrt_deploy.bundled import policy_path

    trackers = _trackers_module()
    src = policy_path("formation")
    assert trackers.main(["--install", f"formation={src}", "--best-dir", str(tmp_path)]) == 0
    assert (tmp_path / "formation" / "best.torchrl").read_bytes() == src.read_bytes()
    prov = json.loads((tmp_path / "formation" / "provenance.json").read_text())
    assert prov["role"] == "formation" and prov["installed_from"] == str(src) and prov["config"]
    with pytest.raises(SystemExit) as e:
        trackers.main(["--install", "nobody=x", "--best-dir", str(tmp_path)])
    assert e.value.code == 2
    with pytest.raises(SystemExit, match="no such checkpoint"):
        trackers.main(["--install", f"formation={tmp_path / 'missing.torchrl'}", "--best-dir", str(tmp_path)])


def test_a_training_seed_is_scored_on_the_test_episodes_and_tabled(tmp_path, monkeypatch):
    from mrt_deploy.bundled import policy_path

    trackers = _trackers_module()
    monkeypatch.setattr(trackers, "SEEDS_DIR", tmp_path)
    ckpt = policy_path("path_follower")  # trained with experiment.seed=0
    row = trackers.test_seed("pathfollow", 0, ckpt, episodes=4, test_seed=123)
    assert (tmp_path / "pathfollow_pathfollow_best_seed0.json").is_file() and row["episodes"] == 4
    info, _ = trackers.run_task("pathfollow", episodes=4, seed=123, best_dir=tmp_path / "none")
    assert row["err_mean_mm"] == pytest.approx(info["controllers"]["learned"]["err_mean_mm"])  # the table's own row
    dump = __import__("json").dumps
    again = dict(row, seed=1, err_mean_mm=row["err_mean_mm"] + 1.0)
    (tmp_path / "pathfollow_pathfollow_best_seed1.json").write_text(dump(again))
    # another preset's seed 0 and another task's row: neither joins this preset's mean
    (tmp_path / "pathfollow_older_seed0.json").write_text(dump(dict(row, config="older", err_mean_mm=50.0)))
    (tmp_path / "pathfollow_dist_pathfollow_best_seed0.json").write_text(dump(dict(row, task="pathfollow_dist")))
    lines = trackers.seed_lines("pathfollow", 123, 4)
    mean = [line for line in lines if line.startswith("| mean")]
    assert len(mean) == 1 and f"{row['err_mean_mm'] + 0.5:.2f} [" in mean[0] and "pathfollow_best" in mean[0]
    rows = [line for line in lines if line.startswith("| 0 |") or line.startswith("| 1 |")]
    assert [r.split(" | ")[1] for r in rows] == ["pathfollow_best", "pathfollow_best", "older"]  # the role's first
    assert lines[-1] == trackers.SEED_NOTES["pathfollow"]  # the task's note under its table
    assert trackers.seed_lines("pathfollow", 999, 4) == []  # other test episodes: not this table's
    with pytest.raises(SystemExit, match="not 3"):
        trackers.test_seed("pathfollow", 3, ckpt, episodes=4, test_seed=123)


def test_a_renamed_run_is_its_preset_only_if_its_settings_are():
    from omegaconf import OmegaConf

    from mrt_train.config import load_config

    trackers = _trackers_module()
    cfg = OmegaConf.to_container(load_config("pointfollow_residual", ["experiment.name=my_run",
                                                                      "collector.max_cpu_seconds=60"]), resolve=True)
    assert trackers.checkpoint_preset(cfg, "pointfollow_residual") == "pointfollow_residual"
    assert trackers.checkpoint_preset(cfg, "pointfollow_best") == "pointfollow_residual"  # found among the others
    cfg["env"]["residual_scale"] = 0.5
    assert trackers.checkpoint_preset(cfg, "pointfollow_residual") is None
    cfg["experiment"]["name"] = "pointfollow_best"  # a preset's own name is taken at its word
    assert trackers.checkpoint_preset(cfg, "pointfollow_residual") == "pointfollow_best"
    # a preset's run with an override that another preset adds is that preset's run
    caps = OmegaConf.to_container(load_config("pointfollow_residual_dist", ["loss.smooth_temporal=0.1"]), resolve=True)
    assert caps["experiment"]["name"] == "pointfollow_residual_dist"
    assert trackers.checkpoint_preset(caps, "pointfollow_residual_dist") == "pointfollow_residual_dist_smooth"
    assert trackers.checkpoint_preset(caps, "pointfollow_residual") == "pointfollow_residual_dist_smooth"
    # and a variant's label is that preset with nothing changed, not its base preset with overrides
    assert trackers.variant_label(caps, "pointfollow_residual_dist") == ("pointfollow_residual_dist_smooth", [])
    hold = OmegaConf.to_container(load_config("pointfollow_residual", ["env.kwargs.hold_steps=100"]), resolve=True)
    assert trackers.variant_label(hold, "pointfollow_residual") == ("pointfollow_residual",
                                                                    ["env.kwargs.hold_steps=100"])


def test_a_variant_is_labelled_by_its_own_config_and_scored_beside_the_classical_controllers(tmp_path, monkeypatch):
    import copy
    import json

    from mrt_deploy.bundled import policy_path
    from mrt_train.checkpointing import read_metadata

    trackers = _trackers_module()
    src = policy_path("formation")
    config = read_metadata(src)["config"]
    # the bundle's settings are the settle preset's, whatever preset the caller names
    assert trackers.variant_label(config, "formation_residual_smooth") == ("formation_residual_smooth_settle", [])
    changed = copy.deepcopy(config)
    changed["env"]["residual_scale"] = 0.25
    changed["experiment"]["name"] = "renamed_run"  # no preset: labelled against the role's preset
    assert trackers.variant_label(changed, "formation_residual_smooth_settle") == (
        "formation_residual_smooth_settle", ["env.residual_scale=0.25"])

    monkeypatch.setattr(trackers, "VARIANTS_DIR", tmp_path)
    row = trackers.score_variant("formation", src, episodes=3, seed=10000)
    saved = list(tmp_path.glob("formation_seed10000_*.json"))
    assert len(saved) == 1 and json.loads(saved[0].read_text())["learned"] == row["learned"]
    again = trackers.score_variant("formation", src, episodes=3, seed=10000)  # the same file: rescored in place
    assert again["learned"] == row["learned"] and list(tmp_path.glob("formation_seed10000_*.json")) == saved
    other = {**json.loads(saved[0].read_text()), "checkpoint_sha256": "0" * 64}  # another run of these settings
    saved[0].write_text(json.dumps(other))
    with pytest.raises(SystemExit, match="holds the scores of another checkpoint"):
        trackers.score_variant("formation", src, episodes=3, seed=10000)
    assert json.loads(saved[0].read_text()) == other  # nothing lost
    trackers.score_variant("formation", src, episodes=3, seed=10000, record=False)  # printed only: allowed
    saved[0].write_text(json.dumps(row))
    assert set(row["classical"]) == {"Kanayama", "HeadingPID"}
    assert row["learned"]["episodes"] == 3 and row["learned"]["err_mean_mm"] > 0
    lines = trackers.variant_lines("formation")
    assert any(line.startswith("| `formation_residual_smooth_settle` | 0 | ") and " [" in line for line in lines)
    assert any(line.startswith("| Kanayama |") for line in lines)
    with pytest.raises(SystemExit, match="no such checkpoint"):
        trackers.score_variant("formation", tmp_path / "missing.torchrl", episodes=3, seed=10000)
    with pytest.raises(SystemExit, match="path follower needs"):  # the formation's file for a path task
        trackers.score_variant("pathfollow", src, episodes=3, seed=10000)


def test_a_run_of_the_preset_at_another_budget_is_a_variant_not_the_preset():
    from omegaconf import OmegaConf

    from mrt_train.config import load_config

    trackers = _trackers_module()
    preset = "formation_residual_smooth_settle"
    same = OmegaConf.to_container(load_config(preset, ["experiment.seed=3"]), resolve=True)
    assert trackers.variant_label(same, preset, trackers.VARIANT_SECTIONS) == (preset, [])
    twice = OmegaConf.to_container(load_config(preset, ["collector.max_cpu_seconds=1140"]), resolve=True)
    assert trackers.variant_label(twice, preset) == (preset, [])  # the settings alone: the preset's
    assert trackers.variant_label(twice, preset, trackers.VARIANT_SECTIONS) == (
        preset, ["collector.max_cpu_seconds=1140.0"])


def test_rollout_measures_how_much_the_command_changes_per_step():
    trackers = _trackers_module()
    core = trackers.build_core("point", False, 3, 20)
    core.seed(5)
    core.reset()
    constant = trackers.rollout(core, lambda obs: torch.tensor([80.0, 0.1]).expand(*obs.shape[:-1], 2), "point", 20)
    # only the first step changes the command (from the (0, 0) of the reset)
    assert constant["dv_mean"] == pytest.approx(80.0 / constant["steps"], rel=1e-5)
    assert constant["dw_mean"] == pytest.approx(0.1 / constant["steps"], rel=1e-4)
    core.seed(5)
    core.reset()
    flip = iter(range(1000))
    chatter = trackers.rollout(core, lambda obs: torch.tensor([80.0 if next(flip) % 2 else 40.0, 0.0]).expand(
        *obs.shape[:-1], 2), "point", 20)
    assert trackers.summarize(chatter)["command_dv_mm_s"] > 35.0  # 40 mm/s every step after the first


def test_a_variant_scored_with_several_seeds_gets_a_mean_row():
    trackers = _trackers_module()

    def row(seed, err, overrides=()):
        return {"preset": "p", "overrides": list(overrides), "training_seed": seed,
                "learned": {"err_mean_mm": err, "err_max_mean_mm": 10 * err, "success_rate": 1.0,
                            "command_dv_mm_s": 2 * err, "command_dw_rad_s": 0.1, "err_mean_ci": [0.0, 1.0]}}

    def what(r):
        return r["preset"] + "+".join(r["overrides"])

    def change(f):
        return f"{f['command_dv_mm_s']:.1f}"

    group = [row(0, 4.0), row(1, 5.0), row(0, 3.0, ["x=1"])]  # "x=1": one seed, no mean row
    assert trackers.variant_means(group, what, change) == ["| p, mean of seeds 0, 1 | | 4.50 | 45.0 | 100 % | 9.0 | |"]


def test_tables_without_saved_results_is_refused(tmp_path, monkeypatch, capsys):
    trackers = _trackers_module()
    monkeypatch.setattr(trackers, "HERE", tmp_path)
    with pytest.raises(SystemExit):
        trackers.main(["--tables"])
    assert "--tables: no saved results in" in capsys.readouterr().err
