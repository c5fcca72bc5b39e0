"""A tiny batched stand-in for ``mrt_envs/GridPath-v0`` with the same TensorDict key layout.

The ``fake/ToyGridPath`` stand-in task (``mrt_train.config.STANDIN_ENV_IDS``, preset
``configs/standin/toygrid_ddqn_astar.yaml``, built by ``mrt_train.common.make_base_env``), so that
the GridPath pipeline - int8 label maps, categorical 8-way action, the ``expert_action`` key, demo
injection - runs in seconds in the trainer tests and for a user trying a config. It is a stand-in
task a config may name, not only a test double, so it lives beside the trainers.
It is not the thesis environment: an open ``height x width`` grid without obstacles, where the
expert (the greedy diagonal-first move) is optimal.

Keys, batch ``B``:
    observation     int8  [B, 4, H, W]  labels of table 3.1 (-1 outside/obstacle, 0 free, 1 goal,
                                        2 robot), the last four frames stacked
    expert_action   int64 [B]           optimal move from the current cell
    episode         int64 [B, 1]        the k-th episode the env started has id k (as GridPath's)
    action          int64 [B]           table 3.2: 0 up-left, 1 up, 2 up-right, 3 left, 4 right,
                                        5 down-left, 6 down, 7 down-right
    ("next", "reward") float32 [B, 1]   table 3.3: 0 at the goal (terminal), -3 hitting the border
                                        (robot stays), else (S_prev - S_cur) - d, distances in cells
    done / terminated / truncated [B, 1] bool; truncated at ``max_steps``
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase

from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

# table 3.2, (d_row, d_col) in image coordinates
MOVES = torch.tensor([[-1, -1], [-1, 0], [-1, 1], [0, -1], [0, 1], [1, -1], [1, 0], [1, 1]])
FRAMES = 4


class ToyGridPath(EnvBase):
    """Open-grid GridPath stand-in; see the module docstring for keys and rewards.

    Args:
        num_envs: batch size.
        height, width: grid size in cells.
        max_steps: truncation length.
        min_start_goal_cells: minimum Chebyshev distance between start and goal.
        device: torch device.
    """

    def __init__(self, num_envs: int = 1, height: int = 8, width: int = 12, max_steps: int = 50,
                 min_start_goal_cells: int = 4, device: str = "cpu") -> None:
        super().__init__(batch_size=torch.Size([num_envs]), device=device)
        if min_start_goal_cells >= max(height, width):
            raise ValueError("min_start_goal_cells must be below max(height, width)")
        self.height, self.width, self.max_steps = height, width, max_steps
        self.min_start_goal_cells = min_start_goal_cells
        b = (num_envs,)
        self.observation_spec = Composite(
            observation=Bounded(-1, 2, shape=(*b, FRAMES, height, width), dtype=torch.int8, device=device),
            expert_action=Categorical(8, shape=b, device=device),
            episode=Unbounded(shape=(*b, 1), dtype=torch.int64, device=device),
            shape=b,
        )
        self.action_spec = Categorical(8, shape=b, device=device)
        self.reward_spec = Unbounded(shape=(*b, 1), device=device)
        self.done_spec = Composite(
            done=Categorical(2, shape=(*b, 1), dtype=torch.bool, device=device),
            terminated=Categorical(2, shape=(*b, 1), dtype=torch.bool, device=device),
            truncated=Categorical(2, shape=(*b, 1), dtype=torch.bool, device=device),
            shape=b,
        )
        self.rng = torch.Generator(device="cpu").manual_seed(0)
        self.pos = torch.zeros(*b, 2, dtype=torch.long)
        self.goal = torch.zeros(*b, 2, dtype=torch.long)
        self.steps = torch.zeros(b, dtype=torch.long)
        self.frames = torch.zeros(*b, FRAMES, height, width, dtype=torch.int8)
        self.episode = torch.zeros(b, dtype=torch.long)
        self.episodes_started = torch.zeros((), dtype=torch.long)

    def _set_seed(self, seed: int | None) -> None:
        self.rng.manual_seed(int(seed) if seed is not None else 0)

    def get_extra_state(self) -> dict[str, torch.Tensor]:
        """The simulation state (plain tensor copies: cells, step counts, frames, the generator),
        so that ``env.state_dict()`` / ``load_state_dict()`` continue episodes in flight bit for bit."""
        return {"generator": self.rng.get_state(), "pos": self.pos.clone(), "goal": self.goal.clone(),
                "steps": self.steps.clone(), "frames": self.frames.clone(), "episode": self.episode.clone(),
                "episodes_started": self.episodes_started.clone()}

    def set_extra_state(self, state: dict[str, torch.Tensor]) -> None:
        for name in ("pos", "goal", "steps", "frames"):
            if state[name].shape != getattr(self, name).shape:
                raise ValueError(f"ToyGridPath: saved {name} has shape {tuple(state[name].shape)}, this env "
                                 f"{tuple(getattr(self, name).shape)} (another num_envs or grid size)")
            setattr(self, name, state[name].clone())
        for name in ("episode", "episodes_started"):  # absent from states saved before them
            if name in state:
                setattr(self, name, state[name].clone())
        self.rng.set_state(state["generator"])

    def _map(self, idx: torch.Tensor) -> torch.Tensor:
        grid = torch.zeros(len(idx), self.height, self.width, dtype=torch.int8)
        rows = torch.arange(len(idx))
        grid[rows, self.goal[idx, 0], self.goal[idx, 1]] = 1
        grid[rows, self.pos[idx, 0], self.pos[idx, 1]] = 2
        return grid

    def _expert(self) -> torch.Tensor:
        delta = (self.goal - self.pos).sign()  # diagonal first, then straight: optimal on an open 8-grid
        match = (MOVES.unsqueeze(0) == delta.unsqueeze(1)).all(-1)  # [B, 8]
        return torch.where(match.any(-1), match.float().argmax(-1), torch.zeros_like(self.steps))

    def _obs(self) -> TensorDict:
        return TensorDict({"observation": self.frames.clone().to(self.device),
                           "expert_action": self._expert().to(self.device),
                           "episode": self.episode.unsqueeze(-1).to(self.device)}, batch_size=self.batch_size,
                          device=self.device)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        if tensordict is not None and "_reset" in tensordict.keys():
            idx = tensordict["_reset"].reshape(-1).cpu().nonzero().squeeze(-1)
        else:
            idx = torch.arange(self.batch_size[0])
        n = len(idx)
        if n:
            pos = torch.stack([torch.randint(self.height, (n,), generator=self.rng),
                               torch.randint(self.width, (n,), generator=self.rng)], -1)
            goal = pos.clone()
            bad = torch.ones(n, dtype=torch.bool)
            while bad.any():  # resample goals closer than min_start_goal_cells
                k = int(bad.sum())
                goal[bad] = torch.stack([torch.randint(self.height, (k,), generator=self.rng),
                                         torch.randint(self.width, (k,), generator=self.rng)], -1)
                bad = (goal - pos).abs().max(-1).values < self.min_start_goal_cells
            self.pos[idx], self.goal[idx], self.steps[idx] = pos, goal, 0
            self.episode[idx] = self.episodes_started + torch.arange(1, n + 1)
            self.episodes_started += n
            self.frames[idx] = self._map(idx).unsqueeze(1).expand(-1, FRAMES, -1, -1)
        out = self._obs()
        false = torch.zeros(*self.batch_size, 1, dtype=torch.bool, device=self.device)
        out.update({"done": false, "terminated": false.clone(), "truncated": false.clone()})
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict["action"].reshape(-1).long().cpu()
        if ((action < 0) | (action > 7)).any():
            raise ValueError(f"GridPath actions are 0..7, got {action.tolist()}")
        new = self.pos + MOVES[action]
        inside = (new[:, 0] >= 0) & (new[:, 0] < self.height) & (new[:, 1] >= 0) & (new[:, 1] < self.width)
        s_prev = (self.goal - self.pos).float().norm(dim=-1)
        self.pos = torch.where(inside.unsqueeze(-1), new, self.pos)
        s_cur = (self.goal - self.pos).float().norm(dim=-1)
        move = MOVES[action].float().norm(dim=-1)
        reached = (self.pos == self.goal).all(-1)
        reward = torch.where(inside, (s_prev - s_cur) - move, torch.full_like(s_prev, -3.0))
        reward = torch.where(reached, torch.zeros_like(reward), reward)
        self.steps += 1
        truncated = (self.steps >= self.max_steps) & ~reached
        idx = torch.arange(self.batch_size[0])
        self.frames = torch.cat([self.frames[:, 1:], self._map(idx).unsqueeze(1)], 1)
        out = self._obs()
        dev = self.device
        out.update({
            "reward": reward.unsqueeze(-1).to(dev),
            "terminated": reached.unsqueeze(-1).to(dev),
            "truncated": truncated.unsqueeze(-1).to(dev),
            "done": (reached | truncated).unsqueeze(-1).to(dev),
        })
        return out
