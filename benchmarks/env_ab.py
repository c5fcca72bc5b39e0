"""Env core throughput of this checkout against an older one, interleaved on one machine.

Run:  git worktree add --detach /tmp/old c9b8888
      .venv/bin/python benchmarks/env_ab.py --old /tmp/old [--repeats 3]

``benchmarks/env_throughput.py`` records one commit on one day; a figure lower than an earlier
record can be the code or the machine (a shared VM's CPU varies from day to day). This times the
same cases with both checkouts' own ``env_throughput.time_core`` (the median of 3 timed runs of
random actions with auto-reset, 2 torch threads), each run in a fresh subprocess, alternating
which checkout goes first (ABBA), and prints the median of ``--repeats`` such runs per checkout
and their ratio. Nothing is recorded: the figures are for a reader deciding "regression or machine".
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
# (family, num_envs, steps per timed run): the headline batch sizes of env_throughput.py
CASES = [("path", 4096, 244), ("path", 65536, 15), ("point", 4096, 244), ("formation", 16384, 61), ("path", 64, 2000)]
CODE = ("import sys, torch; torch.set_num_threads(2); sys.path.insert(0, 'benchmarks'); "
        "from env_throughput import time_core; print(time_core(sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), 3))")


def rate(tree: Path, family: str, n: int, steps: int) -> float:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    out = subprocess.run([sys.executable, "-c", CODE, family, str(n), str(steps)], cwd=tree, env=env,
                         capture_output=True, text=True)
    if out.returncode:
        raise SystemExit(f"{tree}: {family} at {n} envs failed:\n{out.stderr[-2000:]}")
    return float(out.stdout.split()[-1])


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--old", type=Path, required=True, help="a checkout of the older commit (git worktree add)")
    p.add_argument("--repeats", type=int, default=3, help="runs per checkout and case; the median is printed")
    args = p.parse_args(argv)
    if not (args.old / "benchmarks" / "env_throughput.py").exists():
        p.error(f"--old {args.old}: no benchmarks/env_throughput.py there; pass a checkout of this repository")
    trees = {"old": args.old.resolve(), "this": ROOT}
    rates: dict[tuple[str, int], dict[str, list[float]]] = {}
    for k in range(args.repeats):
        order = ["old", "this"] if k % 2 == 0 else ["this", "old"]
        for family, n, steps in CASES:
            for name in order:
                rates.setdefault((family, n), {}).setdefault(name, []).append(rate(trees[name], family, n, steps))
    print(f"{'family':10s} {'envs':>6s}  {'old':>14s}  {'this':>14s}  this/old")
    for (family, n), d in rates.items():
        old, new = statistics.median(d["old"]), statistics.median(d["this"])
        print(f"{family:10s} {n:6d}  {old:14,.0f}  {new:14,.0f}  {new / old:.2f}")


if __name__ == "__main__":
    main()
