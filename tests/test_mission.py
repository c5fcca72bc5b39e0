"""The transport mission (thesis 4.4): sequencer and simulation runner (the `mrt demo` CLI: tests/test_demo.py)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from mrt_envs.dynamics import step_pose
from mrt_envs.mission import (
    MissionConfig,
    MissionMap,
    MissionRecorder,
    MissionSequencer,
    Phase,
    line_errors,
    mission_leader,
    run_mission,
    sample_scenario,
)

SEED = 3


@pytest.fixture(scope="module")
def result():
    return run_mission(SEED)


def test_classical_mission_succeeds_with_a_tight_formation(result):
    assert result.success, result.failure
    m = result.metrics()
    # every phase was reached, in order, and the motion phases took time
    assert list(m["phases"]) == [p.name for p in Phase if p < Phase.DONE]
    assert m["phases"]["FOLLOW_TO_LOADING"]["duration_s"] > 1.0
    assert m["phases"]["FORMATION"]["duration_s"] > 5.0
    # measured over seeds 0-19 without disturbance: max |line error| <= 35 mm, mean 1.5-7 mm
    err = m["formation_line_error_mm"]
    assert err["max_abs"] < 50.0
    assert err["mean_abs"] < 10.0
    # the formation ended on the delivery point: leader within 5 mm, robots on their references
    leader_end = result.leader[-1, :2]
    assert math.dist(leader_end.tolist(), result.delivery_xy) < 5.0
    refs = result.references[-1]
    assert torch.linalg.vector_norm(result.poses[-1, :, :2] - refs, dim=1).max() < 15.0
    # each robot got to its slot in phase 2
    k_end = result.phases["FOLLOW_TO_LOADING"].end_step
    slot_err = torch.linalg.vector_norm(result.poses[k_end, :, :2] - result.goals[:, :2], dim=1)
    assert slot_err.max() < MissionConfig().hold_tolerance_mm
    assert m["collisions"]["steps"] == 0
    assert len(m["path_length_mm"]["robots"]) == 3 and m["path_length_mm"]["group"] > 0


def test_result_shapes_and_line_errors(result):
    t = result.steps
    assert result.poses.shape == (t + 1, 3, 3)
    assert result.commands.shape == (t, 3, 2)
    assert result.line_errors.shape == (t + 1, 3)
    # line errors are distances minus the ideal side of the triangle
    side = 120.0 * math.sqrt(3.0)
    p = result.poses[-1]
    d01 = float(torch.linalg.vector_norm(p[0, :2] - p[1, :2]))
    assert float(result.line_errors[-1, 0]) == pytest.approx(d01 - side, abs=1e-3)
    assert line_errors(result.poses[:1], result.offsets_mm).shape == (1, 3)


def test_same_seed_same_trajectory(result):
    again = run_mission(SEED)
    assert torch.equal(again.poses, result.poses)
    assert torch.equal(again.commands, result.commands)
    other = run_mission(SEED + 1)
    assert other.poses.shape != result.poses.shape or not torch.equal(other.poses, result.poses)


def test_disturbed_mission_is_deterministic_and_succeeds():
    a = run_mission(1, disturbance=True)
    b = run_mission(1, disturbance=True)
    assert a.success, a.failure
    assert a.disturbance and torch.equal(a.poses, b.poses)
    assert not torch.equal(a.measured[:, :, :2], a.poses[:-1, :, :2])  # camera noise


def test_sequencer_fed_from_outside(result):
    """The hardware loop's pattern: poses come from elsewhere (here: eq. 3.5 by hand)."""
    scen = sample_scenario(SEED)
    seq = MissionSequencer(scen.arena, scen.loading_xy, scen.delivery_xy)
    pose = scen.starts.clone()
    rec = MissionRecorder(seq, pose)
    seen = []
    for _ in range(5000):
        if seq.done:
            break
        cmd = seq.update(pose.numpy())  # numpy in, as a camera would give
        assert cmd.shape == (3, 2) and cmd.dtype == torch.float32
        assert bool((cmd[:, 0].abs() <= seq.robot.v_max_mm_s + 1e-6).all())
        pose = step_pose(pose, cmd[:, 0], cmd[:, 1], seq.robot.dt_s)
        rec.record(pose, cmd, pose)
        if not seen or seen[-1] != seq.phase:
            seen.append(seq.phase)
    assert seq.success, seq.failure
    assert seen == [Phase.FOLLOW_TO_LOADING, Phase.FORMATION, Phase.DONE]
    assert seq.update(pose) .abs().sum() == 0  # zeros once done
    own = rec.result()
    # without disturbance and below wheel saturation the runner integrates the same model
    assert own.steps == pytest.approx(result.steps, abs=3)
    assert torch.linalg.vector_norm(own.poses[-1, :, :2] - result.poses[-1, :, :2], dim=1).max() < 2.0


