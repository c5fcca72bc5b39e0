"""Batched GridPath simulation: B independent 24 x 40 grid worlds stepped together.

The Gymnasium env (`mrt_envs.envs.GridPathEnv`) is this class with B = 1 and the TorchRL
env (`mrt_envs.make_batched("mrt_envs/GridPath-v0", B)`) wraps it directly.

Contract on returned tensors: every tensor this class hands out is never written to afterwards,
so collectors, replay buffers and ``env.rollout`` may keep references. Successive observations
share the memory of the frames they have in common (``observation``): read them, or copy one
before writing into it (the Gymnasium view hands out copies).
"""

from __future__ import annotations

import math
import weakref

import numpy as np
import torch
import torch.nn.functional as F

from mrt_envs.geometry import ACTION_COSTS, ACTION_DELTAS
from mrt_envs.maps import MapBatch, MapConfig, sample_maps
from mrt_envs.validation import (
    POSITIVE,
    ArgumentError,
    at_least,
    check_choice,
    check_device,
    check_int,
    check_seed,
    check_sizes,
    check_time_limit,
)

FREE, OBSTACLE, GOAL, ROBOT = 0, -1, 1, 2  # table 3.1
NUM_ACTIONS = 8
HIT_REWARD = -3.0  # table 3.3
FRAMES = 4
THESIS_UPSCALE = 4
OBS_MODES = ("compact", "thesis")
STRIP_BYTES = 64 * 2**20  # target size of one frame strip (see GridPathCore.observation)
FREE_STRIPS = 2  # released strips kept for reuse


def _release(free: list, buf: np.ndarray) -> None:
    """Finaliser of a strip: called once no tensor or array refers to its memory any more."""
    if len(free) < FREE_STRIPS:
        free.append(buf)


