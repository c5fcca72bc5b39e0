"""benchmarks/env_ab.py: an --old that is not a checkout of this repository is refused in one line."""

from __future__ import annotations

import pytest

from _benchmarks import load_benchmark


def test_old_checkout_without_the_benchmark_is_refused(tmp_path, capsys):
    env_ab = load_benchmark("env_ab")
    with pytest.raises(SystemExit) as exit_info:
        env_ab.main(["--old", str(tmp_path)])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "no benchmarks/env_throughput.py there" in err and str(tmp_path) in err


def test_a_failing_case_names_the_checkout_and_the_case(tmp_path):
    (tmp_path / "benchmarks").mkdir()
    (tmp_path / "benchmarks" / "env_throughput.py").write_text("raise RuntimeError('broken checkout')\n")
    env_ab = load_benchmark("env_ab")
    with pytest.raises(SystemExit, match=r"path at 4 envs failed:(.|\n)*broken checkout"):
        env_ab.rate(tmp_path, "path", 4, 2)