def test_sequencer_plugs_in_other_planner_and_controllers(result):
    """A plugged-in planner, path follower and point follower are the ones the sequencer runs:
    wrappers that delegate to the defaults reproduce the default mission exactly, each having been
    called in its phases with that phase's observations; a point follower that stalls fails phase 4."""
    from mrt_envs.baselines import PurePursuit
    from mrt_envs.dynamics import DisturbanceConfig, RobotConfig
    from mrt_envs.maps import astar
    from mrt_envs.mission import SimRobots, mission_kanayama

    scen = sample_scenario(SEED)
    calls = {"plan": [], "path": [], "point": []}

    class Recording:
        def plan(self, free, start, goal):
            calls["plan"].append((start, goal))
            return astar(free, start, goal)

    robot = RobotConfig()
    pure_pursuit, kanayama = PurePursuit(robot=robot), mission_kanayama(robot)

    def path_follower(obs):
        calls["path"].append(tuple(obs.shape))
        return pure_pursuit(obs)

    def point_follower(obs):
        calls["point"].append(tuple(obs.shape))
        return kanayama(obs)

    seq = MissionSequencer(scen.arena, scen.loading_xy, scen.delivery_xy, planner=Recording(),
                           path_follower=path_follower, point_follower=point_follower)
    assert len(calls["plan"]) == 1  # the probe that fixes the formation heading
    # run this sequencer as run_mission does (same disturbance stream: off)
    sim = SimRobots(scen.starts, robot, DisturbanceConfig(), torch.Generator().manual_seed(SEED + 1))
    rec = MissionRecorder(seq, sim.pose)
    while not seq.done:
        measured = sim.measure()
        commands = seq.update(measured)
        rec.record(measured, commands, sim.apply(commands))
    own = rec.result()
    assert seq.success, seq.failure
    # the planner planned the probe, one path per robot and the group path
    assert len(calls["plan"]) >= 1 + 3 + 1 and calls["plan"][-1] == (seq.loading_cell, seq.delivery_cell)
    # the followers ran once per update of their phase, on the "extended" observations
    k2, k4 = own.phase_steps(Phase.FOLLOW_TO_LOADING), own.phase_steps(Phase.FORMATION)
    assert len(calls["path"]) == k2.numel() > 0 and set(calls["path"]) == {(3, 7)}
    assert len(calls["point"]) == k4.numel() > 0 and set(calls["point"]) == {(1, 3, 7)}
    # and their commands are the ones the robots drove: the default mission, step for step
    assert own.steps == result.steps
    torch.testing.assert_close(own.poses, result.poses, rtol=0, atol=0)

    def stalled(obs):
        return torch.zeros(*obs.shape[:-1], 2)

    r = run_mission(SEED, point_follower=stalled, scenario=scen)
    assert not r.success and r.failure.startswith("FORMATION: ") and "behind its reference" in r.failure


def test_sequencer_moves_a_planners_events_into_its_own_with_the_query_step_and_phase():
    from mrt_envs.maps import astar

    class Noting:
        """A planner that leaves a message per query, as a learned planner does per A* fallback."""

        def __init__(self):
            self.events = []

        def plan(self, free, start, goal):
            self.events.append(f"query {start} -> {goal}")
            return astar(free, start, goal)

    planner = Noting()
    r = run_mission(SEED, planner=planner)
    assert r.success and planner.events == []  # every message moved
    noted = [e for e in r.events if e.message.startswith("planner: query ")]
    assert noted[0].step == 0 and noted[0].phase == "PLAN_TO_LOADING"  # the heading probe, before step 0
    group = [e for e in noted if e.phase == "PLAN_GROUP"]
    assert len(group) == 1 and group[0].step == r.phases["PLAN_GROUP"].start_step
    assert len([e for e in noted if e.phase == "PLAN_TO_LOADING"]) >= 4  # the probe and one per robot at least


