"""benchmarks/turn_round.py: pure pursuit turning round behind the actuation delay."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("turn_round_bench", ROOT / "benchmarks" / "turn_round.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def test_the_mission_rule_turns_every_robot_round_behind_the_delay(bench):
    from mrt_envs.baselines import PurePursuit
    from mrt_envs.mission import mission_pure_pursuit

    plain = bench.turn_round(PurePursuit(), 400, True, 0, 0.6, 300)
    tapered = bench.turn_round(mission_pure_pursuit(), 400, True, 0, 0.6, 300)
    assert int(tapered.max()) <= 40, int(tapered.max())  # every robot round within 4 s
    assert int(plain.max()) > int(tapered.max())  # the plain rule's cycles last longer
    # without the delay both turn round; the plain rule at the bound from the start
    undisturbed = bench.turn_round(PurePursuit(), 400, False, 0, 0.6, 300)
    assert int(undisturbed.max()) <= 12


def test_the_cli_prints_its_table_and_refuses_bad_arguments(bench, capsys):
    assert bench.main(["--robots", "50", "--seeds", "0", "--no-record"]) == 0
    out = capsys.readouterr().out
    assert "| mission_pure_pursuit (tapered) | yes |" in out
    with pytest.raises(SystemExit):
        bench.main(["--robots", "0", "--no-record"])
