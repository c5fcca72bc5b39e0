"""Training throughput: env frames per second *including* the gradient updates, and updates per
second, of every trainer on its task, on this machine.

Run:  .venv/bin/python benchmarks/train_throughput.py [--quick] [--threads 1] [--repeats 3] [--only SUBSTR]

Each case is a preset (``mrt_train/configs``) plus overrides, trained for a short budget through
the real entry point (``mrt_train.train.train`` dispatch) with logging, checkpoints and periodic evaluation off. The trainers time their own
loop (``TrainResult.seconds``: collection + replay writes + updates, not the start / end
evaluation) in wall-clock time and in the process's CPU time (``TrainResult.cpu_seconds``: on a
machine shared with other jobs the CPU-time rate is what the loop costs, the wall rate what it got),
and ``learning_starts`` is cut to one minibatch, so the figures are steady-state rates with
updates running from the start. Reported: the median over ``--repeats`` runs, cases interleaved
(run 1 of every case, then run 2, ...) so that a load change hits all cases alike, and the
1-minute load average before and after. A frame is one env step of one world (a formation step
moves all robots of a world).

The goal row is the ``gridpath_fast`` preset as a user runs it (its own envs, batch and replay
ratio); the other GridPath rows show how the rate moves with the replay ratio.

Results go to benchmarks/results/train_throughput.json and to the section of
benchmarks/RESULTS.md between the train-throughput markers.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
import warnings
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import HERE, load_average, machine, write_section  # noqa: E402

GOAL_CASE = "DDQN GridPath compact, gridpath_fast preset"
GOAL_FPS = 1_000  # issue 3 part 7: DDQN on GridPath compact with the default encoder

QUIET = ["logger.backend=''", "checkpoint.dir=''", "logger.eval_interval_frames=0", "logger.eval_episodes=1",
         "logger.eval_num_envs=1", "collector.total_episodes=-1", "eval.final_episodes=0",
         "logger.progress_bar=false"]


def _grid(num_envs: int, fpb: int, upb: int, batch: int, frames: int) -> list[str]:
    """DDQN on GridPath compact (the default compact encoder, one-hot input) at another collection
    size / replay ratio than the preset's."""
    return [f"env.num_envs={num_envs}", f"collector.frames_per_batch={fpb}", f"optim.updates_per_batch={upb}",
            f"buffer.batch_size={batch}", f"collector.total_frames={frames}", "collector.learning_starts=64",
            "env.kwargs.max_steps=100"]


# (label, preset, overrides, quick-run frames)
CASES: list[tuple[str, str, list[str], int]] = [
    (GOAL_CASE, "gridpath_fast", ["collector.total_frames=20480", "collector.learning_starts=64"], 10240),
    ("DDQN GridPath compact, 128 envs, 24 upd of 32 / 1024 fr (2x the preset's ratio)", "gridpath_fast",
     _grid(128, 1024, 24, 32, 20480), 10240),
    ("DDQN GridPath compact, 128 envs, 6 upd of 32 / 1024 fr (half the preset's ratio)", "gridpath_fast",
     _grid(128, 1024, 6, 32, 20480), 10240),
    ("DDQN GridPath compact, 16 envs, 3 upd of 32 / 64 fr (the learning test's former ratio)", "gridpath_fast",
     _grid(16, 64, 3, 32, 4096), 2048),
    ("DDQN GridPath compact, 8 envs, 8 upd of 64 / 64 fr (the former gridpath_fast)", "gridpath_fast",
     _grid(8, 64, 8, 64, 1024), 512),
    ("DDPG PointFollow, 4 envs, 16 upd / 64 fr (pointfollow_fast)", "pointfollow_fast",
     ["collector.total_frames=4096", "collector.learning_starts=256"], 2048),
    ("SAC PointFollow, 4 envs, 16 upd / 64 fr", "pointfollow_fast",
     ["experiment.algorithm=sac", "collector.total_frames=4096", "collector.learning_starts=256",
      "network.actor_cells=[64,64]", "network.critic_cells=[64,64]"], 2048),
    ("SAC v1 (with V) PointFollow, 4 envs, 16 upd / 64 fr", "pointfollow_fast",
     ["experiment.algorithm=sac", "loss.version=1", "collector.total_frames=4096", "collector.learning_starts=256",
      "network.actor_cells=[64,64]", "network.critic_cells=[64,64]"], 2048),
    ("PPO GridPath compact, 16 envs, 512 fr x 4 epochs of 64 (gridpath_ppo_fast)", "gridpath_ppo_fast",
     ["collector.total_frames=8192"], 4096),
    ("PPO-Beta PathFollow, 8 envs, 2048 fr x 5 epochs (pathfollow_fast)", "pathfollow_fast",
     ["collector.total_frames=12288"], 6144),
    ("MAPPO Formation, 16 worlds x 3 robots, 2048 fr x 4 epochs (formation_mappo_fast)", "formation_mappo_fast",
     ["collector.total_frames=12288"], 6144),
    ("IPPO Formation, 16 worlds x 3 robots, 2048 fr x 4 epochs (formation_ippo_fast)", "formation_ippo_fast",
     ["collector.total_frames=12288"], 6144),
]