def test_mission_map_from_occupancy_blocks_walls_for_the_group():
    occ = np.zeros((24, 40), dtype=bool)
    occ[10:12, 18:20] = True
    arena = MissionMap.from_occupancy(occ)
    assert not arena.free_robot[10, 17] and arena.free_robot[10, 16]
    # the robot grid keeps one body radius (one cell) off the wall, as the group grid its footprint
    assert not arena.free_robot[0, 20] and not arena.free_robot[10, 39] and arena.free_robot[1, 20] and arena.free_robot[10, 38]
    assert not arena.free_group[0, 20] and not arena.free_group[10, 15]
    assert arena.free_group[10, 5]


def test_the_group_grid_keeps_the_formation_its_clearance_off_the_edges_too():
    """Session 24: the group grid's wall border was the footprint's alone (3 cells for the thesis
    triangle), so a leader 175 mm off an edge put a reference 55 mm off it and phase 4's robots,
    lagging their references, came within 23-40 mm of an edge (a body over it). Now a leader on
    any free cell keeps every reference `group_clearance_mm` plus a body radius off the edges, as
    off the obstacles; the formation env's maps keep their border (its policy's training maps)."""
    from mrt_envs.dynamics import RobotConfig
    from mrt_envs.maps import GROUP_CLEARANCE_MM, footprint_cells
    from mrt_envs.mission.planning import default_offsets

    robot, offsets = RobotConfig(), default_offsets(None)
    reach = float(torch.linalg.vector_norm(offsets, dim=1).max())  # leader to a robot centre
    assert footprint_cells(offsets, robot, GROUP_CLEARANCE_MM) == (4, 3)  # the formation env's call
    assert footprint_cells(offsets, robot, GROUP_CLEARANCE_MM, wall_clearance_mm=GROUP_CLEARANCE_MM) == (4, 4)
    for arena in (MissionMap.from_occupancy(np.zeros((24, 40), dtype=bool)), sample_scenario(0).arena):
        rows, cols = np.nonzero(arena.free_group)
        x, y = (cols + 0.5) * 50.0, (rows + 0.5) * 50.0
        edge = np.minimum.reduce([x, 2000.0 - x, y, 1200.0 - y])  # a leader's centre to the nearest edge
        assert edge.min() - reach >= robot.radius_mm + GROUP_CLEARANCE_MM, edge.min()


def _footprint_border_scenario(rects, loading_xy, delivery_xy, starts):
    """A scenario on a group grid with the wall border of the formation's footprint alone (3 cells
    for the triangle, the mission's before session 25's change; a loading point may lie 175 mm off
    an edge), which the scenarios drawn since no longer give."""
    from mrt_envs.maps import inflate_mask
    from mrt_envs.mission.scenario import MissionScenario

    arena = MissionMap.from_obstacles(torch.tensor(rects))
    occ = np.zeros(arena.shape, dtype=bool)
    for r, c, h, w in rects:
        occ[r:r + h, c:c + w] = True
    old_group = ~inflate_mask(torch.as_tensor(occ).unsqueeze(0), 4, 3)[0].numpy()
    assert (old_group & ~arena.free_group).any()  # the ring the wider border blocks
    return MissionScenario(dataclasses.replace(arena, free_group=old_group), loading_xy, delivery_xy, torch.tensor(starts))


# mission seed 46 as drawn before the wall border's clearance (session 25): its loading point 175 mm
# off the top edge, so the slots and the edge close a robot's way in
SEED_46 = ([[14, 6, 3, 3], [6, 36, 2, 4], [0, 17, 4, 3]], (1575.0, 175.0), (475.0, 425.0),
           [[725.0, 425.0, -0.9758], [175.0, 175.0, -0.7954], [775.0, 725.0, 3.1292]])


