"""The bundled policies (mrt_deploy/bundled/): every shipped one loads through the safe loader and
solves its seeded check episodes; the bundle builder (python -m mrt_deploy.bundle) on tiny real
checkpoints, its refusals, and `mrt demo` with bundles (defaults, comparison run, planner fallbacks)."""

from __future__ import annotations

import json

import pytest
import torch
from omegaconf import OmegaConf

import mrt_deploy.bundled as bundled
from mrt_deploy import bundle, demo
from mrt_deploy.policies import LearnedGridPlanner, Policies, TrainedFollower, make_policy
from mrt_train.config import from_dict, load_config
from mrt_train.evaluate import evaluate_checkpoint

from _tiny_runs import tiny_run, train_tiny

SHIPPED_DIR = bundled.BUNDLE_DIR


# ----------------------------------------------------------------------------- what ships


@pytest.mark.parametrize("name", list(bundled.BUNDLES))
def test_shipped_bundle_loads_safely_and_solves_its_check_episodes(name):
    if not bundled.is_bundled(name, SHIPPED_DIR):
        pytest.skip(f"{name}: not bundled (nothing shipped for it in mrt_deploy/bundled/; mrt demo gives its role the "
                    "next bundle of mrt_deploy.bundled.PREFERENCE, else the classical controller, and says so)")
    b = bundled.BUNDLES[name]
    path = bundled.policy_path(name, SHIPPED_DIR)
    prov = bundled.read_provenance(name, SHIPPED_DIR)
    assert prov["sha256"] == bundled.sha256(path) and prov["role"] == b.role and prov["env_id"] == b.env_id
    for key in ("config", "seed", "commit", "retrain", "evaluation", "check", "signature"):
        assert prov[key] not in (None, "", {}), key
    assert prov["config"]["env"]["id"] == b.env_id
    held_out = prov["evaluation"]
    assert held_out["episodes"] >= 100 and held_out["success_rate"] >= 0.9
    assert path.stat().st_size < 8 * 1024**2  # a few MB in all
    # the deploy loader, as --planner / --path-follower / --point-follower bundled:NAME
    policy = make_policy(b.role, f"bundled:{name}")
    assert isinstance(policy, LearnedGridPlanner if b.role == "planner" else TrainedFollower)
    # the trainer's deterministic evaluation on the check episodes: all solved, as when bundled
    check = prov["check"]
    figures = evaluate_checkpoint(path, episodes=check["episodes"], seed=check["seed"], num_envs=check["num_envs"])
    assert figures["success_rate"] == 1.0
    # the same figure as when it was bundled, up to float32 rounding: another CPU (an AMD EPYC beside the
    # Intel Xeon that bundled it) rounds the policy's matmuls differently, and 600 closed-loop steps of the
    # formation carry that to 8.5e-5 of the return (-195.742 against -195.726, measured); a policy that
    # is not the bundled one is off by far more
    assert figures["reward_mean"] == pytest.approx(check["reward_mean"], rel=1e-3, abs=1e-3)


# the shipped point followers on a stopped reference (benchmarks/settling.py): the mission's delivery.
# (kind, disturbance, the share that must settle, the largest mean final error [mm]); under the
# disturbance (2 mm camera noise, wheel gains and biases) Kanayama settles in 91 % of the test
# episodes, the bundles before the settle presets in 8-40 %
SETTLE_CHECK = {"point_follower": ("point", False, 0.95, 3.0), "point_follower_dist": ("point", True, 0.8, 6.0),
                "formation": ("formation", False, 0.95, 3.0)}


