"""Does every algorithm learn its task? Short training runs, one per (algorithm, task), each
judged by its own deterministic evaluations on held-out seeds (first = the untrained policy).

Run:  .venv/bin/python benchmarks/learning.py [--only SUBSTRING] [--no-record]

Budgets are small (about a CPU-minute each on one torch thread), so a row says "improves" or
not on this budget, not how good the algorithm gets; the learning tests in tests/ hold the
cases that fit CI. GridPath rows use the small 8 x 12 map (15 x 23 crop) of tests/test_train_learning.py.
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
# the small map of the GridPath learning tests; a 15 x 23 crop sees all of it from any cell
SMALL_GRID = ["env.kwargs.rows=8", "env.kwargs.cols=12", "env.kwargs.min_start_goal_cells=5",
              "env.kwargs.num_obstacles=2", "env.kwargs.max_steps=60", "env.kwargs.obs_mode=compact",
              "env.kwargs.crop=[15,23]", "loss.gamma=0.95",
              "eval.final_episodes=128", "eval.final_num_envs=128"]  # + the final success rate (one episode per env)
GRID_DQN = [*SMALL_GRID, "env.num_envs=128", "collector.frames_per_batch=1024", "collector.total_frames=81920",
            "collector.learning_starts=2000", f"exploration.eps_decay={1 - 3 / 81920}",
            "network.head_cells=[128]", "logger.eval_interval_frames=20480", "demo.ratio=0.5",
            # the learning test's learner (tests/test_train_learning.py::_small_grid_cfg), not gridpath_fast's:
            # with gridpath_fast's lr 5e-4 and no margin loss, DQN ended at 0.10 success (random 0.16) here
            "optim.lr=0.001", "buffer.capacity=20000", "loss.target_update_period=200", "demo.margin_loss=true"]
THESIS_DQN = ["loss.double_dqn=false", "loss.delay_value=false", "loss.target_update_period=0"]
PATHFOLLOW = ["env.id=mrt_envs/PathFollow-v0"]
DDPG = ["collector.total_frames=20032", "exploration.annealing_frames=20000", "optim.updates_per_batch=8",
        "logger.eval_interval_frames=5000"]
SAC = ["experiment.algorithm=sac", "collector.total_frames=10048", "network.actor_cells=[64,64]",
       "network.critic_cells=[64,64]", "optim.updates_per_batch=8", "buffer.batch_size=128",
       "logger.eval_interval_frames=2500"]
PPO_BETA = ["collector.total_frames=40960", "logger.eval_interval_frames=10240"]
# (label, preset, overrides)
CASES: list[tuple[str, str, list[str]]] = [
    ("DQN (thesis algorithm 1: no target net), GridPath 8x12, 50% A* demos", "gridpath_fast", [*GRID_DQN, *THESIS_DQN]),
    ("DDQN, GridPath 8x12, 50% A* demos", "gridpath_fast", GRID_DQN),
    ("PPO shared trunk (fig. 3.13), GridPath 8x12", "gridpath_ppo_fast",
     [*SMALL_GRID, "collector.total_frames=40960", "logger.eval_interval_frames=10240"]),
    ("PPO-Beta, PathFollow", "pathfollow_fast", PPO_BETA),
    ("PPO-Beta, PointFollow", "pathfollow_fast", ["env.id=mrt_envs/PointFollow-v0", *PPO_BETA]),
    ("DDPG, PathFollow", "pointfollow_fast", [*PATHFOLLOW, *DDPG]),
    ("DDPG, PointFollow", "pointfollow_fast", DDPG),
    ("SAC v2, PathFollow", "pointfollow_fast", [*PATHFOLLOW, *SAC]),
    ("SAC v2, PointFollow", "pointfollow_fast", SAC),
    ("SAC v1 (thesis: with a value network), PathFollow", "pointfollow_fast", [*PATHFOLLOW, *SAC, "loss.version=1"]),
    ("SAC v1 (thesis: with a value network), PointFollow", "pointfollow_fast", [*SAC, "loss.version=1"]),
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
    seconds = time.perf_counter() - t
    evals = [[int(f), float(r)] for f, r in result.eval_returns]
    first, last, best = evals[0][1], evals[-1][1], max(r for _, r in evals[1:])
    return {"evals": evals, "first": first, "last": last, "best": best, "frames": result.frames,
            "updates": result.updates, "seconds": seconds, "final_success": result.final_eval.get("success_rate"),
            "random_success": random_success(cfg) if result.final_eval.get("success_rate") is not None else None}


def random_success(cfg) -> float:
    """Success rate of uniform random actions on the final evaluation's own envs and episodes."""
    from torchrl.envs.utils import RandomPolicy

    from mrt_train.common import evaluate_episodes, make_env, summarize_episodes
    from mrt_train.runner import FINAL_EVAL_SEED_OFFSET

    env = make_env(cfg.env, cfg.experiment.seed + FINAL_EVAL_SEED_OFFSET, num_envs=cfg.eval.final_num_envs)
    torch.manual_seed(0)
    figures = summarize_episodes(evaluate_episodes(RandomPolicy(env.action_spec), env, cfg.eval.final_episodes))
    env.close()
    return figures["success_rate"]


def _success(row: dict) -> str:
    if row.get("final_success") is None:
        return ""
    return f"{row['final_success']:.2f} ({row['random_success']:.2f})"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--only", default="", help="run the cases whose label contains this")
    p.add_argument("--no-record", action="store_true", help="do not write the JSON or RESULTS.md")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    record = {"machine": machine(), "commit": git_commit(), "load_before": load_average(), "cases": {}}
    out = HERE / "results" / "learning.json"
    if args.only and out.exists():  # a partial run replaces its rows and keeps the others
        previous = json.loads(out.read_text())
        record["cases"] = previous["cases"]
        record["commit"] = f"{previous['commit']}, rows matching {args.only!r} at {record['commit']}"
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
    out.write_text(json.dumps(record, indent=2))
    lines = ["## Learning check (`benchmarks/learning.py`)", "",
             f"Machine: {record['machine']}; commit {record['commit']}; 1-minute load average "
             f"{record['load_before']:.1f} before, {record['load_after']:.1f} after. One seeded run per row (seed 0), "
             "one torch thread; eval = mean deterministic return of 16 held-out episodes, the first at 0 frames "
             "(the untrained policy). 'Improves' = the last evaluation is above the first. 'Final success' (GridPath): "
             "the success rate of the trained greedy policy over 128 other held-out episodes, one per env, beside "
             "uniform random moves on the same episodes.", "",
             "| algorithm, task | frames | updates | eval return: first | last | best | improves | evaluations | "
             "final success (random) |",
             "|---|---:|---:|---:|---:|---:|---|---|---:|"]
    for label, row in record["cases"].items():
        if "error" in row:
            lines.append(f"| {label} | failed: {row['error']} | | | | | | | |")
            continue
        trace = ", ".join(f"{r:.0f}" for _, r in row["evals"])
        lines.append(f"| {label} | {row['frames']:,} | {row['updates']:,} | {row['first']:.1f} | {row['last']:.1f} | "
                     f"{row['best']:.1f} | {'yes' if row['last'] > row['first'] else 'no'} | {trace} | "
                     f"{_success(row)} |")
    write_section("learning", lines)
    print(f"wrote {out} and the learning section of {HERE / 'RESULTS.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
