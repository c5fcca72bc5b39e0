"""Thesis tables 4.1-4.3 (path planning) side by side with ours, on this CPU.

    .venv/bin/python benchmarks/thesis_planning.py [--cpu-budget 60] [--episodes 100] [--rows conv,ddqn]
    .venv/bin/python benchmarks/thesis_planning.py --from-json      # tables again from the saved JSON
    .venv/bin/python benchmarks/thesis_planning.py --rows ''        # only the A* / gridpath_best rows again

Each thesis preset (mrt_train/configs/gridpath_*.yaml: DQN with the simple conv / ResNet18 /
ResNet50 bodies of figs 3.8-3.12, DDQN, PPO, DDQN with 25 / 50 / 75 % A* episodes) is trained
in this process at a reduced, stated budget: ``--cpu-budget`` CPU seconds of one torch thread
(``collector.max_cpu_seconds``), where the thesis spent 18-65 hours of an RTX 2080 Ti on
10,000 episodes. The ResNet rows see the compact 4 x 43 x 75 label map instead of the thesis's
x4 nearest-neighbour upscale (4 x 172 x 300, the same information at 16x the convolution cost:
one ResNet50 forward pass of the upscaled map costs ~0.5 s here); the simple conv of fig. 3.8
keeps the upscaled input its kernels need. Each row also reports the
run's CPU cost per training frame and what the thesis's 10,000 episodes would cost at that rate (1,000 steps each at most; the thesis's episodes end earlier once it
learns, so this is an upper bound).

Test: the same ``--episodes`` held-out thesis-task maps for every row (seed 700000, one episode
per world, so every policy sees the same maps: the first episode of each seeded world), the
final policy of the run (too few training episodes for the thesis's best-moving-average rule),
deterministic, beside A* on the same maps and ``gridpath_best`` (the project's planner,
benchmarks/planner.py's checkpoint, when it exists). Columns as the thesis's (best 100-episode
moving average of the training return and its episode, training time, test mean / max / min
return) plus what it lacks: success rate, mean gap to A*, frames trained.

Results: benchmarks/results/thesis_planning.json and the ``thesis-planning`` section of RESULTS.md.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks._common import HERE, git_commit, load_average, machine, write_section  # noqa: E402

TEST_SEED = 700_000  # benchmarks/planner.py's thesis-task test set
OUT = HERE / "results" / "thesis_planning.json"
# gridpath_best's model: the training run's best.torchrl, else the shipped planner (the same file when bundled from it)
BEST_CHECKPOINTS = (Path("runs/checkpoints/gridpath_best/best.torchrl"), HERE.parent / "mrt_deploy/bundled/planner.torchrl")
# (the shipped planner may be gridpath_best_ensemble's two nets: its rows are labelled so, from its config)

# the thesis's figures (chapter 4): best MA reward, its episode, train time [s], test mean / max / min
THESIS = {
    "4.1": {"conv": (-11.35, 5766, None, -47.00, -0.37, -600.00), "resnet18": (-8.50, 8145, 303073.72, -47.68, 0.00, -600.00),
            "resnet50": (-5.65, 8093, 213416.94, -15.09, 0.00, -544.36)},
    "4.2": {"resnet50": (-5.65, 8093, 213416.94, -15.09, 0.00, -544.36), "ddqn": (-5.06, 9404, 110687.63, -10.34, 0.00, -600.0),
            "ppo": (-931.45, 1190, None, -250.67, -38.08, -392.23)},
    "4.3": {"ddqn": (-5.06, 9404, 110687.63, -10.34, 0.00, -600.00), "astar25": (-5.81, 9033, 98791.01, -10.23, 0.00, -591.91),
            "astar50": (-2.47, 9501, 78166.37, -12.19, 0.00, -600.00), "astar75": (-2.10, 9483, 64841.65, -30.92, 0.00, -600.00)},
}
TITLES = {"4.1": "Table 4.1: DQN with convolutional layers", "4.2": "Table 4.2: RL algorithms (ResNet50)",
          "4.3": "Table 4.3: DDQN semi-supervised by A*"}
ROWS = {  # key -> (preset, label)
    "conv": ("gridpath_dqn_conv", "DQN, simple conv"),
    "resnet18": ("gridpath_dqn_resnet18", "DQN, ResNet18"),
    "resnet50": ("gridpath_dqn_resnet50", "DQN, ResNet50"),
    "ddqn": ("gridpath_ddqn", "DDQN, ResNet50, 0 % A*"),
    "ppo": ("gridpath_ppo", "PPO, ResNet50"),
    "astar25": ("gridpath_ddqn_astar25", "DDQN, 25 % A*"),
    "astar50": ("gridpath_ddqn_astar50", "DDQN, 50 % A*"),
    "astar75": ("gridpath_ddqn_astar75", "DDQN, 75 % A*"),
}
COMPACT = ["env.kwargs.obs_mode=compact"]
THESIS_OBS = {"conv"}  # fig. 3.8's conv body needs the 172 x 300 input (its kernels outgrow 43 x 75)


def best_moving_average(returns: list[float], window: int = 100) -> tuple[float | None, int | None, int]:
    """(best moving average, the episode (1-based) that ends its window, window used): the thesis's
    rule over ``window`` episodes, or over all of them when fewer finished (window reported)."""
    if not returns:
        return None, None, 0
    w = min(window, len(returns))
    ma = np.convolve(np.asarray(returns, dtype=float), np.ones(w) / w, mode="valid")
    i = int(np.argmax(ma))
    return float(ma[i]), i + w, w


def run_row(key: str, cpu_budget: float, episodes: int) -> dict[str, Any]:
    from benchmarks.planner import evaluate_on, load_policy
    from mrt_train.config import load_config
    from mrt_train.train import train

    preset, label = ROWS[key]
    ckpt = Path("runs/checkpoints") / f"thesis_{preset}"
    obs = [] if key in THESIS_OBS else COMPACT
    overrides = [*obs, f"collector.max_cpu_seconds={cpu_budget}", "logger.backend=csv", "logger.progress_bar=false",
                 "logger.eval_interval_frames=0", "logger.eval_episodes=1", "logger.eval_num_envs=1",
                 "eval.final_episodes=0", f"checkpoint.dir={ckpt}", "checkpoint.interval_frames=100000000",
                 f"experiment.name=thesis_{preset}"]
    cfg = load_config(preset, overrides)
    torch.set_num_threads(1)
    cpu = time.process_time()
    result = train(cfg)
    cpu_s = time.process_time() - cpu
    best, episode, window = best_moving_average(result.episode_returns)
    _, policy, _ = load_policy(ckpt / "best.torchrl")
    test = evaluate_on(policy, cfg, {}, TEST_SEED, episodes, num_envs=episodes)
    per_frame = cpu_s / max(result.frames, 1)  # the run's own CPU cost per training frame
    return {"key": key, "preset": preset, "label": label, "overrides": overrides, "frames": result.frames,
            "updates": result.updates, "episodes": len(result.episode_returns), "cpu_s": cpu_s,
            "best_ma": best, "best_ma_episode": episode, "ma_window": window, "test": test,
            "frame_cpu_s": per_frame, "thesis_budget_cpu_days": per_frame * 10_000 * 1000 / 86_400,
            "stop_reason": result.stop_reason}


# gridpath_best's reference rows: (key in the JSON, decoding of mrt_train.decoding, label)
REFERENCE_DECODINGS = (
    ("gridpath_best", "greedy", "gridpath_best (ours, benchmarks/planner.py), greedy"),
    ("gridpath_best_loop_free", "loop_free", "gridpath_best, loop-free decoding (the same network)"),
    ("gridpath_best_mirrored", "mirrored", "gridpath_best, greedy on the reflection-averaged Q (the same network)"),
    ("gridpath_best_mirrored_loop_free", "mirrored_loop_free",
     "gridpath_best, loop-free on the reflection-averaged Q (the same network)"),
)


def reference_rows(episodes: int) -> dict[str, Any]:
    """A* and gridpath_best (every decoding, benchmarks/planner.py) on the same test maps."""
    from benchmarks.planner import evaluate_on, load_policy
    from mrt_train.algorithms.demos import ExpertPolicy
    from mrt_train.config import load_config

    cfg = load_config("gridpath_fast")
    rows = {"astar": evaluate_on(ExpertPolicy(), cfg, {"max_steps": 1000, "min_start_goal_cells": 32}, TEST_SEED,
                                 episodes, num_envs=episodes)}
    best = next((path for path in BEST_CHECKPOINTS if path.exists()), None)
    if best is not None:
        bcfg, policy, meta = load_policy(best)
        members = int(bcfg.network.get("ensemble", 1))
        for key, decoding, label in REFERENCE_DECODINGS:
            rows[key] = evaluate_on(policy, bcfg, {}, TEST_SEED, episodes, num_envs=episodes, decoding=decoding)
            rows[key].update(frames=meta.get("frames"), checkpoint=str(best))
            if members > 1:  # the shipped planner is a Q-ensemble (mrt_train.ensemble): say so in its rows
                rows[key]["label"] = (label.replace("gridpath_best", "gridpath_best_ensemble", 1)
                                      .replace("the same network", f"the same {members} nets"))
    return rows


def _num(v: float | None, fmt: str = "{:.2f}") -> str:
    return "-" if v is None or (isinstance(v, float) and not np.isfinite(v)) else fmt.format(v)


def section_lines(record: dict[str, Any]) -> list[str]:
    lines = ["## Thesis tables 4.1-4.3: path planning (`benchmarks/thesis_planning.py`)", "",
             f"Machine: {record['machine']}; commit {record['commit']} (the reference rows, A* and gridpath_best: "
             f"{record.get('reference_commit', record['commit'])}); 1-minute load average "
             f"{record['load_before']:.1f} before, {record['load_after']:.1f} after (a machine shared with other jobs: "
             "the budgets are CPU seconds of this process, one torch thread).", "",
             f"Ours: each thesis preset trained for {record['cpu_budget']:.0f} CPU-seconds (a reduced budget: the "
             "thesis trained 10,000 episodes for 18-65 GPU-hours), the compact 4 x 43 x 75 observation for the "
             "ResNet rows (the thesis's x4 upscale carries no more information; the simple conv keeps it), the "
             "run's final policy; test = the same "
             f"{record['episodes']} held-out thesis-task maps (seed {TEST_SEED}) for every row, deterministic. "
             "Best MA = best moving average of the training return over 100 episodes (over all episodes when "
             "fewer finished: the window is given). 'Thesis budget here' = 10,000 episodes of at most 1,000 "
             "steps at the measured CPU cost of one training frame. Thesis figures: its tables, test over 100 "
             "episodes on its own maps (its worst test return, -600, suggests 200-step test episodes; ours "
             "are the thesis task's 1,000 steps, worst -3000).", ""]
    ref = record.get("reference", {})
    same: dict[tuple[float, float, float], list[str]] = {}
    for key, row in record.get("rows", {}).items():
        t = row["test"]
        same.setdefault((round(t["reward_mean"], 4), round(t["reward_max"], 4), round(t["reward_min"], 4)), []).append(
            ROWS[key][1])
    for labels in same.values():
        if len(labels) > 1:
            lines += [f"Rows with identical test mean, max and min returns on the same maps at this budget: "
                      f"{', '.join(labels)}.", ""]
    for table, rows in THESIS.items():
        lines += [f"**{TITLES[table]}**", "",
                  "| model | source | best MA reward (window) | episode | train time | frames | test mean | max | min | "
                  "success | gap to A* | thesis budget here |", "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for key, th in rows.items():
            label = ROWS[key][1]
            lines.append(f"| {label} | thesis | {th[0]:.2f} | {th[1]} | {_num(th[2], '{:,.0f} s') if th[2] else 'too long'} "
                         f"| - | {th[3]:.2f} | {th[4]:.2f} | {th[5]:.2f} | - | - | - |")
            row = record.get("rows", {}).get(key)
            if row:
                t = row["test"]
                win = f" ({row['ma_window']})" if row["ma_window"] else ""
                lines.append(f"| {label} | ours, {record['cpu_budget']:.0f} CPU-s | {_num(row['best_ma'])}{win} | "
                             f"{row['best_ma_episode'] or '-'} | {row['cpu_s']:.0f} CPU-s | {row['frames']:,} | "
                             f"{t['reward_mean']:.2f} | {t['reward_max']:.2f} | {t['reward_min']:.2f} | "
                             f"{100 * t['success_rate']:.0f} % | {t['optimality_gap']:.2f} | "
                             f"{_num(row['thesis_budget_cpu_days'], '{:,.0f} CPU-days')} |")
        if "astar" in ref:
            a = ref["astar"]
            lines.append(f"| A* (optimal) | same maps | - | - | - | - | {a['optimal_return_mean']:.2f} | "
                         f"{a['reward_max']:.2f} | {a['reward_min']:.2f} | {100 * a['success_rate']:.0f} % | 0.00 | - |")
        for key, _, label in REFERENCE_DECODINGS:
            if key in ref:
                b = ref[key]
                lines.append(f"| {b.get('label', label)} | same maps | - | - | see Planner | "
                             f"{b.get('frames') or '-'} | {b['reward_mean']:.2f} | {b['reward_max']:.2f} | "
                             f"{b['reward_min']:.2f} | {100 * b['success_rate']:.0f} % | {b['optimality_gap']:.2f} | - |")
        lines.append("")
    return lines


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cpu-budget", type=float, default=60.0, help="CPU seconds of training per preset")
    p.add_argument("--episodes", type=int, default=100, help="held-out test maps (one per world)")
    p.add_argument("--rows", default=",".join(ROWS), help=f"comma-separated rows among {','.join(ROWS)}")
    p.add_argument("--from-json", action="store_true", help="rewrite the tables from the saved JSON only")
    args = p.parse_args(argv)
    if args.from_json:
        record = json.loads(OUT.read_text())
        write_section("thesis-planning", section_lines(record))
        return 0
    keys = [k for k in args.rows.split(",") if k]
    unknown = [k for k in keys if k not in ROWS]
    if unknown or args.cpu_budget <= 0 or args.episodes < 1:
        p.error(f"unknown rows {unknown} (choose among {','.join(ROWS)})" if unknown
                else "--cpu-budget must be > 0 and --episodes >= 1")
    torch.set_num_threads(1)
    record: dict[str, Any] = json.loads(OUT.read_text()) if OUT.exists() else {}
    if keys:  # the training rows' commit; --rows '' refreshes only the reference rows
        record.update(machine=machine(), commit=git_commit(), load_before=load_average(), cpu_budget=args.cpu_budget,
                      episodes=args.episodes)
    elif args.episodes != record.get("episodes"):
        p.error(f"--rows '': the saved rows were tested on {record.get('episodes')} maps; give --episodes "
                f"{record.get('episodes')} so that the reference rows play the same maps")
    record["reference_commit"] = git_commit()
    record.setdefault("rows", {})
    print("reference rows (A*, gridpath_best) ...", flush=True)
    record["reference"] = reference_rows(args.episodes)
    for key in keys:
        print(f"{key}: {ROWS[key][0]} for {args.cpu_budget:.0f} CPU-s ...", flush=True)
        row = run_row(key, args.cpu_budget, args.episodes)
        record["rows"][key] = row
        print(f"  {row['frames']} frames, {row['episodes']} episodes, test mean {row['test']['reward_mean']:.2f}, "
              f"success {row['test']['success_rate']:.2f}", flush=True)
        OUT.write_text(json.dumps(record, indent=2))
    if keys:
        record["load_after"] = load_average()
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(record, indent=2))
    write_section("thesis-planning", section_lines(record))
    print("\n".join(section_lines(record)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
