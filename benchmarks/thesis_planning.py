"""Thesis tables 4.1-4.3 (path planning) side by side with ours, on this CPU.

    .venv/bin/python benchmarks/thesis_planning.py [--cpu-budget 60] [--episodes 100] [--rows conv,ddqn]
    .venv/bin/python benchmarks/thesis_planning.py --from-json      # tables again from the saved JSON
    .venv/bin/python benchmarks/thesis_planning.py --rows ''        # only the A* / gridpath_best rows again
    .venv/bin/python benchmarks/thesis_planning.py --rows '' --full-quality JOB_DIR [--full-quality ...]
                                     # table 4.3's A* ratios at full quality: gridpath_best jobs' rows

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

Table 4.3's question at full quality (``--full-quality JOB_DIR``, repeatable): does the share of
A*-driven episodes matter once a planner is trained to convergence? Each job is an ``mrt-train
experiment=gridpath_best experiment.seed=S [demo.ratio=R]`` folder (the project's planner with the
thesis's 0 / 25 / 50 / 75 % A* episodes; any other override is refused); its row gives the thesis's
columns (the best 100-episode moving average of the training return, A*'s episodes included as in
the thesis, from the run's last checkpoint's training state), its training time (GNU ``time -v``
where the job folder has the report as ``time.log``) and its best.torchrl on the same test maps,
greedy (the thesis's test) and loop-free (``mrt_train.decoding``). Its curves, in the layout of the
thesis's figs. 4.7-4.8 and 4.11-4.16 (the moving average of the training return; each test map's
return beside A*'s), and the held-out evaluations against frames:
``benchmarks/results/thesis_planning_table4_3.png``. No choice is made on these test maps.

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

from benchmarks._common import HERE, git_commit, load_average, machine, variant_label, write_section  # noqa: E402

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
FULL_DECODINGS = ("greedy", "loop_free")  # the thesis's test, and the shipped planner's decoding
MA_POINTS = 400  # the moving-average curve kept per full-quality row (every k-th episode): the figure's
# (a run finishes ~20,000-40,000 training episodes; their returns stay in its checkpoint)
THESIS_FIGURES = {0.0: ("4.7", "4.8"), 0.25: ("4.11", "4.12"), 0.5: ("4.13", "4.14"), 0.75: ("4.15", "4.16")}
THESIS_RATIO_KEY = {0.0: "ddqn", 0.25: "astar25", 0.5: "astar50", 0.75: "astar75"}
FIGURE = HERE / "results" / "thesis_planning_table4_3.png"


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


def full_quality_row(job: Path, episodes: int) -> dict[str, Any]:
    """A gridpath_best job (``mrt-train experiment=gridpath_best experiment.seed=S [demo.ratio=R]``)
    -> its table 4.3 row: the thesis's training columns from the run's last checkpoint (every
    finished training episode's return: the best moving average over 100 and its episode, a
    thinned moving-average curve for the figure), the job's timing and held-out evaluations
    (``planner.job_training``), and its best.torchrl on the test maps per FULL_DECODINGS, each
    map's return kept. SystemExit when the job is not such a run."""
    from torchrl.checkpoint import CheckpointRotation

    from benchmarks.planner import PRESET, VARIANT_SECTIONS, evaluate_on, job_training, load_policy
    from mrt_train.checkpointing import read_metadata, read_states

    training, best = job_training(job)
    cfg, policy, meta = load_policy(best)
    base, overrides = variant_label(meta["config"], PRESET, VARIANT_SECTIONS)
    other = [o for o in overrides if not o.startswith("demo.ratio=")]
    if base != PRESET or other:
        raise SystemExit(f"--full-quality {job}: a run of {base} with {other or overrides}; give a job of "
                         f"mrt-train experiment={PRESET} [demo.ratio=R] with no other override")
    ratio = float(cfg.demo.ratio)
    if ratio not in THESIS_FIGURES:
        raise SystemExit(f"--full-quality {job}: demo.ratio={ratio}; the thesis's ratios are "
                         f"{', '.join(str(r) for r in THESIS_FIGURES)}")
    last = CheckpointRotation(best.parent, keep_last=int(cfg.checkpoint.keep_last)).latest()
    if last is None:
        raise SystemExit(f"--full-quality {job}: no rotated checkpoint in {best.parent}, so no training returns")
    state = read_states(last, ["state"])["state"]
    returns = np.asarray(state["episode_returns"], dtype=float)
    best_ma, best_ep, window = best_moving_average(list(returns))
    curve: list[list[float]] = []
    if len(returns) >= 100:
        ma = np.convolve(returns, np.ones(100) / 100, mode="valid")
        step = max(1, len(ma) // MA_POINTS)
        curve = [[int(i + 100), float(ma[i])] for i in range(0, len(ma), step)]
    torch.set_num_threads(1)
    tests = {d: evaluate_on(policy, cfg, {}, TEST_SEED, episodes, num_envs=episodes, decoding=d, per_episode=True)
             for d in FULL_DECODINGS}
    return {"ratio": ratio, "seed": int(cfg.experiment.seed), "job": str(job), "checkpoint": str(best),
            "last_checkpoint": str(last), "last_frames": read_metadata(last).get("frames"),
            "best_frames": meta.get("frames"), "training": training, "episodes": int(len(returns)),
            "best_ma": best_ma, "best_ma_episode": best_ep, "ma_window": window, "ma_curve": curve,
            "test": tests, "commit": git_commit()}


def _pct(ratio: float) -> str:
    return f"{100 * ratio:.0f} % A*"


def _label(ax: Any, title: str, xlabel: str, ylabel: str) -> None:
    ax.set_title(title, fontsize=8)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=6)
    ax.grid(alpha=0.3)


