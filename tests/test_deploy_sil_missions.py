"""The SIL twin on seeded missions (issue 13): the seeds that failed, and ``mrt-deploy sim`` ending
with one line when the loop stops the cars.

The statistical version (>= 100 seeds, with and without the disturbance, beside ``mrt demo``)
is ``benchmarks/sil_missions.py``.
"""

import dataclasses
import math

import pytest
import torch

from mrt_deploy import cli
from mrt_deploy.loop import LoopConfig
from mrt_deploy.sil import SimBridge, SimCamera, run_sil, scaled_camera
from mrt_deploy.vision import ArenaHomography, Detector, load_config
from mrt_envs.dynamics import DisturbanceConfig, RobotConfig
from mrt_envs.mission import MissionConfig, MissionSequencer, run_mission, sample_scenario

# Seeds whose `mrt demo` mission drove two robots into each other (centres 26 and 40 mm apart, two
# body radii = 100 mm) or a robot's centre to the arena edge (0.2 mm inside) until mrt_envs.mission
# kept every pair apart in phase 2 (holding robots included) and the robot grid got a wall border;
# the SIL loop's supervisor stopped them (robot_lost: a body covering another's marks, too_close,
# out_of_arena). With the border `sample_scenario` refuses starts on an edge cell, which changed
# these seeds' starts: ISSUE_STARTS are the (x mm, y mm, theta rad) they drew when the issue was
# filed, the same arenas and points otherwise, so the tests replay the cases that failed.
MISSION_FAULT = {200: "robots 1 and 2 collided (robot 1 kept the right of way)",
                 206: "robot 1 drove into robot 0 holding its slot",
                 209: "robot 1 started 25 mm from the edge and drove out of the arena"}
ISSUE_STARTS = {200: [(925.0, 975.0, 0.2348), (1175.0, 675.0, -1.6718), (75.0, 1175.0, -2.9174)],
                206: [(475.0, 1175.0, -1.7956), (25.0, 925.0, -0.5455), (1825.0, 475.0, 2.1838)],
                209: [(1325.0, 875.0, 0.8373), (1175.0, 25.0, -2.9907), (375.0, 375.0, 2.8538)],
                212: [(125.0, 775.0, 1.7963), (425.0, 925.0, 2.1709), (1625.0, 25.0, 1.6362)]}


def issue_scenario(seed: int, robot: RobotConfig | None = None):
    """`sample_scenario(seed)` with the starts it drew when issue 13 was filed."""
    scenario = sample_scenario(seed, robot=robot)
    return dataclasses.replace(scenario, starts=torch.tensor(ISSUE_STARTS[seed]))


@pytest.mark.parametrize("seed", [200, 206, 209, 212])
def test_start_up_frame_shows_every_robot(seed):
    """1080p, as `mrt-deploy sim --seed S`: seeds 206 and 212 stopped at start-up ("robots [0]
    / [2] not seen") while the top view ended at the arena edge, cutting the marks of a robot
    standing on an edge cell (the issue's starts: robots no longer start there)."""
    config, robot = load_config(), RobotConfig()
    scenario = issue_scenario(seed, robot)
    bridge = SimBridge()
    try:
        cam = SimCamera(scenario, bridge, config=config, camera=scaled_camera(1920), robot=robot,
                        disturbance=DisturbanceConfig(), seed=seed)
        frame = cam.render()
    finally:
        bridge.close()
    calib = cam.camera.calibration
    # the set-up's homography, from the empty arena (the issue's starts put a car on a corner
    # marker's edge once the cars are boxes seen in perspective)
    homography = ArenaHomography.from_markers(cam.empty_frame(), calib, config)
    det = Detector(config, calib, homography).detect(frame)
    assert det.missing == []
    for rid, (x, y, _theta) in cam.truth().items():
        pose = det.robots[rid]
        assert math.hypot(pose.x_mm - x, pose.y_mm - y) < 3.0, (rid, pose, (x, y))


