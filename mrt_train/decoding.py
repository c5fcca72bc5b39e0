"""Loop-free greedy decoding of a GridPath Q-policy: argmax Q over the moves to the least-visited cells.

A greedy planner (argmax Q in every state) fails on a map when its argmax leads back into a
state it has been in: it is deterministic, so it loops until the time limit (the failures of
``gridpath_best`` on held-out thesis maps are all such loops, a robot pushing into an obstacle
or cycling between cells; ``benchmarks/planner.py``). A planner knows where it has been.
:class:`LoopFreeQ` counts, per world and episode, the visits of every cell, and picks the
highest-Q move among those that end in a least-visited cell of the 8 ends: a cell not visited
yet while there is one (a move into an obstacle or a wall keeps the robot in its cell, which
is visited, so it is never chosen while another move is left); where every end is visited,
the ones visited least often (node counting: Koenig, Szymanski and Liu, "Efficient and
inefficient ant coverage methods", Annals of Mathematics and Artificial Intelligence 31,
2001), so a dead end is left instead of looped in: every pass round a loop raises its cells'
counts. Along an episode in which the greedy policy never steps back onto a visited cell (every
successful episode of an optimal planner), the decoded one plays the same moves: the decoding
changes only the steps where the greedy policy would step back onto its own trail.

The Q-values and the masked argmax are TorchRL's (``QValueModule(action_mask_key=...)``); the
visit counts are what TorchRL lacks (its ``ActionMask`` transform reads a mask the env
computes, and the env is the benchmark: it must not remember the episode for the policy), so
they are written here. The decoder is stateful: ``evaluate_episodes`` steps its episodes to the
end instead of cutting loops (``stateful = True``). It reads the robot's cell and the move
table from the env's ``GridPathCore``, as ``mrt_train.cycles`` does.

:class:`MirroredQ` makes the Q-function itself reflection-invariant: it plays the argmax of the
mean of the net's Q-values over the arena's 4 reflections of the crop, each view's moves mapped
back (``mrt_train.symmetry``): Q(s, a) = 1/4 sum_m Q_net(m(s), m(a)). Group averaging makes any
net invariant to the group (Puny et al., "Frame Averaging for Invariant and Equivariant Network
Design", ICLR 2022; for MDP symmetries, van der Pol et al., "MDP Homomorphic Networks", NeurIPS
2020); a net trained on reflected batches (``buffer.mirror``) has seen every view, and its four
views' errors partly cancel. It costs 4 forward passes per step and is stateless; the ``mirrored``
decodings are ``greedy`` and ``loop_free`` on that Q. The average is what TorchRL lacks (its
``QValueModule`` takes the net's values as they are).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.modules import QValueModule

from mrt_train.config import DECODING_HELP, DECODINGS, MIRRORED  # noqa: F401  (defined torch-free there, for the CLIs)

MASK_KEY = "action_mask"


def q_value_module(policy: Any) -> QValueModule:
    """The ``QValueModule`` inside a Q-policy (``QValueActor``); ValueError if there is none."""
    for module in policy.modules():
        if isinstance(module, QValueModule):
            return module
    raise ValueError(f"decoding loop_free needs a Q-value policy (dqn); {type(policy).__name__} has no "
                     "QValueModule: evaluate it with decoding greedy")


def least_visited_moves(core: Any, visits: np.ndarray) -> np.ndarray:
    """[B, NUM_ACTIONS] bool: the moves of each world's robot that end in a cell whose count in
    ``visits`` [B, rows * cols] is the smallest of the 8 ends (a blocked move ends in the robot's own cell)."""
    from mrt_envs.core.grid import NUM_ACTIONS

    b = np.arange(core.num_envs)
    cell = core.cell.numpy()
    ends = core.next_cell.numpy().reshape(core.num_envs, -1, NUM_ACTIONS)[b, cell]
    counts = visits[b[:, None], ends]
    return counts == counts.min(-1, keepdims=True)


class LoopFreeQ(TensorDictModuleBase):
    """``policy`` (a Q-policy writing ``action_value``) decoded loop-free on ``core``'s worlds (see
    the module docstring). Call it once per env step, after each reset, as a policy."""

    stateful = True  # remembers the episode: evaluate_episodes must not cut its loops

    def __init__(self, policy: Any, core: Any) -> None:
        super().__init__()
        self.policy, self.core = policy, core
        q = q_value_module(policy)
        self.select = QValueModule(action_space=q.action_space, action_value_key=q.action_value_key,
                                   action_mask_key=MASK_KEY, out_keys=list(q.out_keys), spec=q.spec)
        self.in_keys, self.out_keys = list(policy.in_keys), [*q.out_keys, MASK_KEY]
        self.visits = np.zeros((core.num_envs, core.cfg.rows * core.cfg.cols), dtype=np.int64)

    @classmethod
    def of(cls, policy: Any, env: Any) -> LoopFreeQ:
        """Decode ``policy`` on the GridPath env ``env`` (ValueError for any other env)."""
        from mrt_train.cycles import _grid_core

        core = _grid_core(env)
        if core is None:
            raise ValueError("decoding loop_free applies to the batched GridPath env only (mrt_envs/GridPath-v0 "
                             "or ToyGridPath); evaluate this env with decoding greedy")
        return cls(policy, core)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict = self.policy(tensordict)
        self.visits[self.core.steps.numpy() == 0] = 0  # a new episode (reset) in these worlds
        self.visits[np.arange(self.core.num_envs), self.core.cell.numpy()] += 1
        allowed = least_visited_moves(self.core, self.visits)
        values = tensordict.get(self.select.action_value_key)
        tensordict.set(MASK_KEY, torch.from_numpy(allowed).reshape(values.shape))
        tensordict = self.select(tensordict)
        return tensordict.set(self.select.action_value_key, values)  # the net's Q-values, not the masked ones


class MirroredQ(TensorDictModuleBase):
    """``policy`` (a Q-policy on GridPath crops: the last two observation dims are a crop centred
    on the robot, odd in both sizes) acting on its Q-values averaged over the arena's 4 reflections
    (see the module docstring). ``action_value`` is the averaged Q; stateless."""

    stateful = False

    def __init__(self, policy: Any) -> None:
        super().__init__()
        from mrt_train.symmetry import PERMUTATION_TABLE

        q = q_value_module(policy)
        values = [m for m in policy.modules() if isinstance(m, TensorDictModuleBase) and m is not q
                  and q.action_value_key in getattr(m, "out_keys", ()) and len(getattr(m, "in_keys", ())) == 1
                  and m is not policy]
        if not values:
            raise ValueError(f"decoding mirrored needs a Q-policy whose value net reads one observation; "
                             f"{type(policy).__name__} has none")
        self.policy, self.values = policy, values[0]
        self.select = QValueModule(action_space=q.action_space, action_value_key=q.action_value_key,
                                   out_keys=list(q.out_keys), spec=q.spec)
        self.register_buffer("perm", PERMUTATION_TABLE.clone(), persistent=False)
        self.in_keys, self.out_keys = list(self.values.in_keys), list(q.out_keys)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        from mrt_train.symmetry import MIRRORS

        key = self.values.in_keys[0]
        obs = tensordict.get(key)
        if obs.ndim < 2 or obs.shape[-1] % 2 == 0 or obs.shape[-2] % 2 == 0:
            raise ValueError(f"decoding mirrored: the observation {tuple(obs.shape)} is not a robot-centred "
                             "crop odd in both sizes (a GridPath crop, e.g. 47 x 79)")
        views = torch.stack([obs.flip([d for d, f in ((-2, rows), (-1, cols)) if f]) if rows or cols else obs
                             for rows, cols in MIRRORS])
        batch = tensordict.empty().expand(len(MIRRORS), *tensordict.batch_size).clone()
        q = self.values(batch.set(key, views)).get(self.select.action_value_key)  # [4, *B, 8]
        # view m's move perm[m][a] is move a of the original (a reflection is its own inverse)
        index = self.perm.reshape(len(MIRRORS), *[1] * (q.ndim - 2), -1).expand_as(q)
        tensordict.set(self.select.action_value_key, q.gather(-1, index).mean(0))
        return self.select(tensordict)


def decode(policy: Any, env: Any, decoding: str) -> Any:
    """``policy`` as is (``greedy``), wrapped in :class:`LoopFreeQ` (``loop_free``), or either on
    the reflection-averaged Q of :class:`MirroredQ` (``mirrored``, ``mirrored_loop_free``)."""
    from mrt_train.cycles import _grid_core

    if decoding == "greedy":
        return policy
    core = _grid_core(env) if decoding in DECODINGS else None
    if decoding in DECODINGS and core is None:
        raise ValueError(f"decoding {decoding} applies to the batched GridPath env only (mrt_envs/GridPath-v0 "
                         "or ToyGridPath); evaluate this env with decoding greedy")
    return decode_on_core(policy, core, decoding)


def decode_on_core(policy: Any, core: Any, decoding: str) -> Any:
    """``decode`` for a policy stepped on a ``GridPathCore`` directly (the mission planner)."""
    if decoding not in DECODINGS:
        raise ValueError(f"decoding {decoding!r}: expected one of {', '.join(DECODINGS)}")
    if decoding in MIRRORED:
        from mrt_train.ensemble import EnsembleQ

        # an ensemble's mean over its members' reflection-averaged Q (MirroredQ reads one value net)
        policy = policy.mirrored() if isinstance(policy, EnsembleQ) else MirroredQ(policy)
    return LoopFreeQ(policy, core) if decoding.endswith("loop_free") else policy
