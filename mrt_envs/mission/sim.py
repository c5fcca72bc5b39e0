"""The mission in simulation: simulated cars (`SimRobots`) fed by a `MissionSequencer` (`run_mission`)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch

from mrt_envs.dynamics import Actuation, DisturbanceConfig, RobotConfig, step_pose
from mrt_envs.maps import MapConfig
from mrt_envs.mission.config import MissionConfig
from mrt_envs.mission.planning import default_offsets
from mrt_envs.mission.record import MissionRecorder, MissionResult
from mrt_envs.mission.scenario import MissionScenario, sample_scenario
from mrt_envs.mission.sequencer import MissionSequencer
from mrt_envs.validation import SEED_LIMIT, check_seed


class SimRobots:
    """n simulated cars: the core's actuation (wheel saturation, and the disturbance when on) and
    eq. 3.5 kinematics, with the camera's measurement noise."""

    def __init__(self, poses: torch.Tensor, robot: RobotConfig, disturbance: DisturbanceConfig, gen: torch.Generator) -> None:
        self.robot, self.gen = robot, gen
        self.pose = poses.clone().float()
        self.act = Actuation((poses.shape[0],), robot, disturbance, "cpu")
        self.act.reset(torch.ones(poses.shape[0], dtype=torch.bool), gen)

    def measure(self) -> torch.Tensor:
        return self.act.measure(self.pose, self.gen)

    def apply(self, commands: torch.Tensor) -> torch.Tensor:
        v, w = self.act.apply(commands[:, 0], commands[:, 1], self.gen)
        self.pose = step_pose(self.pose, v, w, self.robot.dt_s)
        return self.pose.clone()


def run_mission(
    seed: int,
    *,
    disturbance: bool | DisturbanceConfig | dict | None = False,
    map_cfg: MapConfig | None = None,
    offsets_mm: torch.Tensor | None = None,
    robot: RobotConfig | None = None,
    config: MissionConfig | None = None,
    scenario: MissionScenario | None = None,
    on_step: Callable[[MissionSequencer], None] | None = None,
    **sequencer_options: Any,
) -> MissionResult:
    """Simulate one mission: draw a scenario from `seed` (unless given), then step the robots and
    feed their measured poses to a `MissionSequencer` until it is done.

    Args:
        seed: the scenario's seed (unless `scenario` is given) and the disturbance's.
        disturbance: off (False / None), on with its defaults (True), or a `DisturbanceConfig`
            (or a dict of its fields).
        map_cfg: the scenario's map (`sample_scenario`).
        offsets_mm, robot, config: as for `MissionSequencer`; the scenario and the simulated
            cars use them too.
        scenario: run this scenario instead of drawing one.
        on_step: `on_step(seq)` is called after every update (a progress bar).
        **sequencer_options: the rest of `MissionSequencer`'s keyword arguments, passed on as
            given: `planner`, `path_follower`, `point_follower`, `leader`, `follow`, `track`
            (another name: the sequencer's TypeError).

    The run ends by itself: every phase has a time limit (`MissionConfig`), and the result says
    why it failed.
    """
    robot, cfg = robot or RobotConfig(), config or MissionConfig()
    dist = DisturbanceConfig.coerce(disturbance)
    offsets = default_offsets(offsets_mm, cfg.formation_radius_mm)
    scen = scenario or sample_scenario(seed, map_cfg, offsets, robot, cfg)
    seq = MissionSequencer(
        scen.arena, scen.loading_xy, scen.delivery_xy, offsets_mm=offsets, robot=robot, config=cfg, **sequencer_options
    )
    seed = check_seed(seed, "run_mission", allow_none=False)
    gen = torch.Generator().manual_seed((seed + 1) % SEED_LIMIT)  # the disturbance's own stream
    sim = SimRobots(scen.starts, robot, dist, gen)
    rec = MissionRecorder(seq, sim.pose, seed=int(seed), disturbance=dist.enabled)
    while not seq.done:
        measured = sim.measure()
        commands = seq.update(measured)
        rec.record(measured, commands, sim.apply(commands))
        if on_step is not None:
            on_step(seq)
    return rec.result()