@pytest.mark.parametrize("seed, issue_starts", [(200, True), (206, True), (209, True), (212, False)])
def test_sil_seeded_mission_succeeds(seed, issue_starts, tmp_path):
    """At 960 px (`--camera-width 960`, top view 0.5 px/mm), which before the fix reproduced 200
    (robot_lost) and 206 (too_close) but not 209's out_of_arena (1080p only, and ~4x the time);
    209's wall fault is checked on the true poses below. 212: the scenario the seed draws now."""
    scenario = issue_scenario(seed) if issue_starts else None
    run = run_sil(scenario, seed=seed, out_dir=tmp_path, disturbance=False, camera_width_px=960,
                  render_px_per_mm=0.5, loop=LoopConfig(video=False))
    r = run.result
    assert r.reason is None and r.success, (r.reason, r.failure)


@pytest.mark.parametrize("disturbance", [False, True])
def test_demo_keeps_the_loop_rules_on_the_fault_seeds(disturbance):
    """`mrt demo`'s own mission on those seeds, held to the loop's rules on the true poses: no two
    centres closer than the loop's too-close distance, every body inside the arena (it used to
    report success with the robots overlapping: collisions were a metric there, not a failure)."""
    loop, robot = LoopConfig(), RobotConfig()
    for seed in MISSION_FAULT:
        for scenario in (issue_scenario(seed), sample_scenario(seed)):
            r = run_mission(seed, disturbance=disturbance, scenario=scenario)
            xy = r.poses[..., :2]
            sep = float((torch.cdist(xy, xy) + torch.eye(xy.shape[1]) * 1e9).min())
            edge = torch.stack((xy[..., 0], 2000 - xy[..., 0], xy[..., 1], 1200 - xy[..., 1])).amin(dim=(0, 2))
            assert r.success, (seed, r.failure)
            assert sep >= loop.min_separation_mm, (seed, sep)
            # the issue's starts lie 25 mm from the wall: from there on inward; drawn starts: a body
            # radius, less the few mm a disturbed robot drifts turning in place by a wall (seed 200: 2.7)
            slip = 5.0 if disturbance else 0.0
            assert float(edge[1:].min()) >= min(float(edge[0]) - 2.0, robot.radius_mm - slip), (seed, edge.min())


def _one_error_line(err: str) -> str:
    assert "Traceback" not in err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, lines
    return lines[0]


SIM_SMALL = ["sim", "--short", "--camera-width", "960", "--top-view-px-per-mm", "0.5",
             "--no-video"]


def test_cli_sim_stopped_by_the_loop_ends_with_one_line(tmp_path, capsys):
    assert cli.main([*SIM_SMALL, "--max-steps", "15", "--out", str(tmp_path)]) == 1
    out, err = capsys.readouterr()
    line = _one_error_line(err)
    assert line.startswith("mrt-deploy sim: the loop stopped the cars after 15 steps: max_steps")
    assert "vision vs truth" in out and (tmp_path / "phases.png").stat().st_size > 0


def test_cli_sim_stopped_at_start_up_writes_no_replay(tmp_path, capsys, monkeypatch):
    """No robot seen: the loop stops before its first control step, the log has no step record
    (issue 13's RunLogError traceback from the replay helpers)."""
    monkeypatch.setattr("mrt_deploy.vision.detect.detect_robots_hsv", lambda *a, **k: {})
    assert cli.main([*SIM_SMALL, "--out", str(tmp_path)]) == 1
    out, err = capsys.readouterr()
    assert "startup" in _one_error_line(err) and "no control step was logged" in out
    assert not (tmp_path / "phases.png").exists()


def test_cli_sim_nan_command_stops_before_the_first_step(tmp_path, capsys, monkeypatch):
    """A policy that outputs NaN (issue 9: NaN weights) is stopped before anything is sent, so
    the log has a header but no step record; sim says so instead of crashing in the replay."""
    monkeypatch.setattr(MissionSequencer, "update",
                        lambda self, poses: torch.full((poses.shape[0], 2), math.nan))
    assert cli.main([*SIM_SMALL, "--out", str(tmp_path)]) == 1
    out, err = capsys.readouterr()
    assert "bad_command" in _one_error_line(err) and "no control step was logged" in out
    assert cli.main(["replay", str(tmp_path / "run.jsonl"), "--no-video"]) == 2
    assert "no control steps" in _one_error_line(capsys.readouterr().err)


