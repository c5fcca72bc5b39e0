"""Keyword-argument plumbing shared by the Gymnasium, PettingZoo and TorchRL views.

Every env family builds its batched core from flat keyword arguments (`gym.make(id, **kw)`,
`make_batched(id, n, **kw)`): each known name goes to the config dataclass that owns it, and
anything left over is an error that lists what is accepted (as VMAS scenarios do).
"""

from __future__ import annotations

import dataclasses
from typing import Any

from mrt_envs.validation import ArgumentTypeError, UnknownArgumentError


def split_kwargs(
    owner: str, kwargs: dict[str, Any], configs: dict[str, type], extra: dict[str, Any]
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Split flat `kwargs` into config dataclasses and plain options.

    Args:
        owner: env name for error messages.
        kwargs: what the user passed.
        configs: {name: dataclass type}; a kwarg named like the config itself (e.g. `map`)
            may pass a whole instance, any field name sets that field.
        extra: {name: default} plain options.
    Returns:
        ({config name: instance}, {option: value}).
    Raises:
        UnknownArgumentError (a TypeError) naming unknown keywords and listing the valid ones;
        ArgumentTypeError when a whole config is not an instance of its class.
    """
    kwargs = dict(kwargs)
    out: dict[str, Any] = {}
    for name, cls in configs.items():
        base = kwargs.pop(name, None)
        if base is not None and not isinstance(base, cls):
            raise ArgumentTypeError(f"{owner}: {name}= must be a {cls.__name__}, not {type(base).__name__}")
        names = {f.name for f in dataclasses.fields(cls)}
        picked = {k: kwargs.pop(k) for k in list(kwargs) if k in names}
        base = base or cls()
        out[name] = dataclasses.replace(base, **picked) if picked else base
    options = {k: kwargs.pop(k, v) for k, v in extra.items()}
    if kwargs:
        valid = sorted(set(extra) | set(configs) | {f.name for c in configs.values() for f in dataclasses.fields(c)})
        raise UnknownArgumentError(f"{owner}: unknown keyword argument(s) {sorted(kwargs)}; valid ones: {', '.join(valid)}")
    return out, options