@pytest.mark.parametrize("name", list(SETTLE_CHECK))
def test_shipped_point_followers_settle_on_a_stopped_reference(name):
    """Each robot starts within 40 mm of its stopped reference with any heading; after 30 s it must
    have been within the mission's 10 mm tolerance for the last 10 s (the delivery's "settled")."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from settling import settle_rollout

    if not bundled.is_bundled(name, SHIPPED_DIR):
        pytest.skip(f"{name}: not bundled")
    kind, disturbance, share, final_mm = SETTLE_CHECK[name]
    policy = make_policy("point_follower", f"bundled:{name}")
    r = settle_rollout(kind, disturbance, policy, 32, seed=0, seconds=30.0)
    assert r["settled"].mean() >= share, (r["settled"].mean(), r["final"].round(1))
    assert float(r["final"].mean()) < final_mm, r["final"].round(1)


def test_bundled_spec_picks_the_role_bundle_for_the_disturbance(tmp_path):
    assert bundled.bundle_for("planner", True, tmp_path) == "planner"
    assert bundled.bundle_for("path_follower", folder=tmp_path) == "path_follower"
    assert bundled.bundle_for("path_follower", True, tmp_path) == "path_follower_dist"
    assert bundled.bundle_for("point_follower", disturbance=True, folder=tmp_path) == "point_follower_dist"
    assert bundled.bundle_for("point_follower", folder=tmp_path) == "formation"  # none shipped: the first choice
    for suffix in (".torchrl", ".json"):
        (tmp_path / f"point_follower{suffix}").write_text("")
    assert bundled.bundle_for("point_follower", folder=tmp_path) == "point_follower"  # the one shipped
    assert bundled.bundle_for("point_follower", True, tmp_path) == "point_follower_dist"  # only one trained with it
    assert {b.role for b in bundled.BUNDLES.values()} == {"planner", "path_follower", "point_follower"}
    assert set(bundled.BUNDLES) == {n for names in bundled.PREFERENCE.values() for n in names}


def test_make_demo_default_runs_the_shipped_bundles_beside_the_classical_controllers(tmp_path, capsys):
    if not bundled.available(SHIPPED_DIR):
        pytest.skip("no policy is bundled (the demo then runs the classical controllers: tests/test_demo.py)")
    out = tmp_path / "demo"
    rc = demo.main(["demo", "--seed", "0", "--out", str(out), "--quiet", "--no-video"])
    printed = capsys.readouterr().out
    metrics = json.loads((out / "metrics.json").read_text())
    for name in bundled.available(SHIPPED_DIR):
        role = bundled.BUNDLES[name].role
        if bundled.bundle_for(role, folder=SHIPPED_DIR) == name:
            assert metrics["policies"][role] == f"bundled:{name}" and f"bundled:{name}" in printed
    assert metrics["classical"]["success"], metrics["classical"]["failure"]
    assert set(metrics["comparison"]["success"]) == {"learned", "classical"}
    assert (out / "comparison.png").stat().st_size > 0 and (out / "classical" / "phases.png").is_file()
    assert rc == 0 and metrics["success"], metrics["failure"]


def test_the_shipped_disturbed_followers_hold_the_formation_round_a_sharp_corner():
    """Mission seed 224 with the disturbance: the group path turns by ~115 degrees two cells after
    the loading point. With the core's leader (1.5 rad/s) robot 0's reference swung round at up to
    180 mm/s and the bundled disturbed point follower fell 172 mm behind (the abort is 170 mm);
    the mission's leader (`mrt_envs.mission.mission_leader`) turns slowly enough."""
    from mrt_envs.mission import run_mission

    if not bundled.available(SHIPPED_DIR):
        pytest.skip("no policy is bundled")
    roles = dict(planner=make_policy("planner", "bundled", planner_fallback="astar"),
                 path_follower=make_policy("path_follower", "bundled", disturbance=True),
                 point_follower=make_policy("point_follower", "bundled", disturbance=True))
    r = run_mission(224, disturbance=True, **roles)
    assert r.success, r.failure


def test_the_shipped_path_follower_keeps_a_body_radius_off_the_walls_in_the_mission():
    """Mission seeds 21, 29, 283: a robot starting 75 mm off an edge, facing away from its path.
    The bundled path follower reversed to turn round, to 0.3 / 0.5 / 1.7 mm of the edge (half
    the car over it); the mission's clearance rule (`mrt_envs.mission.follow.keep_clear`, on the
    arena's edges) slows it to a body radius."""
    from mrt_envs.mission import run_mission

    if not bundled.available(SHIPPED_DIR):
        pytest.skip("no policy is bundled")
    roles = dict(planner=make_policy("planner", "bundled", planner_fallback="astar"),
                 path_follower=make_policy("path_follower", "bundled"), point_follower=make_policy("point_follower", "bundled"))
    for seed in (21, 29, 283):
        r = run_mission(seed, **roles)
        safety = r.safety()
        assert r.success, (seed, r.failure)
        assert safety["min_wall_distance_mm"] >= r.robot_radius_mm and safety["wall_contact_steps"] == 0, (seed, safety)


