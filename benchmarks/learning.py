"""Does every algorithm learn its task? Short training runs, one per (algorithm, task), each
judged by its own deterministic evaluations on held-out seeds (first = the untrained policy).

Run:  .venv/bin/python benchmarks/learning.py [--only SUBSTRING] [--no-record]

Budgets are small (about a CPU-minute each on one torch thread), so a row says "improves" or
not on this budget, not how good the algorithm gets; the learning tests in tests/ hold the
cases that fit CI. GridPath rows use the small 8 x 12 map of tests/test_train_learning.py.
Results go to benchmarks/results/learning.json and the ``learning`` section of RESULTS.md.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import HERE, git_commit, load_average, machine, write_section  # noqa: E402

QUIET = ["logger.backend=''", "checkpoint.dir=''", "logger.progress_bar=false", "eval.final_episodes=0",
         "logger.eval_episodes=16", "logger.eval_num_envs=8", "collector.total_episodes=-1"]
SMALL_GRID = ["env.kwargs.rows=8", "env.kwargs.cols=12", "env.kwargs.min_start_goal_cells=5",
              "env.kwargs.num_obstacles=2", "env.kwargs.max_steps=60", "env.kwargs.obs_mode=compact"]
GRID_FAST = [*SMALL_GRID, "env.num_envs=128", "collector.frames_per_batch=1024", "collector.total_frames=40960",
             "collector.learning_starts=2000", "exploration.eps_decay=0.99992676", "loss.gamma=0.95",
             "logger.eval_interval_frames=10240", "network.head_cells=[128]"]
PATHFOLLOW = ["env.id=mrt_envs/PathFollow-v0"]
# (label, preset, overrides)
CASES: list[tuple[str, str, list[str]]] = [
    ("DQN (thesis algorithm 1: no target net), GridPath 8x12, 50% A* demos", "gridpath_fast",
     [*GRID_FAST, "loss.double_dqn=false", "loss.delay_value=false", "loss.target_update_period=0",
      "demo.ratio=0.5"]),
    ("DDQN, GridPath 8x12, 50% A* demos", "gridpath_fast", [*GRID_FAST, "demo.ratio=0.5"]),
    ("PPO shared trunk (fig. 3.13), GridPath 8x12", "gridpath_ppo",
     [*SMALL_GRID, "env.num_envs=16", "collector.frames_per_batch=1024", "collector.total_frames=20480",
      "buffer.capacity=1024", "buffer.batch_size=256", "loss.epochs=2", "loss.lmbda=0.95", "loss.gamma=0.95",
      "loss.entropy_coeff=0.01", "loss.normalize_advantage=true", "loss.critic_coeff=0.5", "optim.lr=0.0003",
      "network.encoder=compact", "network.preprocess=onehot", "network.head_cells=[128]",
      "logger.eval_interval_frames=5120"]),  # 61,440 frames x 4 epochs ran > 10 min beside CI
    ("PPO-Beta, PathFollow", "pathfollow_fast", ["collector.total_frames=40960", "logger.eval_interval_frames=10240"]),
    ("PPO-Beta, PointFollow", "pathfollow_fast", ["env.id=mrt_envs/PointFollow-v0", "collector.total_frames=40960",
                                                  "logger.eval_interval_frames=10240"]),
    ("DDPG, PathFollow", "pointfollow_fast", [*PATHFOLLOW, "collector.total_frames=20032",
                                              "exploration.annealing_frames=20000", "optim.updates_per_batch=8",
                                              "logger.eval_interval_frames=5000"]),
    ("DDPG, PointFollow", "pointfollow_fast", ["collector.total_frames=20032", "exploration.annealing_frames=20000",
                                               "optim.updates_per_batch=8", "logger.eval_interval_frames=5000"]),
    ("SAC v2, PathFollow", "pointfollow_fast", [*PATHFOLLOW, "experiment.algorithm=sac", "collector.total_frames=10048",
                                                "network.actor_cells=[64,64]", "network.critic_cells=[64,64]",
                                                "optim.updates_per_batch=8", "buffer.batch_size=128",
                                                "logger.eval_interval_frames=2500"]),
    ("SAC v1 (thesis: with a value network), PointFollow", "pointfollow_fast",
     ["experiment.algorithm=sac", "loss.version=1", "collector.total_frames=10048", "network.actor_cells=[64,64]",
      "network.critic_cells=[64,64]", "optim.updates_per_batch=8", "buffer.batch_size=128",
      "logger.eval_interval_frames=2500"]),
    ("IPPO, formation of 3", "formation_ippo_fast", ["collector.total_frames=61440", "logger.eval_interval_frames=20480"]),
    ("MAPPO, formation of 3", "formation_mappo_fast", ["collector.total_frames=61440",
                                                       "logger.eval_interval_frames=20480"]),
]


def run_case(preset: str, overrides: list[str]) -> dict:
    from mrt_train.config import load_config
    from mrt_train.train import train

    cfg = load_config(preset, [*QUIET, *overrides, "experiment.torch_threads=1"])
    t = time.perf_counter()
    result = train(cfg)
    evals = [[int(f), float(r)] for f, r in result.eval_returns]
    first, last, best = evals[0][1], evals[-1][1], max(r for _, r in evals[1:])
    return {"evals": evals, "first": first, "last": last, "best": best, "frames": result.frames,
            "updates": result.updates, "seconds": time.perf_counter() - t}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--only", default="", help="run the cases whose label contains this")
    p.add_argument("--no-record", action="store_true", help="do not write the JSON or RESULTS.md")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    record = {"machine": machine(), "commit": git_commit(), "load_before": load_average(), "cases": {}}
    for label, preset, overrides in CASES:
        if args.only not in label:
            continue
        print(f"{label} ...", flush=True)
        try:
            row = run_case(preset, overrides)
        except Exception as err:  # noqa: BLE001 - a failing case is reported, the others still run
            row = {"error": f"{type(err).__name__}: {err}"}
        record["cases"][label] = {"preset": preset, "overrides": overrides, **row}
        if "error" in row:
            print(f"  failed: {row['error']}")
        else:
            print(f"  eval return {row['first']:.1f} -> last {row['last']:.1f}, best {row['best']:.1f} "
                  f"({row['frames']} frames, {row['updates']} updates, {row['seconds']:.0f} s)")
    record["load_after"] = load_average()
    if args.no_record:
        return 0
    out = HERE / "results" / "learning.json"
    out.write_text(json.dumps(record, indent=2))
    lines = ["## Learning check (`benchmarks/learning.py`)", "",
             f"Machine: {record['machine']}; commit {record['commit']}; 1-minute load average "
             f"{record['load_before']:.1f} before, {record['load_after']:.1f} after. One seeded run per row (seed 0), "
             "one torch thread; eval = mean deterministic return of 16 held-out episodes, the first at 0 frames "
             "(the untrained policy). 'Improves' = the last evaluation is above the first.", "",
             "| algorithm, task | frames | updates | eval return: first | last | best | improves | evaluations |",
             "|---|---:|---:|---:|---:|---:|---|---|"]
    for label, row in record["cases"].items():
        if "error" in row:
            lines.append(f"| {label} | failed: {row['error']} | | | | | | |")
            continue
        trace = ", ".join(f"{r:.0f}" for _, r in row["evals"])
        lines.append(f"| {label} | {row['frames']:,} | {row['updates']:,} | {row['first']:.1f} | {row['last']:.1f} | "
                     f"{row['best']:.1f} | {'yes' if row['last'] > row['first'] else 'no'} | {trace} |")
    write_section("learning", lines)
    print(f"wrote {out} and the learning section of {HERE / 'RESULTS.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
