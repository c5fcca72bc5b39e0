"""Build each env family's batched core from flat keyword arguments.

The Gymnasium classes call these with num_envs=1 and `make_batched` with num_envs=B, so the
two views accept exactly the same arguments.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from mrt_envs.core.drive import FollowConfig, LeaderConfig, PathFollowCore, PathSourceConfig, TrackConfig, TrackCore
from mrt_envs.core.grid import GridPathCore
from mrt_envs.dynamics import DisturbanceConfig, RobotConfig
from mrt_envs.maps import MapConfig
from mrt_envs.options import split_kwargs


def _source(configs: dict[str, Any], user_kwargs: dict[str, Any]) -> PathSourceConfig:
    """A PathSourceConfig whose map is the user's map, whichever way it was given."""
    source = configs["source"]
    map_fields = {f.name for f in dataclasses.fields(MapConfig)} | {"map"}
    if map_fields & set(user_kwargs):
        source = dataclasses.replace(source, map=configs["map"])
    return source


def _pop_disturbance(kwargs: dict[str, Any]) -> DisturbanceConfig:
    return DisturbanceConfig.coerce(kwargs.pop("disturbance", False))


def grid_core(num_envs: int, device="cpu", **kwargs) -> GridPathCore:
    """GridPath: map fields of `MapConfig`, plus obs_mode, crop (rows, cols) and max_steps."""
    configs, opts = split_kwargs(
        "mrt_envs/GridPath", kwargs, {"map": MapConfig}, {"obs_mode": "compact", "crop": (43, 75), "max_steps": None}
    )
    return GridPathCore(num_envs, configs["map"], obs_mode=opts["obs_mode"], crop=opts["crop"],
                        max_steps=opts["max_steps"], device=device)


def path_follow_core(num_envs: int, device="cpu", **kwargs) -> PathFollowCore:
    """PathFollow: fields of MapConfig, PathSourceConfig, RobotConfig, FollowConfig; disturbance; obs_mode; max_steps."""
    kwargs = dict(kwargs)
    dist = _pop_disturbance(kwargs)
    user = dict(kwargs)
    configs, opts = split_kwargs(
        "mrt_envs/PathFollow",
        kwargs,
        {"map": MapConfig, "source": PathSourceConfig, "robot": RobotConfig, "follow": FollowConfig},
        {"obs_mode": "basic", "max_steps": None},
    )
    return PathFollowCore(
        num_envs,
        source=_source(configs, user),
        robot=configs["robot"],
        follow=configs["follow"],
        disturbance=dist,
        obs_mode=opts["obs_mode"],
        max_steps=opts["max_steps"],
        device=device,
    )


def track_core(owner: str, num_envs: int, num_robots: int, device="cpu", defaults: dict | None = None, **kwargs) -> TrackCore:
    """PointFollow / formation: fields of MapConfig, PathSourceConfig, RobotConfig, LeaderConfig,
    TrackConfig; disturbance; offsets_mm; obs_mode; neighbours; last_command; preview_steps; max_steps."""
    kwargs = {**(defaults or {}), **kwargs}
    dist = _pop_disturbance(kwargs)
    user = dict(kwargs)
    configs, opts = split_kwargs(
        owner,
        kwargs,
        {"map": MapConfig, "source": PathSourceConfig, "robot": RobotConfig, "leader": LeaderConfig, "track": TrackConfig},
        {"obs_mode": "basic", "neighbours": False, "offsets_mm": None, "max_steps": None, "last_command": False,
         "preview_steps": 0},
    )
    return TrackCore(
        num_envs,
        num_robots,
        offsets_mm=opts["offsets_mm"],
        source=_source(configs, user),
        robot=configs["robot"],
        leader=configs["leader"],
        track=configs["track"],
        disturbance=dist,
        obs_mode=opts["obs_mode"],
        neighbours=opts["neighbours"],
        max_steps=opts["max_steps"],
        last_command=opts["last_command"],
        preview_steps=opts["preview_steps"],
        device=device,
    )


def point_follow_core(num_envs: int, device="cpu", **kwargs) -> TrackCore:
    """PointFollow: one robot tracking the leader itself (zero offset)."""
    if "offsets_mm" in kwargs or "neighbours" in kwargs:
        raise TypeError("mrt_envs/PointFollow: offsets_mm and neighbours belong to the formation env")
    return track_core("mrt_envs/PointFollow", num_envs, 1, device=device, **kwargs)

