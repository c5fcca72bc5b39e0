"""Argument checks shared by every env, core and config of `mrt_envs`: one function per rule.

Every check raises `ArgumentError` (a ValueError) or, for a value of the wrong type,
`ArgumentTypeError` (a TypeError and an ArgumentError), with a message that names the argument,
repeats the value and says what would be valid, e.g.
``MapConfig.rows=10.5 (float) must be an integer >= 2``. The config dataclasses declare the
range of each field in a `LIMITS` class attribute and call `check_fields` first thing in
`__post_init__`; the type of each field is its annotation (`int`, `float` or `bool`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
import torch

SEED_LIMIT = 2**64  # torch.Generator.manual_seed takes a 64-bit seed


class ArgumentError(ValueError):
    """An argument of an env, core or config with a value it cannot take."""


class ArgumentTypeError(ArgumentError, TypeError):
    """An argument of the wrong type (also a ValueError, so `except ValueError` still catches it)."""


class UnknownArgumentError(TypeError):
    """A keyword argument that no config field or option of the env is called."""


@dataclass(frozen=True)
class Range:
    """The values a number may take: >= low, or > low when `strict`; `why` is added to the message."""

    low: float
    strict: bool = False
    why: str = ""

    def admits(self, value: float) -> bool:
        return value > self.low if self.strict else value >= self.low

    def __str__(self) -> str:
        low = int(self.low) if float(self.low).is_integer() else self.low
        return f"{'>' if self.strict else '>='} {low}"


POSITIVE = Range(0, strict=True)
NON_NEGATIVE = Range(0)


def at_least(low: float, why: str = "") -> Range:
    return Range(low, why=why)


def _shown(value: Any) -> str:
    """`value!r (type)`, short."""
    text = repr(value)
    if len(text) > 60:
        text = text[:57] + "..."
    return f"{text} ({type(value).__name__})"


def _bound(name: str, value: Any, what: str, limit: Range | None) -> None:
    if limit is not None and not limit.admits(value):
        why = f" ({limit.why})" if limit.why else ""
        raise ArgumentError(f"{name}={value!r} must be {what} {limit}{why}")


def is_int(value: Any) -> bool:
    """A Python or numpy integer, not a bool."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def is_real(value: Any) -> bool:
    """A Python or numpy int or float, not a bool (finite or not)."""
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))


def check_int(value: Any, name: str, limit: Range | None = None, allow_none: bool = False) -> int | None:
    """`value` as an int; `name` is how the message calls it (e.g. "GridPath: max_steps")."""
    if value is None and allow_none:
        return None
    if not is_int(value):
        alt = " or None" if allow_none else ""
        raise ArgumentTypeError(f"{name}={_shown(value)} must be an integer{f' {limit}' if limit else ''}{alt}")
    _bound(name, value, "an integer", limit)
    return int(value)


def check_float(value: Any, name: str, limit: Range | None = None) -> float:
    """`value` as a finite float (an int is fine, a bool, str or complex is not)."""
    if not is_real(value):
        raise ArgumentTypeError(f"{name}={_shown(value)} must be a real number{f' {limit}' if limit else ''}")
    if not math.isfinite(value):
        raise ArgumentError(f"{name}={value!r} must be finite{f' and {limit}' if limit else ''}")
    _bound(name, value, "a number", limit)
    return float(value)


def check_bool(value: Any, name: str) -> bool:
    """A real bool: a truthy string such as 'no' is not accepted as True."""
    if not isinstance(value, (bool, np.bool_)):
        raise ArgumentTypeError(f"{name}={_shown(value)} must be True or False")
    return bool(value)


def check_choice(value: Any, name: str, choices: tuple[str, ...]) -> str:
    if not isinstance(value, str) or value not in choices:
        raise ArgumentError(f"{name}={value!r}: choose one of {choices}")
    return value


def check_sizes(value: Any, name: str, count: int, limit: Range | None = None) -> tuple[int, ...]:
    """A sequence (tuple, list) of `count` integers, e.g. a crop (rows, cols)."""
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) != count:
        raise ArgumentTypeError(f"{name}={_shown(value)} must be a sequence of {count} integers")
    for v in value:
        if not is_int(v) or (limit is not None and not limit.admits(v)):
            error = ArgumentError if is_int(v) else ArgumentTypeError
            raise error(f"{name}={value!r} must be {count} integers{f' {limit}' if limit else ''}; {v!r} is not")
    return tuple(int(v) for v in value)