SEED_STYLE = (("tab:red", "."), ("tab:orange", "x"), ("tab:purple", "+"))  # a ratio's seeds, in order


def plot_full_quality(full: dict[str, dict[str, Any]], astar: dict[str, Any] | None) -> Path | None:
    """Table 4.3's figures for the full-quality rows, one column per A* ratio (its seeds overlaid):
    the moving average of the training return against the episode with the thesis's best moving
    average marked (its figs. 4.7 / 4.11 / 4.13 / 4.15), each test map's greedy return beside A*'s
    (figs. 4.8 / 4.12 / 4.14 / 4.16), and every run's held-out evaluations against frames. None
    without rows."""
    ratios: dict[float, list[dict[str, Any]]] = {}
    for row in sorted(full.values(), key=lambda r: (r["ratio"], r["seed"])):
        ratios.setdefault(row["ratio"], []).append(row)
    if not ratios:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, len(ratios), figsize=(3.6 * len(ratios), 8.4), squeeze=False)
    for col, (ratio, runs) in enumerate(ratios.items()):
        train_fig, test_fig = THESIS_FIGURES[ratio]
        thesis = THESIS["4.3"][THESIS_RATIO_KEY[ratio]]
        top, mid = axes[0][col], axes[1][col]
        for row, (color, marker) in zip(runs, SEED_STYLE):
            if row["ma_curve"]:
                ep, ma = np.asarray(row["ma_curve"]).T
                top.plot(ep, ma, color=color, lw=1, label=f"ours, seed {row['seed']}: moving average (100)")
            test = row["test"]["greedy"]
            r = np.asarray(test["returns"])
            mid.plot(np.arange(1, len(r) + 1), r, marker, color=color, ms=3,
                     label=f"ours, seed {row['seed']}, greedy: mean {r.mean():.2f}")
        top.axhline(thesis[0], color="k", ls="--", lw=0.8, label=f"thesis's best, {thesis[0]:.2f} (ep. {thesis[1]})")
        top.set_ylim(max(-60.0, min(top.get_ylim()[0], thesis[0] - 5)), 5)
        _label(top, f"fig. {train_fig} layout: DDQN, {_pct(ratio)}\n{runs[0]['episodes']:,} episodes (seed "
                    f"{runs[0]['seed']}), {runs[0]['training']['frames']:,} frames", "training episode",
               "return (moving average)")
        test = runs[0]["test"]["greedy"]  # every run plays the same maps
        opt = np.asarray(test["optimal_returns"])
        mid.plot(np.arange(1, len(opt) + 1), opt, color="k", lw=0.8, label="A* (optimal)")
        mid.set_yscale("symlog", linthresh=10)
        mid.set_ylim(-4000, 1)  # one scale for every ratio: a failed episode (1,000 steps) ends near -3,000
        _label(mid, f"fig. {test_fig} layout: test, {len(opt)} maps (seed {test['seed']})\n"
                    f"thesis: mean {thesis[3]:.2f}, min {thesis[5]:.2f}", "test episode", "return")
    ax = axes[2][0]
    for runs in ratios.values():
        for row in runs:
            ev = [e for e in row["training"]["evaluations"] if "reward_mean" in e]
            if ev:
                ax.plot([e["frames"] for e in ev], [e["reward_mean"] for e in ev], marker="o", ms=3,
                        label=f"{_pct(row['ratio'])}, seed {row['seed']}")
    if astar is not None:
        ax.axhline(astar["optimal_return_mean"], color="k", ls="--", lw=0.8, label="A*, mean on the test maps")
    ax.set_yscale("symlog", linthresh=10)
    _label(ax, "held-out evaluations (model-selection maps)", "frames", "mean return")
    for ax in axes[2][1:]:
        ax.axis("off")
    fig.suptitle("Table 4.3 at full quality: gridpath_best with the thesis's shares of A* episodes", fontsize=10)
    fig.tight_layout()
    FIGURE.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(FIGURE, dpi=100)
    plt.close(fig)
    return FIGURE