def test_the_shipped_path_follower_keeps_a_body_radius_off_the_obstacles_in_the_mission():
    """Mission seed 41: a robot starting 75 mm off an obstacle reversed to 0.3 mm of it with the
    bundled path follower; the clearance rule on the obstacles too holds it a body radius off.
    Seed 401 (its scenario since the group grid's wider border): the rule inside the radius."""
    from mrt_envs.mission import run_mission, sample_scenario
    from mrt_envs.mission.follow import rect_distance

    if not bundled.available(SHIPPED_DIR):
        pytest.skip("no policy is bundled")
    roles = dict(planner=make_policy("planner", "bundled", planner_fallback="astar"),
                 path_follower=make_policy("path_follower", "bundled"), point_follower=make_policy("point_follower", "bundled"))
    scenario = sample_scenario(41)
    r = run_mission(41, scenario=scenario, **roles)
    assert r.success, r.failure
    closest = float(rect_distance(r.poses[:, :, :2], scenario.arena.obstacle_rects_mm()).min())
    assert closest >= r.robot_radius_mm, closest
    safety = r.safety()  # what `mrt demo`'s metrics JSON reports of it
    assert safety["min_obstacle_distance_mm"] == round(closest, 1) and safety["obstacle_contact_steps"] == 0, safety
    # mission seed 401: a reversing turn's arc left robot 0 49.97 mm off an obstacle, inside the
    # radius, where the rule let it go (placed there, it thought) and it reversed into the obstacle
    # (centre 0.0 mm off); inside the radius it now comes no closer (the arc: 49.35 mm). Its
    # paths as found: the planner played greedily (the bundle named no decoding then)
    greedy = make_policy("planner", "bundled", planner_fallback="astar")
    assert greedy.set_decoding("greedy") == "greedy"
    r = run_mission(401, **{**roles, "planner": greedy})
    assert r.success, r.failure
    assert r.safety()["min_obstacle_distance_mm"] >= r.robot_radius_mm - 1.0, r.safety()


def test_a_shipped_path_follower_the_clearance_rule_holds_turns_along_the_obstacle_and_goes_on():
    """Mission seed 315's scenario as session 24 drew it (the group grid's wall border widened):
    robot 1 drove to 50.2 mm of an obstacle's face, heading 16 deg into it; the clearance rule
    cut its speed to 0, the bundled follower's deterministic action (v > 0, w ~ 0) did not change
    since its state did not, and it stood 1,400 steps until phase 2's time limit. Held 1 s, it now
    turns along the face (`mrt_envs.mission.follow.clear_turn`; twice here: held again at the
    corner) and the mission goes on."""
    from mrt_envs.mission import MissionConfig, MissionMap, run_mission
    from mrt_envs.mission.scenario import MissionScenario

    if not bundled.available(SHIPPED_DIR):
        pytest.skip("no policy is bundled")
    roles = dict(planner=make_policy("planner", "bundled", planner_fallback="astar"),
                 path_follower=make_policy("path_follower", "bundled"), point_follower=make_policy("point_follower", "bundled"))
    rects = torch.tensor([[1, 11, 4, 2], [9, 7, 2, 4], [8, 20, 4, 3]])  # row, col, height, width [cells]
    starts = torch.tensor([[925.0, 275.0, 0.52639], [925.0, 575.0, -1.0307], [1075.0, 1025.0, -2.0518]])
    scenario = MissionScenario(MissionMap.from_obstacles(rects), (1625.0, 625.0), (425.0, 775.0), starts)
    r = run_mission(315, scenario=scenario, **roles)
    assert r.success, r.failure
    turned = [e for e in r.events if "turning along it" in e.message]
    assert 1 <= len(turned) <= 3 and all(e.message.startswith("robot 1 ") and e.phase == "FOLLOW_TO_LOADING" for e in turned), r.events
    assert r.safety()["min_obstacle_distance_mm"] >= r.robot_radius_mm - 1.0, r.safety()  # a turn's arc: 49.3 mm
    # without the turn (held "for ever" before it), the robot stands until the time limit
    stuck = run_mission(315, scenario=scenario, config=MissionConfig(clear_turn_after_s=1e9), **roles)
    assert not stuck.success and "robot 1" in stuck.failure and "150 s" in stuck.failure, stuck.failure


# ----------------------------------------------------------------------------- the builder, on tiny checkpoints