def run_case(preset: str, overrides: list[str], threads: int) -> dict[str, float]:
    """One short training run -> frames/s and updates/s (wall and CPU time), frames, updates."""
    from mrt_train.config import load_config
    from mrt_train.train import train

    cfg = load_config(preset, [*QUIET, *overrides, f"experiment.torch_threads={threads}"])
    result = train(cfg)
    return {"fps": result.frames / result.seconds, "ups": result.updates / result.seconds,
            "cpu_fps": result.frames / max(result.cpu_seconds, 1e-9), "frames": result.frames,
            "updates": result.updates, "samples_per_frame": result.updates * cfg.buffer.batch_size / result.frames}


def encoder_costs(repeats: int = 5) -> dict[str, dict[str, float]]:
    """CPU milliseconds of the compact encoder (the default 16-32-32 widths against the former
    32-32-64), side by side on the same random label maps: inference per observation at the
    preset's 128 envs, and forward + backward of one 32-batch (one DDQN minibatch), medians."""
    from mrt_train.networks import compact_qnet

    gen = torch.Generator().manual_seed(0)
    obs = torch.randint(-1, 3, (128, 4, 43, 75), generator=gen).to(torch.int8)
    out: dict[str, dict[str, float]] = {}
    for name, channels in (("compact 16-32-32 (default)", (16, 32, 32)), ("compact 32-32-64 (former)", (32, 32, 64))):
        net = compact_qnet((4, 43, 75), 8, channels=channels)

        def cpu_ms(fn) -> float:
            fn()
            times = []
            for _ in range(repeats):
                start = time.process_time()
                fn()
                times.append((time.process_time() - start) * 1e3)
            return statistics.median(times)

        def fwd_bwd() -> None:
            net(obs[:32]).mean().backward()
            net.zero_grad(set_to_none=True)

        with torch.no_grad():
            infer = cpu_ms(lambda: net(obs)) / len(obs)
        out[name] = {"infer_ms_per_obs": infer, "fwd_bwd_ms_batch32": cpu_ms(fwd_bwd)}
    return out


