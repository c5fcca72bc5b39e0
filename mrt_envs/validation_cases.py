"""Bad-input cases for every env view: one table per env, argument x bad value.

`tests/test_bad_input.py` asserts that every case is refused clearly and
`benchmarks/bad_input.py` counts the verdicts into benchmarks/RESULTS.md; both read `TABLES`.

A `Case` is one bad value for one argument at one stage of one env: a constructor keyword
("make"), the seed of `reset` ("reset") or an action ("step"). `attempt` builds the env, resets
it and steps it once, feeding the bad value at its stage; `verdict` then says what happened:

- "refused": a ValueError or TypeError raised by mrt_envs' own code whose message names the
  argument (`fragment`, by default ``"<argument>="``, i.e. the argument and its value);
- "accepted": no error at all (for a bad value, a silent accept);
- "incidental": any other error, e.g. one raised inside torch or numpy, or one that does not
  name the argument.

The config-field rows come from the config dataclasses: each `int`, `float` and `bool` field
gets a wrong type, a non-finite value where it is a float, and a value just outside its
`LIMITS` range.
"""

from __future__ import annotations

import dataclasses
import math
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mrt_envs.core.drive import FollowConfig, LeaderConfig, PathSourceConfig, TrackConfig
from mrt_envs.dynamics import DisturbanceConfig, RobotConfig
from mrt_envs.maps import MapConfig
from mrt_envs.validation import POSITIVE, Range, at_least

PACKAGE_DIR = Path(__file__).resolve().parent
GRID, PATH, POINT = "mrt_envs/GridPath-v0", "mrt_envs/PathFollow-v0", "mrt_envs/PointFollow-v0"
FORMATION = "formation_v0"
BATCHED_IDS = (GRID, PATH, POINT, "mrt_envs/Formation-v0")
BATCHED_PREFIX = "batched:"
NUM_ENVS = 2  # batch of the batched cases

# The config dataclasses behind each env's keyword arguments (DisturbanceConfig via `disturbance={...}`).
CONFIGS: dict[str, tuple[type, ...]] = {
    GRID: (MapConfig,),
    PATH: (MapConfig, PathSourceConfig, RobotConfig, FollowConfig, DisturbanceConfig),
    POINT: (MapConfig, PathSourceConfig, RobotConfig, LeaderConfig, TrackConfig, DisturbanceConfig),
    FORMATION: (MapConfig, PathSourceConfig, RobotConfig, LeaderConfig, TrackConfig, DisturbanceConfig),
}


@dataclass(frozen=True, eq=False)
class Case:
    """One bad value for one argument of one env.

    env: a Gymnasium id, "formation_v0" (the PettingZoo parallel env) or "batched:<id>"
        (`mrt_envs.make_batched(<id>, NUM_ENVS)`).
    argument: what the error message must name.
    value: the bad value; at stage "step" the action (for a batched env a {key: tensor} dict
        set into the tensordict, None deleting the key).
    stage: "make" (keyword argument), "reset" (seed), "step" (action) or, for a batched env,
        "partial_reset" (the `_reset` mask of a later `env.reset(td)`).
    via: a make-stage value goes in as `{via: {argument: value}}` (e.g. disturbance fields).
    fragment: the text the message must contain; default "<argument>=".
    """

    env: str
    argument: str
    value: Any
    stage: str = "make"
    via: str | None = None
    fragment: str | None = None

    @property
    def expected(self) -> str:
        return self.fragment if self.fragment is not None else f"{self.argument}="

    @property
    def id(self) -> str:
        shown = repr(self.value) if not isinstance(self.value, (np.ndarray, torch.Tensor, dict)) else _short(self.value)
        where = f"{self.via}." if self.via else ""
        return f"{self.stage}:{where}{self.argument}={shown[:40]}"


def _short(value: Any) -> str:
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k}: {_short(v)}" for k, v in value.items()) + "}"
    if isinstance(value, (np.ndarray, torch.Tensor)):
        return f"{type(value).__name__}{tuple(value.shape)}:{str(value.dtype).replace('torch.', '')}"
    return repr(value)


# ----------------------------------------------------------------------------- bad values


def _outside(limit: Range, integer: bool) -> list[Any]:
    """The value just below the range: 0 for "> 0", low - 1 for ">= low"."""
    low = int(limit.low) if integer else float(limit.low)
    return [low if limit.strict else low - 1]


