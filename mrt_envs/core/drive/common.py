"""What the drive cores share: copies of their state, action validation, features toward a target.

Units: mm, s, rad; image coordinates (see `mrt_envs.geometry`).
"""

from __future__ import annotations

import torch

from mrt_envs.geometry import to_local
from mrt_envs.validation import ArgumentTypeError, check_real_dtype

# What a reset or a step changes in the classes below: their state_dict. The constructor's
# arguments (configs, offsets, batch size, device) are not part of it.
ACTUATION_STATE = ("gain", "bias", "queue")  # mrt_envs.dynamics.Actuation


def copy_tensors(obj, names: tuple[str, ...]) -> dict[str, torch.Tensor | None]:
    """``{name: a copy of obj.name}`` for the tensor attributes ``names``; an empty tensor (no
    delay line, no obstacles: its shape comes from the config) is None."""
    return {name: getattr(obj, name).clone() if getattr(obj, name).numel() else None for name in names}


def set_tensors(obj, state: dict, names: tuple[str, ...]) -> None:
    """The inverse of :func:`copy_tensors`: each attribute becomes a copy of its entry, on its device.
    Dtypes and ranks are checked; sizes are not (waypoint tables grow with the longest path so far)."""
    missing = [name for name in names if name not in state]
    if missing:
        raise KeyError(f"{type(obj).__name__}.load_state_dict: missing entries {missing}")
    for name in names:
        live, value = getattr(obj, name), state[name]
        if value is None:  # empty when saved: it must be empty here too (same config)
            if live.numel():
                raise ValueError(f"{type(obj).__name__}.load_state_dict: {name} was empty when saved, this one has "
                                 f"shape {tuple(live.shape)} (another config)")
            continue
        if value.dtype != live.dtype or value.dim() != live.dim():
            raise ValueError(f"{type(obj).__name__}.load_state_dict: {name} is {tuple(value.shape)} {value.dtype}, "
                             f"expected {live.dim()} dims of {live.dtype}")
        setattr(obj, name, value.to(live.device).clone())


def check_action(action: torch.Tensor, low: torch.Tensor, high: torch.Tensor, shape: tuple, name: str) -> None:
    """Refuse an action tensor of another type, dtype or shape, with NaN / inf, or outside [low, high] (v, w)."""
    if not isinstance(action, torch.Tensor):
        raise ArgumentTypeError(f"{name}: action must be a torch.Tensor of shape {shape}, not {type(action).__name__}")
    check_real_dtype(action.dtype, f"{name}: action")
    if tuple(action.shape) != shape:
        raise ValueError(f"{name}: action shape {tuple(action.shape)} != {shape}; actions are (v mm/s, w rad/s)")
    # one reduction on the happy path; min and max propagate NaN, so NaN fails it too
    lo, hi = torch.aminmax(action.reshape(-1, action.shape[-1]), dim=0)
    if bool(((lo >= low) & (hi <= high)).all()):
        return
    if not bool(torch.isfinite(action).all()):
        raise ValueError(f"{name}: action contains NaN or inf: {action.flatten()[:6].tolist()}")
    if bool(((action < low) | (action > high)).any()):
        raise ValueError(
            f"{name}: action outside the bounds v in [{low[0].item():g}, {high[0].item():g}] mm/s,"
            f" w in [{low[1].item():g}, {high[1].item():g}] rad/s; clip it to the action space first"
        )


def target_features(pose: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """(distance [mm], heading error [rad], dx_local, dy_local [mm]) from pose [..., 3] to target [..., 2] (fig. 3.15)."""
    dx, dy = target[..., 0] - pose[..., 0], target[..., 1] - pose[..., 1]
    lx, ly = to_local(dx, dy, pose[..., 2])
    dist = torch.hypot(dx, dy)
    return dist, torch.atan2(ly, lx), lx, ly