TINY = {  # a few hundred frames each: real checkpoints, not trained to solve anything
    "planner": tiny_run("planner"),
    "path_follower": tiny_run("path_follower"),
    "point_follower_dist": tiny_run("point_follower", "env.kwargs.disturbance=true"),
}
FAST = ["--episodes", "1", "--check-episodes", "1", "--missions", "0", "--min-success", "0", "--no-progress"]
ANY_MISSIONS = ["--min-mission-success", "0"]  # a tiny follower need not finish a mission


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return train_tiny(TINY, tmp_path_factory.mktemp("tiny"))


@pytest.fixture(scope="module")
def tiny_bundles(tiny, tmp_path_factory):
    """A bundle folder with the tiny planner and path follower (built with --min-success 0)."""
    folder = tmp_path_factory.mktemp("bundled")
    assert bundle.main(["--role", "planner", "--checkpoint", str(tiny["planner"]), "--out", str(folder), *FAST]) == 0
    assert bundle.main(["--role", "path_follower", "--checkpoint", str(tiny["path_follower"]), "--out", str(folder),
                        *FAST, "--missions", "1", *ANY_MISSIONS]) == 0
    # its mission ran beside the planner bundled before it, as mrt demo would run them
    others = bundled.read_provenance("path_follower", folder)["missions"]["others"]
    assert others == {"planner": "bundled:planner", "point_follower": "kanayama"}
    return folder


def test_bundle_writes_the_policy_and_its_provenance(tiny, tmp_path, capsys):
    out = tmp_path / "b"
    argv = ["--role", "path_follower", "--checkpoint", str(tiny["path_follower"]), "--out", str(out),
            "--episodes", "2", "--check-episodes", "1", "--missions", "1", "--min-success", "0", "--no-progress",
            *ANY_MISSIONS]
    assert bundle.main(argv) == 0
    assert "bundled path_follower" in capsys.readouterr().out
    prov = bundled.read_provenance("path_follower", out)
    assert bundled.policy_path("path_follower", out).read_bytes() == tiny["path_follower"].read_bytes()
    assert prov["sha256"] == bundled.sha256(tiny["path_follower"]) and prov["source"] == str(tiny["path_follower"])
    assert prov["seed"] == 0 and prov["commit"] and prov["config"]["experiment"]["name"] == "pathfollow_fast"
    assert prov["evaluation"]["episodes"] == 2 and prov["evaluation"]["seed"] == bundle.HELD_OUT_OFFSET
    assert prov["check"]["seed"] == bundle.CHECK_SEED and len(prov["missions"]["per_seed"]) == 1
    assert prov["missions"]["others"] == {"planner": "astar", "point_follower": "kanayama"}  # nothing else in out
    # the retrain command is the preset plus overrides that give back the checkpoint's config exactly
    assert prov["retrain"] == " ".join(["mrt-train", "experiment=pathfollow_fast", *prov["retrain_overrides"]])
    again = OmegaConf.to_container(load_config("pathfollow_fast", prov["retrain_overrides"]), resolve=True)
    assert again == OmegaConf.to_container(from_dict(prov["config"]), resolve=True)
    assert bundle.main(["--list", "--out", str(out)]) == 0
    listing = capsys.readouterr().out
    assert "path_follower " in listing and "planner " in listing and "not bundled" in listing


@pytest.mark.parametrize("name, source, extra, fragment", [
    ("path_follower", "path_follower", ["--min-success", "0.9"], "under --min-success 0.9; not bundled"),
    ("path_follower", "path_follower", ["--min-success", "0", "--missions", "1"],
     "0/1 missions succeeded beside {'planner': 'astar', 'point_follower': 'kanayama'}, under --min-mission-success 1.0: seed 0"),
    ("path_follower", "planner", [], "trained on mrt_envs/GridPath-v0; bundle path_follower holds a mrt_envs/PathFollow-v0"),
    ("point_follower", "point_follower_dist", [], "trained with the disturbance on; bundle point_follower holds one"),
    ("planner", None, [], "no such file"),
    ("path_follower", "path_follower", ["--decoding", "mirrored"], "only a planner's Q-values are decoded"),
    ("planner", "planner", ["--decoding", "sideways"], "--decoding 'sideways': use one of greedy, loop_free"),
])
def test_bundle_refuses_with_one_line_and_writes_nothing(name, source, extra, fragment, tiny, tmp_path, capsys):
    out = tmp_path / "b"
    ckpt = tiny[source] if source else tmp_path / "missing.torchrl"
    argv = ["--role", name, "--checkpoint", str(ckpt), "--out", str(out), "--episodes", "1", "--check-episodes", "1",
            "--missions", "0", "--no-progress", *extra]
    assert bundle.main(argv) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mrt_deploy.bundle: error: ") and fragment in lines[0], lines
    assert not out.exists()


