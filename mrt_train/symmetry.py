"""Mirror augmentation of sampled GridPath transitions (``buffer.mirror``): the rectangle's 4 symmetries.

A GridPath task is invariant under the left-right and the up-down reflection of the arena: the
maps' distribution (obstacle rectangles, start and goal drawn uniformly: ``mrt_envs.maps.sample_maps``),
the moves (8-connected, their costs) and the reward (table 3.3: distances to the goal and move
lengths) all are. The observation is a crop centred on the robot, odd in both sizes, so the
reflected crop is the crop of the reflected world around the robot's reflected cell, and a
sampled transition (s, a, r, s') reflected, (m(s), m(a), r, m(s')), with its A* labels
(``expert_action``, ``optimal_actions``) relabelled the same way, is a transition of the
reflected map: the buffer's states stand for 4 times the maps the agent played, at no extra
update cost. tests/test_symmetry.py checks it on the env itself (the reflected map's crops,
shortest-path moves and rewards are the reflected ones of the original, step for step).

This is DrQ's idea (Kostrikov, Yarats and Fergus, "Image Augmentation Is All You Need", ICLR
2021: augment the replay samples) with exact symmetries instead of random shifts. TorchRL has
image transforms for envs, not a replay-sample transform that also relabels discrete actions,
hence this module.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from mrt_envs.geometry import ACTION_DELTAS

# the transforms, by index: 0 identity, 1 left-right (columns reversed), 2 up-down (rows), 3 both
MIRRORS = ((False, False), (False, True), (True, False), (True, True))
OBSERVATION_KEYS = ("observation", ("next", "observation"))
MOVE_KEYS = ("action", "expert_action", ("next", "expert_action"))  # one move index per sample
MOVE_SET_KEYS = ("optimal_actions", ("next", "optimal_actions"))  # [N, 8] bool, one entry per move


def move_permutation(flip_rows: bool, flip_cols: bool) -> torch.Tensor:
    """[8] int64: ``perm[a]`` is the move that move ``a`` becomes in the reflected world
    (``ACTION_DELTAS``' (d_row, d_col) with the reflected signs). A reflection is its own inverse,
    so ``perm[perm[a]] == a``."""
    index = {delta: i for i, delta in enumerate(ACTION_DELTAS)}
    return torch.tensor([index[(-dr if flip_rows else dr, -dc if flip_cols else dc)] for dr, dc in ACTION_DELTAS])


PERMUTATIONS = tuple(move_permutation(*m) for m in MIRRORS)
PERMUTATION_TABLE = torch.stack(PERMUTATIONS)  # [4, 8]


def mirror(batch: TensorDictBase, which: torch.Tensor) -> TensorDictBase:
    """``batch`` (1-D, GridPath transitions) with sample ``i`` reflected by ``MIRRORS[which[i]]``;
    a shallow copy: the input's tensors are not written. The observations' last two dims are the
    crop's rows and columns; every key that is neither an observation nor a move is a scalar the
    reflection keeps (reward, done, returns, episode ids)."""
    if batch.batch_dims != 1 or which.shape != batch.shape:
        raise ValueError(f"mirror: expected a 1-D batch and one transform index per sample, got batch "
                         f"{tuple(batch.shape)} and which {tuple(which.shape)}")
    if "observation" not in batch.keys():
        raise KeyError("mirror: the batch has no 'observation' (a GridPath transition batch has)")
    out = batch.clone(False)
    perm = PERMUTATION_TABLE[which]  # [N, 8]: each sample's move permutation
    for key in set(batch.keys(True, True)) & {*OBSERVATION_KEYS, *MOVE_KEYS, *MOVE_SET_KEYS}:
        value = batch.get(key)  # read, never written: the new values are new tensors
        if key in OBSERVATION_KEYS:
            value = _reflect_images(value, which)
        elif key in MOVE_KEYS:
            value = perm.gather(1, value.reshape(-1, 1).long()).reshape(value.shape).to(value.dtype)
        else:  # a move set: new[:, perm[a]] = old[:, a], i.e. new[:, j] = old[:, perm[j]] (perm is its own inverse)
            value = value.gather(-1, perm)
        out.set(key, value)
    return out


def _reflect_images(images: torch.Tensor, which: torch.Tensor) -> torch.Tensor:
    """[N, ..., H, W] with sample i's last two dims reflected by ``MIRRORS[which[i]]``: one gather
    over the flattened H x W (masked ``flip``s per reflection took 2-4x as long at gridpath_best's batch)."""
    n, (h, w) = images.shape[0], images.shape[-2:]
    rows, cols = torch.arange(h), torch.arange(w)
    flip = torch.tensor(MIRRORS)[which]  # [N, 2]: (rows, cols) reflected
    r = torch.where(flip[:, :1], h - 1 - rows, rows)
    c = torch.where(flip[:, 1:], w - 1 - cols, cols)
    flat = images.reshape(n, -1, h * w)
    index = (r[:, :, None] * w + c[:, None, :]).reshape(n, 1, h * w).expand_as(flat)
    return flat.gather(2, index).reshape(images.shape)


def random_mirror(batch: TensorDictBase) -> TensorDictBase:
    """``batch`` with each sample reflected by one of the 4 symmetries drawn uniformly (the
    global torch generator, as the replay buffer's sampler: a seeded run draws the same ones)."""
    return mirror(batch, torch.randint(0, len(MIRRORS), batch.shape))