def bad_values(kind: str, limit: Range | None, allow_none: bool = False) -> list[Any]:
    """Wrong types, non-finite numbers and out-of-range values for an argument of `kind`
    ("int", "float" or "bool") that must lie in `limit`."""
    if kind == "int":
        out: list[Any] = [10.5, "24", True, 3j] + ([] if allow_none else [None])
        return out + (_outside(limit, True) if limit else [])
    if kind == "float":
        out = ["1.5", True, 1j, math.nan, math.inf, -math.inf] + ([] if allow_none else [None])
        return out + (_outside(limit, False) if limit else [])
    if kind == "bool":
        return ["no", "yes", 1, None]
    raise ValueError(f"bad_values: unknown kind {kind!r}")


def config_fields(env: str) -> list[tuple[str, str, Range | None, str | None]]:
    """(field, kind, limit, via) of every int/float/bool field of the env's configs."""
    out = []
    for cls in CONFIGS[env]:
        limits = getattr(cls, "LIMITS", {})
        via = "disturbance" if cls is DisturbanceConfig else None
        for f in dataclasses.fields(cls):
            kind = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", "")
            if kind in ("int", "float", "bool"):
                out.append((f.name, kind, limits.get(f.name), via))
    return out


# Numeric keyword arguments that are not config fields: (kind, limit, None allowed).
OPTIONS: dict[str, dict[str, tuple[str, Range | None, bool]]] = {
    GRID: {"max_steps": ("int", at_least(1), True)},
    PATH: {"max_steps": ("int", at_least(1), True)},
    POINT: {"max_steps": ("int", at_least(1), True)},
    FORMATION: {
        "max_cycles": ("int", at_least(1), False),
        "num_robots": ("int", at_least(2), True),
        "formation_radius_mm": ("float", POSITIVE, True),
    },
}
BATCHED_OPTIONS = {"num_envs": ("int", at_least(1), False), "max_steps": ("int", at_least(1), True)}


def numeric_arguments(env: str) -> list[tuple[str, str, Range | None, str | None, bool]]:
    """(argument, kind, limit, via, None allowed) for every numeric keyword of `env`."""
    base = env[len(BATCHED_PREFIX):] if env.startswith(BATCHED_PREFIX) else env
    base = FORMATION if base == "mrt_envs/Formation-v0" else base
    out = [(name, kind, limit, via, False) for name, kind, limit, via in config_fields(base)]
    options = dict(OPTIONS[base])
    if env.startswith(BATCHED_PREFIX):
        options.pop("max_cycles", None)  # the batched formation calls it max_steps
        options.update(BATCHED_OPTIONS)
    out += [(name, kind, limit, None, none_ok) for name, (kind, limit, none_ok) in options.items()]
    return out


def _generated(env: str) -> list[Case]:
    return [
        Case(env, name, v, via=via)
        for name, kind, limit, via, none_ok in numeric_arguments(env)
        for v in bad_values(kind, limit, none_ok)
    ]


SEEDS = [2**70, 2**64, -1, 1.5, "0", True]
DEVICES = ["nonsense", "cuda:99", "meta", 3]
OBS_MODES = ["pixels", 3, None]
MOTION_ACTIONS = [
    [1j, 0.0], np.array([1j, 0.0]), torch.tensor([1j, 0.0]), [math.nan, 0.0], [math.inf, 0.0], [1e4, 0.0],
    [0.0, -100.0], [1e300, 0.0], [1.0, 2.0, 3.0], np.zeros((1, 2)), [[1.0, 2.0], [3.0]], "ab", None,
    [True, False], {"v": 1.0, "w": 0.0},
]


def _common(env: str) -> list[Case]:
    """Seeds, devices, obs_mode and render_mode: every Gymnasium / PettingZoo env has them. (gym.make
    handles render_mode="human" and non-str modes itself, before the env sees them.)"""
    return (
        [Case(env, "seed", s, stage="reset") for s in SEEDS]
        + [Case(env, "device", d) for d in DEVICES]
        + [Case(env, "obs_mode", m) for m in OBS_MODES]
        + [Case(env, "render_mode", m) for m in (["human", 1] if env == FORMATION else ["ascii"])]
        + [Case(env, "bogus", 1, fragment="bogus")]
    )