def test_demo_with_a_bundled_planner_reports_every_astar_fallback(tiny_bundles, monkeypatch, tmp_path, capsys):
    """Every rollout of the bundled planner fails (stubbed), so A* plans every query: the run must say
    so query by query, and plan exactly what the classical run plans."""
    from mrt_train.decoding import LoopFreeQ

    monkeypatch.setattr(bundled, "BUNDLE_DIR", tiny_bundles)
    decoded = []  # per rollout: was the policy decoded loop-free (--planner-decoding loop_free)?

    def failing_rollout(self, core, policy, start, limit):
        decoded.append(isinstance(policy.policy, LoopFreeQ))
        return None, "stub failure"

    monkeypatch.setattr(LearnedGridPlanner, "_rollout", failing_rollout)
    out = tmp_path / "d"
    rc = demo.main(["demo", "--seed", "3", "--out", str(out), "--quiet", "--no-video", "--path-follower", "purepursuit",
                    "--planner-decoding", "loop_free"])
    printed = capsys.readouterr().out
    metrics = json.loads((out / "metrics.json").read_text())
    assert rc == 0 and metrics["success"], metrics["failure"]
    assert metrics["policies"]["planner"] == "bundled:planner" and metrics["policies"]["planner_fallback"] == "astar"
    assert metrics["policies"]["planner_decoding"] == "loop_free" and decoded and all(decoded)
    assert metrics["policies"]["path_follower"] == "purepursuit" and metrics["policies"]["point_follower"] == "kanayama"
    assert metrics["policies"]["not_bundled"] == [
        "no bundled formation or point_follower policy is shipped: the point follower is kanayama (classical)"]
    pl = metrics["planner"]
    assert pl["learned"] and pl["queries"] >= 5 and pl["astar_fallbacks"] == pl["queries"] == len(pl["fallback_events"])
    assert all("stub failure" in e["message"] and "A* instead" in e["message"] for e in pl["fallback_events"])
    assert {e["phase"] for e in pl["fallback_events"]} >= {"PLAN_TO_LOADING", "PLAN_GROUP"}
    assert f"{pl['queries']} queries, {pl['queries']} planned by A* instead" in printed
    assert printed.count("stub failure") == pl["queries"]
    comparison = metrics["comparison"]
    for row in ("success", "planned robot paths [mm]", "group path [mm]", "mission time [s]"):
        assert comparison[row]["learned"] == comparison[row]["classical"], row
    assert (out / "comparison.png").stat().st_size > 0 and (out / "classical" / "formation_errors.png").is_file()


