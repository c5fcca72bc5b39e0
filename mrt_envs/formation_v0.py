"""formation_v0: n robots keep a formation around a PID-driven virtual leader (PettingZoo).

PettingZoo's module convention::

    from mrt_envs import formation_v0

    env = formation_v0.parallel_env(num_robots=3, obs_mode="extended", render_mode="rgb_array")
    observations, infos = env.reset(seed=0)
    while env.agents:
        actions = {agent: env.action_space(agent).sample() for agent in env.agents}
        observations, rewards, terminations, truncations, infos = env.step(actions)

- `parallel_env(**kwargs)`: the ParallelEnv (`FormationEnv`), the native form;
- `env(**kwargs)`: the AEC view, `pettingzoo.utils.conversions.parallel_to_aec` of it (which adds
  PettingZoo's `OrderEnforcingWrapper`);
- `raw_env(**kwargs)`: the same AEC conversion without the order-enforcing wrapper.

The env is a view over `mrt_envs.core.drive.TrackCore` with one world: dynamics, observation,
reward and termination are the core's; this module only names the agents, builds the spaces,
plans the group path on a map inflated for the formation's footprint and packs the infos.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium
import numpy as np
import torch
from gymnasium import spaces
from pettingzoo import AECEnv, ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec, parallel_to_aec_wrapper

from mrt_envs import TIME_LIMITS
from mrt_envs.core.drive import FORMATION_RADIUS_MM, LeaderConfig, regular_offsets, ring_edges
from mrt_envs.dynamics import RobotConfig
from mrt_envs.envs.factories import track_core
from mrt_envs.envs.spaces import box, preview_bounds, wheel_action_box
from mrt_envs.geometry import ARENA_HEIGHT_MM, ARENA_WIDTH_MM, CELL_MM
from mrt_envs.maps import GROUP_CLEARANCE_MM, footprint_cells, rasterise
from mrt_envs.options import split_kwargs
from mrt_envs.render import draw_scene
from mrt_envs.validation import (
    POSITIVE,
    ArgumentTypeError,
    UnknownArgumentError,
    check_float,
    check_real_array,
    check_seed,
    check_time_limit,
)

OWNER = "formation_v0"  # the name in error messages
NEIGHBOUR_SPACING_RADII = 2.4  # default polygon: neighbouring robots' centres >= 2.4 body radii apart
MIN_FORMATION_RADIUS_MM = FORMATION_RADIUS_MM  # the thesis-sized triangle; larger groups get a larger circle
DEFAULT_MIN_START_GOAL_CELLS = 16.0  # 800 mm; the thesis's 32 cells barely fit once the border is cleared


def default_radius_mm(num_robots: int, robot_radius_mm: float) -> float:
    """Radius [mm] of the default regular polygon: 120 mm, grown so that neighbouring robots
    stand at least 2.4 body radii apart (chord 2 R sin(pi / n) >= 2.4 r)."""
    chord_mm = NEIGHBOUR_SPACING_RADII * robot_radius_mm
    return max(MIN_FORMATION_RADIUS_MM, chord_mm / (2.0 * math.sin(math.pi / num_robots)))


def leader_turn_limit(robot: RobotConfig, leader_speed_mm_s: float, footprint_mm: float) -> float:
    """Default leader turn-rate limit [rad/s]: the core's 1.5 rad/s, lowered so that the outermost
    reference never outruns a robot at full speed, |v| + |w| R <= v_max_mm_s (1.0 rad/s for the
    triangle, 0.39 rad/s for 16 robots)."""
    if robot.v_max_mm_s <= leader_speed_mm_s:
        return LeaderConfig.turn_max_rad_s
    return min(LeaderConfig.turn_max_rad_s, (robot.v_max_mm_s - leader_speed_mm_s) / footprint_mm)


def formation_offsets(num_robots, offsets_mm, formation_radius_mm, robot_radius_mm: float) -> np.ndarray:
    """Validate the formation arguments -> offsets [n, 2] float64 (leader frame, mm)."""
    is_int = isinstance(num_robots, (int, np.integer)) and not isinstance(num_robots, bool)
    if num_robots is not None and not (is_int and num_robots >= 2):
        raise ValueError(f"{OWNER}: num_robots={num_robots!r} must be an integer >= 2 (PointFollow is the one-robot task)")
    if offsets_mm is None:
        n = 3 if num_robots is None else int(num_robots)
        if formation_radius_mm is None:
            formation_radius_mm = default_radius_mm(n, robot_radius_mm)
        radius_mm = check_float(formation_radius_mm, f"{OWNER}: formation_radius_mm", POSITIVE)
        offsets = regular_offsets(n, radius_mm).double().numpy()
    else:
        if formation_radius_mm is not None:
            raise ValueError(f"{OWNER}: give either offsets_mm or formation_radius_mm, not both")
        if isinstance(offsets_mm, torch.Tensor):
            offsets_mm = offsets_mm.detach().cpu().numpy()
        try:
            offsets = np.asarray(offsets_mm, dtype=np.float64)
        except (TypeError, ValueError) as e:
            raise ValueError(f"{OWNER}: offsets_mm must be a list of (x, y) mm pairs: {e}") from None
        if offsets.ndim != 2 or offsets.shape[1] != 2 or offsets.shape[0] < 2:
            raise ValueError(f"{OWNER}: offsets_mm must have shape (n >= 2, 2) of (x, y) mm, got shape {offsets.shape}")
        if not np.isfinite(offsets).all():
            raise ValueError(f"{OWNER}: offsets_mm must be finite, got {offsets.tolist()}")
        if num_robots is not None and num_robots != offsets.shape[0]:
            raise ValueError(f"{OWNER}: num_robots={num_robots} but {offsets.shape[0]} offsets were given")
    gaps = np.linalg.norm(offsets[:, None] - offsets[None], axis=-1)
    np.fill_diagonal(gaps, np.inf)
    i, j = np.unravel_index(np.argmin(gaps), gaps.shape)
    if gaps[i, j] < 2.0 * robot_radius_mm:
        raise ValueError(
            f"{OWNER}: offsets_mm of robot_{i} and robot_{j} are {gaps[i, j]:.1f} mm apart; robots of radius"
            f" {robot_radius_mm:g} mm would overlap on their references (need >= {2 * robot_radius_mm:g} mm)"
        )
    return offsets


def reference_speed_bound(leader: LeaderConfig, footprint_mm: float) -> float:
    """Fastest a reference point moves [mm/s]: leader speed + turn rate x footprint."""
    return leader.speed_mm_s + leader.turn_max_rad_s * footprint_mm


def build_formation_core(num_envs, num_robots, offsets_mm, formation_radius_mm, max_steps, device, kwargs):
    """The formation's `TrackCore` with the formation defaults; shared by `FormationEnv` (one
    world) and `make_batched("mrt_envs/Formation-v0", B)`.

    Returns (core, footprint [mm], inflation [cells]).
    """
    if "max_steps" in kwargs:
        raise TypeError(f"{OWNER}: the time limit is max_cycles (PettingZoo's name), not max_steps")
    # The robot radius sizes the default formation and the map inflation, before the core exists.
    robot_keys = {"robot"} | {f.name for f in dataclasses.fields(RobotConfig)}
    robot_kwargs = {k: v for k, v in kwargs.items() if k in robot_keys}
    robot = split_kwargs(OWNER, robot_kwargs, {"robot": RobotConfig}, {})[0]["robot"]
    offsets = formation_offsets(num_robots, offsets_mm, formation_radius_mm, robot.radius_mm)
    n = offsets.shape[0]
    # Plan the group path for the whole footprint with the mission's one rule
    # (`mrt_envs.maps.footprint_cells` with `GROUP_CLEARANCE_MM`: 4 and 3 cells for the triangle),
    # so that the env trains on the group grids the mission plans on.
    footprint_mm = round(float(np.linalg.norm(offsets, axis=1).max()), 3)  # float32 offsets: drop the noise
    inflate, border = footprint_cells(offsets, robot, GROUP_CLEARANCE_MM)
    defaults: dict[str, Any] = {}
    if not {"map", "source"} & set(kwargs):
        defaults.update(
            inflate_cells=inflate,
            min_start_goal_cells=DEFAULT_MIN_START_GOAL_CELLS,
            num_obstacles=3 if inflate <= 6 else 1,
        )
    if "source" not in kwargs:
        defaults.update(border_cells=border)
    if not {"leader", "turn_max_rad_s"} & set(kwargs):
        speed_mm_s = LeaderConfig(speed_mm_s=kwargs.get("speed_mm_s", LeaderConfig.speed_mm_s)).speed_mm_s  # validated
        defaults["turn_max_rad_s"] = leader_turn_limit(robot, speed_mm_s, footprint_mm)
    try:
        core = track_core(
            OWNER, num_envs, n, device=device, defaults=defaults,
            offsets_mm=torch.as_tensor(offsets, dtype=torch.float32), max_steps=max_steps, **kwargs,
        )
    except UnknownArgumentError as e:  # add this env's own keywords to the list
        own = "num_robots, offsets_mm, formation_radius_mm, max_cycles, render_mode, device"
        raise UnknownArgumentError(f"{e}; and {OWNER}'s own: {own}") from None
    src = core.source.cfg
    free_rows, free_cols = src.map.rows - 2 * src.border_cells, src.map.cols - 2 * src.border_cells
    if free_rows < 1 or free_cols < 1:
        raise ValueError(
            f"{OWNER}: the formation's footprint ({footprint_mm:.0f} mm + {robot.radius_mm:g} mm robot radius ="
            f" {border} cells from the wall) does not fit the {ARENA_WIDTH_MM:g} x {ARENA_HEIGHT_MM:g} mm arena;"
            " use smaller offsets"
        )
    free_diag = math.hypot(free_rows - 1, free_cols - 1)
    if src.map.min_start_goal_cells > free_diag:
        raise ValueError(
            f"{OWNER}: min_start_goal_cells={src.map.min_start_goal_cells!r} exceeds {free_diag:.1f}, the diagonal"
            f" of the {free_rows} x {free_cols} cells a leader of this formation may use; lower it"
        )
    return core, footprint_mm, inflate


class FormationEnv(ParallelEnv):
    """n robots track reference points rigidly attached to a virtual leader.

    ## Description

    The formation phase of multi-robot object transport (thesis 3.1, 3.5). A virtual leader, a
    unicycle that a PID steers inside the env, follows an A* path planned on a random
    2000 x 1200 mm map whose obstacles are inflated by the formation's footprint (the largest
    offset plus the robot radius and `GROUP_CLEARANCE_MM`, in 50 mm cells) and whose border strip
    of the footprint's width is kept clear, so every reference point stays inside the arena: the group grid
    the mission plans on (`mrt_envs.maps.footprint_cells`). Robot i's reference is
    the leader's pose composed with its offset (x forward, y to the right, in the leader frame).
    Agents `robot_0` .. `robot_{n-1}` command their own wheels; each sees its own error (and, with
    `neighbours=True`, where the others are). Formation line k (k = 1..E) joins robot_{k-1} and
    robot_{k mod n} (E = n; the triangle's line1 = 0-1, line2 = 1-2, line3 = 2-0); its error is
    the robots' distance minus the ideal distance.

    Simulation, observation, reward and termination are `mrt_envs.core.drive.TrackCore` with one
    world; the env is a view over it (`env.core`).

    ## Action Space

    `Box(low=[-v_max, -w_max], high=[v_max, w_max], shape=(2,), float32)` per robot:

    | index | meaning | min | max | unit |
    |-------|---------|-----|-----|------|
    | 0 | linear speed v | -v_max_mm_s (-200) | v_max_mm_s (200) | mm/s |
    | 1 | angular speed w (positive turns from +x toward +y, clockwise on screen) | -w_max_rad_s (-2) | w_max_rad_s (2) | rad/s |

    Wheel speeds saturate at `wheel_max_mm_s`. An action outside the box, NaN or inf raises
    ValueError naming the agent (it is not clipped, in the AEC view either).

    ## Observation Space

    `Box(float32)` per robot, from the robot's camera pose (noisy under `disturbance`). "basic"
    has indices 0-1, "extended" 0-6 (what a Kanayama tracker needs); `neighbours=True` appends
    2 (n - 1) entries after them (D = 2 or 7 below).

    | index | meaning | min | max | unit |
    |-------|---------|-----|-----|------|
    | 0 | distance to the reference | 0 | reach | mm |
    | 1 | heading error: bearing of the reference in the robot frame | -pi | pi | rad |
    | 2 | reference x in the robot frame (ahead +) [extended] | -reach | reach | mm |
    | 3 | reference y in the robot frame (right +) [extended] | -reach | reach | mm |
    | 4 | reference's direction of motion minus robot heading [extended] | -pi | pi | rad |
    | 5 | reference speed [extended] | 0 | speed_mm_s + turn_max_rad_s x footprint (200) | mm/s |
    | 6 | reference turn rate (the leader's) [extended] | -turn_max_rad_s | turn_max_rad_s | rad/s |
    | D + 2k, D + 2k + 1 | k-th other robot (ascending index, self skipped): x, y in this robot's frame [neighbours] | -far | far | mm |
    | next 2 k | where this robot's reference will be after step j = 1..k, x, y in the robot frame [`preview_steps=k`] | -(reach + j dt_s 200) | reach + j dt_s 200 | mm |
    | last two | the (v, w) this robot was sent on the previous step, 0 after a reset [`last_command=True`] | -v_max, -w_max | v_max, w_max | mm/s, rad/s |

    `reach` is the farthest a robot gets from its reference: the episode aborts beyond
    `abort_error_mm`, plus twice what robot and reference move in one period, plus camera noise:
    `reach = max(abort_error_mm, 6 init_pos_noise_mm) + 2 dt_s (wheel_max_mm_s + speed_mm_s +
    turn_max_rad_s footprint) + 6 pose_noise_mm` (disturbance on); `far = 2 (footprint + reach)`.
    With the defaults reach = 270 mm, far = 780 mm for the triangle and 1155 mm for 16 robots;
    `env.bounds` holds footprint, reach and far.

    `state()` is `TrackCore.state()` [3 + 5 n + 2]: leader pose (x, y [mm], theta [rad]), every
    robot pose, every reference (x, y), the leader's (v [mm/s], w [rad/s]); `state_space` bounds
    positions by the arena grown by `reach`.

    ## Rewards

    Per robot and step (TrackCore): 1 - e / error_scale_mm (50 mm), floored at -3, e the true
    distance to the reference [mm]; minus collision_penalty (1) while the robot overlaps another;
    minus abort_penalty (100) on the failing step; minus command_change_cost (0: off) x
    (|dv| / v_max + |dw| / w_max), the change of its command since the previous step. A robot on
    its reference earns +1 per step.

    ## Starting State

    A fresh random map per reset (`num_obstacles` rectangles of 2-4 cells), with a start and goal
    at least `min_start_goal_cells` apart; the leader on the start cell facing the first waypoint;
    each robot on its reference with N(0, 10 mm) position noise and N(0, 0.1 rad) heading noise
    around the leader's heading (`TrackConfig`).

    ## Episode End

    - Termination, for all agents at once: success once the leader has stopped on the goal and
      every robot is within done_tolerance_mm (10 mm) of its reference; abort once any robot is
      farther than abort_error_mm (170 mm) from its reference.
    - Truncation after `max_cycles` steps (600 = 60 s at 10 Hz).

    Then `agents` is empty until the next `reset`. Infos, for every agent at reset and at every
    step (a fixed set of flat keys, so that TorchRL's `PettingZooWrapper` records all of them
    under ("agents", "info")):

    - "formation_errors_mm": float32 [E], line k at index k - 1 (the same for every agent);
    - "distance_error_mm": this robot's true distance to its reference;
    - "collision": this robot overlaps another; "leader_progress": fraction of waypoints passed;
      "is_success": the episode ended in success;
    - "episode_error_mean_mm", "episode_error_max_mm", "episode_error_min_mm": this robot's
      distance error over the steps so far (0 before the first), so on the final step the
      episode's statistics (tables 4.6, 4.7);
    - "rms_line_error_mm": the root mean square of this step's line errors
      (`TrackCore.rms_line_errors`); "episode_rms_line_error_mm": the root mean square of every
      line error over the steps so far (0 before the first): the formation's tracking error.

    ## Arguments

    - `num_robots` (int >= 2; default 3, or the number of `offsets_mm`).
    - `offsets_mm` ((x, y) mm pairs in the leader frame): the formation; default
      `regular_offsets(n, formation_radius_mm)`, robot_0 ahead: the equilateral triangle for 3.
    - `formation_radius_mm`: radius of the default regular polygon; default 120 mm, grown so that
      neighbours stand >= 2.4 robot radii apart (`default_radius_mm`: 308 mm for 16 robots).
    - `max_cycles` (int, default 600): truncation; `render_mode` (None | "rgb_array"); `device`.
    - The shared flat keywords of `mrt_envs.envs.factories.track_core`: `obs_mode` ("basic" |
      "extended"), `neighbours`, `last_command`, `preview_steps` (`TrackCore`), `disturbance` (bool | dict |
      DisturbanceConfig), and any field of
      `MapConfig`, `PathSourceConfig`, `RobotConfig`, `LeaderConfig`, `TrackConfig` (or a whole
      instance as `map=`, `source=`, `robot=`, `leader=`, `track=`). The formation's own defaults
      for them, each replaced by what the caller passes:
      - `inflate_cells`, `border_cells` = `mrt_envs.maps.footprint_cells(offsets, robot,
        GROUP_CLEARANCE_MM)`, the mission's group grid rule: 4 and 3 for the triangle, 8 and 7
        for 16 robots;
      - `min_start_goal_cells` = 16 (800 mm): the thesis's 32 barely fit once the border is
        cleared (the leader's free area has a 37-cell diagonal for the triangle, 27 for 16
        robots); 16 fits every formation up to 16 robots and still gives a trip of several
        formation diameters;
      - `num_obstacles` = 3 (thesis 3.3) up to 6 cells of inflation (12 robots at the default
        spacing), else 1: three obstacles inflated by 7+ cells wall the 1200 mm-high arena off in
        most draws, and `sample_maps` would redraw them many times;
      - maps come from the lazily filled bank of `PathSourceConfig.bank_size` (fresh until full);
      - `turn_max_rad_s` = min(1.5, (v_max_mm_s - speed_mm_s) / footprint) (`leader_turn_limit`):
        1.0 rad/s for the triangle, 0.39 for 16 robots, so that the outermost reference never
        outruns a robot at full speed.

    Unknown keywords raise TypeError listing the valid ones. `reset(seed=...)` seeds the core's
    generator, the only source of randomness (maps, start noise, disturbance); the first reset
    without a seed draws one from the OS, as Gymnasium does; `options` is accepted and unused.

    ## Version History

    - v0: initial version.
    """

    metadata = {"name": "formation_v0", "render_modes": ["rgb_array"], "render_fps": 10, "is_parallelizable": True}

    def __init__(
        self,
        num_robots: int | None = None,
        offsets_mm: Sequence[Sequence[float]] | np.ndarray | torch.Tensor | None = None,
        formation_radius_mm: float | None = None,
        max_cycles: int = TIME_LIMITS["mrt_envs/Formation-v0"],
        render_mode: str | None = None,
        device: torch.device | str = "cpu",
        **kwargs: Any,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            modes = self.metadata["render_modes"]
            raise ValueError(f"{OWNER}: render_mode={render_mode!r}; choose None or one of {modes}")
        self.render_mode = render_mode
        check_time_limit(max_cycles, f"{OWNER}: max_cycles", allow_none=False)
        self.core, footprint_mm, inflate = build_formation_core(
            1, num_robots, offsets_mm, formation_radius_mm, max_cycles, device, kwargs
        )
        n = self.core.n
        self.max_cycles = max_cycles  # validates
        c = self.core
        self.robot, leader, track, dist = c.robot, c.leader.cfg, c.track, c.dist_cfg
        self.possible_agents = [f"robot_{i}" for i in range(n)]
        self.agents: list[str] = []
        self.edges = ring_edges(n)

        # Bounds (see the docstring): the farthest a robot strays from its reference, and from another robot.
        ref_speed_mm_s = reference_speed_bound(leader, footprint_mm)
        step_mm = 2.0 * self.robot.dt_s * (self.robot.wheel_max_mm_s + ref_speed_mm_s)
        noise_mm = 6.0 * dist.pose_noise_mm if dist.enabled else 0.0
        reach_mm = max(track.abort_error_mm, 6.0 * track.init_pos_noise_mm) + step_mm + noise_mm
        far_mm = 2.0 * (footprint_mm + reach_mm)
        self.bounds = {"footprint_mm": footprint_mm, "reach_mm": reach_mm, "far_mm": far_mm}
        pi = math.pi
        low, high = [0.0, -pi], [reach_mm, pi]
        if c.obs_mode == "extended":
            low += [-reach_mm, -reach_mm, -pi, 0.0, -leader.turn_max_rad_s]
            high += [reach_mm, reach_mm, pi, ref_speed_mm_s, leader.turn_max_rad_s]
        if c.neighbours:
            low += [-far_mm] * (2 * (n - 1))
            high += [far_mm] * (2 * (n - 1))
        ahead = preview_bounds(reach_mm, c.preview_steps, self.robot.dt_s, ref_speed_mm_s)
        low, high = low + [-b for b in ahead], high + ahead
        if c.last_command:
            low += [-self.robot.v_max_mm_s, -self.robot.w_max_rad_s]
            high += [self.robot.v_max_mm_s, self.robot.w_max_rad_s]
        assert len(low) == c.obs_dim
        r = self.robot
        self.observation_spaces = {a: box(low, high) for a in self.possible_agents}
        self.action_spaces = {
            a: wheel_action_box(r) for a in self.possible_agents
        }
        x_lo, x_hi = -reach_mm, ARENA_WIDTH_MM + reach_mm
        y_lo, y_hi = -reach_mm, ARENA_HEIGHT_MM + reach_mm
        pose_lo, pose_hi = [x_lo, y_lo, -pi], [x_hi, y_hi, pi]
        s_lo = pose_lo * (1 + n) + [x_lo, y_lo] * n + [0.0, -leader.turn_max_rad_s]
        s_hi = pose_hi * (1 + n) + [x_hi, y_hi] * n + [leader.speed_mm_s, leader.turn_max_rad_s]
        assert len(s_lo) == c.state_dim
        self.state_space = box(s_lo, s_hi)

        self._seeded = False
        self._trails: list[np.ndarray] = []
        self._line_sq_sum, self._line_steps = 0.0, 0  # sum of squared RMS line errors, steps (episode)

    # ----------------------------------------------------------------------------- spaces

    def observation_space(self, agent: str) -> spaces.Box:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        return self.action_spaces[agent]

    @property
    def max_cycles(self) -> int:
        return self.core.max_steps

    @max_cycles.setter
    def max_cycles(self, value: int) -> None:
        self.core.max_steps = check_time_limit(value, f"{OWNER}: max_cycles", allow_none=False)

    # ----------------------------------------------------------------------------- episode

    def reset(self, seed: int | None = None, options: dict | None = None):
        if check_seed(seed, OWNER) is not None:
            self.core.seed(seed)
            self._seeded = True
        elif not self._seeded:
            self.core.seed(int(np.random.SeedSequence().entropy) % 2**63)  # OS entropy, as Gymnasium does
            self._seeded = True
        self.core.reset()
        self._line_sq_sum, self._line_steps = 0.0, 0
        self.agents = self.possible_agents[:]
        self._trails = [self.core.pose[0, :, :2].cpu().numpy()] if self.render_mode else []
        return self._observations(), self._infos(torch.zeros(1, dtype=torch.bool))

    def step(self, actions: dict):
        if not self.core.initialised:
            raise RuntimeError(f"{OWNER}: step() called before reset(); call env.reset(seed=...) first")
        if not self.agents:
            raise RuntimeError(f"{OWNER}: the episode is over (env.agents is empty); call env.reset() before stepping")
        if not isinstance(actions, Mapping):
            raise ArgumentTypeError(
                f"{OWNER}: actions must be a dict {{agent: (v mm/s, w rad/s)}} keyed by {self.agents},"
                f" not {type(actions).__name__}"
            )
        missing = [a for a in self.agents if a not in actions]
        extra = [a for a in actions if a not in self.agents]
        if missing or extra:
            raise ValueError(
                f"{OWNER}: actions must have one entry per live agent {self.agents}; missing {missing}, unknown {extra}"
            )
        with np.errstate(over="ignore"):  # beyond float32: inf, refused by the core
            act = np.stack([check_real_array(actions[a], f"{OWNER}: action of {a}", (2,)) for a in self.agents])
            act = act.astype(np.float32)
        try:
            reward, terminated, truncated, success = self.core.step(torch.from_numpy(act).unsqueeze(0))
        except ValueError as e:
            space = self.action_spaces[self.agents[0]]
            ok = np.isfinite(act).all(axis=1) & (act >= space.low).all(axis=1) & (act <= space.high).all(axis=1)
            bad = [a for a, good in zip(self.agents, ok) if not good]
            raise ValueError(f"{OWNER}: invalid action for {bad}: {e}") from None
        obs = self._observations()
        self._line_sq_sum += float(self.core.rms_line_errors()[0]) ** 2
        self._line_steps += 1
        infos = self._infos(success)
        reward = reward[0].tolist()
        term, trunc = bool(terminated[0]), bool(truncated[0])
        rewards = {a: reward[i] for i, a in enumerate(self.agents)}
        terminations = dict.fromkeys(self.agents, term)
        truncations = dict.fromkeys(self.agents, trunc)
        if self.render_mode:
            self._trails.append(self.core.pose[0, :, :2].cpu().numpy())
        if term or trunc:
            self.agents = []
        return obs, rewards, terminations, truncations, infos

    def _observations(self) -> dict[str, np.ndarray]:
        obs = self.core.observation()[0].cpu().numpy().astype(np.float32, copy=False)
        return {a: obs[i].copy() for i, a in enumerate(self.possible_agents)}

    def _infos(self, success: torch.Tensor) -> dict[str, dict]:
        c = self.core
        lines = c.line_errors()[0].cpu().numpy().astype(np.float32)
        collide = c.collisions()[0].cpu().tolist()
        err = torch.linalg.vector_norm(c.references() - c.pose[..., :2], dim=-1)[0].cpu().tolist()
        progress = float(c.leader.progress()[0])
        ep = c.episode_errors()
        started = bool(c.steps[0] > 0)
        stats = {k: (ep[k][0].cpu().tolist() if started else [0.0] * c.n) for k in ("mean", "max", "min")}
        ok = bool(success[0])
        rms = float(c.rms_line_errors()[0])
        episode_rms = math.sqrt(self._line_sq_sum / self._line_steps) if self._line_steps else 0.0
        return {
            a: {
                "formation_errors_mm": lines.copy(),
                "distance_error_mm": err[i],
                "collision": bool(collide[i]),
                "leader_progress": progress,
                "is_success": ok,
                "episode_error_mean_mm": stats["mean"][i],
                "episode_error_max_mm": stats["max"][i],
                "episode_error_min_mm": stats["min"][i],
                "rms_line_error_mm": rms,
                "episode_rms_line_error_mm": episode_rms,
            }
            for i, a in enumerate(self.possible_agents)
        }

    def state(self) -> np.ndarray:
        if not self.core.initialised:
            raise RuntimeError(f"{OWNER}: state() called before reset(); call env.reset(seed=...) first")
        return self.core.state()[0].cpu().numpy().astype(np.float32, copy=False)

    # ----------------------------------------------------------------------------- rendering

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gymnasium.logger.warn(f"{OWNER}: render() without a render_mode; pass render_mode='rgb_array' at construction")
            return None
        if not self.core.initialised:
            raise RuntimeError(f"{OWNER}: render() called before reset(); call env.reset(seed=...) first")
        c = self.core
        obstacles = c.obstacles[:1]
        src = c.source.cfg
        free = ~rasterise(src.map, obstacles, src.border_cells)[0]
        count = int(c.leader.paths.count[0])
        path = c.leader.paths.wp[0, :count]
        trails = np.stack(self._trails, axis=1) if len(self._trails) > 1 else None
        lines = c.line_errors()[0].abs()
        t_s = int(c.steps[0]) * self.robot.dt_s
        text = f"t={t_s:.1f} s  progress {float(c.leader.progress()[0]):.0%}  max |line error| {float(lines.max()):.0f} mm"
        return draw_scene(
            obstacles[0],
            free=free,
            paths=[path],
            robots=c.pose[0],
            leader=c.leader.pose[0],
            references=c.references()[0],
            goals=[path[-1]],
            trails=list(trails) if trails is not None else None,
            text=text,
            robot_radius_mm=self.robot.radius_mm,
        )

    def close(self) -> None:
        self._trails = []


def parallel_env(**kwargs) -> FormationEnv:
    """The formation as a PettingZoo ParallelEnv; see `FormationEnv` for the arguments."""
    return FormationEnv(**kwargs)


def raw_env(**kwargs) -> parallel_to_aec_wrapper:
    """The AEC conversion of `parallel_env(**kwargs)`, without PettingZoo's order-enforcing wrapper."""
    return parallel_to_aec_wrapper(FormationEnv(**kwargs))


def env(**kwargs) -> AECEnv:
    """The AEC view: `parallel_to_aec(parallel_env(**kwargs))`, which enforces reset-before-step order.

    Actions outside the Box raise ValueError rather than being clipped, as in the parallel env.
    """
    return parallel_to_aec(FormationEnv(**kwargs))
