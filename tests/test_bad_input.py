"""Bad input to every env view is refused with a message that names the argument (issue 9).

One table per env, argument x bad value, from `mrt_envs.validation_cases` (which
`benchmarks/bad_input.py` counts into RESULTS.md), and a property test that draws values of
every kind for every numeric keyword.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mrt_envs.validation import Range, is_int, is_real
from mrt_envs.validation_cases import TABLES, Case, attempt, numeric_arguments, raised_by_package, run, verdict


def _cases(table: str) -> list:
    return [pytest.param(c, id=f"{c.env.rsplit('/', 1)[-1]}-{c.id}") for c in TABLES[table]]


def _assert_refused(case: Case) -> None:
    result, exc = run(case)
    assert result == "refused", (
        f"{case.env} {case.id}: {result}"
        + (f": {type(exc).__name__}: {exc}" if exc is not None else " (no error)")
        + f"; expected a ValueError/TypeError from mrt_envs naming {case.expected!r}"
    )


@pytest.mark.parametrize("case", _cases("GridPath-v0"))
def test_grid_path(case):
    _assert_refused(case)


@pytest.mark.parametrize("case", _cases("PathFollow-v0"))
def test_path_follow(case):
    _assert_refused(case)


@pytest.mark.parametrize("case", _cases("PointFollow-v0"))
def test_point_follow(case):
    _assert_refused(case)


@pytest.mark.parametrize("case", _cases("formation_v0"))
def test_formation(case):
    _assert_refused(case)


@pytest.mark.parametrize("case", _cases("make_batched"))
def test_batched(case):
    _assert_refused(case)


def test_the_issue_items_are_in_the_tables():
    """Each item of issue 9 is a row of some table (so a later edit cannot drop one unnoticed)."""
    rows = {(c.env, c.argument, c.stage, repr(c.value)) for cases in TABLES.values() for c in cases}
    point, path, grid, formation = "mrt_envs/PointFollow-v0", "mrt_envs/PathFollow-v0", "mrt_envs/GridPath-v0", "formation_v0"
    wanted = [
        (path, "action", "step", repr([1j, 0.0])), (point, "action", "step", repr([1j, 0.0])),
        (path, "max_steps", "make", "0"), (point, "max_steps", "make", "0"),
        (path, "max_steps", "make", "-1"), (point, "max_steps", "make", "-1"),
        (point, "ki", "make", "nan"), (point, "kd", "make", "inf"), (formation, "ki", "make", "nan"),
        (formation, "kd", "make", "inf"), (formation, "neighbours", "make", "'no'"),
        (grid, "rows", "make", "10.5"), (grid, "rows", "make", "'24'"), (grid, "crop", "make", "5"),
        (grid, "seed", "reset", repr(2**70)), (path, "seed", "reset", repr(2**70)), (formation, "seed", "reset", repr(2**70)),
        (grid, "device", "make", "'nonsense'"), (formation, "device", "make", "'nonsense'"),
        ("batched:mrt_envs/GridPath-v0", "device", "make", "'nonsense'"),
    ]
    missing = [w for w in wanted if w not in rows]
    assert not missing
    assert any(c.env == formation and c.stage == "step" and isinstance(c.value, np.ndarray) for c in TABLES[formation])

    def shapes(env_id: str) -> set[tuple[int, ...]]:
        steps = [c for c in TABLES["make_batched"] if c.env == f"batched:{env_id}" and c.stage == "step"]
        return {tuple(v.shape) for c in steps for v in c.value.values() if v is not None}

    assert (2, 1, 2) in shapes(path) and (2, 4) in shapes(point) and (2, 2) in shapes(grid)
    assert (2, 3, 3) in shapes("mrt_envs/Formation-v0")


def test_verdicts():
    case = Case("mrt_envs/GridPath-v0", "rows", 10.5)
    assert verdict(case, None) == "accepted"
    assert verdict(case, RuntimeError("rows=10.5")) == "incidental"  # not a ValueError / TypeError
    assert verdict(case, ValueError("zeros(): argument 'size' must be tuple of ints")) == "incidental"  # no argument
    try:
        attempt(case)
    except ValueError as e:
        assert raised_by_package(e) and verdict(case, e) == "refused"


# ----------------------------------------------------------------------------- property test

PROPERTY_ENVS = [
    "mrt_envs/GridPath-v0",
    "mrt_envs/PathFollow-v0",
    "mrt_envs/PointFollow-v0",
    "formation_v0",
    "batched:mrt_envs/GridPath-v0",
    "batched:mrt_envs/PointFollow-v0",
    "batched:mrt_envs/Formation-v0",
]
ALL_ARGUMENTS = {name for env in PROPERTY_ENVS for name, *_ in numeric_arguments(env)}

# Values of every kind: integers (in and out of range), finite floats, non-finite floats, strings,
# bools, complex numbers, None and lists. Magnitudes stay modest: a valid 10**9-row grid is a valid
# request for 10**9 rows.
VALUES = st.one_of(
    st.integers(-1000, 48),
    st.floats(-1e4, 1e4),
    st.sampled_from([math.nan, math.inf, -math.inf, 0.0, -0.0, 1e-300]),
    st.text(max_size=3),
    st.booleans(),
    st.complex_numbers(max_magnitude=10, allow_nan=False),
    st.none(),
    st.lists(st.integers(0, 5), max_size=2),
)


def admissible(kind: str, limit: Range | None, none_ok: bool, value) -> bool:
    """What the argument's own rule allows (the env may still refuse a combination)."""
    if value is None:
        return none_ok
    if kind == "int":
        return is_int(value) and (limit is None or limit.admits(value))
    if kind == "float":
        return is_real(value) and math.isfinite(value) and (limit is None or limit.admits(value))
    return isinstance(value, bool)


