"""TorchRL views of the batched cores: `make_batched(env_id, num_envs, device=...)`.

Each class is a thin `EnvBase` over a core of batch size [num_envs]; per-env partial resets
come through the `_reset` key, as TorchRL collectors send them. Keys:

- GridPath: `observation` int8 [B, 4, 43, 75], `action` int64 [B] (Categorical(8)),
  `expert_action` int64 [B] (A*'s move), `optimal_actions` bool [B, 8] (every move that starts a
  shortest path; ties are common on an 8-connected grid), `optimal_return` [B, 1], `episode`
  int64 [B, 1] (the k-th episode the env started has id k: `GridPathCore.episode`).
- PathFollow / PointFollow: `observation` float32 [B, D], `action` float32 [B, 2] (v, w),
  `is_success` bool [B, 1], `distance_error` [B, 1] mm (PathFollow: to the current waypoint, what
  the robot aims at; PointFollow: to the moving reference point); with `tracking_error=True` also
  `tracking_error` [B, 1] mm, the distance to the reference itself (PathFollow: the cross-track
  distance to the reference path polyline, `PathFollowCore.cross_track_errors`, which costs about
  as much as a step at 1,024 robots, hence opt-in; PointFollow: the same as `distance_error`).
  Evaluation envs (`mrt_train.common.make_env(..., evaluation=True)`) turn it on.
- Formation: (`agents`, `observation`) [B, n, D], (`agents`, `action`) [B, n, 2],
  (`agents`, `reward`) [B, n, 1], `state` [B, S], `line_errors` [B, E] mm,
  (`agents`, `collision`) bool [B, n, 1]; done flags at the root [B, 1].
All: `reward` [B, 1] (except formation), `done`, `terminated`, `truncated` bool [B, 1].
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Binary, Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from mrt_envs import TIME_LIMITS
from mrt_envs.core.grid import NUM_ACTIONS
from mrt_envs.envs.factories import grid_core, path_follow_core, point_follow_core
from mrt_envs.validation import ArgumentError, at_least, check_int, check_real_dtype


def _done_spec(shape) -> Composite:
    return Composite(
        done=Categorical(2, shape=(*shape, 1), dtype=torch.bool),
        terminated=Categorical(2, shape=(*shape, 1), dtype=torch.bool),
        truncated=Categorical(2, shape=(*shape, 1), dtype=torch.bool),
        shape=shape,
    )


def _flags(terminated: torch.Tensor, truncated: torch.Tensor) -> dict[str, torch.Tensor]:
    return {
        "done": (terminated | truncated).unsqueeze(-1),
        "terminated": terminated.unsqueeze(-1),
        "truncated": truncated.unsqueeze(-1),
    }


def _reset_mask(tensordict: TensorDictBase | None, num_envs: int) -> torch.Tensor | None:
    if tensordict is None or "_reset" not in tensordict.keys():
        return None
    mask = tensordict.get("_reset")
    if mask.dtype != torch.bool or mask.numel() != num_envs:
        raise ArgumentError(
            f"'_reset' must be a bool mask of {num_envs} entries (one per env), got {mask.dtype} of shape {tuple(mask.shape)}"
        )
    return mask.reshape(num_envs)


class _CoreEnv(EnvBase):
    """Shared plumbing: batch size, seeding, and the first-reset guard."""

    def __init__(self, core, device) -> None:
        super().__init__(batch_size=torch.Size([core.num_envs]), device=torch.device(device))
        self.core = core
        self.num_envs = core.num_envs

    def _set_seed(self, seed: int | None) -> None:
        if seed is not None:
            self.core.seed(seed)

    def get_extra_state(self) -> dict:
        """The core's simulation state (``core.state_dict()``: plain tensors), so that
        ``env.state_dict()`` / ``env.load_state_dict()`` (torch.nn.Module's) save and restore the
        worlds, episodes in flight and the generator, not only the transforms' buffers."""
        return self.core.state_dict()

    def set_extra_state(self, state: dict) -> None:
        self.core.load_state_dict(state)

    reports_success = True  # an `is_success` key beside the done flags

    def _action(self, tensordict: TensorDictBase, key) -> torch.Tensor:
        """The action entry `key`, of the action spec's shape and a real dtype (before any reshape,
        which would hide a wrong shape of the same size)."""
        name = f"{type(self).__name__}: action {key!r}"
        if key not in tensordict.keys(include_nested=True):
            raise ArgumentError(f"{name} is missing from the tensordict; set it, e.g. td = env.rand_action(td)")
        action = tensordict.get(key)
        check_real_dtype(action.dtype, name)
        expected = tuple(self.full_action_spec[key].shape)
        if tuple(action.shape) != expected:
            raise ArgumentError(f"{name} has shape {tuple(action.shape)}; expected {expected} (see env.action_spec)")
        return action

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = _reset_mask(tensordict, self.num_envs)
        if not self.core.initialised:
            mask = None  # the first reset initialises every world
        self.core.reset(mask)
        zeros = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
        out = {**self._obs(), **_flags(zeros, zeros)}
        if self.reports_success:
            out["is_success"] = zeros.unsqueeze(-1)
        return TensorDict(out, batch_size=self.batch_size, device=self.device)


class GridPathBatched(_CoreEnv):
    """`mrt_envs/GridPath-v0` with B worlds (see `mrt_envs.envs.grid_path.GridPathEnv`)."""

    reports_success = False

    def __init__(self, num_envs: int, device="cpu", **kwargs) -> None:
        kwargs.setdefault("max_steps", TIME_LIMITS["mrt_envs/GridPath-v0"])
        super().__init__(grid_core(num_envs, device=device, **kwargs), device)
        b = (num_envs,)
        self.observation_spec = Composite(
            observation=Bounded(-1, 2, shape=(*b, *self.core.obs_shape), dtype=torch.int8, device=self.device),
            expert_action=Categorical(NUM_ACTIONS, shape=b, dtype=torch.int64, device=self.device),
            optimal_actions=Binary(NUM_ACTIONS, shape=(*b, NUM_ACTIONS), dtype=torch.bool, device=self.device),
            optimal_return=Unbounded(shape=(*b, 1), device=self.device),
            episode=Unbounded(shape=(*b, 1), dtype=torch.int64, device=self.device),
            shape=b,
        )
        self.action_spec = Categorical(NUM_ACTIONS, shape=b, dtype=torch.int64, device=self.device)
        self.reward_spec = Unbounded(shape=(*b, 1), device=self.device)
        self.done_spec = _done_spec(b)

    def _obs(self) -> dict[str, torch.Tensor]:
        c = self.core
        return {
            "observation": c.observation(),
            "expert_action": c.expert_action(),
            "optimal_actions": c.optimal_actions(),
            "optimal_return": c.optimal_return.unsqueeze(-1).clone(),
            "episode": c.episode.unsqueeze(-1).clone(),
        }

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        reward, terminated, truncated = self.core.step(self._action(tensordict, "action"))
        out = {**self._obs(), "reward": reward.unsqueeze(-1), **_flags(terminated, truncated)}
        return TensorDict(out, batch_size=self.batch_size, device=self.device)


class _MotionBatched(_CoreEnv):
    def _specs(self, obs_dim: int, tracking_error: bool) -> None:
        if not isinstance(tracking_error, bool):
            raise ArgumentError(f"{type(self).__name__}: tracking_error={tracking_error!r} must be True or False")
        self.reports_tracking_error = tracking_error
        b = (self.num_envs,)
        r = self.core.robot
        errors = {"distance_error": Unbounded(shape=(*b, 1), device=self.device)}
        if tracking_error:
            errors["tracking_error"] = Unbounded(shape=(*b, 1), device=self.device)
        self.observation_spec = Composite(
            observation=Unbounded(shape=(*b, obs_dim), device=self.device),
            is_success=Categorical(2, shape=(*b, 1), dtype=torch.bool, device=self.device),
            **errors,
            shape=b,
        )
        self.action_spec = Bounded(
            low=torch.tensor([-r.v_max_mm_s, -r.w_max_rad_s]).expand(*b, 2),
            high=torch.tensor([r.v_max_mm_s, r.w_max_rad_s]).expand(*b, 2),
            shape=(*b, 2),
            device=self.device,
        )
        self.reward_spec = Unbounded(shape=(*b, 1), device=self.device)
        self.done_spec = _done_spec(b)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        # PathFollowCore takes [B, 2], the one-robot TrackCore of PointFollow [B, 1, 2]
        action = self._action(tensordict, "action").reshape(self._core_action_shape)
        reward, terminated, truncated, success = self.core.step(action)
        out = {**self._obs(), "reward": reward.reshape(self.num_envs, 1), "is_success": success.unsqueeze(-1),
               **_flags(terminated, truncated)}
        return TensorDict(out, batch_size=self.batch_size, device=self.device)


class PathFollowBatched(_MotionBatched):
    """`mrt_envs/PathFollow-v0` with B robots (see `mrt_envs.envs.motion.PathFollowEnv`)."""

    def __init__(self, num_envs: int, device="cpu", tracking_error: bool = False, **kwargs) -> None:
        kwargs.setdefault("max_steps", TIME_LIMITS["mrt_envs/PathFollow-v0"])
        super().__init__(path_follow_core(num_envs, device=device, **kwargs), device)
        self._specs(self.core.obs_dim, tracking_error)
        self._core_action_shape = (num_envs, 2)

    def _obs(self) -> dict[str, torch.Tensor]:
        c = self.core
        err = torch.hypot(c.target[:, 0] - c.pose[:, 0], c.target[:, 1] - c.pose[:, 1])
        out = {"observation": c.observation(), "distance_error": err.unsqueeze(-1)}
        if self.reports_tracking_error:
            out["tracking_error"] = c.cross_track_errors().unsqueeze(-1)
        return out


class PointFollowBatched(_MotionBatched):
    """`mrt_envs/PointFollow-v0` with B robots (see `mrt_envs.envs.motion.PointFollowEnv`)."""

    def __init__(self, num_envs: int, device="cpu", tracking_error: bool = False, **kwargs) -> None:
        kwargs.setdefault("max_steps", TIME_LIMITS["mrt_envs/PointFollow-v0"])
        super().__init__(point_follow_core(num_envs, device=device, **kwargs), device)
        self._specs(self.core.obs_dim, tracking_error)
        self._core_action_shape = (num_envs, 1, 2)

    def _obs(self) -> dict[str, torch.Tensor]:
        c = self.core
        err = c.errors()[:, 0].unsqueeze(-1)
        out = {"observation": c.observation()[:, 0], "distance_error": err}
        if self.reports_tracking_error:
            out["tracking_error"] = err.clone()
        return out


class FormationBatched(_CoreEnv):
    """The formation phase with B worlds of n robots, keyed per agent group `agents`."""

    def __init__(
        self, num_envs: int, num_robots: int | None = None, offsets_mm=None, formation_radius_mm=None,
        max_steps: int = TIME_LIMITS["mrt_envs/Formation-v0"], device="cpu", **kwargs,
    ) -> None:
        from mrt_envs.formation_v0 import build_formation_core

        core = build_formation_core(num_envs, num_robots, offsets_mm, formation_radius_mm, max_steps, device, kwargs)[0]
        super().__init__(core, device)
        b, n = (num_envs,), core.n
        r = core.robot
        self.observation_spec = Composite(
            agents=Composite(
                observation=Unbounded(shape=(*b, n, core.obs_dim), device=self.device),
                collision=Categorical(2, shape=(*b, n, 1), dtype=torch.bool, device=self.device),
                shape=(*b, n),
            ),
            state=Unbounded(shape=(*b, core.state_dim), device=self.device),
            line_errors=Unbounded(shape=(*b, len(core.edges)), device=self.device),
            is_success=Categorical(2, shape=(*b, 1), dtype=torch.bool, device=self.device),
            shape=b,
        )
        self.action_spec = Composite(
            agents=Composite(
                action=Bounded(
                    low=torch.tensor([-r.v_max_mm_s, -r.w_max_rad_s]).expand(*b, n, 2),
                    high=torch.tensor([r.v_max_mm_s, r.w_max_rad_s]).expand(*b, n, 2),
                    shape=(*b, n, 2),
                    device=self.device,
                ),
                shape=(*b, n),
            ),
            shape=b,
        )
        self.reward_spec = Composite(
            agents=Composite(reward=Unbounded(shape=(*b, n, 1), device=self.device), shape=(*b, n)), shape=b
        )
        self.done_spec = _done_spec(b)

    def _obs(self) -> dict:
        c = self.core
        col = c.collisions()
        if col is None:
            col = torch.zeros(self.num_envs, c.n, dtype=torch.bool, device=self.device)
        agents = TensorDict(
            {"observation": c.observation(), "collision": col.unsqueeze(-1)},
            batch_size=(self.num_envs, c.n),
            device=self.device,
        )
        return {
            "agents": agents,
            "state": c.state(),
            "line_errors": c.line_errors(),
        }

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        reward, terminated, truncated, success = self.core.step(self._action(tensordict, ("agents", "action")))
        obs = self._obs()
        obs["agents"].set("reward", reward.unsqueeze(-1))
        out = {**obs, "is_success": success.unsqueeze(-1), **_flags(terminated, truncated)}
        return TensorDict(out, batch_size=self.batch_size, device=self.device)


BATCHED = {
    "mrt_envs/GridPath-v0": GridPathBatched,
    "mrt_envs/PathFollow-v0": PathFollowBatched,
    "mrt_envs/PointFollow-v0": PointFollowBatched,
    "mrt_envs/Formation-v0": FormationBatched,
}


def make_batched(env_id: str, num_envs: int, device="cpu", **kwargs) -> EnvBase:
    """A TorchRL env of batch size [num_envs] for one of `BATCHED`'s ids.

    Keyword arguments are the same as the Gymnasium / PettingZoo env's, plus `max_steps`
    (the truncation the registration applies there, `mrt_envs.TIME_LIMITS`: 1000 / 400 / 400, and 600
    for the formation, its PettingZoo env's `max_cycles`).
    """
    if not isinstance(env_id, str) or env_id not in BATCHED:
        raise ValueError(f"make_batched: unknown env id {env_id!r}; known ids: {', '.join(BATCHED)}")
    check_int(num_envs, "make_batched: num_envs", at_least(1))
    return BATCHED[env_id](num_envs, device=device, **kwargs)