def test_demo_runs_bundled_followers_and_the_planner_fallback_none_fails_the_run(tiny_bundles, monkeypatch, tmp_path,
                                                                               capsys):
    monkeypatch.setattr(bundled, "BUNDLE_DIR", tiny_bundles)
    out = tmp_path / "d"
    rc = demo.main(["demo", "--seed", "3", "--out", str(out), "--quiet", "--no-video", "--planner", "astar"])
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["policies"]["path_follower"] == "bundled:path_follower"
    assert rc == (0 if metrics["success"] else 1)  # a barely trained follower need not finish
    assert metrics["classical"]["success"] and metrics["comparison"]["success"]["classical"] is True
    capsys.readouterr()
    monkeypatch.setattr(LearnedGridPlanner, "_rollout", lambda self, core, policy, start, limit: (None, "stub failure"))
    rc = demo.main(["demo", "--seed", "3", "--out", str(tmp_path / "n"), "--quiet", "--no-video",
                    "--planner-fallback", "none", "--path-follower", "purepursuit"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1 and err[-1].startswith("mrt demo: mission failed: learned planner") and "stub failure" in err[-1]


def test_a_changed_bundle_file_is_refused(tiny_bundles, monkeypatch, tmp_path, capsys):
    folder = tmp_path / "bundled"
    folder.mkdir()
    for suffix in (".torchrl", ".json"):
        (folder / f"path_follower{suffix}").write_bytes((tiny_bundles / f"path_follower{suffix}").read_bytes())
    data = bytearray((folder / "path_follower.torchrl").read_bytes())
    data[-40] ^= 0xFF
    (folder / "path_follower.torchrl").write_bytes(bytes(data))
    monkeypatch.setattr(bundled, "BUNDLE_DIR", folder)
    assert demo.main(["demo", "--seed", "3", "--out", str(tmp_path / "d"), "--quiet", "--no-video"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "SHA-256 differs" in lines[0] and "python -m mrt_deploy.bundle" in lines[0]
    spec = Policies.from_specs(planner="astar", path_follower="purepursuit").specs
    assert spec["path_follower"] == "purepursuit"


def test_mrt_deploy_sim_takes_the_same_bundled_specs(tiny_bundles, monkeypatch, tmp_path, capsys):
    from mrt_deploy import cli
    from mrt_deploy.runlog import read_log

    monkeypatch.setattr(bundled, "BUNDLE_DIR", tiny_bundles)
    sim = ["sim", "--short", "--camera-width", "960", "--top-view-px-per-mm", "0.5", "--no-video"]
    rc = cli.main([*sim, "--max-steps", "5", "--planner", "bundled", "--planner-fallback", "astar",
                   "--path-follower", "bundled", "--out", str(tmp_path / "s")])
    assert rc in (0, 1), capsys.readouterr().err
    header = read_log(tmp_path / "s" / "run.jsonl").header["policies"]
    assert header["planner"] == "bundled:planner" and header["path_follower"] == "bundled:path_follower"
    assert header["planner_fallback"] == "astar"
    capsys.readouterr()
    # with the disturbance, `bundled` means the follower trained with it, which this folder lacks
    assert cli.main([*sim, "--disturbance", "--path-follower", "bundled", "--out", str(tmp_path / "d")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no path_follower_dist policy is bundled" in err[0]
    assert not (tmp_path / "d" / "run.jsonl").exists()


def test_a_planner_bundle_names_the_decoding_the_mission_plays_by_default(tiny, tmp_path, monkeypatch):
    from mrt_deploy import policies

    out = tmp_path / "b"
    assert bundle.main(["--role", "planner", "--checkpoint", str(tiny["planner"]), "--out", str(out), *FAST,
                        "--decoding", "loop_free"]) == 0
    prov = bundled.read_provenance("planner", out)
    assert prov["decoding"] == "loop_free" and prov["bundle_command"].endswith("--decoding loop_free")
    assert policies.bundled_decoding("bundled:planner", out) == "loop_free"
    assert policies.bundled_decoding("checkpoint:x.torchrl", out) == "greedy"
    monkeypatch.setattr(bundled, "BUNDLE_DIR", out)  # the package's bundle folder, for the mission's loader
    made = Policies.from_specs(planner="bundled", path_follower="purepursuit")
    assert made.specs["planner_decoding"] == "loop_free" and made.planner.decoding == "loop_free"
    told = Policies.from_specs(planner="bundled", path_follower="purepursuit", planner_decoding="greedy")
    assert told.specs["planner_decoding"] == "greedy"  # --planner-decoding wins over the bundle's
    assert bundle.main(["--role", "planner", "--checkpoint", str(tiny["planner"]), "--out", str(out), *FAST]) == 0
    assert "decoding" not in bundled.read_provenance("planner", out)
    assert policies.bundled_decoding("bundled:planner", out) == "greedy"


def test_the_shipped_planner_solves_validation_maps_as_the_mission_plays_it():
    """The shipped planner, decoded as its bundle says the mission plays it, on 100 of the
    validation maps (the thesis task: 24 x 40, 3 obstacles, start-goal >= 32 cells; seed 600000,
    where its decoding was chosen): every map solved, the mean return within 0.5 of A*'s."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from planner import THESIS_TASK, VALIDATION_SEED, evaluate_on, load_policy

    if not bundled.is_bundled("planner", SHIPPED_DIR):
        pytest.skip("planner: not bundled")
    prov = bundled.read_provenance("planner", SHIPPED_DIR)
    cfg, policy, _ = load_policy(bundled.policy_path("planner", SHIPPED_DIR))
    f = evaluate_on(policy, cfg, dict(THESIS_TASK), VALIDATION_SEED, 100, decoding=prov.get("decoding", "greedy"))
    assert f["episodes"] == 100 and f["failures"] == 0, f
    assert f["optimality_gap"] <= 0.5, f
