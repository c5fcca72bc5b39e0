"""Recording a mission and its metrics: formation line errors, collisions, the deploy loop's
stop rules (`safety_rules`), `MissionRecorder` (step by step) and `MissionResult` (the whole run).

Units: mm, s, rad; image coordinates (see `mrt_envs.geometry`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from mrt_envs.core.drive import collisions, line_errors
from mrt_envs.geometry import CELL_MM
from mrt_envs.maps import path_cost
from mrt_envs.mission.follow import rect_distance
from mrt_envs.mission.planning import Cell, MissionMap
from mrt_envs.mission.sequencer import MissionEvent, MissionSequencer, Phase, PhaseRecord


def safety_rules(poses: torch.Tensor, radius_mm: float, arena_mm: tuple[float, float]) -> dict:
    """The deploy loop's stop rules held to poses [T, n, 3] in an arena (width, height) [mm]: a
    run it would have stopped is one in which two robot centres came closer than two body radii
    (its too_close, `LoopConfig.min_separation_mm`) or a centre left the arena (its out_of_arena).

    Returns {min_robot_distance_mm, too_close_steps, min_wall_distance_mm (centre to the
    nearest edge, < 0 outside), outside_steps, wall_contact_steps (a body over the edge: centre
    closer than one radius, not a stop), broken: the first rule broken (a sentence) or None}.
    """
    xy = poses[..., :2]
    n = xy.shape[-2]
    d = torch.cdist(xy, xy) + torch.eye(n) * 1e9
    close = (d < 2.0 * radius_mm).any(dim=-1).any(dim=-1)
    w, h = arena_mm
    edge = torch.minimum(torch.minimum(xy[..., 0], w - xy[..., 0]), torch.minimum(xy[..., 1], h - xy[..., 1]))
    outside = (edge < 0).any(dim=-1)
    broken = None
    if bool(close.any()):
        k = int(torch.nonzero(close)[0])
        i, j = divmod(int(d[k].argmin()), n)
        broken = f"robots {i} and {j} came {float(d[k].min()):.0f} mm apart at step {k} (the deploy loop stops the cars below {2.0 * radius_mm:g} mm)"
    elif bool(outside.any()):
        k = int(torch.nonzero(outside)[0])
        i = int(edge[k].argmin())
        broken = f"robot {i}'s centre left the arena at step {k} (the deploy loop stops the cars there)"
    return {
        "min_robot_distance_mm": round(float(d.min()), 1),
        "too_close_steps": int(close.sum()),
        "min_wall_distance_mm": round(float(edge.min()), 1),
        "outside_steps": int(outside.sum()),
        "wall_contact_steps": int((edge < radius_mm).any(dim=-1).sum()),
        "broken": broken,
    }


@dataclass
class MissionResult:
    """Everything one mission produced. T = number of control steps.

    poses: [T + 1, n, 3] true poses (x, y mm, theta rad); poses[k + 1] follows commands[k].
    measured: [T, n, 3] what the sequencer was fed at step k.
    commands: [T, n, 2] (v mm/s, w rad/s) the sequencer returned at step k.
    phase: [T] int, the `Phase` that issued commands[k] (`FAILED` / `DONE` on the last step).
    leader: [T, 3] the virtual leader after step k (NaN outside phase 4).
    references: [T, n, 2] the references after step k (NaN outside phase 4).
    line_errors: [T + 1, E] formation line errors of the true poses [mm] (`line_errors`).
    collisions: [T + 1, n] bool, robot overlaps another (true poses).

    `success` from `MissionRecorder` also asks that the true poses keep the deploy loop's stop
    rules (`safety_rules`): a mission the hardware loop would have stopped is a failure here too.
    """

    success: bool
    failure: str | None
    dt_s: float
    arena: MissionMap
    loading_xy: tuple[float, float]
    delivery_xy: tuple[float, float]
    offsets_mm: torch.Tensor
    goals: torch.Tensor
    formation_heading: float
    paths: list[list[Cell]]
    group_path: list[Cell]
    phases: dict[str, PhaseRecord]
    events: list[MissionEvent]
    poses: torch.Tensor
    measured: torch.Tensor
    commands: torch.Tensor
    phase: torch.Tensor
    leader: torch.Tensor
    references: torch.Tensor
    line_errors: torch.Tensor
    collisions: torch.Tensor
    robot_radius_mm: float = 50.0
    seed: int | None = None
    disturbance: bool = False

    @property
    def steps(self) -> int:
        return int(self.commands.shape[0])

    @property
    def duration_s(self) -> float:
        return self.steps * self.dt_s

    def phase_steps(self, phase: Phase) -> torch.Tensor:
        """Indices k of the steps whose commands `phase` issued."""
        return torch.nonzero(self.phase == int(phase)).flatten()

    def formation_line_errors(self) -> torch.Tensor:
        """[T4, E] line errors [mm] over phase 4, measured after each formation command."""
        k = self.phase_steps(Phase.FORMATION)
        return self.line_errors[k + 1] if k.numel() else torch.zeros(0, self.line_errors.shape[1])

    def safety(self) -> dict:
        """`safety_rules` of the true poses (distances between robots and to the wall [mm]), and
        the obstacles' (not a stop rule of the loop, which sees no obstacle after start-up):
        min_obstacle_distance_mm (centre to the nearest obstacle rectangle, 0 inside; None
        without obstacles) and obstacle_contact_steps (a body over an obstacle: centre closer
        than one radius)."""
        out = safety_rules(self.poses, self.robot_radius_mm, self.arena.size_mm)
        rects = self.arena.obstacle_rects_mm()
        if rects.shape[0] == 0:
            return {**out, "min_obstacle_distance_mm": None, "obstacle_contact_steps": 0}
        d = rect_distance(self.poses[..., :2], rects).amin(dim=-1)  # [T, n]
        return {**out, "min_obstacle_distance_mm": round(float(d.min()), 1),
                "obstacle_contact_steps": int((d < self.robot_radius_mm).any(dim=-1).sum())}

    def metrics(self) -> dict:
        """JSON-ready summary: success, phase durations, formation errors, collisions, path lengths."""
        err = self.formation_line_errors().abs()
        coll_any = self.collisions.any(dim=1)
        onsets = int((coll_any[1:] & ~coll_any[:-1]).sum()) + int(coll_any[0])
        travelled = torch.linalg.vector_norm(self.poses[1:, :, :2] - self.poses[:-1, :, :2], dim=-1).sum(0)
        by_phase = {}
        for ph in (Phase.FOLLOW_TO_LOADING, Phase.FORMATION):
            k = self.phase_steps(ph)
            by_phase[ph.name] = int(coll_any[k + 1].sum()) if k.numel() else 0
        return {
            "seed": self.seed,
            "disturbance": self.disturbance,
            "success": self.success,
            "failure": self.failure,
            "steps": self.steps,
            "dt_s": self.dt_s,
            "duration_s": round(self.duration_s, 3),
            "phases": {
                name: {"start_step": r.start_step, "end_step": r.end_step, "duration_s": round(r.duration_s, 3), "compute_s": round(r.compute_s, 4)}
                for name, r in self.phases.items()
            },
            "formation_line_error_mm": {
                "max_abs": float(err.max()) if err.numel() else None,
                "mean_abs": float(err.mean()) if err.numel() else None,
                "per_line_max_abs": [float(v) for v in err.max(0).values] if err.numel() else None,
                "per_line_mean_abs": [float(v) for v in err.mean(0)] if err.numel() else None,
            },
            "collisions": {"steps": int(coll_any.sum()), "events": onsets, "steps_by_phase": by_phase},
            "safety": self.safety(),
            "path_length_mm": {
                "robots": [round(path_cost(p) * CELL_MM, 1) for p in self.paths],
                "group": round(path_cost(self.group_path) * CELL_MM, 1) if self.group_path else None,
            },
            "travelled_mm": [round(float(v), 1) for v in travelled],
            "loading_xy_mm": list(self.loading_xy),
            "delivery_xy_mm": list(self.delivery_xy),
            "events": [f"step {e.step} [{e.phase}] {e.message}" for e in self.events],
        }


class MissionRecorder:
    """Records a sequencer's run step by step; the hardware loop uses it as `run_mission` does."""

    def __init__(self, seq: MissionSequencer, initial_poses: torch.Tensor | np.ndarray, seed: int | None = None, disturbance: bool = False) -> None:
        self.seq, self.seed, self.disturbance = seq, seed, disturbance
        self.poses = [torch.as_tensor(np.asarray(initial_poses, dtype=np.float32)).reshape(seq.n, 3)]
        self.measured: list[torch.Tensor] = []
        self.commands: list[torch.Tensor] = []
        self.phase: list[int] = []
        self.leader: list[torch.Tensor] = []
        self.references: list[torch.Tensor] = []

    def record(self, measured: torch.Tensor | np.ndarray, commands: torch.Tensor, true_after: torch.Tensor | np.ndarray) -> None:
        """After `commands = seq.update(measured)` and the move: the true poses after it (on hardware: the next measurement)."""
        s = self.seq
        self.measured.append(torch.as_tensor(np.asarray(measured, dtype=np.float32)).reshape(s.n, 3))
        self.commands.append(torch.as_tensor(commands).float().reshape(s.n, 2))
        self.poses.append(torch.as_tensor(np.asarray(true_after, dtype=np.float32)).reshape(s.n, 3))
        # transitions fall through inside `update`, so the phase after it issued the commands
        self.phase.append(int(s.phase))
        lp, ref = s.leader_pose, s.references
        self.leader.append(lp if lp is not None else torch.full((3,), math.nan))
        self.references.append(ref if ref is not None else torch.full((s.n, 2), math.nan))

    def result(self) -> MissionResult:
        s = self.seq
        poses = torch.stack(self.poses)
        t = len(self.commands)
        broken = safety_rules(poses, s.robot.radius_mm, s.arena.size_mm)["broken"]
        success, failure = s.success, s.failure
        if success and broken is not None:  # the hardware loop would have stopped it
            success, failure = False, f"SAFETY: {broken}"
        return MissionResult(
            success=success,
            failure=failure,
            dt_s=s.dt,
            arena=s.arena,
            loading_xy=s.loading,
            delivery_xy=s.delivery,
            offsets_mm=s.offsets.clone(),
            goals=s.goals.clone(),
            formation_heading=s.formation_heading,
            paths=[list(p) for p in s.paths],
            group_path=list(s.group_path),
            phases={p.name: r for p, r in s.phases.items()},
            events=list(s.events),
            poses=poses,
            measured=torch.stack(self.measured) if t else torch.zeros(0, s.n, 3),
            commands=torch.stack(self.commands) if t else torch.zeros(0, s.n, 2),
            phase=torch.tensor(self.phase, dtype=torch.long),
            leader=torch.stack(self.leader) if t else torch.zeros(0, 3),
            references=torch.stack(self.references) if t else torch.zeros(0, s.n, 2),
            line_errors=line_errors(poses, s.offsets),
            collisions=collisions(poses, s.robot.radius_mm),
            robot_radius_mm=s.robot.radius_mm,
            seed=self.seed,
            disturbance=self.disturbance,
        )