def record(results: dict) -> None:
    lines = ["", "## Training throughput (`benchmarks/train_throughput.py`)", "",
             f"Machine: {results['machine']}. Median of {results['repeats']} runs per case, cases interleaved"
             f"{' (quick budgets)' if results['quick'] else ''}, {results['date']}; 1-minute load average "
             f"{results.get('load_before', float('nan')):.1f} before, {results.get('load_after', float('nan')):.1f} after. "
             "Frames/s counts env steps of one world per second *including* the updates, per wall-clock second "
             "and per CPU-second of the training process (on a shared machine the CPU-time rate is the loop's "
             "cost, the wall rate what it got).", "",
             "| case | env frames/s, wall (incl. updates) | env frames/s per CPU-s | updates/s (wall) "
             "| frames per update | samples per frame |",
             "|---|---:|---:|---:|---:|---:|"]
    for label, row in results["cases"].items():
        if "error" in row:
            lines.append(f"| {label} | failed: {row['error']} | | | | |")
            continue
        ratio = row["fps"] / row["ups"] if row["ups"] else float("inf")  # both over the same loop seconds
        lines.append(f"| {label} | {row['fps']:,.0f} | {row.get('cpu_fps', float('nan')):,.0f} | {row['ups']:,.1f} "
                     f"| {ratio:,.0f} | {row.get('samples_per_frame', float('nan')):.2f} |")
    enc = results.get("encoders")
    if enc:
        lines += ["", "Compact encoder cost, side by side (CPU ms, median): " + "; ".join(
            f"{name}: {v['infer_ms_per_obs']:.3f} per observation at batch 128, {v['fwd_bwd_ms_batch32']:.1f} "
            f"forward + backward of a 32-batch" for name, v in enc.items()) + "."]
    if results.get("note"):
        lines += ["", results["note"]]
    g = results.get("goal")
    if g:
        lines += ["", f"Goal: DDQN on GridPath compact with the default encoder >= {GOAL_FPS:,} env frames/s including "
                  f"updates, as the `gridpath_fast` preset runs (its own replay ratio): {g['fps']:,.0f} frames/s wall, "
                  f"{g['cpu_fps']:,.0f} per CPU-second "
                  f"({'reached' if g['reached'] else 'not reached'} on wall-clock time; "
                  f"{'reached' if g['cpu_fps'] >= GOAL_FPS else 'not reached'} on CPU time)."]
    write_section("train-throughput", [*lines, ""])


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
    if args.only and out.exists():  # a partial run updates the recorded cases and keeps the rest of the record
        previous = json.loads(out.read_text())
        results["cases"] = previous["cases"]
        results["date"] = f"{previous['date']}; partly {results['date']} (load {load_average():.1f})"
        for key in ("encoders", "note", "load_before", "load_after"):
            if key in previous and not results.get(key):
                results[key] = previous[key]
    cases = [(label, preset, [*overrides, f"collector.total_frames={quick}"] if args.quick else overrides)
             for label, preset, overrides, quick in CASES if not args.only or args.only in label]
    runs: dict[str, list[dict[str, float]]] = {label: [] for label, _, _ in cases}
    results.setdefault("load_before", load_average())
    for _ in range(args.repeats):  # interleaved: run 1 of every case, then run 2, ...
        for label, preset, overrides in cases:
            if label in results["cases"] and "error" in results["cases"][label]:
                continue
            try:
                runs[label].append(run_case(preset, overrides, args.threads))
            except Exception as err:  # a broken trainer fails its row, not the whole benchmark
                results["cases"][label] = {"error": f"{type(err).__name__}: {err}", "preset": preset}
                print(f"{label:90s} failed: {err!r}", flush=True)
                continue
            r = runs[label][-1]
            print(f"{label:90s} {r['fps']:9.0f} frames/s wall {r['cpu_fps']:9.0f} per CPU-s {r['ups']:8.1f} updates/s",
                  flush=True)
    results.setdefault("load_after", load_average())
    if not args.only or "encoder" in args.only:
        results["encoders"] = encoder_costs()
    for label, preset, overrides in cases:
        if not runs[label]:
            continue
        rs = runs[label]
        row = {key: statistics.median(r[key] for r in rs) for key in ("fps", "ups", "cpu_fps", "samples_per_frame")}
        row.update(frames=rs[0]["frames"], updates=rs[0]["updates"], fps_runs=[r["fps"] for r in rs],
                   cpu_fps_runs=[r["cpu_fps"] for r in rs], preset=preset, overrides=overrides)
        results["cases"][label] = row
    if GOAL_CASE in results["cases"] and "fps" in results["cases"][GOAL_CASE]:
        g = results["cases"][GOAL_CASE]
        results["goal"] = {"target_fps": GOAL_FPS, "case": GOAL_CASE, "fps": g["fps"], "cpu_fps": g["cpu_fps"],
                           "reached": g["fps"] >= GOAL_FPS}
    if not args.no_record and "goal" in results:
        out.parent.mkdir(exist_ok=True)
        out.write_text(json.dumps(results, indent=1))
        record(results)
        print(f"wrote {out} and {HERE / 'RESULTS.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
