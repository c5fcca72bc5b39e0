"""The object-transport mission of thesis 3.1, 3.5 and 4.4 (fig. 4.41): four phases, one sequencer.

Three robots start anywhere; the group must carry an object from a loading point to a
delivery point:

1. PLAN_TO_LOADING: plan a path for every robot from its cell to its formation slot at the
   loading point (the planner is pluggable: A* by default, a learned GridPath policy later);
2. FOLLOW_TO_LOADING: every robot follows its path with the path follower (pure pursuit by
   default, a learned PathFollow policy later); a robot that has arrived holds its slot and
   turns to the formation heading. The paths keep clear of the other robots' slots, and no
   robot drives closer to another than `MissionConfig.yield_distance_mm` (the thesis has no
   such coordination); a robot kept waiting plans again around the robots in its way, or a
   robot holding its slot (or one waiting at its slot, itself kept waiting at the other's) steps
   aside to let it in; a robot's speed toward an arena edge or an obstacle
   (`MissionMap.obstacle_rects_mm`: the camera's boxes on the hardware) is cut so that where it
   would be `yield_lookahead_s` ahead stays a body radius off it, and one inside that radius
   comes no closer (`follow.keep_clear`; slip can still push a disturbed robot a few mm closer); a robot it has held `clear_turn_after_s`, not
   turning on its own, turns in place along the edge or obstacle in its way (`follow.clear_turn`).
   The default pure pursuit is the mission's
   (`mission_pure_pursuit`: its turn in place tapered near straight behind, where behind the
   disturbance's delay the plain rule's turn flipped back and forth). A mission whose robots break the deploy
   loop's stop rules (`safety_rules`) fails, as on the hardware;
   (LOAD_OBJECT: an optional pause while the object is put on the robots, 0 s by default;)
3. PLAN_GROUP: plan the virtual leader's path from the loading to the delivery point on a grid
   inflated for the whole formation, its footprint plus `group_clearance_mm` off the obstacles
   and the arena's edges;
4. FORMATION: the PID leader drives that path (its turn rate capped so that no robot's reference
   moves faster than the leader cruises: `mission_leader`), every robot tracks the leader's pose composed
   with its offset (Kanayama by default, a learned PointFollow policy later), until the leader
   is at the delivery point and every robot has settled on its reference.

`MissionSequencer` holds this logic and nothing else: it is fed measured poses and returns
wheel commands, so the simulation (`run_mission`) and the hardware loop run the same phases:

    seq = MissionSequencer(MissionMap.from_obstacles(rects), loading_xy, delivery_xy)
    poses = camera()                        # [3, 3] (x mm, y mm, theta rad), world frame
    rec = MissionRecorder(seq, poses)
    while not seq.done:
        commands = seq.update(poses)        # [3, 2] (v mm/s, w rad/s), within the robot bounds
        send(commands)                      # ... and wait one period, robot.dt_s
        measured, poses = poses, camera()
        rec.record(measured, commands, poses)  # on hardware the "true" pose is the next measurement
    result = rec.result()                   # trajectories, phases, line errors, success

Formation goals: robot i's slot at the loading point is the loading point composed with its
offset (`mrt_envs.geometry.compose`), with the leader's heading at loading equal to the
direction from the loading cell to the group path's first waypoint (`path_heading`: what
`Leader.reset` gives the leader), so the references of phase 4 start exactly on the slots. The sequencer asks the planner for the group
path once at construction to fix that heading, and again in phase 3 (a planner that sees a
changed map then may change it; with A* it is the same path).

Units: mm, s, rad; image coordinates (see `mrt_envs.geometry`).

Where each part lives (`from mrt_envs.mission import X` works for every name below):

- `planning`: `Planner`, `AStarPlanner`, `MissionMap` (phases 1 and 3's grids), slots, waypoints;
- `config`: `MissionConfig`;
- `sequencer`: `Phase`, `MissionSequencer` (the state machine), `PhaseRecord`, `MissionEvent`;
- `follow`: phase 2's rules (arrival, re-approach, alignment turn, keep-apart);
- `record`: `MissionRecorder`, `MissionResult`, `line_errors`, `collisions`, `safety_rules`;
- `scenario`: `MissionScenario`, `sample_scenario`;
- `sim`: `SimRobots`, `run_mission`.
"""

from mrt_envs.mission.config import MissionConfig
from mrt_envs.mission.planning import (
    AStarPlanner, Cell, MissionMap, Planner, cell_centre, cell_of, cells_to_waypoints, default_offsets, footprint_cells,
    formation_slots, nearest_free, path_heading, stack_waypoints,
)
from mrt_envs.mission.record import MissionRecorder, MissionResult, collisions, line_errors, safety_rules
from mrt_envs.mission.scenario import MissionScenario, sample_scenario
from mrt_envs.mission.sequencer import MissionEvent, MissionSequencer, Phase, PhaseRecord, Policy, mission_kanayama, mission_leader, mission_pure_pursuit
from mrt_envs.mission.sim import SimRobots, run_mission

__all__ = [
    "mission_kanayama", "mission_leader", "mission_pure_pursuit",
    "AStarPlanner", "Cell", "MissionConfig", "MissionEvent", "MissionMap", "MissionRecorder", "MissionResult",
    "MissionScenario", "MissionSequencer", "Phase", "PhaseRecord", "Planner", "Policy", "SimRobots", "cell_centre",
    "cell_of", "cells_to_waypoints", "collisions", "default_offsets", "footprint_cells", "formation_slots",
    "line_errors", "nearest_free", "path_heading", "run_mission", "safety_rules", "sample_scenario", "stack_waypoints",
]