@pytest.mark.parametrize("disturbance", [False, True])
def test_phase_two_keeps_robots_apart_and_off_the_wall(disturbance):
    """Issue 13's seeds: 200 (a robot yielding on the path of the one with the right of way) and
    206 (a robot driving into one holding its slot) collided, 209 started a robot on an edge cell
    and drove its centre to 0.2 mm from the edge; 233 needed a holding robot to step aside (the
    two others' slots and an obstacle closed robot 1's way in). Since the group grid keeps
    `GROUP_CLEARANCE_MM` (issue 12) the seeds draw other loading points, and since the slots
    face the leader's first waypoint (`path_heading` with the leader's stride) none of 200-299
    needs a robot to step aside; of 0-199, 46, 139, 161, 170 and 186 did, each with its loading
    point 175 mm off an edge (found by running every seed's mission, undisturbed). Since the
    group grid keeps that clearance off the edges too, none of 0-199 or 500-822 does: seed 46 is
    run here as it was drawn before (`_footprint_border_scenario`)."""
    slip_mm = 5.0 if disturbance else 0.0  # a disturbed robot turning in place by a wall drifts (seed 200: 2.7 mm)
    for seed in (200, 206, 209, 233, 46):
        scenario = _footprint_border_scenario(*SEED_46) if seed == 46 else None
        r = run_mission(seed, disturbance=disturbance, scenario=scenario)
        safety = r.safety()
        assert r.success, (seed, r.failure)
        assert safety["min_robot_distance_mm"] >= MissionConfig().yield_holding_mm - 10.0, (seed, safety)
        assert safety["min_wall_distance_mm"] >= r.robot_radius_mm - slip_mm, (seed, safety)
        if seed == 46 and not disturbance:
            assert any("steps aside from its slot" in e.message for e in r.events), r.events


def test_two_robots_waiting_at_each_others_slots_do_not_wait_for_ever():
    """Mission seed 32 with the disturbance: robot 2 stopped 85 mm from its slot, in robot 0's
    slot, and robot 0 beside robot 2's slot, each kept waiting by the other. Each one's re-plan
    found a robot at its slot and waited on, so neither moved for 143 s and the mission failed
    at `follow_max_s`. Now the one standing at the other's slot, itself waiting, steps aside."""
    r = run_mission(32, disturbance=True)
    assert r.success, r.failure
    aside = [e for e in r.events if "steps aside on its way" in e.message]
    assert aside and aside[0].phase == "FOLLOW_TO_LOADING", r.events
    # and it went back: every robot arrived at its slot after it
    arrived = {int(e.message.split()[1]) for e in r.events if "arrived at its slot" in e.message and e.step >= aside[0].step}
    assert int(aside[0].message.split()[1]) in arrived, r.events
    assert r.safety()["min_robot_distance_mm"] >= MissionConfig().yield_holding_mm - 10.0


def test_the_mission_leader_turns_no_reference_faster_than_it_cruises():
    from mrt_envs.core.drive import LeaderConfig

    base = LeaderConfig()
    regular = torch.tensor([[120.0, 0.0], [-60.0, 103.923], [-60.0, -103.923]])
    assert mission_leader(regular).turn_max_rad_s == pytest.approx(base.speed_mm_s / 120.0)
    assert mission_leader(2 * regular).turn_max_rad_s == pytest.approx(base.speed_mm_s / 240.0)
    slow = LeaderConfig(turn_max_rad_s=0.1)  # a leader that already turns slower keeps its rate
    assert mission_leader(regular, slow) == slow
    # in the mission: every reference moves relative to the leader (its turn swinging it round)
    # at most at the leader's cruise speed, so a turn in place moves none faster than that
    def swing(result):
        form = ~torch.isnan(result.leader[:, 0])
        lead, refs = result.leader[form], result.references[form]
        rel = (refs[1:] - refs[:-1]) - (lead[1:, :2] - lead[:-1, :2]).unsqueeze(1)
        return float(torch.linalg.vector_norm(rel, dim=2).max()) / result.dt_s  # mm/s

    r = run_mission(SEED, disturbance=True)
    assert r.success, r.failure
    assert base.speed_mm_s * 0.9 < swing(r) <= base.speed_mm_s * 1.001  # the cap binds at a corner
    # the core's default leader (1.5 rad/s) swung them at up to 180 mm/s
    assert swing(run_mission(SEED, disturbance=True, leader=base)) > 1.5 * base.speed_mm_s


