"""mrt_envs: the multi-robot transport env suite on one batched simulation core.

Importing registers the Gymnasium ids `mrt_envs/GridPath-v0`, `mrt_envs/PathFollow-v0` and
`mrt_envs/PointFollow-v0`; the formation phase is the PettingZoo module
`mrt_envs.formation_v0`; `make_batched(env_id, num_envs)` gives TorchRL envs of any batch.
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

ENV_IDS = ("mrt_envs/GridPath-v0", "mrt_envs/PathFollow-v0", "mrt_envs/PointFollow-v0")
# Time limits live in the registration, and only here (the batched views of
# `mrt_envs.torchrl_envs` read them): "Max step" of thesis tables 3.4-3.6 (path planning: 1000)
# and 3.7-3.9 (motion control, both path following and point following: 400).
TIME_LIMITS = {
    "mrt_envs/GridPath-v0": 1000,
    "mrt_envs/PathFollow-v0": 400,
    "mrt_envs/PointFollow-v0": 400,
    "mrt_envs/Formation-v0": 600,  # 60 s at 10 Hz: `formation_v0`'s max_cycles and the batched max_steps
}
_ENTRY_POINTS = {
    "mrt_envs/GridPath-v0": "mrt_envs.envs.grid_path:GridPathEnv",
    "mrt_envs/PathFollow-v0": "mrt_envs.envs.motion:PathFollowEnv",
    "mrt_envs/PointFollow-v0": "mrt_envs.envs.motion:PointFollowEnv",
}
for _id, _entry in _ENTRY_POINTS.items():
    if _id not in registry:
        register(id=_id, entry_point=_entry, max_episode_steps=TIME_LIMITS[_id])


def make_batched(env_id: str, num_envs: int, device="cpu", **kwargs):
    """A TorchRL `EnvBase` of batch size [num_envs] over the batched core; see `mrt_envs.torchrl_envs`."""
    from mrt_envs.torchrl_envs import make_batched as _make

    return _make(env_id, num_envs, device=device, **kwargs)


def __getattr__(name: str):
    if name == "formation_v0":
        import importlib

        return importlib.import_module("mrt_envs.formation_v0")
    raise AttributeError(f"module 'mrt_envs' has no attribute {name!r}")


__all__ = ["ENV_IDS", "TIME_LIMITS", "make_batched", "formation_v0"]