class GridPathCore:
    """B grid worlds with the reward of table 3.3 and the stacked crop observation of 3.3.

    Args:
        num_envs: batch size B.
        map_cfg: random map parameters.
        obs_mode: "compact" (4 x 43 x 75 int8) or "thesis" (the same upscaled x4: 4 x 172 x 300).
        crop: (rows, cols) of the robot-centred crop, odd; the thesis's 43 x 75.
        max_steps: truncate after this many steps (None: never; the Gymnasium registration
            adds the thesis's 1000-step TimeLimit instead).
        device: torch device.
    """

    def __init__(
        self,
        num_envs: int,
        map_cfg: MapConfig | None = None,
        obs_mode: str = "compact",
        crop: tuple[int, int] = (43, 75),
        max_steps: int | None = None,
        device: torch.device | str = "cpu",
    ) -> None:
        check_choice(obs_mode, "GridPath: obs_mode", OBS_MODES)
        num_envs = check_int(num_envs, "GridPath: num_envs", at_least(1))
        crop = check_sizes(crop, "GridPath: crop", 2, POSITIVE)
        if crop[0] % 2 == 0 or crop[1] % 2 == 0:
            raise ArgumentError(f"GridPath: crop={crop} must be two odd positive sizes (rows, cols), e.g. (43, 75)")
        max_steps = check_time_limit(max_steps, "GridPath: max_steps")
        self.cfg = map_cfg or MapConfig()
        self.num_envs, self.obs_mode, self.max_steps = num_envs, obs_mode, max_steps
        self.device = check_device(device, "GridPath")
        self.crop = crop
        self.half = (crop[0] // 2, crop[1] // 2)
        b, r, c = num_envs, self.cfg.rows, self.cfg.cols
        dev = self.device
        self.gen = torch.Generator(device=dev)
        self.gen.manual_seed(0)
        self.deltas = torch.tensor(ACTION_DELTAS, dtype=torch.long, device=dev)
        self.costs = torch.tensor(ACTION_COSTS, dtype=torch.float32, device=dev)
        self.bounds = torch.tensor((r, c), dtype=torch.long, device=dev)
        self.env_idx = torch.arange(b, device=dev)
        # every cell (row, col) [R*C, 2], which of its 8 neighbours lie inside the map [R*C, 8], and
        # their flat indices, clamped to the map [R*C, 8]: the same for every map
        self._grid_cells = torch.stack(torch.meshgrid(torch.arange(r, device=dev), torch.arange(c, device=dev),
                                                      indexing="ij"), dim=-1).view(-1, 2)
        nb = self._grid_cells.unsqueeze(1) + self.deltas
        self._inside = ((nb >= 0) & (nb < self.bounds)).all(dim=-1)
        nbc = torch.minimum(nb.clamp_min(0), self.bounds - 1)
        self._flat_nb = nbc[..., 0] * c + nbc[..., 1]
        self.free = torch.zeros(b, r, c, dtype=torch.bool, device=dev)
        self.obstacles = torch.zeros(b, self.cfg.num_obstacles, 4, dtype=torch.long, device=dev)
        self.cost = torch.zeros(b, r, c, device=dev)
        self.start = torch.zeros(b, 2, dtype=torch.long, device=dev)
        self.goal = torch.zeros(b, 2, dtype=torch.long, device=dev)
        self._cell = torch.zeros(b, dtype=torch.long, device=dev)  # robot cell, row * cols + col
        self.goal_cell = torch.zeros(b, dtype=torch.long, device=dev)
        self.next_cell = torch.zeros(b, r * c * NUM_ACTIONS, dtype=torch.long, device=dev)
        self.dist_goal = torch.zeros(b, r * c, device=dev)
        self.expert = torch.zeros(b, r * c, dtype=torch.long, device=dev)
        self.optimal_moves = torch.zeros(b, r * c, dtype=torch.uint8, device=dev)  # bit a: move a is optimal
        self.row_c = torch.arange(b, device=dev) * (r * c)  # flat offsets of each env's tables
        self.row_nc = self.row_c * NUM_ACTIONS
        self._s_cur = torch.zeros(b, device=dev)  # S of table 3.3 at the robot's cell
        self.steps = torch.zeros(b, dtype=torch.long, device=dev)
        # episode ids: the k-th episode this core started has id k (1, 2, ...; env order within a
        # reset), so a consumer can tell episodes apart from data alone (mrt_train's ExpertMixer)
        self.episode = torch.zeros(b, dtype=torch.long, device=dev)
        self.episodes_started = torch.zeros((), dtype=torch.long, device=dev)
        self.optimal_length = torch.zeros(b, device=dev)
        self.optimal_return = torch.zeros(b, device=dev)
        hr, hc = self.half
        self.labels = torch.full((b, r + 2 * hr, c + 2 * hc), OBSTACLE, dtype=torch.int8, device=dev)
        # Frames live in time-major strips [slots, B, h, w]; the observation is a view of the newest
        # FRAMES slots, and a slot is never written once an observation shows it (see observation()).
        self.strip_slots = max(2 * FRAMES, min(64, STRIP_BYTES // (b * crop[0] * crop[1])))
        self._free_strips: list[np.ndarray] = []  # released CPU strips, filled by _release
        self._strip, self._slot = self._new_strip(), FRAMES
        self._strip[:FRAMES] = 0
        self._frames: torch.Tensor | None = None  # the view of the newest FRAMES slots, made on demand
        # Crop gathers: torch's CPU advanced indexing over this strided view is ~100x slower
        # than numpy's (measured: 8 ms vs 7 us for one env), so the CPU path indexes a numpy
        # view sharing the tensor's memory; other devices use torch.
        # Small CPU batches move through numpy views of the same tables (`_move_numpy`).
        self.numpy_step = self.device.type == "cpu" and num_envs < 256
        # numpy views of tables that are only ever written in place (the CPU step, the crops)
        self._np = {name: getattr(self, name).numpy().reshape(-1) for name in (
            "next_cell", "dist_goal", "row_nc", "row_c", "goal_cell", "steps", "costs", "cell", "s_cur", "expert",
            "env_idx")} if self.device.type == "cpu" else {}
        if self.device.type == "cpu":
            self._windows = np.lib.stride_tricks.sliding_window_view(self.labels.numpy(), crop, axis=(1, 2))
            # the same windows with one index each, env * padded map size + row * padded cols + col:
            # index_select writes a large batch's crops straight into their slot (2x faster than
            # numpy's fancy indexing and a copy at 1024-4096 envs, measured on one thread)
            pr, pc = self.labels.shape[1:]
            self._flat_windows = self.labels.view(-1).as_strided(
                (b * pr * pc - (crop[0] - 1) * pc - (crop[1] - 1), *crop), (1, pc, 1))
            self._window_base = torch.arange(b) * (pr * pc)
            self._cell_window = (self._grid_cells[:, 0] * pc + self._grid_cells[:, 1]).contiguous()
        else:
            self._windows = self.labels.unfold(1, crop[0], 1).unfold(2, crop[1], 1)
        self.initialised = False

    @property
    def obs_shape(self) -> tuple[int, int, int]:
        k = THESIS_UPSCALE if self.obs_mode == "thesis" else 1
        return (FRAMES, self.crop[0] * k, self.crop[1] * k)

    def seed(self, seed: int) -> None:
        self.gen.manual_seed(check_seed(seed, "GridPath", allow_none=False))

    # every tensor that a reset or a step changes; the others are fixed by the constructor
    STATE = ("free", "obstacles", "cost", "start", "goal", "cell", "goal_cell", "next_cell", "dist_goal", "expert",
             "optimal_moves", "s_cur", "steps", "optimal_length", "optimal_return", "labels", "frames", "episode",
             "episodes_started")
    ADDED_STATE = ("episode", "episodes_started")  # absent from states saved before them: left at zero

    def state_dict(self) -> dict:
        """The whole simulation state as plain tensors (copies; None for an empty one) plus a bool:
        the worlds, the robots, the transition tables and the generator. ``load_state_dict`` of it
        on a core built with the same arguments continues bit for bit, episodes in flight included."""
        state = {name: getattr(self, name).clone() if getattr(self, name).numel() else None for name in self.STATE}
        return {**state, "generator": self.gen.get_state(), "initialised": bool(self.initialised)}

    def load_state_dict(self, state: dict) -> None:
        """Restores :meth:`state_dict`; fails naming the entry if a shape or dtype differs (another
        batch size, map size or crop)."""
        missing = [name for name in (*self.STATE, "generator", "initialised") if name not in state
                   and name not in self.ADDED_STATE]
        if missing:
            raise KeyError(f"GridPath.load_state_dict: missing entries {missing}")
        names = [name for name in self.STATE if name in state]
        for name in names:
            live, value = getattr(self, name), state[name]
            if value is None and live.numel() == 0:  # empty when saved (no obstacles): nothing to restore
                continue
            if value is None or value.shape != live.shape or value.dtype != live.dtype:
                saved = "empty" if value is None else f"{tuple(value.shape)} {value.dtype}"
                raise ValueError(f"GridPath.load_state_dict: {name} is {saved}, this core has {tuple(live.shape)} "
                                 f"{live.dtype}")
        for name in names:
            if state[name] is None:
                continue
            if name == "frames":  # slots shown by an observation are never written: new slots
                start = self._advance(FRAMES)
                self._strip[start : start + FRAMES] = self._native(state[name].to(self.device).transpose(0, 1))
            else:  # in place: numpy views (the CPU step, the crop windows) share these tensors' memory
                getattr(self, name).copy_(state[name])
        self.gen.set_state(state["generator"])
        self.initialised = bool(state["initialised"])

    def _native(self, t: torch.Tensor) -> np.ndarray | torch.Tensor:
        """``t`` as the strips' array type: a numpy view on the CPU, the tensor itself elsewhere."""
        return t.numpy() if isinstance(self._windows, np.ndarray) else t

    def _window(self, idx: torch.Tensor, pos: torch.Tensor | None) -> np.ndarray | torch.Tensor:
        """The robot-centred crop [n, h, w] of envs `idx` at cells `pos` [n, 2] (None: every
        env at its robot's cell): a new numpy array on the CPU, a tensor elsewhere."""
        if isinstance(self._windows, np.ndarray):
            if pos is None:
                r, c = np.divmod(self._np["cell"], self.cfg.cols)
            else:
                r, c = pos[:, 0].numpy(), pos[:, 1].numpy()
            win = self._windows[idx.numpy(), r, c]
        else:
            pos = self.pos if pos is None else pos
            win = self._windows[idx, pos[:, 0], pos[:, 1]]
        win[:, self.half[0], self.half[1]] = ROBOT
        return win

    def _new_strip(self) -> np.ndarray | torch.Tensor:
        """Memory for ``strip_slots`` frames of every env that no tensor or array refers to.

        On the CPU, a released strip or a new one: a fresh observation stack for 4096 envs is ~50 MB
        of new memory per step, and the page faults of a fresh allocation cost more than the copy.
        A numpy view ``handle`` made for this strip carries the finaliser that returns the memory to
        the free list; the strip is ``torch.from_numpy(handle).numpy()``, whose views (and
        ``torch.from_numpy`` of them, and every tensor, view, storage or array derived from those)
        keep ``handle`` alive: the finaliser runs only once nothing refers to the memory.
        Other devices allocate: their caching allocators recycle memory without page faults.
        """
        shape = (self.strip_slots, self.num_envs, *self.crop)
        if self.device.type != "cpu":
            return torch.empty(shape, dtype=torch.int8, device=self.device)
        buf = self._free_strips.pop() if self._free_strips else np.empty(shape, dtype=np.int8)
        handle = buf.view()
        weakref.finalize(handle, _release, self._free_strips, buf).atexit = False
        # numpy collapses a view's base to the array owning the memory (buf), which would skip
        # handle; the base of a view of this array is the array itself (its own base, a tensor,
        # is no array), and the tensor's storage holds handle
        return torch.from_numpy(handle).numpy()

    def _advance(self, k: int) -> int:
        """Makes room for ``k`` new slots after the newest frame and returns the first; starts a new
        strip when the current one is full, carrying over the frames the next observation still
        shows (FRAMES - k of them). The view of the old newest frames stays valid."""
        if self._slot + k > self.strip_slots:
            keep = max(FRAMES - k, 0)
            old, end = self._strip, self._slot
            self._strip = self._new_strip()
            self._strip[:keep] = old[end - keep : end]
            self._slot = keep
        start = self._slot
        self._slot += k
        self._frames = None
        return start

    @property
    def frames(self) -> torch.Tensor:
        """[B, FRAMES, h, w] int8: the newest frames, oldest first (a view into the current strip)."""
        if self._frames is None:
            newest = self._strip[self._slot - FRAMES : self._slot]
            if isinstance(newest, np.ndarray):  # from_numpy: ~3x cheaper than slicing a tensor
                self._frames = torch.from_numpy(newest.swapaxes(0, 1))
            else:
                self._frames = newest.transpose(0, 1)
        return self._frames

    def frames_numpy(self) -> np.ndarray:
        """CPU only: ``frames`` as a numpy view, without a torch call (the Gymnasium view's path);
        the same guarantee as ``observation``."""
        return self._strip[self._slot - FRAMES : self._slot].swapaxes(0, 1)

    @property
    def cell(self) -> torch.Tensor:
        """[B] int64 robot cell, row * cols + col; assigning copies into it (numpy views share it)."""
        return self._cell

    @cell.setter
    def cell(self, value: torch.Tensor) -> None:
        self._cell.copy_(value)

    @property
    def s_cur(self) -> torch.Tensor:
        """[B] float32 distance S (table 3.3) from each robot's cell to its goal; assigning copies."""
        return self._s_cur

    @s_cur.setter
    def s_cur(self, value: torch.Tensor) -> None:
        self._s_cur.copy_(value)

    @property
    def pos(self) -> torch.Tensor:
        """[B, 2] int64 (row, col) of each robot."""
        return torch.stack((torch.div(self.cell, self.cfg.cols, rounding_mode="floor"), self.cell % self.cfg.cols), dim=1)

    def reset(self, mask: torch.Tensor | None = None) -> None:
        """Draw new maps where `mask` [B] is True (all when None)."""
        idx = self.env_idx if mask is None else self.env_idx[mask.to(self.device)]
        n = idx.numel()
        if n == 0:
            return
        self.load(idx, sample_maps(self.cfg, n, self.gen, self.device))

    def load(self, idx: torch.Tensor, maps: MapBatch) -> None:
        """Start envs `idx` [n] on given maps (n of them, this core's grid shape), e.g. a map
        seen by the camera; `reset` loads freshly sampled ones through here."""
        n = idx.numel()
        dev = self.device
        rows, cols = self.cfg.rows, self.cfg.cols
        if maps.free.shape != (n, rows, cols):
            raise ValueError(f"GridPath.load: maps.free has shape {tuple(maps.free.shape)}, expected {(n, rows, cols)}")
        unreachable = ~torch.isfinite(maps.cost_to_go[torch.arange(n), maps.start[:, 0], maps.start[:, 1]])
        if bool(unreachable.any()):
            raise ValueError(f"GridPath.load: the goal is unreachable from the start in maps {unreachable.nonzero().flatten().tolist()}")
        maps = MapBatch(*(t.to(dev) for t in (maps.free, maps.obstacles, maps.start, maps.goal, maps.cost_to_go)))
        ar = torch.arange(n, device=dev)
        self.free[idx], self.obstacles[idx], self.cost[idx] = maps.free, maps.obstacles, maps.cost_to_go
        self.start[idx], self.goal[idx] = maps.start, maps.goal
        self.cell[idx] = maps.start[:, 0] * cols + maps.start[:, 1]
        self.goal_cell[idx] = maps.goal[:, 0] * cols + maps.goal[:, 1]
        self.steps[idx] = 0
        self.episode[idx] = self.episodes_started + torch.arange(1, n + 1, device=dev)
        self.episodes_started += n
        # Transition tables, so a step is a few gathers: the next cell of every (cell, action)
        # (the same cell when the move is illegal), the distance S of every cell to the goal,
        # and A*'s move from every cell.
        cells, inside, flat_nb = self._grid_cells, self._inside, self._flat_nb
        legal = inside & maps.free.view(n, -1).index_select(1, flat_nb.view(-1)).view(n, -1, NUM_ACTIONS)
        here = torch.arange(rows * cols, device=dev).view(1, -1, 1)
        self.next_cell[idx] = torch.where(legal, flat_nb, here).view(n, -1)
        diff = (cells.unsqueeze(0) - maps.goal.unsqueeze(1)).float()
        self.dist_goal[idx] = torch.hypot(diff[..., 0], diff[..., 1])
        self.s_cur.copy_(self.dist_goal.view(-1).index_select(0, self.row_c + self.cell))  # S of table 3.3 now
        self.expert[idx], self.optimal_moves[idx] = self._expert_table(maps.cost_to_go)
        length = maps.cost_to_go[ar, maps.start[:, 0], maps.start[:, 1]]
        # Any successful path earns sum (S_prev - S_cur - d) over its moves but the last (which
        # earns 0): it telescopes to S_start - length, so the best return is S_start - A* length.
        self.optimal_length[idx] = length
        self.optimal_return[idx] = torch.hypot(*(maps.start - maps.goal).float().unbind(-1)) - length
        hr, hc = self.half
        lab = torch.where(maps.free, FREE, OBSTACLE).to(torch.int8)
        lab[ar, maps.goal[:, 0], maps.goal[:, 1]] = GOAL
        self.labels[idx, hr : hr + rows, hc : hc + cols] = lab  # internal: never handed out
        # slots shown by an observation are never written: FRAMES new ones, copies of the newest
        # ones but for the envs loaded here, which show their start FRAMES times
        newest = self._strip[self._slot - FRAMES : self._slot]
        start = self._advance(FRAMES)
        new = self._strip[start : start + FRAMES]
        new[...] = newest
        new[:, self._native(idx)] = self._window(idx, maps.start)[None]
        self.initialised = True

    # Two path costs a + b sqrt(2) with a, b below 64 differ by more than 0.01 unless equal
    # (|29 sqrt(2) - 41| = 0.012 is the closest pair in range): this tolerance only absorbs rounding.
    TIE_TOL = 1e-3

    def _expert_table(self, cost: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """A* from every cell: [n, R*C] int64 move (argmin over neighbours of move cost +
        cost-to-go; the lowest action index among ties) and [n, R*C] uint8, bit a set where move a
        is optimal too (every move that starts a shortest path)."""
        n, rows, cols = cost.shape
        p = F.pad(cost, (1, 1, 1, 1), value=math.inf)
        # one [n, R, C] tensor per move, min / argmin in a loop: no [n, R, C, 8] stack (its
        # reductions cost ~25x more on a small batch, measured with 2 threads)
        vals = [p[:, 1 + dr : 1 + dr + rows, 1 + dc : 1 + dc + cols] + c for (dr, dc), c in zip(ACTION_DELTAS, ACTION_COSTS)]
        best, move = vals[0], torch.zeros(cost.shape, dtype=torch.long, device=cost.device)
        for a, v in enumerate(vals[1:], start=1):
            better = v < best  # strict: the lowest action index among ties, as argmin
            best = torch.minimum(best, v)
            move.masked_fill_(better, a)
        bits = torch.zeros(cost.shape, dtype=torch.uint8, device=cost.device)
        for a, v in enumerate(vals):
            bits |= ((v <= best + self.TIE_TOL) & torch.isfinite(v)).to(torch.uint8) << a
        return move.view(n, -1), bits.view(n, -1)

    def step(self, action: torch.Tensor, checked: bool = False) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Move every robot. Returns reward [B] float32, terminated [B], truncated [B] bool.

        `checked=True` skips the action validation when the caller has done it already
        (the Gymnasium view validates its Python integer).
        """
        if not self.initialised:
            raise RuntimeError("GridPath: step() called before reset(); call reset() first")
        if not checked:
            if action.shape != (self.num_envs,):
                raise ValueError(f"GridPath: action shape {tuple(action.shape)} != ({self.num_envs},)")
            if action.dtype.is_floating_point or action.dtype == torch.bool or action.is_complex():
                raise ValueError(f"GridPath: actions are integer indices 0..7, got dtype {action.dtype}")
            if self.numpy_step and action.device.type == "cpu":  # numpy's checks cost less per call
                return tuple(torch.from_numpy(x) for x in self.step_numpy(action.numpy()))
            lo, hi = torch.aminmax(action)
            if lo < 0 or hi >= NUM_ACTIONS:
                raise ValueError(f"GridPath: actions must be in 0..7 (table 3.2), got {action.tolist()[:8]}")
            action = action.to(self.device, torch.long)
        if self.numpy_step:
            return tuple(torch.from_numpy(x) for x in self.step_numpy(action.numpy(), checked=True))
        reward, terminated, truncated = self._move_torch(action)
        self._push_frame()
        return reward, terminated, truncated

    def step_numpy(self, action: np.ndarray, checked: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``step`` through numpy on a CPU core: [B] int actions in, numpy reward, terminated,
        truncated out, no torch call (the Gymnasium view's path; ``checked`` as in ``step``)."""
        if not self.initialised:
            raise RuntimeError("GridPath: step() called before reset(); call reset() first")
        if not checked:
            action = np.asarray(action)
            if action.shape != (self.num_envs,):
                raise ValueError(f"GridPath: action shape {action.shape} != ({self.num_envs},)")
            if action.dtype.kind not in "iu":
                raise ValueError(f"GridPath: actions are integer indices 0..7, got dtype {action.dtype}")
            if action.min() < 0 or action.max() >= NUM_ACTIONS:
                raise ValueError(f"GridPath: actions must be in 0..7 (table 3.2), got {action.tolist()[:8]}")
        out = self._move_one(int(action[0])) if self.num_envs == 1 else self._move_numpy(action)
        self._push_frame()
        return out

    def _push_frame(self) -> None:
        """Every robot's crop at its cell, written into a new slot."""
        slot = self._advance(1)  # first: it may start a new strip
        dst = self._strip[slot]
        if self.num_envs == 1 and isinstance(dst, np.ndarray):  # one env: a view, no index arrays
            dst[0] = self._windows[(0, *divmod(int(self._np["cell"][0]), self.cfg.cols))]
            dst[0, self.half[0], self.half[1]] = ROBOT
        elif isinstance(dst, np.ndarray) and not self.numpy_step:  # large batches: torch's gather
            at = self._window_base + self._cell_window.index_select(0, self.cell)
            torch.index_select(self._flat_windows, 0, at, out=torch.from_numpy(dst))
            dst[:, self.half[0], self.half[1]] = ROBOT
        else:
            dst[...] = self._window(self.env_idx, None)

    def _move_torch(self, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Table 3.3 for every env: new cells, reward, terminated, truncated."""
        cell = self.cell
        # flat index_select: on CPU far cheaper than gather or advanced indexing (measured)
        new = self.next_cell.view(-1).index_select(0, self.row_nc + cell * NUM_ACTIONS + action)
        s_cur = self.dist_goal.view(-1).index_select(0, self.row_c + new)
        terminated = new == self.goal_cell
        reward = torch.where(new != cell, self.s_cur - s_cur - self.costs.index_select(0, action), HIT_REWARD)
        reward = torch.where(terminated, 0.0, reward)
        self.s_cur.copy_(s_cur)  # in place: the CPU's numpy views share these tensors
        self.cell.copy_(new)
        self.steps += 1
        if self.max_steps is None:
            truncated = torch.zeros_like(terminated)
        else:
            truncated = (self.steps >= self.max_steps) & ~terminated
        return reward, terminated, truncated

    def _move_one(self, action: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """`_move_numpy` for one env on numpy scalars (float32 arithmetic, the same rounding):
        a numpy call on a one-element array costs ~1 us, an operation on a scalar ~0.1 us."""
        t = self._np
        cell = int(t["cell"][0])
        new = int(t["next_cell"][cell * NUM_ACTIONS + action])
        s_cur = t["dist_goal"][new]
        terminated = new == int(t["goal_cell"][0])
        if terminated:
            reward = np.float32(0.0)
        elif new != cell:
            reward = t["s_cur"][0] - s_cur - t["costs"][action]
        else:
            reward = np.float32(HIT_REWARD)
        t["s_cur"][0], t["cell"][0] = s_cur, new
        t["steps"][0] += 1
        truncated = self.max_steps is not None and not terminated and int(t["steps"][0]) >= self.max_steps
        return np.array([reward], dtype=np.float32), np.array([terminated]), np.array([truncated])

    def _move_numpy(self, action: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """`_move_torch` through numpy views of the same tensors (CPU, small batches): one torch
        op costs ~5-10 us of dispatch here against ~1 us for numpy on a handful of elements."""
        t = self._np  # numpy views of tables that are only ever written in place
        cell = t["cell"]
        new = t["next_cell"][t["row_nc"] + cell * NUM_ACTIONS + action]
        s_cur = t["dist_goal"][t["row_c"] + new]
        terminated = new == t["goal_cell"]
        reward = np.where(new != cell, t["s_cur"] - s_cur - t["costs"][action], np.float32(HIT_REWARD))
        reward[terminated] = 0.0
        t["s_cur"][:], cell[:] = s_cur, new
        steps = t["steps"]
        steps += 1
        if self.max_steps is None:
            truncated = np.zeros(self.num_envs, dtype=bool)
        else:
            truncated = (steps >= self.max_steps) & ~terminated
        return reward, terminated, truncated

    def observation(self) -> torch.Tensor:
        """[B, 4, h, w] int8 labels (table 3.1), the last frame newest; x4 upscaled in "thesis" mode.

        Never written to afterwards, nor is any view of it: a caller may keep it as long as it
        likes. In "compact" mode it is a view of 4 slots of a time-major frame strip
        ([slots, B, h, w], so not contiguous for B > 1; ``.contiguous()`` copies it); a step writes
        one new slot, a reset FRAMES new ones, and a strip's memory is reused only once nothing
        refers to it any more (``_new_strip``)."""
        if self.obs_mode == "thesis":
            return self.frames.repeat_interleave(THESIS_UPSCALE, dim=2).repeat_interleave(THESIS_UPSCALE, dim=3)
        return self.frames

    def expert_numpy(self) -> np.ndarray:
        """CPU only: ``expert_action`` as numpy, without a torch call."""
        t = self._np
        return t["expert"][t["row_c"] + t["cell"]]

    def expert_action(self) -> torch.Tensor:
        """[B] int64: A*'s optimal move from each robot's cell (arbitrary at the goal)."""
        return self.expert.view(-1).index_select(0, self.row_c + self.cell)

    def optimal_actions(self) -> torch.Tensor:
        """[B, 8] bool: the moves from each robot's cell that start a shortest path to the goal
        (``expert_action`` is one of them; several where paths tie, as 8-connected grids often do)."""
        bits = self.optimal_moves.view(-1).index_select(0, self.row_c + self.cell)
        shifts = torch.arange(NUM_ACTIONS, dtype=torch.uint8, device=bits.device)
        return ((bits.unsqueeze(-1) >> shifts) & 1).bool()

    def grid_labels(self) -> torch.Tensor:
        """[B, R, C] int8 map labels of table 3.1 without the robot (free 0, obstacle -1, goal 1)."""
        hr, hc = self.half
        return self.labels[:, hr : hr + self.cfg.rows, hc : hc + self.cfg.cols].clone()
