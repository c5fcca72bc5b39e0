"""Batched motion-control simulation: path following, point following and the formation.

One family of classes, batched over B worlds (torch, any device):

- `PathSource` draws A* paths on random maps (a seeded bank of maps, or fresh maps per reset);
- `Leader` is the virtual leader, a unicycle that a PID steers along a path (thesis 3.1, 3.5);
- `TrackCore` is n robots tracking reference points rigidly attached to the leader:
  PointFollow is n = 1 with a zero offset, the formation is n >= 2;
- `PathFollowCore` is one robot following the waypoints of its path (thesis 3.5).

Units: mm, s, rad; image coordinates (see `mrt_envs.geometry`). Every tensor handed out is
fresh: nothing returned is written to later.

One module per task (`from mrt_envs.core.drive import X` works for every name below):

- `paths`: `cells_path_to_waypoints`, `pad_waypoints`, `PathSourceConfig`, `PathSource`, `Paths`,
  `advance_waypoints`, `polyline_distance`;
- `leader`: `LeaderConfig`, `Leader`, `FORMATION_RADIUS_MM`, `regular_offsets`, `ring_edges`;
- `track`: `TrackConfig`, `TrackCore`, `line_errors`, `collisions`, `rms_line_error`;
- `follow`: `FollowConfig`, `PathFollowCore`;
- `common`: state copies (`copy_tensors`, `set_tensors`), `check_action`, `target_features`.
"""

from mrt_envs.core.drive.common import ACTUATION_STATE, check_action, copy_tensors, set_tensors, target_features
from mrt_envs.core.drive.follow import FollowConfig, PathFollowCore
from mrt_envs.core.drive.leader import FORMATION_RADIUS_MM, Leader, LeaderConfig, regular_offsets, ring_edges
from mrt_envs.core.drive.paths import (
    PathSource,
    PathSourceConfig,
    Paths,
    advance_waypoints,
    cells_path_to_waypoints,
    pad_waypoints,
    polyline_distance,
)
from mrt_envs.core.drive.track import TrackConfig, TrackCore, collisions, line_errors, rms_line_error

__all__ = [
    "ACTUATION_STATE", "FORMATION_RADIUS_MM", "FollowConfig", "Leader", "LeaderConfig", "PathFollowCore", "PathSource",
    "PathSourceConfig", "Paths", "TrackConfig", "TrackCore", "advance_waypoints", "cells_path_to_waypoints",
    "check_action", "collisions", "copy_tensors", "line_errors", "pad_waypoints", "polyline_distance",
    "regular_offsets", "ring_edges", "rms_line_error", "set_tensors", "target_features",
]