def full_quality_lines(full: dict[str, dict[str, Any]]) -> list[str]:
    """Table 4.3's full-quality rows (greedy and loop-free per A* ratio), in the table's columns."""
    lines = []
    for row in sorted(full.values(), key=lambda r: (r["ratio"], r["seed"])):
        t = row["training"]
        for decoding in FULL_DECODINGS:
            x = row["test"][decoding]
            how = "greedy" if decoding == "greedy" else "loop-free decoding"
            lines.append(f"| gridpath_best, {_num(100 * row['ratio'], '{:.0f}')} % A* episodes, {how} | ours, full "
                         f"quality, seed {row['seed']} | {_num(row['best_ma'])} ({row['ma_window']}) | "
                         f"{row['best_ma_episode'] or '-'} | {t['cpu_s'] / 60:.1f} CPU-min | {t['frames']:,} | "
                         f"{x['reward_mean']:.2f} | {x['reward_max']:.2f} | {x['reward_min']:.2f} | "
                         f"{100 * x['success_rate']:.0f} % | {x['optimality_gap']:.2f} | - |")
    return lines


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
        if table == "4.3":
            lines += full_quality_lines(record.get("full_quality", {}))
        lines.append("")
    full = record.get("full_quality", {})
    if full:
        lines += full_quality_notes(full)
    return lines


def full_quality_notes(full: dict[str, dict[str, Any]]) -> list[str]:
    """What the full-quality rows of table 4.3 are, their commands and timing, and their figure."""
    rows = sorted(full.values(), key=lambda r: (r["ratio"], r["seed"]))
    runs = "; ".join(f"{_pct(r['ratio'])}, seed {r['seed']}: `{r['training']['command']}`, "
                     f"{r['training']['cpu_s'] / 60:.1f} CPU-min, {r['training']['wall_s'] / 60:.1f} wall-min "
                     f"({r['training']['timing']}), best.torchrl at {r['best_frames']:,} frames, scored at commit "
                     f"{r['commit']}" for r in rows)
    lines = ["Table 4.3's rows 'ours, full quality': the project's planner (`gridpath_best`: DDQN, dueling head, "
             "the large margin against A*'s moves in every sampled state, 983,040 frames) with the thesis's "
             "shares of A*-driven episodes (`demo.ratio`; the preset's own is 25 %), the training seeds as listed, "
             "each run's best.torchrl (picked by the periodic held-out evaluation on its model-selection maps) on the "
             "same test maps as every row, greedy and loop-free; best MA over the run's training episodes, A*'s "
             "included as in the thesis (its 128 worlds step together, so A*'s episodes, tens of steps, end "
             "before the agent's first ones, up to 1,000: an early window can hold A*'s episodes only). "
             f"Runs: {runs}.", ""]
    figure = FIGURE.relative_to(HERE.parent)
    lines += [f"Curves (figs. 4.7-4.8 and 4.11-4.16 in the thesis's layout, ours at full quality): `{figure}`. "
              "Figs. 4.1-4.6 and 4.9-4.10 (the DQN bodies, PPO) have no curve here: at the reduced budget above "
              "their runs finish no training episode, and the thesis's 10,000 episodes cost the CPU-days in "
              "the last column.", ""]
    return lines


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cpu-budget", type=float, default=60.0, help="CPU seconds of training per preset")
    p.add_argument("--episodes", type=int, default=100, help="held-out test maps (one per world)")
    p.add_argument("--rows", default=",".join(ROWS), help=f"comma-separated rows among {','.join(ROWS)}")
    p.add_argument("--from-json", action="store_true", help="rewrite the tables from the saved JSON only")
    p.add_argument("--full-quality", action="append", default=[], type=Path, metavar="JOB_DIR",
                   help="an mrt-train experiment=gridpath_best [demo.ratio=R] job folder: table 4.3's full-quality row")
    args = p.parse_args(argv)
    if args.from_json:
        record = json.loads(OUT.read_text())
        write_section("thesis-planning", section_lines(record))
        plot_full_quality(record.get("full_quality", {}), record.get("reference", {}).get("astar"))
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
    record.setdefault("rows", {})
    if keys or not args.full_quality or "reference" not in record:  # full-quality rows alone keep the saved ones
        record["reference_commit"] = git_commit()
        print("reference rows (A*, gridpath_best) ...", flush=True)
        record["reference"] = reference_rows(args.episodes)
    for job in args.full_quality:
        print(f"full quality: {job} ...", flush=True)
        row = full_quality_row(job, args.episodes)
        record.setdefault("full_quality", {})[f"{row['ratio']}_s{row['seed']}"] = row
        g = row["test"]["greedy"]
        print(f"  {_pct(row['ratio'])}: best MA {row['best_ma']:.2f} at episode {row['best_ma_episode']}, test greedy "
              f"mean {g['reward_mean']:.2f}, success {g['success_rate']:.2f}", flush=True)
        OUT.write_text(json.dumps(record, indent=2))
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
    plot_full_quality(record.get("full_quality", {}), record["reference"].get("astar"))
    print("\n".join(section_lines(record)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