def test_the_clearance_rule_slows_a_robot_to_the_radius_line_off_walls_and_lets_it_turn_or_leave():
    from mrt_envs.dynamics import RobotConfig
    from mrt_envs.mission.follow import keep_clear

    cfg, robot = MissionConfig(), RobotConfig()  # look-ahead 0.2 s, radius 50 mm
    # x, y, heading; 60 mm off the left edge (x = 0) unless said
    poses = torch.tensor([
        [60.0, 600.0, math.pi],  # facing the edge, forward 100 mm/s: 20 mm ahead -> 10 mm allowed, 50 mm/s
        [60.0, 600.0, 0.0],  # facing away, in reverse: the same
        [60.0, 600.0, 0.0],  # facing away, forward -> drives
        [40.0, 600.0, 0.0],  # already inside the radius, forward -> drives away
        [40.0, 600.0, 0.0],  # ... in reverse, closer still -> stopped (inside: no closer than now)
        [1000.0, 1140.0, math.pi / 2],  # 60 mm off the bottom edge (y = 1200), facing it: 50 mm/s
        [1000.0, 1140.0, 0.0],  # along that edge -> drives
        [60.0, 1140.0, 0.75 * math.pi],  # a corner, both edges 60 mm off, heading into both
        [50.0, 600.0, math.pi],  # on the radius line, facing the edge -> stopped
    ])
    commands = torch.tensor([[100.0, 1.0], [-100.0, -0.5], [100.0, 0.0], [100.0, 0.0], [-50.0, 0.3], [100.0, 0.0],
                             [150.0, 0.0], [100.0, 0.2], [80.0, 0.0]])
    out, stopped = keep_clear(poses, commands, (2000.0, 1200.0), torch.zeros(0, 4), cfg, robot)
    torch.testing.assert_close(out[:, 0], torch.tensor([50.0, -50.0, 100.0, 100.0, 0.0, 50.0, 150.0, 100.0 * 10 / (20 * 0.5 ** 0.5), 0.0]))
    assert stopped.tolist() == [False, False, False, False, True, False, False, False, True]
    # inside the radius it may drive along the edge, not toward it (session 23's rule left it free:
    # mission seed 401's robot, pushed 0.03 mm inside by a turn's arc, reversed on into an obstacle)
    along = keep_clear(torch.tensor([[40.0, 600.0, math.pi / 2], [40.0, 600.0, math.pi / 2 + 0.1]]),
                       torch.tensor([[100.0, 0.0], [100.0, 0.0]]), (2000.0, 1200.0), torch.zeros(0, 4), cfg, robot)
    assert along[0][:, 0].tolist() == [100.0, 0.0] and along[1].tolist() == [False, True]
    assert torch.equal(out[:, 1], commands[:, 1])  # turns kept
    # what it allows lands the look-ahead on the radius line, no closer
    ahead = poses[:, :2] + (out[:, :1] * cfg.yield_lookahead_s) * torch.stack((torch.cos(poses[:, 2]), torch.sin(poses[:, 2])), dim=1)
    edge = torch.stack((ahead[:, 0], 2000 - ahead[:, 0], ahead[:, 1], 1200 - ahead[:, 1]), dim=1).amin(dim=1)
    assert bool((edge[[0, 1, 5, 7, 8]] >= robot.radius_mm - 1e-3).all())


def test_the_clearance_rule_keeps_the_look_ahead_a_radius_off_obstacles():
    from mrt_envs.dynamics import RobotConfig
    from mrt_envs.mission.follow import GRAZE_MM, keep_clear, rect_distance

    cfg, robot = MissionConfig(), RobotConfig()
    rects = torch.tensor([[1000.0, 500.0, 1100.0, 700.0]])  # x0, y0, x1, y1: a 100 x 200 mm box
    poses = torch.tensor([
        [940.0, 600.0, 0.0],  # 60 mm left of it, facing it, 100 mm/s: 20 mm ahead -> 10 mm allowed
        [940.0, 600.0, math.pi],  # facing away, reversing into it: the same
        [940.0, 600.0, math.pi / 2],  # along its side -> drives
        [940.0, 450.0, math.pi / 4],  # diagonally toward its corner (1000, 500), 78 mm off
        [970.0, 600.0, 0.0],  # 30 mm off (inside the radius), forward into it: stopped, no closer
        [970.0, 600.0, math.pi],  # ... driving away -> drives
        [800.0, 600.0, 0.0],  # far off -> drives
    ])
    commands = torch.tensor([[100.0, 0.5], [-100.0, 0.0], [100.0, 0.0], [200.0, 0.0], [50.0, 1.0], [50.0, 0.0], [200.0, 0.0]])
    out, stopped = keep_clear(poses, commands, (2000.0, 1200.0), rects, cfg, robot)
    assert stopped.tolist() == [False, False, False, False, True, False, False]
    torch.testing.assert_close(out[[0, 1], 0], torch.tensor([50.0, -50.0]), atol=100.0 / 32, rtol=0)  # to a sample
    assert torch.equal(out[[2, 5, 6]], commands[[2, 5, 6]]) and torch.equal(out[:, 1], commands[:, 1])
    assert float(out[4, 0]) == 0.0
    assert 0.0 < float(out[3, 0]) < 200.0
    # every point of what it allows stays a radius off (the rows that started outside it), but for
    # GRAZE_MM past the corner; the one inside comes no closer
    f = torch.linspace(0, 1, 201).view(1, -1, 1)
    way = poses[:, None, :2] + f * (out[:, :1] * cfg.yield_lookahead_s * torch.stack((torch.cos(poses[:, 2]), torch.sin(poses[:, 2])), 1))[:, None]
    d = rect_distance(way, rects)[..., 0]
    assert float(d[[0, 1, 2, 3, 6]].min()) >= robot.radius_mm - GRAZE_MM, d.amin(1)
    assert float(d[5].min()) >= float(d[5, 0])
    # mission seed 310: robot 0 started 50.04 mm off an obstacle's corner, its way grazing it at
    # 49.8 mm; cut to the first way point that did not clear it never moved
    corner = torch.tensor([[300.0, 500.0, 400.0, 600.0]])
    graze = torch.tensor([[269.22, 460.54, -0.5673]])
    out, stopped = keep_clear(graze, torch.tensor([[100.0, 0.0]]), (2000.0, 1200.0), corner, cfg, robot)
    assert not bool(stopped[0]) and float(out[0, 0]) == 100.0