def check_fields(cfg: Any) -> None:
    """Every `int`, `float` and `bool` field of the dataclass `cfg` has that type (floats finite)
    and lies in `type(cfg).LIMITS[field]` where one is given."""
    owner = type(cfg).__name__
    limits: Mapping[str, Range] = getattr(cfg, "LIMITS", {})
    for f in fields(cfg):
        kind = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", "")
        value, name, limit = getattr(cfg, f.name), f"{owner}.{f.name}", limits.get(f.name)
        if kind == "int":
            check_int(value, name, limit)
        elif kind == "float":
            check_float(value, name, limit)
        elif kind == "bool":
            check_bool(value, name)


def check_time_limit(value: Any, name: str, allow_none: bool = True) -> int | None:
    """A truncation after `value` steps (`max_steps`, `max_cycles`): an integer >= 1, or None for none."""
    return check_int(value, name, at_least(1), allow_none=allow_none)


def check_seed(seed: Any, owner: str, allow_none: bool = True) -> int | None:
    """An integer in [0, 2**64) (what numpy and torch generators both take), or None where allowed."""
    if seed is None and allow_none:
        return None
    who = f"{owner}: " if owner else ""
    if not is_int(seed):
        alt = " or None" if allow_none else ""
        raise ArgumentTypeError(f"{who}seed={_shown(seed)} must be an integer in [0, 2**64){alt}")
    if not 0 <= seed < SEED_LIMIT:
        raise ArgumentError(
            f"{who}seed={seed} is outside [0, 2**64); torch generators take 64-bit seeds (e.g. seed % 2**64)"
        )
    return int(seed)


def check_device(device: Any, owner: str) -> torch.device:
    """A torch device this machine has: 'cpu', or 'cuda' / 'cuda:N' where CUDA is available."""
    hint = "use 'cpu'" + (f" or 'cuda' / 'cuda:0'..'cuda:{torch.cuda.device_count() - 1}'" if torch.cuda.is_available() else "")
    if isinstance(device, torch.device):
        dev = device
    elif isinstance(device, str):
        try:
            dev = torch.device(device)
        except RuntimeError:
            raise ArgumentError(f"{owner}: device={device!r} is not a torch device; {hint}") from None
    else:
        raise ArgumentTypeError(f"{owner}: device={_shown(device)} must be a str or torch.device; {hint}")
    if dev.type == "cpu":
        return dev
    if dev.type == "cuda" and torch.cuda.is_available():
        if dev.index is None or dev.index < torch.cuda.device_count():
            return dev
        raise ArgumentError(f"{owner}: device={device!r}, but this machine has {torch.cuda.device_count()} CUDA device(s); {hint}")
    if dev.type == "mps" and torch.backends.mps.is_available():
        return dev
    raise ArgumentError(f"{owner}: device={device!r} is not available here (torch {torch.__version__}); {hint}")


def check_real_dtype(dtype: Any, name: str) -> None:
    """A numpy or torch dtype of integers or floats: complex (the imaginary part would be dropped),
    bool, str and object arrays are refused."""
    if isinstance(dtype, torch.dtype):
        ok = not dtype.is_complex and dtype != torch.bool
    else:
        ok = np.dtype(dtype).kind in "iuf"
    if not ok:
        raise ArgumentTypeError(f"{name} has dtype {dtype}; it must hold real numbers (integer or floating point)")


def check_real_array(value: Any, name: str, shape: tuple[int, ...]) -> np.ndarray:
    """`value` (list, numpy array or torch tensor) as a float64 array of `shape`, refusing
    complex, bool, str and ragged inputs. Finiteness and bounds are the caller's."""
    if isinstance(value, torch.Tensor):
        check_real_dtype(value.dtype, name)
        value = value.detach().cpu().numpy()
    if isinstance(value, (Mapping, str, bytes)):
        raise ArgumentTypeError(f"{name}={_shown(value)} must be an array of shape {shape}")
    try:
        a = np.asarray(value)
    except (TypeError, ValueError) as e:  # ragged nesting
        raise ArgumentTypeError(f"{name}={_shown(value)} must be an array of shape {shape}: {e}") from None
    check_real_dtype(a.dtype, name)
    if a.shape != shape:
        raise ArgumentError(f"{name} has shape {a.shape}; expected {shape}")
    return a.astype(np.float64)