@pytest.mark.parametrize("env", PROPERTY_ENVS)
@settings(max_examples=25, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_any_value_of_a_numeric_argument(env, data):
    """Either the env takes the value (and resets and steps), or it refuses it clearly: a value outside
    the argument's own rule must be refused naming `argument=`; one inside it may only be refused by
    mrt_envs itself, naming some argument (a combination, e.g. obstacles that do not fit the grid)."""
    name, kind, limit, via, none_ok = data.draw(st.sampled_from(numeric_arguments(env)), label="argument")
    value = data.draw(VALUES, label="value")
    case = Case(env, name, value, via=via)
    result, exc = run(case)
    if not admissible(kind, limit, none_ok, value):
        assert result == "refused", f"{env}: {name}={value!r} was {result}: {exc!r}"
    elif exc is not None:
        assert isinstance(exc, (ValueError, TypeError, RuntimeError)) and raised_by_package(exc), repr(exc)
        assert any(arg in str(exc) for arg in ALL_ARGUMENTS), f"{env}: {name}={value!r}: {exc!r} names no argument"


# ----------------------------------------------------------------------------- the mrt command line


@pytest.mark.parametrize("argv, fragment", [
    (["--seed", str(2**70), "--out", "{out}"], "seed="),
    (["--seed", "-1", "--out", "{out}"], "--seed"),
    (["--out", "{file}/x"], "--out"),
    (["--out", "{file}"], "--out"),
])
def test_mrt_demo_refuses_bad_arguments(argv, fragment, tmp_path, capsys):
    from mrt_deploy.demo import main

    file = tmp_path / "a_file"
    file.write_text("")
    argv = ["demo", *(a.format(out=tmp_path / "out", file=file) for a in argv), "--no-video", "--quiet"]
    with pytest.raises(SystemExit) as e:
        main(argv)
    err = capsys.readouterr().err
    assert e.value.code == 2 and fragment in err.splitlines()[-1] and "Traceback" not in err


def test_the_mission_checks_its_seed():
    from mrt_envs.mission import sample_scenario
    from mrt_envs.validation import ArgumentError

    with pytest.raises(ArgumentError, match="seed="):
        sample_scenario(2**70)
