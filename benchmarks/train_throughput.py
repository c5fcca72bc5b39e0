"""Training throughput: env frames per second *including* the gradient updates, and updates per
second, of every trainer on its task, on this machine.

Run:  .venv/bin/python benchmarks/train_throughput.py [--quick] [--threads 1] [--repeats 3] [--only SUBSTR]

Each case is a preset (``mrt_train/configs``) plus overrides, trained for a short budget through
the real entry point (``mrt_train.train.train`` dispatch; ``mrt_train.marl.train_marl`` for the
formation) with logging, checkpoints and periodic evaluation off. The trainers time their own
loop (``TrainResult.seconds``: collection + replay writes + updates, not the start / end
evaluation), and ``learning_starts`` is cut to one minibatch, so the figures are steady-state
rates with updates running from the start. Reported: the median over ``--repeats`` runs.
A frame is one env step of one world (a formation step moves all robots of a world).

Results go to benchmarks/results/train_throughput.json and to the section of
benchmarks/RESULTS.md between the train-throughput markers.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
import warnings
from pathlib import Path

import torch

HERE = Path(__file__).resolve().parent
START, END = "<!-- train-throughput:start -->", "<!-- train-throughput:end -->"
GOAL_CASE_PREFIX = "DDQN GridPath compact"
GOAL_FPS = 1_000  # issue 3 part 7: DDQN on GridPath compact with the default encoder

QUIET = ["logger.backend=''", "checkpoint.dir=''", "logger.eval_interval_frames=0", "logger.eval_episodes=1",
         "logger.eval_num_envs=1", "collector.total_episodes=-1"]


def _grid(num_envs: int, fpb: int, upb: int, frames: int) -> list[str]:
    """DDQN on GridPath compact (default compact encoder, one-hot input, batch 64)."""
    return [f"env.num_envs={num_envs}", f"collector.frames_per_batch={fpb}", f"optim.updates_per_batch={upb}",
            f"collector.total_frames={frames}", "collector.learning_starts=64", "env.kwargs.max_steps=100"]


# (label, preset, overrides, quick-run frames)
CASES: list[tuple[str, str, list[str], int]] = [
    ("DDQN GridPath compact, 8 envs, 8 upd / 64 fr (gridpath_fast)", "gridpath_fast", _grid(8, 64, 8, 1024), 512),
    ("DDQN GridPath compact, 16 envs, 2 upd / 64 fr", "gridpath_fast", _grid(16, 64, 2, 4096), 2048),
    ("DDQN GridPath compact, 64 envs, 2 upd / 256 fr", "gridpath_fast", _grid(64, 256, 2, 16384), 8192),
    ("DDQN GridPath compact, 256 envs, 4 upd / 1024 fr", "gridpath_fast", _grid(256, 1024, 4, 32768), 16384),
    ("DDQN GridPath compact, 256 envs, 2 upd / 1024 fr", "gridpath_fast", _grid(256, 1024, 2, 65536), 32768),
    ("DDPG PointFollow, 4 envs, 16 upd / 64 fr (pointfollow_fast)", "pointfollow_fast",
     ["collector.total_frames=4096", "collector.learning_starts=256"], 2048),
    ("SAC PointFollow, 4 envs, 16 upd / 64 fr", "pointfollow_fast",
     ["experiment.algorithm=sac", "collector.total_frames=4096", "collector.learning_starts=256",
      "network.actor_cells=[64,64]", "network.critic_cells=[64,64]"], 2048),
    ("PPO-Beta PathFollow, 8 envs, 2048 fr x 5 epochs (pathfollow_fast)", "pathfollow_fast",
     ["collector.total_frames=12288"], 6144),
    ("MAPPO Formation, 16 worlds x 3 robots, 2048 fr x 4 epochs (formation_mappo_fast)", "formation_mappo_fast",
     ["collector.total_frames=12288"], 6144),
    ("IPPO Formation, 16 worlds x 3 robots, 2048 fr x 4 epochs (formation_ippo_fast)", "formation_ippo_fast",
     ["collector.total_frames=12288"], 6144),
]


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    cores = len(__import__("os").sched_getaffinity(0))
    threads = torch.get_num_threads()
    return (f"{cpu}, {cores} cores, {threads} torch thread{'s' * (threads != 1)}, torch {torch.__version__}, "
            f"Python {platform.python_version()}")


def run_case(preset: str, overrides: list[str], threads: int) -> tuple[float, float, int, int]:
    """One short training run -> (frames/s, updates/s, frames, updates)."""
    from mrt_train.config import load_config
    from mrt_train.marl import MARL_ALGORITHMS, train_marl  # also registers the ippo / mappo schemas
    from mrt_train.train import train

    cfg = load_config(preset, [*QUIET, *overrides, f"experiment.torch_threads={threads}"])
    if cfg.experiment.algorithm in MARL_ALGORITHMS:
        result, _ = train_marl(cfg)
    else:
        result = train(cfg)
    return result.frames / result.seconds, result.updates / result.seconds, result.frames, result.updates


def record(results: dict) -> None:
    lines = [START, "", "## Training throughput (`benchmarks/train_throughput.py`)", "",
             f"Machine: {results['machine']}. Median of {results['repeats']} runs per case"
             f"{' (quick budgets)' if results['quick'] else ''}, {results['date']}. Frames/s counts env steps of "
             "one world per second *including* the updates; the machine was shared with other jobs, so "
             "treat differences under ~20 % as noise.", "",
             "| case | env frames/s (incl. updates) | updates/s | frames per update |",
             "|---|---:|---:|---:|"]
    for label, row in results["cases"].items():
        if "error" in row:
            lines.append(f"| {label} | failed: {row['error']} | | |")
            continue
        ratio = row["fps"] / row["ups"] if row["ups"] else float("inf")  # both over the same loop seconds
        lines.append(f"| {label} | {row['fps']:,.0f} | {row['ups']:,.1f} | {ratio:,.0f} |")
    g = results["goal"]
    if results.get("note"):
        lines += ["", results["note"]]
    lines += ["", f"Goal: DDQN on GridPath compact with the default encoder >= {GOAL_FPS:,} env frames/s including "
              f"updates: best case `{g['best_case']}` at {g['best_fps']:,.0f} frames/s "
              f"({'reached' if g['reached'] else 'not reached'}).", "", END]
    path = HERE / "RESULTS.md"
    text = path.read_text() if path.exists() else "# Benchmark results\n"
    block = "\n".join(lines)
    if START in text and END in text:
        text = text[:text.index(START)] + block + text[text.index(END) + len(END):]
    else:
        text = text.rstrip("\n") + "\n\n" + block + "\n"
    path.write_text(text)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="half the frame budgets")
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads (1: the presets' "
                   "experiment.torch_threads; 2 threads on a 2-core machine shared with other jobs ran 6x slower)")
    p.add_argument("--repeats", type=int, default=3, help="runs per case (median)")
    p.add_argument("--only", default="", help="run the cases whose label contains this")
    p.add_argument("--no-record", action="store_true", help="do not write the JSON or RESULTS.md")
    p.add_argument("--note", default="", help="a sentence recorded under the table (e.g. what loaded the machine)")
    p.add_argument("--rerecord", action="store_true",
                   help="rewrite RESULTS.md from benchmarks/results/train_throughput.json (with --note) without running")
    args = p.parse_args(argv)
    out = HERE / "results" / "train_throughput.json"
    if args.rerecord:
        results = json.loads(out.read_text())
        if args.note:
            results["note"] = args.note
            out.write_text(json.dumps(results, indent=1))
        record(results)
        return 0
    warnings.filterwarnings("ignore")
    torch.set_num_threads(args.threads)
    results = {"machine": machine(), "threads": args.threads, "repeats": args.repeats, "quick": args.quick,
               "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "note": args.note, "cases": {}}
    if args.only and out.exists():  # a partial run updates the recorded cases
        previous = json.loads(out.read_text())
        results["cases"] = previous["cases"]
        results["date"] = f"{previous['date']}; partly {results['date']}"
    for label, preset, overrides, quick_frames in CASES:
        if args.only and args.only not in label:
            continue
        if args.quick:
            overrides = [*overrides, f"collector.total_frames={quick_frames}"]
        try:
            runs = [run_case(preset, overrides, args.threads) for _ in range(args.repeats)]
        except Exception as err:  # a broken trainer fails its row, not the whole benchmark
            results["cases"][label] = {"error": f"{type(err).__name__}: {err}", "preset": preset}
            print(f"{label:90s} failed: {err!r}", flush=True)
            continue
        row = {"fps": statistics.median(r[0] for r in runs), "ups": statistics.median(r[1] for r in runs),
               "frames": runs[0][2], "updates": runs[0][3], "fps_runs": [r[0] for r in runs], "preset": preset,
               "overrides": overrides}
        results["cases"][label] = row
        print(f"{label:90s} {row['fps']:9.0f} frames/s {row['ups']:8.1f} updates/s", flush=True)
    grid = {k: v for k, v in results["cases"].items() if k.startswith(GOAL_CASE_PREFIX) and "fps" in v}
    if grid:
        best = max(grid, key=lambda k: grid[k]["fps"])
        results["goal"] = {"target_fps": GOAL_FPS, "best_case": best, "best_fps": grid[best]["fps"],
                           "reached": grid[best]["fps"] >= GOAL_FPS}
    if not args.no_record and "goal" in results:
        out.parent.mkdir(exist_ok=True)
        out.write_text(json.dumps(results, indent=1))
        record(results)
        print(f"wrote {out} and {HERE / 'RESULTS.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
