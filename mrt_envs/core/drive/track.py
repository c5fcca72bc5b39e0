"""Point following and the formation: n robots tracking references rigidly attached to a
virtual leader (`TrackCore`; PointFollow is n = 1 with a zero offset), and the formation's
metrics (`line_errors`, `collisions`, `rms_line_error`), which the mission records too.

Units: mm, s, rad; image coordinates (see `mrt_envs.geometry`).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import ClassVar

import torch

from mrt_envs.core.drive.common import ACTUATION_STATE, check_action, copy_tensors, set_tensors, target_features
from mrt_envs.core.drive.leader import FORMATION_RADIUS_MM, Leader, LeaderConfig, regular_offsets, ring_edges
from mrt_envs.core.drive.paths import PathSource, PathSourceConfig
from mrt_envs.dynamics import Actuation, DisturbanceConfig, RobotConfig, step_pose
from mrt_envs.geometry import compose, to_local, wrap_angle
from mrt_envs.validation import (
    NON_NEGATIVE,
    POSITIVE,
    Range,
    at_least,
    check_bool,
    check_choice,
    check_device,
    check_fields,
    check_int,
    check_seed,
    check_time_limit,
)

@dataclass(frozen=True)
class TrackConfig:
    """Point-following task parameters (PointFollow and the formation).

    The thesis states no threshold for point following: `abort_error_mm` (170) and
    `error_scale_mm` (50) reuse its path-following thresholds, given there in pixels (thesis 3.5:
    50 and 170 px) and read here as mm; `done_tolerance_mm` is this project's choice.

    Attributes:
        abort_error_mm: an episode fails when a robot is farther than this from its reference [mm].
        done_tolerance_mm: success once the leader has stopped and every robot is this close [mm].
        init_pos_noise_mm: std of each robot's start position around its reference [mm].
        init_heading_noise_rad: std of each robot's start heading around the leader's [rad].
        collision_penalty: reward subtracted per step while a robot overlaps another.
        abort_penalty: reward subtracted on the failing step.
        error_scale_mm: distance error at which the step reward crosses zero [mm].
        command_change_cost: reward subtracted per step, per robot, times the change of its
            command since the previous step, |dv| / v_max + |dw| / w_max (0: none; a cost on
            chatter, not in the thesis; the first step after a reset counts from (0, 0)).
        hold_steps: success only once the leader has stood at its goal for this many steps and
            every robot is then within `done_tolerance_mm` (0, the thesis task: as soon as it
            stops). The mission's delivery asks the robots to settle on stopped references;
            with 0 an episode ends there, so a policy never learns to hold them.
        settle_fraction: the share of episodes (drawn per reset, from the core's generator) that
            start on a stopped reference instead of a path: the leader stands on the drawn path's
            start, already at its goal, and each robot starts uniformly within
            `settle_radius_mm` of its reference with a uniform heading (0: none, the thesis
            task; nothing extra is drawn, so the episodes are those of earlier versions).
            Meant for training with `hold_steps` > 0, where these episodes last that long.
        settle_radius_mm: the largest start distance of a settle episode's robot [mm].
    """

    abort_error_mm: float = 170.0
    done_tolerance_mm: float = 10.0
    init_pos_noise_mm: float = 10.0
    init_heading_noise_rad: float = 0.1
    collision_penalty: float = 1.0
    abort_penalty: float = 100.0
    error_scale_mm: float = 50.0
    command_change_cost: float = 0.0
    hold_steps: int = 0
    settle_fraction: float = 0.0
    settle_radius_mm: float = 40.0

    LIMITS: ClassVar[dict[str, Range]] = {
        "abort_error_mm": POSITIVE,
        "done_tolerance_mm": POSITIVE,
        "init_pos_noise_mm": NON_NEGATIVE,
        "init_heading_noise_rad": NON_NEGATIVE,
        "collision_penalty": NON_NEGATIVE,
        "abort_penalty": NON_NEGATIVE,
        "error_scale_mm": POSITIVE,
        "command_change_cost": NON_NEGATIVE,
        "hold_steps": NON_NEGATIVE,
        "settle_fraction": NON_NEGATIVE,
        "settle_radius_mm": NON_NEGATIVE,
    }

    def __post_init__(self) -> None:
        check_fields(self)
        if self.settle_fraction > 1.0:
            raise ValueError(f"TrackConfig.settle_fraction={self.settle_fraction} must be in [0, 1] (the share of "
                             "episodes that start on a stopped reference)")

def line_errors(poses: torch.Tensor, offsets_mm: torch.Tensor, edges: tuple[torch.Tensor, torch.Tensor] | None = None) -> torch.Tensor:
    """Formation line errors [..., E] [mm] (fig. 4.42) of poses [..., n, >= 2]: the distance between
    the robots of each ring edge (`ring_edges`: line1 = robot_0-robot_1, line2 = robot_1-robot_2,
    line3 = robot_2-robot_0) minus the ideal distance from `offsets_mm` [n, 2]. `edges`: the
    (i, j) index tensors of `ring_edges`, when the caller keeps them."""
    if edges is None:
        pairs = ring_edges(offsets_mm.shape[0])
        if not pairs:
            return poses.new_zeros(poses.shape[:-2] + (0,))
        e = torch.tensor(pairs, device=poses.device)
        edges = e[:, 0], e[:, 1]
    i, j = edges
    ideal = torch.linalg.vector_norm(offsets_mm[i] - offsets_mm[j], dim=-1)
    return torch.linalg.vector_norm(poses[..., i, :2] - poses[..., j, :2], dim=-1) - ideal


def collisions(poses: torch.Tensor, radius_mm: float) -> torch.Tensor:
    """[..., n] bool: the robot overlaps another one (centres of poses [..., n, >= 2] closer than two radii)."""
    d = torch.cdist(poses[..., :2], poses[..., :2])
    d = d + torch.eye(poses.shape[-2], device=poses.device) * 1e9
    return (d < 2.0 * radius_mm).any(dim=-1)


def rms_line_error(line_errors: torch.Tensor) -> torch.Tensor:
    """Root mean square [mm] of formation line errors [..., E] over the lines -> [...] (0 for E = 0)."""
    if line_errors.shape[-1] == 0:
        return line_errors.new_zeros(line_errors.shape[:-1])
    return line_errors.square().mean(dim=-1).sqrt()


class TrackCore:
    """B worlds, each with a leader and n robots tracking `offsets` around it.

    Observation per robot ("basic", D = 2): distance [mm] and heading error [rad] to its
    reference, measured from its (noisy, under disturbance) camera pose. "extended" (D = 7) adds
    the reference in the robot frame (dx, dy [mm]), the reference's direction of motion minus
    the robot's heading [rad], its speed [mm/s] and turn rate [rad/s] (`reference_motion`),
    which is what a Kanayama tracker needs;
    `neighbours=True` appends every other robot's position in this robot's frame.
    `preview_steps=k` (default 0) appends where this robot's reference will be after each of the
    next k steps, (dx, dy) [mm] in the robot frame, k pairs: the virtual leader is the mission's
    own deterministic PID (`Leader`), so its coming motion is known to the controller that drives
    it (on the hardware too); the first pair is the point this step's error will be measured
    against. Without it the reference's motion in the observation is the leader's last twist, one
    step late at the start of every turn (`preview_references`).
    `last_command=True` appends, last, the (v [mm/s], w [rad/s]) this robot was sent on the
    previous step (zeros after a reset): under the disturbance's one-period actuation delay
    (`DisturbanceConfig.delay_steps`) that is the command still in flight, which the robot
    drives during the coming step, so the observation describes the state again (the delayed
    MDP's augmented state, Katsikopoulos & Engelbrecht 2003). A controller on the hardware knows
    it: it is the command it sent.

    Reward per robot and step: 1 - e / error_scale_mm, floored at -3, minus collision_penalty
    while it overlaps another robot, minus abort_penalty on the failing step (e = distance to
    the reference), minus command_change_cost x (|dv| / v_max + |dw| / w_max), the change of its
    command since the last step (default 0). A robot on its reference earns +1 per step.
    """

    OBS_MODES = ("basic", "extended")

    def __init__(
        self,
        num_envs: int,
        num_robots: int = 1,
        offsets_mm: torch.Tensor | None = None,
        source: PathSourceConfig | None = None,
        robot: RobotConfig | None = None,
        leader: LeaderConfig | None = None,
        track: TrackConfig | None = None,
        disturbance: DisturbanceConfig | None = None,
        obs_mode: str = "basic",
        neighbours: bool = False,
        max_steps: int | None = None,
        device: torch.device | str = "cpu",
        last_command: bool = False,
        preview_steps: int = 0,
    ) -> None:
        owner = "PointFollow/formation"
        check_choice(obs_mode, f"{owner}: obs_mode", self.OBS_MODES)
        num_envs = check_int(num_envs, f"{owner}: num_envs", at_least(1))
        num_robots = check_int(num_robots, f"{owner}: num_robots", at_least(1))
        neighbours = check_bool(neighbours, f"{owner}: neighbours")
        last_command = check_bool(last_command, f"{owner}: last_command")
        preview_steps = check_int(preview_steps, f"{owner}: preview_steps", at_least(0))
        max_steps = check_time_limit(max_steps, f"{owner}: max_steps")
        self.device = check_device(device, owner)
        dev = self.device
        self.num_envs, self.n = num_envs, num_robots
        self.robot = robot or RobotConfig()
        self.track = track or TrackConfig()
        self.dist_cfg = disturbance or DisturbanceConfig()
        self.obs_mode, self.neighbours, self.max_steps = obs_mode, neighbours, max_steps
        self.last_command, self.preview_steps = last_command, preview_steps
        if offsets_mm is None:
            offsets_mm = regular_offsets(num_robots, FORMATION_RADIUS_MM if num_robots > 1 else 0.0)
        offsets_mm = torch.as_tensor(offsets_mm, dtype=torch.float32)
        if offsets_mm.shape != (num_robots, 2) or not bool(torch.isfinite(offsets_mm).all()):
            raise ValueError(f"offsets_mm must be finite with shape ({num_robots}, 2), got {tuple(offsets_mm.shape)}")
        self.offsets = offsets_mm.to(dev)
        self.zero_offsets = not bool(offsets_mm.any())
        self.source = PathSource(source or PathSourceConfig(), dev)
        self.leader = Leader(num_envs, leader or LeaderConfig(), self.robot.dt_s, dev)
        self.act = Actuation((num_envs, num_robots), self.robot, self.dist_cfg, dev)
        self.gen = torch.Generator(device=dev)
        self.gen.manual_seed(0)
        self.pose = torch.zeros(num_envs, num_robots, 3, device=dev)
        self.measured = torch.zeros_like(self.pose)
        self.command = torch.zeros(num_envs, num_robots, 2, device=dev)  # the last (v, w) sent
        self.steps = torch.zeros(num_envs, dtype=torch.long, device=dev)
        self.stopped = torch.zeros(num_envs, dtype=torch.long, device=dev)  # steps since the leader stopped
        self.err_sum = torch.zeros(num_envs, num_robots, device=dev)
        self.err_max = torch.zeros(num_envs, num_robots, device=dev)
        self.err_min = torch.full((num_envs, num_robots), math.inf, device=dev)
        self.obstacles = torch.zeros(num_envs, self.source.cfg.map.num_obstacles, 4, dtype=torch.long, device=dev)
        self.edges = ring_edges(num_robots)
        if self.edges:
            e = torch.tensor(self.edges, device=dev)
            self.edge_i, self.edge_j = e[:, 0], e[:, 1]
        r = self.robot
        self.low = torch.tensor((-r.v_max_mm_s, -r.w_max_rad_s), device=dev)
        self.high = torch.tensor((r.v_max_mm_s, r.w_max_rad_s), device=dev)
        self.env_idx = torch.arange(num_envs, device=dev)
        self._refs: torch.Tensor | None = None
        self.initialised = False

    @property
    def obs_dim(self) -> int:
        d = 2 if self.obs_mode == "basic" else 7
        return (d + (2 * (self.n - 1) if self.neighbours else 0) + 2 * self.preview_steps
                + (2 if self.last_command else 0))

    @property
    def state_dim(self) -> int:
        return 3 + 5 * self.n + 2  # leader pose, robot poses and references, leader twist

    def seed(self, seed: int) -> None:
        self.gen.manual_seed(check_seed(seed, "PointFollow/formation", allow_none=False))
        self.source.reseed()

    STATE = ("pose", "measured", "command", "steps", "stopped", "err_sum", "err_max", "err_min", "obstacles")

    def state_dict(self) -> dict:
        """The whole simulation state as plain tensors (copies) plus a bool: robots, leader, paths,
        map bank, actuation terms and the generator. ``load_state_dict`` of it on a core built with
        the same arguments continues bit for bit, episodes in flight included."""
        return {**copy_tensors(self, self.STATE), "leader": self.leader.state_dict(), "source": self.source.state_dict(),
                "actuation": copy_tensors(self.act, ACTUATION_STATE), "generator": self.gen.get_state(),
                "initialised": bool(self.initialised)}

    def load_state_dict(self, state: dict) -> None:
        if "stopped" not in state:  # a state saved before hold_steps existed: no hold was counted
            state = {**state, "stopped": torch.zeros_like(self.stopped)}
        set_tensors(self, state, self.STATE)
        self.leader.load_state_dict(state["leader"])
        self.source.load_state_dict(state["source"])
        set_tensors(self.act, state["actuation"], ACTUATION_STATE)
        self.gen.set_state(state["generator"])
        self.initialised = bool(state["initialised"])
        self._refs = None  # a cache of the leader's pose

    def references(self) -> torch.Tensor:
        """Each robot's reference point [B, n, 2]: the leader's pose composed with its offset."""
        if self._refs is None:
            if self.zero_offsets:  # PointFollow: the reference is the leader itself
                self._refs = self.leader.pose[:, None, :2].expand(self.num_envs, self.n, 2)
            else:
                self._refs = compose(self.leader.pose.unsqueeze(1), self.offsets.unsqueeze(0))
        return self._refs

    def errors(self) -> torch.Tensor:
        """[B, n] true distance of each robot to its reference [mm]."""
        ref = self.references()
        return torch.hypot(ref[..., 0] - self.pose[..., 0], ref[..., 1] - self.pose[..., 1])

    def preview_references(self, k: int) -> torch.Tensor:
        """[B, n, k, 2]: each robot's reference point after each of the next k steps [mm], from a
        copy of the leader stepped k times (the leader itself does not move; it has no noise)."""
        # a shallow copy is enough: Leader.step assigns new tensors, it never writes into its state
        ghost = copy.copy(self.leader)
        out = []
        for _ in range(k):
            ghost.step()
            out.append(compose(ghost.pose.unsqueeze(1), self.offsets.unsqueeze(0)))
        return torch.stack(out, dim=2)

    def reference_motion(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Each reference point's speed [mm/s], direction of motion [rad] and turn rate [rad/s], [B, n].

        A point rigidly attached at (ox, oy) to a leader moving at (v, w) moves at
        (v - w oy, w ox) in the leader frame, so in a turn it is faster or slower than the
        leader and its direction is rotated; when it barely moves, the leader's heading is used.
        """
        v, w = self.leader.twist[:, 0:1], self.leader.twist[:, 1:2]
        vx = v - w * self.offsets[:, 1]
        vy = w * self.offsets[:, 0].expand_as(vx)
        speed = torch.hypot(vx, vy)
        heading = self.leader.pose[:, 2:3] + torch.atan2(vy, vx)
        heading = torch.where(speed > 1e-3, wrap_angle(heading), self.leader.pose[:, 2:3].expand_as(speed))
        return speed, heading, w.expand_as(speed)

    def reset(self, mask: torch.Tensor | None = None) -> None:
        idx = self.env_idx if mask is None else mask.to(self.device).nonzero().squeeze(1)
        n = idx.numel()
        if n == 0:
            return
        obstacles, _, wp, count, start = self.source.draw(n, self.gen)
        if self.track.settle_fraction <= 0.0:
            self.load(idx, wp, count, start, obstacles=obstacles, goal_padded=True)
            return
        settle = torch.rand(n, generator=self.gen, device=self.device) < self.track.settle_fraction
        # a stopped reference: the leader's path is its start point alone, so it stops on its first step
        wp = torch.where(settle[:, None, None], start.unsqueeze(1).to(wp), wp)
        count = torch.where(settle, 1, count)
        self.load(idx, wp, count, start, obstacles=obstacles, goal_padded=True)
        if bool(settle.any()):
            self._scatter_robots(idx[settle])

    def _scatter_robots(self, idx: torch.Tensor) -> None:
        """Robots of envs `idx` uniformly within `settle_radius_mm` of their references (uniform
        over the disc), with uniform headings (a settle episode's start, `TrackConfig.settle_fraction`)."""
        m, g, dev = idx.numel(), self.gen, self.device
        ref = compose(self.leader.pose[idx].unsqueeze(1), self.offsets.unsqueeze(0)).expand(m, self.n, 2)
        r = self.track.settle_radius_mm * torch.rand(m, self.n, generator=g, device=dev).sqrt()
        a = torch.rand(m, self.n, generator=g, device=dev) * (2.0 * math.pi)
        th = torch.rand(m, self.n, generator=g, device=dev) * (2.0 * math.pi) - math.pi
        xy = ref + torch.stack((r * torch.cos(a), r * torch.sin(a)), dim=-1)
        self.pose.index_copy_(0, idx, torch.cat((xy, th.unsqueeze(-1)), dim=-1))
        self.measured = self.act.measure(self.pose, self.gen)

    def load(self, idx, wp, count, start, obstacles=None, robot_poses: torch.Tensor | None = None,
             goal_padded: bool = False) -> None:
        """Start envs `idx` on given leader paths; robots at `robot_poses` [n, N, 3] or around their
        references. `goal_padded`: see `Paths.load`."""
        m = idx.numel()
        self.leader.reset(idx, start, wp, count, goal_padded)
        self._refs = None
        if obstacles is not None:
            self.obstacles.index_copy_(0, idx, obstacles.to(self.obstacles))
        if robot_poses is None:
            lp = self.leader.pose[idx].unsqueeze(1)
            ref = compose(lp, self.offsets.unsqueeze(0)).expand(m, self.n, 2)
            noise = torch.randn(m, self.n, 3, generator=self.gen, device=self.device)
            xy = ref + self.track.init_pos_noise_mm * noise[..., :2]
            th = lp[..., 2] + self.track.init_heading_noise_rad * noise[..., 2]
            robot_poses = torch.cat((xy, wrap_angle(th).unsqueeze(-1)), dim=-1)
        self.pose.index_copy_(0, idx, robot_poses.to(self.pose))
        if self.dist_cfg.enabled:
            mask = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
            mask[idx] = True
            self.act.reset(mask, self.gen)
        self.measured = self.act.measure(self.pose, self.gen)
        self.command.index_fill_(0, idx, 0.0)
        self.steps.index_fill_(0, idx, 0)
        self.stopped.index_fill_(0, idx, 0)
        self.err_sum.index_fill_(0, idx, 0.0)
        self.err_max.index_fill_(0, idx, 0.0)
        self.err_min.index_fill_(0, idx, math.inf)
        self.initialised = True

    def step(self, action: torch.Tensor):
        """action [B, n, 2] (v, w): move the robots, then the leader, and score.

        Returns reward [B, n], terminated [B], truncated [B], success [B].
        """
        if not self.initialised:
            raise RuntimeError("step() called before reset(); call reset() first")
        check_action(action, self.low, self.high, (self.num_envs, self.n, 2), "PointFollow/Formation")
        action = action.to(self.device, torch.float32)
        cost = self.track.command_change_cost
        change = (action - self.command).abs().div(self.high).sum(-1) if cost > 0 else None  # [B, n]
        self.command = action.clone()
        v, w = self.act.apply(action[..., 0], action[..., 1], self.gen)
        self.pose = step_pose(self.pose, v, w, self.robot.dt_s)
        self.measured = self.act.measure(self.pose, self.gen)
        reward, terminated, truncated, success = self._advance()
        if change is not None:
            reward = reward.sub_(change, alpha=cost)
        return reward, terminated, truncated, success

    def set_poses(self, poses: torch.Tensor):
        """Hardware / external simulation: robots are where the camera says [B, n, 3]; advance the
        leader one period and score, exactly as `step` does after its dynamics (the
        `last_command` entries stay what they were: the sender keeps its own, see
        `mrt_deploy.policies.TrainedFollower`)."""
        if not self.initialised:
            raise RuntimeError("set_poses() called before reset(); call reset() or load() first")
        self.pose = poses.to(self.pose)
        self.measured = self.pose
        return self._advance()

    def _advance(self):
        self.leader.step()
        self._refs = None
        err = self.errors()  # true error [B, n]
        self.steps += 1
        self.stopped = torch.where(self.leader.finished, self.stopped + 1, 0)
        self.err_sum += err
        self.err_max = torch.maximum(self.err_max, err)
        self.err_min = torch.minimum(self.err_min, err)
        t = self.track
        reward = err.mul(-1.0 / t.error_scale_mm).add_(1.0).clamp_(min=-3.0)  # 1 - e / scale, floored
        collide = self.collisions()
        if collide is not None:
            reward = reward.sub_(collide.float(), alpha=t.collision_penalty)
        over = err > t.abort_error_mm
        abort = over.any(dim=1)
        reward = reward.sub_(over.float(), alpha=t.abort_penalty)
        held = self.stopped > t.hold_steps  # hold_steps = 0: the step the leader stops
        success = held & (err < t.done_tolerance_mm).all(dim=1) & ~abort
        terminated = abort | success
        if self.max_steps is None:
            truncated = torch.zeros_like(terminated)
        else:
            truncated = (self.steps >= self.max_steps) & ~terminated
        return reward, terminated, truncated, success

    def collisions(self) -> torch.Tensor | None:
        """[B, n] bool: the robot overlaps another (centres closer than two radii); None for n = 1."""
        return collisions(self.pose, self.robot.radius_mm) if self.n >= 2 else None

    def line_errors(self) -> torch.Tensor:
        """[B, E] formation line errors [mm]: distance between robots minus the ideal distance."""
        if not self.edges:
            return torch.zeros(self.num_envs, 0, device=self.device)
        return line_errors(self.pose, self.offsets, (self.edge_i, self.edge_j))

    def rms_line_errors(self) -> torch.Tensor:
        """[B] root mean square of this step's formation line errors [mm] (`rms_line_error`)."""
        return rms_line_error(self.line_errors())

    def observation(self) -> torch.Tensor:
        """[B, n, D] float32, from the measured poses."""
        ref = self.references()
        dist, herr, lx, ly = target_features(self.measured, ref)
        feats = [dist, herr]
        if self.obs_mode == "extended":
            ref_speed, ref_heading, ref_turn = self.reference_motion()
            eth = wrap_angle(ref_heading - self.measured[..., 2])
            feats += [lx, ly, eth, ref_speed, ref_turn]
        obs = torch.stack(feats, dim=-1)
        if self.neighbours and self.n > 1:
            p = self.measured
            dx = p[:, None, :, 0] - p[:, :, None, 0]  # [B, i, j]: j relative to i
            dy = p[:, None, :, 1] - p[:, :, None, 1]
            lx, ly = to_local(dx, dy, p[:, :, None, 2])
            keep = ~torch.eye(self.n, dtype=torch.bool, device=self.device)
            rel = torch.stack((lx, ly), dim=-1)[:, keep].view(self.num_envs, self.n, self.n - 1, 2)
            obs = torch.cat((obs, rel.flatten(2)), dim=-1)
        if self.preview_steps:
            p = self.measured
            ahead = self.preview_references(self.preview_steps)  # [B, n, k, 2]
            lx, ly = to_local(ahead[..., 0] - p[..., None, 0], ahead[..., 1] - p[..., None, 1], p[..., None, 2])
            obs = torch.cat((obs, torch.stack((lx, ly), dim=-1).flatten(2)), dim=-1)
        if self.last_command:
            obs = torch.cat((obs, self.command), dim=-1)
        return obs

    def state(self) -> torch.Tensor:
        """[B, 3 + 5 n + 2]: leader pose, every robot pose, every reference, the leader's (v, w)."""
        b = self.num_envs
        return torch.cat(
            (self.leader.pose, self.pose.reshape(b, -1), self.references().reshape(b, -1), self.leader.twist), dim=1
        )

    def episode_errors(self) -> dict[str, torch.Tensor]:
        """Per env: mean / max / min distance error over the episode so far [mm] (tables 4.6, 4.7)."""
        steps = self.steps.clamp_min(1).float().unsqueeze(1)
        return {"mean": self.err_sum / steps, "max": self.err_max, "min": self.err_min}