# Seeds 200-299 with the disturbance that failed (benchmarks/sil_missions.py, before
# `MissionConfig.align_ki`): a holding robot 4 deg off the formation heading whose wheel bias
# cancelled the proportional turn (236, 282, 284: phase 2's time limit), and robots orbiting their
# stopped references ~10 mm off, just outside `TrackConfig.done_tolerance_mm` (247, 299: phase 4's
# time limit; 299 in `mrt demo` as well; 247 still in SIL with the PI alone, until
# `MissionConfig.settle_seek_soft_mm`).
ALIGN_STALL_SEEDS = (236, 282, 284)
ORBIT_SEEDS = (247, 299)


@pytest.mark.parametrize("seed", ALIGN_STALL_SEEDS + ORBIT_SEEDS)
def test_demo_with_disturbance_completes_the_seeds_that_failed(seed):
    r = run_mission(seed, disturbance=True)
    assert r.success, (seed, r.failure)


def test_the_alignment_turn_grows_while_the_heading_error_stays():
    """A holding robot that does not turn (its wheel bias cancels the command) is asked for more
    turn every period, up to the proportional term + `align_integral_max_rad_s`; inside the dead
    band it stops turning and the integral restarts; a robot not holding gets the P term only."""
    from mrt_envs.mission.follow import align_turn

    cfg, robot = MissionConfig(), RobotConfig()
    herr = torch.tensor([0.07, -0.07, 0.07])
    holding = torch.tensor([True, True, False])
    integral, turns = torch.zeros(3), []
    for _ in range(40):
        turn, integral = align_turn(herr, holding, integral, cfg, robot)
        turns.append(turn)
    turns = torch.stack(turns)
    p_term = cfg.align_gain * herr
    first = p_term + cfg.align_ki * torch.tensor([0.07, -0.07, 0.0]) * robot.dt_s
    assert torch.allclose(turns[0], first)
    assert bool((turns[1:, 0] > turns[:-1, 0]).any()) and bool((turns[1:, 0] >= turns[:-1, 0]).all())
    assert torch.allclose(turns[-1, :2], p_term[:2] + torch.tensor([1.0, -1.0]) * cfg.align_integral_max_rad_s)
    assert torch.allclose(turns[:, 2], p_term[2].expand(40))
    inside = torch.full((3,), 0.4 * cfg.align_tolerance_rad)
    turn, integral = align_turn(inside, holding, integral, cfg, robot)
    assert torch.equal(turn, torch.zeros(3)) and torch.equal(integral, torch.zeros(3))
    assert torch.allclose(align_turn(herr, holding, integral, cfg, robot)[0], first)


@pytest.mark.parametrize("seed", [236, 247])
def test_sil_with_disturbance_completes_the_seeds_that_failed(seed, tmp_path):
    """At 960 px, as the benchmark: 236 failed in SIL (robot 2, 1 mm, 4 deg) but not in mrt demo;
    247's robots orbited their stopped references until phase 4's time limit."""
    run = run_sil(None, seed=seed, out_dir=tmp_path, disturbance=True, camera_width_px=960,
                  render_px_per_mm=0.5, loop=LoopConfig(video=False))
    r = run.result
    assert r.reason is None and r.success, (r.reason, r.failure)


def test_the_mission_and_the_deploy_spec_use_one_classical_point_follower():
    from mrt_deploy.policies import Policies
    from mrt_envs.mission import mission_kanayama

    k = mission_kanayama(RobotConfig())
    assert k.seek_soft_mm == MissionConfig().settle_seek_soft_mm
    scen = sample_scenario(247)
    assert MissionSequencer(scen.arena, scen.loading_xy, scen.delivery_xy).point_follower == k
    assert Policies.from_specs(robot=RobotConfig()).point_follower == k