def _disturbance(env: str) -> list[Case]:
    return [Case(env, "disturbance", v) for v in ["yes", 1, 0.5, [True]]] + [
        Case(env, "bogus_noise", 1.0, via="disturbance", fragment="bogus_noise")
    ]


def grid_path_table() -> list[Case]:
    env = GRID
    crops = [5, (5.5, 7), "57", (4, 7), (0, 7), (5,), (-1, -1), None]
    actions = [8, -1, 2.5, np.array([1, 2]), True, "1", None, 1j, np.float32(1.0), np.array([1.5])]
    return (
        _generated(env)
        + [Case(env, "crop", c) for c in crops]
        + [Case(env, "max_steps", v) for v in [-1, "10"]]
        + _common(env)
        + [Case(env, "action", a, stage="step", fragment="action") for a in actions]
    )


def _motion_table(env: str) -> list[Case]:
    return (
        _generated(env)
        + [Case(env, "max_steps", v) for v in [-1, -600]]
        + _common(env)
        + _disturbance(env)
        + [Case(env, "action", a, stage="step", fragment="action") for a in MOTION_ACTIONS]
    )


def path_follow_table() -> list[Case]:
    return _motion_table(PATH)


def point_follow_table() -> list[Case]:
    env = POINT
    return _motion_table(env) + [
        Case(env, "neighbours", True, fragment="neighbours"),
        Case(env, "offsets_mm", [[0.0, 0.0]], fragment="offsets_mm"),
    ] + [Case(env, "last_command", v) for v in ["yes", 1, None]] + [Case(env, "preview_steps", v) for v in [-1, "2", 1.5]]


def formation_table() -> list[Case]:
    env = FORMATION
    agents = [f"robot_{i}" for i in range(3)]

    def each(a: Any) -> dict:
        return dict.fromkeys(agents, a)

    actions = [
        np.zeros((3, 2)), [[0.0, 0.0]] * 3, torch.zeros(3, 2), None, "go",
        each([1j, 0.0]), each(np.array([1j, 0.0])), each([math.nan, 0.0]), each([0.0, math.inf]), each([1e4, 0.0]),
        each([1.0, 2.0, 3.0]), each("ab"), each(None), each([True, False]),
        {a: [0.0, 0.0] for a in agents[:2]}, {**each([0.0, 0.0]), "robot_9": [0.0, 0.0]},
    ]
    offsets = [[[0.0, 0.0]], [[math.nan, 0.0], [200.0, 0.0]], "abc", [[0.0, 0.0], [1.0, 1.0]], [[0.0, 0.0, 0.0]] * 3]
    return (
        _generated(env)
        + [Case(env, "neighbours", v) for v in ["no", "yes", "False", 1, 0, None, [True]]]
        + [Case(env, "last_command", v) for v in ["no", 0, [True]]]
        + [Case(env, "preview_steps", v) for v in [-2, None, [1]]]
        + [Case(env, "offsets_mm", v, fragment="offsets_mm") for v in offsets]
        + [Case(env, "max_steps", 10, fragment="max_cycles")]
        + _common(env)
        + _disturbance(env)
        + [Case(env, "action", a, stage="step", fragment="action") for a in actions]
    )


def batched_table() -> list[Case]:
    cases: list[Case] = []
    b = NUM_ENVS
    for env_id in BATCHED_IDS:
        env = BATCHED_PREFIX + env_id
        cases += _generated(env)
        cases += [Case(env, "seed", s, stage="reset") for s in SEEDS]
        cases += [Case(env, "device", d) for d in DEVICES]
        if env_id == GRID:
            key, shape = "action", (b,)
            cases += [Case(env, "crop", 5)]
            steps = [
                torch.zeros(b, 2, dtype=torch.long), torch.zeros(b), torch.zeros(b, dtype=torch.bool),
                torch.zeros(b, dtype=torch.complex64), torch.full((b,), 8),
            ]
        else:
            key = ("agents", "action") if env_id.endswith("Formation-v0") else "action"
            shape = (b, 3, 2) if env_id.endswith("Formation-v0") else (b, 2)
            wrong = (b, 3, 3) if env_id.endswith("Formation-v0") else (b, 1, 2)
            steps = [
                torch.zeros(wrong), torch.zeros(*shape[:-1], 4), torch.zeros(shape, dtype=torch.complex64),
                torch.zeros(shape, dtype=torch.bool), torch.full(shape, math.nan), torch.full(shape, 1e4),
            ]
        cases += [Case(env, "action", {key: a}, stage="step", fragment="action") for a in steps]
        cases += [Case(env, "action", {key: None}, stage="step", fragment="action")]
        masks = [torch.ones(b, 3, dtype=torch.bool), torch.ones(b, 1), torch.zeros(b, dtype=torch.uint8)]
        cases += [Case(env, "_reset", m, stage="partial_reset", fragment="_reset") for m in masks]
    first = BATCHED_PREFIX + GRID
    cases += [Case(first, "env_id", v, fragment="env id") for v in ["mrt_envs/Nope-v0", ["x"], None]]
    return cases