def test_a_robot_the_clearance_rule_holds_turns_along_the_edge_in_its_way():
    from mrt_envs.dynamics import RobotConfig
    from mrt_envs.mission.follow import clear_turn, keep_clear

    cfg, robot = MissionConfig(), RobotConfig()
    rects = torch.tensor([[1000.0, 400.0, 1150.0, 600.0]])  # x0, y0, x1, y1
    poses = torch.tensor([
        [949.8, 591.2, 1.3],  # mission seed 315's stand: 50.2 mm off the box's left face, 16 deg into it
        [949.8, 500.0, 0.0],  # facing the face square on: the tangent toward its slot (up, y < 500)
        [949.8, 591.2, 1.3],  # held, but turning faster than the rule's rate on its own: kept
        [949.8, 591.2, 1.3],  # not held yet: kept
        [52.0, 600.0, math.pi + 0.2],  # 52 mm off the left edge, heading into it
    ])
    commands = torch.tensor([[150.0, 0.0], [150.0, 0.1], [150.0, -1.0], [150.0, 0.0], [150.0, -0.2]])
    held = torch.tensor([True, True, True, False, True])
    goals = torch.tensor([[1600.0, 500.0], [949.8, 200.0], [1600.0, 500.0], [1600.0, 500.0], [300.0, 900.0]])
    out, turned = clear_turn(poses, commands, held, (2000.0, 1200.0), rects, goals, cfg, robot)
    assert turned.tolist() == [True, True, False, False, True]
    torch.testing.assert_close(out[:, 1], torch.tensor([0.5, -0.5, -1.0, 0.0, 0.5]))
    assert torch.equal(out[:, 0], commands[:, 0])  # the speed is the clearance rule's to cut
    # held: the one square on stopped, the others cut to under a tenth of their speed (an edge's
    # cut is continuous; seed 315's may dip GRAZE_MM past the corner); turned onto the tangent,
    # the rule lets each drive
    out, stopped = keep_clear(poses[[0, 1, 4]], commands[[0, 1, 4]], (2000.0, 1200.0), rects, cfg, robot)
    assert stopped.tolist() == [False, True, False]
    assert bool((out[[0, 2], 0] > 0).all()) and bool((out[[0, 2], 0] < 0.1 * commands[[0, 4], 0]).all()), out
    along = poses[[0, 1, 4]].clone()
    along[:, 2] = torch.tensor([math.pi / 2, -math.pi / 2, -math.pi / 2])
    out, stopped = keep_clear(along, commands[[0, 1, 4]], (2000.0, 1200.0), rects, cfg, robot)
    assert not bool(stopped.any()) and torch.equal(out[:, 0], commands[[0, 1, 4], 0])
    # a turn once begun runs on while the robot is held, over its follower's own turn back
    # (seed 315's learned follower turned back at 1 rad/s, undoing every step of it)
    out, turned = clear_turn(poses[[2]], commands[[2]], torch.tensor([True]), (2000.0, 1200.0), rects, goals[[2]], cfg,
                             robot, turning=torch.tensor([True]))
    assert turned.tolist() == [True] and float(out[0, 1]) == 0.5
    with pytest.raises(ValueError, match="clear_turn_rad_s"):
        MissionConfig(clear_turn_rad_s=0.0)


