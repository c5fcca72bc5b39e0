"""Early end of GridPath evaluation episodes that have entered a loop.

A deterministic feed-forward policy (argmax Q, or a policy's mode) on a GridPath world is a
deterministic system: the map is static and the robot's dynamic state is the window of its
last ``FRAMES`` cells (the stacked crops are a function of them, ``s_cur`` of the cell). Once
that window repeats, every later step repeats the steps in between, until the time limit
truncates the episode; an untrained or failing planner spends most of its 1,000 steps in such
a loop (pushing into a wall is a loop of period 1). This module spots the repeat and
completes the episode in closed form: length ``max_steps``, success 0, and the return of the
rest of the episode as the loop's rewards repeated up to the time limit (float64 sums: equal
to the stepped return up to float32 rounding, see tests/test_train_cycles.py).

TorchRL's rollout has no such hook, and Gymnasium's ``TimeLimit`` cannot know that a policy
is deterministic, hence this hand-written piece. It applies only to the project's batched
GridPath env (``GridPathCore`` under the TorchRL wrappers); elsewhere ``CycleStopper.of``
returns None and the caller steps every episode out.
"""

from __future__ import annotations

from typing import Any

import torch
from torchrl.envs import EnvBase


def _grid_core(env: EnvBase) -> Any:
    """The ``GridPathCore`` under ``env``'s transforms, or None."""
    base = getattr(env, "base_env", env)
    core = getattr(base, "core", None)
    from mrt_envs.core.grid import GridPathCore

    return core if isinstance(core, GridPathCore) and core.max_steps is not None else None


class CycleStopper:
    """Tracks each world's window of recent cells in the current episode and tells when it
    has repeated; ``finish(i, ret, steps)`` gives the episode's closed-form end."""

    def __init__(self, core: Any) -> None:
        from mrt_envs.core.grid import FRAMES

        self.core, self.frames, self.max_steps = core, FRAMES, int(core.max_steps)
        n = core.num_envs
        self.seen: list[dict[tuple[int, ...], int]] = [{} for _ in range(n)]
        self.window: list[tuple[int, ...]] = [()] * n
        self.rewards: list[list[float]] = [[] for _ in range(n)]

    @classmethod
    def of(cls, env: EnvBase) -> CycleStopper | None:
        core = _grid_core(env)
        return cls(core) if core is not None else None

    def start(self, mask: torch.Tensor | None = None) -> None:
        """New episodes in the worlds of ``mask`` [B] (all when None): the frame stack starts
        as ``FRAMES`` copies of the start cell."""
        cells = self.core.cell.tolist()
        idx = range(len(cells)) if mask is None else mask.nonzero().flatten().tolist()
        for i in idx:
            self.window[i] = (cells[i],) * self.frames
            self.seen[i] = {self.window[i]: 0}
            self.rewards[i] = []

    def step(self, reward: torch.Tensor, running: torch.Tensor) -> list[int]:
        """After an env step (reward [B]; ``running`` [B]: the worlds whose episode goes on):
        the worlds whose window has just repeated."""
        cells, rewards = self.core.cell.tolist(), reward.reshape(-1).tolist()
        looped = []
        for i in running.nonzero().flatten().tolist():
            self.rewards[i].append(rewards[i])
            self.window[i] = (*self.window[i][1:], cells[i])
            t = len(self.rewards[i])
            first = self.seen[i].setdefault(self.window[i], t)
            if first != t:
                looped.append(i)
        return looped

    def finish(self, i: int) -> tuple[float, int]:
        """(return, length) of world i's episode if stepped to the time limit: the rewards since
        the window's first visit repeat until ``max_steps``."""
        r = self.rewards[i]
        t = len(r)
        first = self.seen[i][self.window[i]]
        loop = r[first:t]
        rest = self.max_steps - t
        full, part = divmod(rest, len(loop))
        total = sum(r) + full * sum(loop) + sum(loop[:part])
        return float(total), self.max_steps
