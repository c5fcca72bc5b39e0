"""`mrt_envs/GridPath-v0`: learn to plan a path on the 24 x 40 grid (thesis 3.3)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

from mrt_envs.core.grid import NUM_ACTIONS
from mrt_envs.envs.factories import grid_core
from mrt_envs.maps import descend
from mrt_envs.render import draw_grid_labels
from mrt_envs.validation import check_seed


class GridPathEnv(gym.Env):
    """
    ## Description
    A robot on a 24 x 40 grid of 50 mm cells (the 2000 x 1200 mm arena) must reach a goal while
    avoiding three random rectangular obstacles (sides 2 to 4 cells, inflated by the robot
    radius). Start and goal are at least 32 cells apart (thesis 3.3). Obstacles, start and
    goal are redrawn at every reset. This is a view over `mrt_envs.core.grid.GridPathCore`
    with a batch of one; `mrt_envs.make_batched("mrt_envs/GridPath-v0", n)` steps n at once.

    ## Action Space
    `Discrete(8)`, table 3.2 in image coordinates (row 0 at the top):

    | Num | Move       |
    |-----|------------|
    | 0   | up-left    |
    | 1   | up         |
    | 2   | up-right   |
    | 3   | left       |
    | 4   | right      |
    | 5   | down-left  |
    | 6   | down       |
    | 7   | down-right |

    ## Observation Space
    `Box(-1, 2, (4, 43, 75), int8)` ("compact", default) or `Box(-1, 2, (4, 172, 300), int8)`
    ("thesis": the same upscaled x4). The last 4 crops of 43 x 75 cells centred on the robot,
    oldest first; cells outside the map read -1 (table 3.1):

    | Index          | Meaning                          | Min | Max | Unit  |
    |----------------|----------------------------------|-----|-----|-------|
    | [f, i, j]      | label of the cell at crop (i, j) | -1  | 2   | label |
    |                | in frame f (3 = newest)          |     |     |       |

    Labels: free 0, obstacle -1, goal 1, robot 2 (always at the crop centre [21, 37]).

    ## Rewards
    Table 3.3, in cells: a move to a free cell earns R = (S_prev - S_cur) - d, where S is the
    Euclidean distance to the goal and d the move length (1 or sqrt 2); a move into an
    obstacle or off the map earns -3 and the robot stays; reaching the goal earns 0. Any
    successful episode returns S_start - (path length), so `info["optimal_return"]`
    (S_start - A* length) is the best possible return.

    ## Starting State
    The robot on the random start cell; the 4 frames all show it there.

    ## Episode End
    Terminated on the goal; truncated after 1000 steps (the registration's TimeLimit).

    ## Info
    Every step: `expert_action` (A*'s optimal move from the current cell), `optimal_return`,
    `optimal_length` (A* from the start, cells), `is_success`. Reset also gives `grid` (24 x 40
    int8 labels without the robot), `start` and `goal` (row, col).

    ## Arguments
    `obs_mode` ("compact" | "thesis"), `crop` (odd rows, cols of the robot-centred crop; default
    the thesis's (43, 75); a crop of (2 rows - 1, 2 cols - 1) already sees the whole map, e.g.
    (15, 23) on an 8 x 12 map, and makes the image nets several times cheaper), and any field of `mrt_envs.maps.MapConfig`:
    `rows`, `cols`, `num_obstacles`, `obstacle_min_cells`, `obstacle_max_cells`,
    `min_start_goal_cells`, `inflate_cells`; `render_mode="rgb_array"`; `device`.

    ## Version History
    - v0: initial release.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, render_mode: str | None = None, device: str = "cpu", **kwargs: Any) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode={render_mode!r}: GridPath supports None or 'rgb_array'")
        self.render_mode = render_mode
        self.core = grid_core(1, device=device, **kwargs)
        self.observation_space = spaces.Box(-1, 2, self.core.obs_shape, dtype=np.int8)
        self.action_space = spaces.Discrete(NUM_ACTIONS)
        self._started = False
        self._astar_path: list | None = None
        self._trail: list[tuple[int, int]] = []
        self._cpu = self.core.device.type == "cpu"
        self._compact_cpu = self._cpu and self.core.obs_mode == "compact"
        self._action = torch.zeros(1, dtype=torch.long, device=self.core.device)
        self._action_np = np.zeros(1, dtype=np.int64)

    def _obs(self) -> np.ndarray:
        """A copy: the core's observations share the memory of their common frames, and Gymnasium
        users may write into what they are given (`env_checker` checks for shared memory)."""
        if self._compact_cpu:
            return self.core.frames_numpy()[0].copy()
        return self.core.observation()[0].cpu().numpy()  # thesis mode, or not the CPU: a new array

    def _info(self) -> dict[str, Any]:
        if self._cpu:  # one env on the CPU: read the expert table through numpy, no torch op
            expert = int(self.core.expert_numpy()[0])
        else:
            expert = self.core.expert_action().item()
        return {"expert_action": expert, **self._episode_info}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=check_seed(seed, "GridPath"))
        if seed is not None:
            self.core.seed(seed)
        elif not self._started:
            self.core.seed(int(self.np_random.integers(2**62)))
        self.core.reset()
        self._started = True
        c = self.core
        self._astar_path = None  # drawn by render(), planned on demand
        self._trail = [tuple(int(v) for v in c.start[0])]
        self._episode_info = {"optimal_return": float(c.optimal_return[0]), "optimal_length": float(c.optimal_length[0])}
        info = self._info()
        info.update(
            grid=self.core.grid_labels()[0].cpu().numpy(),
            start=tuple(int(v) for v in self.core.start[0]),
            goal=tuple(int(v) for v in self.core.goal[0]),
            is_success=False,
        )
        return self._obs(), info

    def step(self, action):
        if not self._started:
            raise RuntimeError("GridPath: step() called before reset(); call env.reset() first")
        if isinstance(action, np.ndarray):
            if action.size != 1:
                raise ValueError(f"GridPath: one action per step, got an array of shape {action.shape}")
            action = action.reshape(()).item()
        if isinstance(action, (bool, np.bool_)) or not isinstance(action, (int, np.integer)) or not 0 <= action < NUM_ACTIONS:
            raise ValueError(f"GridPath: action must be an integer in 0..7 (table 3.2), got {action!r}")
        if self._cpu:  # a reused [1] buffer (the core reads it within step()), no torch op
            self._action_np[0] = action
            reward, terminated, truncated = self.core.step_numpy(self._action_np, checked=True)
        else:
            self._action.fill_(int(action))
            reward, terminated, truncated = self.core.step(self._action, checked=True)
        info = self._info()
        term = bool(terminated[0])
        info["is_success"] = term
        if self.render_mode is not None:
            self._trail.append(tuple(int(v) for v in self.core.pos[0]))
        return self._obs(), float(reward[0]), term, bool(truncated[0]), info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if not self._started:
            raise RuntimeError("GridPath: render() before reset(); call env.reset() first")
        c = self.core
        if self._astar_path is None:
            cells, length = descend(c.cost[:1], c.start[:1])
            self._astar_path = cells[0, : int(length[0])].tolist()
        return draw_grid_labels(c.grid_labels()[0], robot=c.pos[0].tolist(), paths=[self._astar_path, self._trail])