@pytest.mark.parametrize("path", [
    [(12, 29), (11, 28), (12, 28), (13, 28), (14, 27)],  # mission seed 750's learned group path: a zigzag
    [(5, 5), (6, 6), (6, 7), (6, 8), (6, 9)],  # a diagonal first move, then straight on
    [(5, 5), (5, 6)],  # shorter than the stride
])
def test_slots_are_where_the_leaders_references_start(path):
    """`path_heading` gives the heading `Leader.reset` gives a leader started on the path's
    waypoints, so phase 4's references start on the slots (formation_slots with that heading)."""
    from mrt_envs.core.drive import TrackCore
    from mrt_envs.mission import cell_centre, cells_to_waypoints, default_offsets, formation_slots, path_heading

    cfg, offsets = MissionConfig(), default_offsets(None)
    core = TrackCore(1, 3, offsets)
    wp, count = cells_to_waypoints(path, None, cfg.group_waypoint_stride)
    core.load(torch.tensor([0]), wp.unsqueeze(0), torch.tensor([count]), torch.tensor(cell_centre(path[0])).unsqueeze(0))
    slots = formation_slots(cell_centre(path[0]), path_heading(path, cfg.group_waypoint_stride), offsets)
    torch.testing.assert_close(core.references()[0], slots[:, :2], atol=1e-3, rtol=0)
    if path[1] == (11, 28):  # the first move's heading (the rule before) put them ~170 mm off
        wrong = formation_slots(cell_centre(path[0]), path_heading(path), offsets)
        assert float(torch.linalg.vector_norm(core.references()[0] - wrong[:, :2], dim=1).max()) > 150.0


@pytest.mark.parametrize(
    "robot, moved_to, failure",
    [(1, (60.0, 0.0), "SAFETY: robots 0 and 1 came 60 mm apart at step 1"), (2, None, "SAFETY: robot 2's centre left the arena at step 1")],
)
def test_finished_mission_that_breaks_the_loop_rules_is_a_failure(robot, moved_to, failure):
    """The deploy loop would have stopped it (too_close / out_of_arena), so `mrt demo` fails it too."""
    scen = sample_scenario(SEED)
    seq = MissionSequencer(scen.arena, scen.loading_xy, scen.delivery_xy)
    rec = MissionRecorder(seq, scen.starts)
    after = scen.starts.clone()
    after[robot, :2] = after[0, :2] + torch.tensor(moved_to) if moved_to else torch.tensor((-5.0, 600.0))
    rec.record(scen.starts, torch.zeros(3, 2), after)
    seq.phase = Phase.DONE  # as if the sequencer had finished the mission
    r = rec.result()
    assert not r.success and r.failure.startswith(failure), r.failure
    safety = r.metrics()["safety"]
    assert (safety["too_close_steps"], safety["outside_steps"]) == ((1, 0) if moved_to else (0, 1))


def test_invalid_parameters_fail_clearly():
    scen = sample_scenario(0)
    with pytest.raises(ValueError, match="follow_max_s"):
        MissionConfig(follow_max_s=0)
    with pytest.raises(ValueError, match="hold_tolerance_mm"):
        MissionConfig(arrive_tolerance_mm=40.0, hold_tolerance_mm=20.0)
    # every field has its range (mrt_envs.validation.check_fields), so none goes unchecked
    assert set(MissionConfig.LIMITS) == {f.name for f in dataclasses.fields(MissionConfig)}
    for bad in (math.nan, math.inf, -1.0, True, "3"):
        with pytest.raises(ValueError, match="yield_max_s"):
            MissionConfig(yield_max_s=bad)
    with pytest.raises(ValueError, match="waypoint_stride"):
        MissionConfig(waypoint_stride=1.5)
    with pytest.raises(ValueError, match="no room for the formation"):
        MissionSequencer(scen.arena, (10.0, 10.0), scen.delivery_xy)  # in the corner
    with pytest.raises(ValueError, match="outside"):
        MissionSequencer(scen.arena, (5000.0, 10.0), scen.delivery_xy)
    with pytest.raises(ValueError, match="share the cell"):
        MissionSequencer(scen.arena, scen.loading_xy, scen.loading_xy)
    seq = MissionSequencer(scen.arena, scen.loading_xy, scen.delivery_xy)
    with pytest.raises(ValueError, match="expected poses of 3 robots"):
        seq.update(torch.zeros(2, 3))
    with pytest.raises(ValueError, match="NaN"):
        seq.update(torch.full((3, 3), math.nan))
    with pytest.raises(RuntimeError, match="no mission scenario"):
        sample_scenario(0, config=MissionConfig(min_group_distance_cells=45.0, max_scenario_tries=2))
    with pytest.raises(ValueError, match="offsets_mm"):
        run_mission(0, offsets_mm=torch.zeros(3, 3))
    # an impossible time limit ends the run with a reason instead of running forever
    r = run_mission(0, config=MissionConfig(follow_max_s=0.5))
    assert not r.success and "FOLLOW_TO_LOADING" in r.failure and "0.5 s" in r.failure
    assert r.steps <= 7 and int(r.phase[-1]) == Phase.FAILED