TABLES: dict[str, list[Case]] = {
    "GridPath-v0": grid_path_table(),
    "PathFollow-v0": path_follow_table(),
    "PointFollow-v0": point_follow_table(),
    "formation_v0": formation_table(),
    "make_batched": batched_table(),
}


# ----------------------------------------------------------------------------- running a case


def make_env(env: str, kwargs: dict[str, Any]):
    import gymnasium as gym

    import mrt_envs

    if env == FORMATION:
        from mrt_envs import formation_v0

        return formation_v0.parallel_env(**kwargs)
    if env.startswith(BATCHED_PREFIX):
        kwargs = dict(kwargs)
        env_id = kwargs.pop("env_id", env[len(BATCHED_PREFIX):])
        num_envs = kwargs.pop("num_envs", NUM_ENVS)
        return mrt_envs.make_batched(env_id, num_envs, **kwargs)
    return gym.make(env, disable_env_checker=True, **kwargs)


def _zero_action(env: str, handle) -> Any:
    if env == GRID:
        return 0
    if env == FORMATION:
        return {a: np.zeros(2, dtype=np.float32) for a in handle.possible_agents}
    return np.zeros(2, dtype=np.float32)


def attempt(case: Case) -> None:
    """Build the env (the bad keyword in), reset it (the bad seed), step it once (the bad action)."""
    kwargs: dict[str, Any] = {}
    if case.stage == "make":
        kwargs = {case.via: {case.argument: case.value}} if case.via else {case.argument: case.value}
    env = make_env(case.env, kwargs)
    seed = case.value if case.stage == "reset" else 0
    if case.env.startswith(BATCHED_PREFIX):
        env.set_seed(seed)
        td = env.reset()
        td.update(env.full_action_spec.zero())
        if case.stage == "step":
            for key, value in case.value.items():
                if value is None:
                    del td[key]
                else:
                    td.set(key, value)
        if case.stage == "partial_reset":
            from tensordict import TensorDict

            env.reset(TensorDict({"_reset": case.value}, batch_size=[NUM_ENVS]))
            return
        env.step(td)
        return
    env.reset(seed=seed)
    env.step(case.value if case.stage == "step" else _zero_action(case.env, env))


def origin(exc: BaseException) -> BaseException:
    """The first exception of a chain re-raised `from` another (gym.make re-raises TypeErrors)."""
    while exc.__cause__ is not None:
        exc = exc.__cause__
    return exc


def raised_by_package(exc: BaseException) -> bool:
    """The error's innermost Python frame lies in mrt_envs (an error raised by torch or numpy C code
    is refused by `verdict` for its type or its message instead)."""
    frames = traceback.extract_tb(origin(exc).__traceback__)
    return bool(frames) and Path(frames[-1].filename).resolve().is_relative_to(PACKAGE_DIR)


def verdict(case: Case, exc: BaseException | None) -> str:
    """"refused", "accepted" or "incidental" (see the module docstring)."""
    if exc is None:
        return "accepted"
    clear = isinstance(exc, (ValueError, TypeError)) and case.expected in str(exc) and raised_by_package(exc)
    return "refused" if clear else "incidental"


def run(case: Case) -> tuple[str, BaseException | None]:
    """(verdict, the exception or None)."""
    try:
        attempt(case)
    except Exception as e:  # noqa: BLE001 - classifying every failure is the point
        return verdict(case, e), e
    return "accepted", None