def test_mission_map_obstacle_boxes_in_mm():
    """`MissionMap.obstacle_rects_mm`: the cell rectangles (row, col, height, width) times the cell
    size, unless measured boxes were given; malformed boxes are refused with what was wrong."""
    rects = torch.tensor([[2, 8, 3, 4]])
    arena = MissionMap.from_obstacles(rects)
    assert arena.obstacle_rects_mm().tolist() == [[400.0, 100.0, 600.0, 250.0]]
    occ = ~arena.free_robot
    measured = MissionMap.from_occupancy(occ, obstacles=rects, obstacles_mm=torch.tensor([[405.0, 98.0, 590.0, 247.5]]))
    assert measured.obstacle_rects_mm().tolist() == [[405.0, 98.0, 590.0, 247.5]]
    with pytest.raises(ValueError, match="x1 >= x0"):
        MissionMap.from_occupancy(occ, obstacles_mm=torch.tensor([[600.0, 100.0, 400.0, 250.0]]))


def test_mission_pure_pursuit_turns_round_behind_the_actuation_delay():
    """Mission seed 386 with the disturbance: robot 1 started with its path straight behind it and,
    behind the one-period delay, turned back and forth across +-pi (0.24 rad each way) until it was
    170 mm from its first waypoint. The mission's pure pursuit tapers its turn in place to a small
    turn toward +w at +-pi (continuous there); the PathFollow baseline keeps the plain rule."""
    from mrt_envs.baselines import PurePursuit
    from mrt_envs.mission import mission_pure_pursuit

    plain, mission = PurePursuit(), mission_pure_pursuit()

    def turn(ctrl, herr):
        obs = torch.zeros(len(herr), 7)
        obs[:, 0], obs[:, 1] = 200.0, torch.tensor(herr)
        return ctrl(obs)[:, 1]

    eps = 1e-3
    assert turn(plain, [math.pi - eps, -math.pi + eps]).tolist() == [2.0, -2.0]  # the flip
    near = turn(mission, [math.pi - eps, -math.pi + eps])
    assert abs(float(near[0] - near[1])) < 0.05 and float(near.min()) > 0.0  # continuous, toward +w
    # away from straight behind the two agree
    herr = [0.5, -1.2, 2.0, -2.7]
    assert torch.equal(turn(plain, herr), turn(mission, herr))
    with pytest.raises(ValueError, match="behind_taper_rad"):
        PurePursuit(behind_taper_rad=3.0)
    r = run_mission(386, disturbance=True)
    assert r.success, r.failure


def test_safety_reports_the_obstacles_it_came_close_to(result):
    """`MissionResult.safety()`: the closest centre to an obstacle, and the steps with a body over
    one; a run moved onto an obstacle's edge shows it."""
    safety = result.safety()
    rects = result.arena.obstacle_rects_mm()
    assert rects.shape[0] > 0 and safety["obstacle_contact_steps"] == 0
    assert safety["min_obstacle_distance_mm"] >= result.robot_radius_mm
    poses = result.poses.clone()
    x0, y0, x1, _ = rects[0].tolist()
    poses[3, 0, :2] = torch.tensor([0.5 * (x0 + x1), y0 - 20.0])  # one step, 20 mm above its top edge
    moved = dataclasses.replace(result, poses=poses).safety()
    assert moved["min_obstacle_distance_mm"] <= 20.0 and moved["obstacle_contact_steps"] >= 1
