"""Thesis tables 4.4-4.7 side by side: PPO / DDPG / SAC on PathFollow and PointFollow, with and
without disturbance, from the thesis presets at a reduced, stated budget.

Run:  OMP_NUM_THREADS=1 .venv/bin/python benchmarks/thesis_tracking.py --seconds 570   # every row (~1 hour)
      OMP_NUM_THREADS=1 .venv/bin/python benchmarks/thesis_tracking.py --rows pathfollow_ppo,pointfollow_ddpg
      OMP_NUM_THREADS=1 .venv/bin/python benchmarks/thesis_tracking.py --no-train     # rewrite the tables only
      options: --seconds 60 --episodes 100 --seed 900000

Each row trains the thesis preset (`mrt_train/configs/<task>_<alg>[_dist].yaml`: tables 3.7-3.9,
500 episodes of one env) until those 500 episodes or ``--seconds`` of its training loop, whichever
ends first (the thesis ran 1.5-3.5 hours per row on a GPU workstation; at 570 s, our tuned
presets' budget, the PPO and DDPG rows reach their 500 episodes, SAC's do not: a reduced budget,
which the table's budget cell says), picks best.torchrl by the thesis's rule (the highest moving
average of the training reward, `checkpoint.best_by=train_ma`, over 10 episodes at this budget;
the last policy when a row ends before 10 episodes), and tests it
deterministically on the held-out episodes of `benchmarks/trackers.py` (100 worlds of one core
seeded 900_000; never used in training or selection), beside the classical baseline on the same
episodes (pure pursuit for PathFollow, Kanayama for PointFollow), and the best classical
controller of benchmarks/trackers.py where that is another (PathFollow + disturbance: pure pursuit
with its final approach).

Columns as in the thesis: best moving-average reward, its episode, training time [s] (ours: CPU
seconds of this process on one torch thread), test mean / max / min reward (4.4, 4.5) or test mean
/ max / min error (4.6, 4.7: over the episodes, of each episode's mean distance to the reference
[mm]); added: success rate, tracking error (PathFollow: cross-track distance to the reference
path), time to goal. The thesis's rewards are not comparable to ours: it publishes no reward
function, `mrt_envs` defines its own (see the env docstrings). Rows are saved one by one under
benchmarks/results/thesis_tracking/ so a subset can be rerun; the RESULTS.md section
``thesis-tracking`` is rebuilt from the saved rows. Training curves in the layout of the thesis's
figures 4.x (each training episode's return and its moving average against the episode, one panel
per algorithm): benchmarks/results/thesis_tracking_table<N>.png, one per table, from the returns
each row saves (rows saved before they were kept have no curve).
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

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import HERE, git_commit, load_average, machine, write_section  # noqa: E402
from trackers import TEST_SEED, build_core, classical, rollout, summarize  # noqa: E402

ROW_DIR = HERE / "results" / "thesis_tracking"
TABLES = {  # table -> (title, task kind, disturbance)
    "4.4": ("Path following, no disturbance", "path", False),
    "4.5": ("Path following, with disturbance", "path", True),
    "4.6": ("Point following, no disturbance", "point", False),
    "4.7": ("Point following, with disturbance", "point", True),
}
ALGS = ("ppo", "ddpg", "sac")
# thesis tables 4.4-4.7, verbatim: best MA reward, its episode, train time [s], test mean / max / min
# (reward for 4.4 / 4.5, distance error for 4.6 / 4.7)
THESIS = {
    "4.4": {"ppo": (823.14, 343, 6584.83, 696.88, 1088.60, 433.60), "ddpg": (770.89, 372, 7379.68, 525.16, 789.34, 302.33),
            "sac": (796.15, 192, 8953.38, 557.69, 914.14, 377.90)},
    "4.5": {"ppo": (786.92, 355, 8745.09, 554.40, 918.46, 373.27), "ddpg": (705.04, 331, 7828.17, 507.78, 830.97, 245.14),
            "sac": (782.11, 176, 8968.46, 562.52, 990.71, 172.29)},
    "4.6": {"ppo": (1121.62, 145, 5983.04, 8.58, 9.80, 7.27), "ddpg": (1289.62, 272, 10997.53, 3.44, 4.01, 2.70),
            "sac": (1086.43, 120, 11721.35, 10.71, 38.04, 6.55)},
    "4.7": {"ppo": (967.47, 294, 6172.42, 11.59, 16.72, 7.88), "ddpg": (796.75, 129, 9678.17, 8.48, 28.80, 3.81),
            "sac": (970.62, 448, 12206.50, 13.85, 23.10, 8.75)},
}
TUNED = {"4.4": "pathfollow", "4.5": "pathfollow_dist", "4.6": "pointfollow", "4.7": "pointfollow_dist"}  # trackers.py tasks
MA_WINDOW = 10  # episodes: a reduced-budget row sees 5-100 training episodes (the thesis states no window)


def _sha256(path: Path) -> str:
    import hashlib

    return hashlib.sha256(path.read_bytes()).hexdigest()


def preset_name(table: str, alg: str) -> str:
    _, kind, dist = TABLES[table]
    return f"{'pathfollow' if kind == 'path' else 'pointfollow'}_{alg}{'_dist' if dist else ''}"


def best_moving_average(returns: list[float], window: int = MA_WINDOW) -> tuple[float, int]:
    """(highest moving average of the episode rewards, its 1-based episode); the window grows from 1
    to ``window`` over the first episodes, as `mrt-train-plot` draws it."""
    r = np.asarray(returns, dtype=float)
    if len(r) == 0:
        return float("nan"), 0
    c = np.cumsum(np.insert(r, 0, 0.0))
    idx = np.arange(1, len(r) + 1)
    lo = np.maximum(idx - window, 0)
    ma = (c[idx] - c[lo]) / (idx - lo)
    full = ma[window - 1:] if len(r) >= window else ma
    best = int(np.argmax(full)) + (window - 1 if len(r) >= window else 0)
    return float(ma[best]), best + 1


def test_figures(controller, kind: str, dist: bool, episodes: int, seed: int) -> dict[str, Any]:
    core = build_core(kind, dist, episodes, 400)
    core.seed(seed)
    core.reset()
    return summarize(rollout(core, controller, kind, 400))


def run_row(table: str, alg: str, seconds: float, episodes: int, seed: int) -> dict[str, Any]:
    from mrt_deploy.policies import load_trainer_checkpoint
    from mrt_train.config import load_config
    from mrt_train.train import train

    name = preset_name(table, alg)
    _, kind, dist = TABLES[table]
    overrides = [f"collector.max_seconds={seconds}", "logger.progress_bar=false", "checkpoint.best_by=train_ma",
                 f"checkpoint.best_window={MA_WINDOW}", f"checkpoint.dir=runs/checkpoints/thesis_tracking/{name}",
                 "eval.final_episodes=0", "logger.eval_interval_frames=0", "logger.eval_episodes=4",
                 "logger.eval_num_envs=4"]
    cfg = load_config(name, overrides)
    torch.set_num_threads(1)
    load0, cpu, wall = load_average(), time.process_time(), time.perf_counter()
    result = train(cfg)
    cpu_s, wall_s = time.process_time() - cpu, time.perf_counter() - wall
    best_ma, best_ep = best_moving_average(result.episode_returns)
    role = "path_follower" if kind == "path" else "point_follower"
    policy = load_trainer_checkpoint(role, Path(cfg.checkpoint.dir) / "best.torchrl")
    test = test_figures(policy, kind, dist, episodes, seed)
    row = {"table": table, "alg": alg, "preset": name, "overrides": overrides, "seconds_budget": seconds,
           "frames": result.frames, "episodes": len(result.episode_returns), "cpu_s": round(cpu_s, 1),
           "wall_s": round(wall_s, 1), "load_before": load0, "load_after": load_average(), "best_ma": best_ma,
           "best_ma_episode": best_ep, "test": test, "seed": seed, "commit": git_commit(), "machine": machine(),
           "episode_returns": [round(float(r), 3) for r in result.episode_returns],
           "command": f"OMP_NUM_THREADS=1 .venv/bin/python benchmarks/thesis_tracking.py --rows {name} --seconds {seconds:g}"}
    ROW_DIR.mkdir(parents=True, exist_ok=True)
    (ROW_DIR / f"{name}.json").write_text(json.dumps(row, indent=2))
    print(f"{table} {alg}: {result.frames} frames, {len(result.episode_returns)} episodes, {cpu_s:.0f} CPU-s; best MA "
          f"{best_ma:.1f} at {best_ep}; test reward {test['reward_mean']:.1f}, error {test['err_mean_mm']:.2f} mm, "
          f"success {test['success_rate']:.2f}", flush=True)
    return row


def baseline_rows(episodes: int, seed: int) -> dict[str, list[dict[str, Any]]]:
    """Per table the classical rows: the thesis's kind of controller (the first of
    `trackers.classical`: the plain PurePursuit / Kanayama), then the best classical one by the
    trackers benchmark's rule (highest success, then lowest mean error) where that is another."""
    out = {}
    for table, (_, kind, dist) in TABLES.items():
        probe = build_core(kind, dist, 1, 400)
        scored = [{"name": name, "test": test_figures(ctrl, kind, dist, episodes, seed)}
                  for name, ctrl in classical(kind, probe.robot).items()]
        out[table] = pick_baselines(scored)
    return out


def pick_baselines(scored: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The first of `scored` and, where it is another, the best (success, then mean error)."""
    best = min(scored, key=lambda b: (-b["test"]["success_rate"], b["test"]["err_mean_mm"]))
    return [scored[0]] + ([best] if best is not scored[0] else [])


def _time(t: dict[str, Any]) -> str:
    """Time to goal [s], or '-' when no episode succeeded."""
    return "-" if not np.isfinite(t["time_to_goal_s"]) else f"{t['time_to_goal_s']:.1f}"


def tuned_rows() -> dict[str, Any]:
    """Our best presets' test figures (benchmarks/results/trackers.json) and provenance (runs/best,
    else the shipped bundle's record of it, mrt_deploy/bundled/<role>.json)."""
    path = HERE / "results" / "trackers.json"
    if not path.exists():
        return {}
    tasks = json.loads(path.read_text()).get("tasks", {})
    out = {}
    for table, task in TUNED.items():
        info = tasks.get(task, {})
        if "learned" in info.get("controllers", {}):
            prov_path = HERE.parent / "runs" / "best" / info["role"] / "provenance.json"
            bundle_path = HERE.parent / "mrt_deploy" / "bundled" / f"{info['role']}.json"
            bundle = json.loads(bundle_path.read_text()) if bundle_path.exists() else {}
            ckpt = prov_path.parent / "best.torchrl"
            if bundle and (not ckpt.exists() or _sha256(ckpt) == bundle.get("sha256")):
                prov = bundle.get("training", {})  # the shipped policy: its trainer's provenance, in git
            elif prov_path.exists():
                prov = json.loads(prov_path.read_text())
            else:
                prov = {"config": info["learned"].get("config")}
            out[table] = {"test": info["controllers"]["learned"], "provenance": prov}
    return out


def tuned_budget(prov: dict[str, Any]) -> tuple[str, str]:
    """A tuned row's (CPU seconds, frames) cells from its provenance: the run's own figures where
    recorded (its summary.json beside the checkpoint at ``--install``), else the preset's CPU budget
    and the frames of the best checkpoint, each said to be that."""
    from mrt_train.config import ConfigError, load_config

    tr = prov.get("training", {})
    if "cpu_s" in tr:
        cpu = f"{tr['cpu_s']:.0f}"
    else:
        try:
            c = load_config(str(prov.get("config"))).collector
            budget = c.max_cpu_seconds or c.max_seconds
        except ConfigError:
            budget = 0
        cpu = f"<= {budget:.0f} (the preset's budget)" if budget else "not recorded"
    frames = (f"{tr['frames']:,} frames" if "frames" in tr else
              f"best at {tr['best_at_frames']:,} frames" if "best_at_frames" in tr else "frames not recorded")
    return cpu, frames


THESIS_EPISODES = 500  # tables 3.7-3.9: every thesis preset's collector.total_episodes


def budget_cell(row: dict[str, Any]) -> str:
    """What ended a row: the thesis's episode budget, or (a reduced budget) the seconds."""
    if row["episodes"] >= THESIS_EPISODES:
        return f"{row['episodes']} ep (the thesis's {THESIS_EPISODES}; {row['seconds_budget']:g} s allowed)"
    return f"{row['seconds_budget']:g} s (reduced), {row['episodes']} ep"


def section_lines(rows: dict[str, dict[str, Any]], base: dict[str, Any], meta: dict[str, Any]) -> list[str]:
    lines = ["## Thesis tables 4.4-4.7: PPO / DDPG / SAC trackers, the thesis presets (`benchmarks/thesis_tracking.py`)",
             "", f"Machine: {meta['machine']}; commit {meta['commit']}; load average {meta['load']:.1f} when the "
             "tables were written (each row's own load is in its JSON). **Budget**: each of our rows is the "
             f"thesis preset trained until its own budget, {THESIS_EPISODES} episodes (the thesis: 1.5-3.5 hours per "
             "row), or the stated seconds of its training loop if those end first (a **reduced** budget: the budget "
             "cell says which), best model by the thesis's rule (highest moving average of the training "
             f"reward, over {MA_WINDOW} episodes here; the last policy if a row ends before that), tested on the 100 held-out episodes of `benchmarks/trackers.py` (seed "
             f"{meta['seed']}). Train time: thesis seconds (GPU workstation) / ours CPU seconds on one torch thread. "
             "Rewards are not comparable across the two columns (the thesis publishes no reward function). "
             "Tracking error: PathFollow cross-track distance to the reference path, PointFollow distance to the "
             "reference. `tuned` rows: our best presets (`runs/best`, <= 10 minutes each, chosen by the periodic "
             "held-out evaluation, not by the moving average; trained on shaped rewards, `cross_track_weight`, "
             "`error_scale_mm`), from `benchmarks/results/trackers.json` on the same episodes. Every test reward "
             "here is the env's default reward. A policy that stands at its start scores a PathFollow tracking "
             "error of 0 (the start lies on the path): read the error beside the success.",
             ""]
    for table, (title, kind, _) in TABLES.items():
        unit = "reward" if kind == "path" else "error [mm]"
        lines += [f"**Table {table}: {title}**", "",
                  f"| model | budget | best MA reward (thesis) | its episode (thesis) | train time s (thesis) | "
                  f"test mean {unit} (thesis) | test max (thesis) | test min (thesis) | success | mean tracking "
                  "error [mm] | time to goal [s] |", "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for alg in ALGS:
            th = THESIS[table][alg]
            row = rows.get(preset_name(table, alg))
            if row is None:
                lines.append(f"| {alg.upper()} | not run | - ({th[0]:.2f}) | - ({th[1]}) | - ({th[2]:.0f}) | - ({th[3]:.2f}) "
                             f"| - ({th[4]:.2f}) | - ({th[5]:.2f}) | - | - | - |")
                continue
            t = row["test"]
            m = (t["reward_mean"], t["reward_max"], t["reward_min"]) if kind == "path" else \
                (t["err_mean_mm"], t["err_mean_max_mm"], t["err_mean_min_mm"])
            lines.append(f"| {alg.upper()} | {budget_cell(row)}, {row['frames']:,} frames "
                         f"| {row['best_ma']:.2f} ({th[0]:.2f}) | {row['best_ma_episode']} ({th[1]}) | {row['cpu_s']:.0f} "
                         f"({th[2]:.0f}) | {m[0]:.2f} ({th[3]:.2f}) | {m[1]:.2f} ({th[4]:.2f}) | {m[2]:.2f} ({th[5]:.2f}) "
                         f"| {100 * t['success_rate']:.0f} % | {t['err_mean_mm']:.2f} | {_time(t)} |")
        tuned = meta.get("tuned", {}).get(table)
        if tuned:
            t, prov = tuned["test"], tuned["provenance"]
            m = (t["reward_mean"], t["reward_max"], t["reward_min"]) if kind == "path" else \
                (t["err_mean_mm"], t["err_mean_max_mm"], t["err_mean_min_mm"])
            cpu, frames = tuned_budget(prov)
            lines.append(f"| tuned `{prov.get('config')}` | {cpu} CPU-s, {frames} | - | - | {cpu} | {m[0]:.2f} | "
                         f"{m[1]:.2f} | {m[2]:.2f} | {100 * t['success_rate']:.0f} % | {t['err_mean_mm']:.2f} | {_time(t)} |")
        found = base.get(table) or []
        for i, b in enumerate([found] if isinstance(found, dict) else found):  # a dict: a record before the list
            t = b["test"]
            m = (t["reward_mean"], t["reward_max"], t["reward_min"]) if kind == "path" else \
                (t["err_mean_mm"], t["err_mean_max_mm"], t["err_mean_min_mm"])
            label = "classical" if i == 0 else "best classical"
            lines.append(f"| {b['name']} ({label}) | no training | - | - | - | {m[0]:.2f} | {m[1]:.2f} | {m[2]:.2f} | "
                         f"{100 * t['success_rate']:.0f} % | {t['err_mean_mm']:.2f} | {_time(t)} |")
        lines.append("")
    missing = [preset_name(t, a) for t in TABLES for a in ALGS if preset_name(t, a) not in rows]
    if missing:
        lines += [f"Rows not run yet (`benchmarks/thesis_tracking.py --rows NAME`): {', '.join(missing)}.", ""]
    lines += ["Each row's command and figures: `benchmarks/results/thesis_tracking/<preset>.json`; "
              "the table: `OMP_NUM_THREADS=1 .venv/bin/python benchmarks/thesis_tracking.py --no-train`."]
    return lines


def plot_table_curves(table: str, rows: dict[str, dict[str, Any]]) -> Path | None:
    """Thesis-figure-style training curves of one table: per algorithm, each training episode's
    return (faint) and its moving average over MA_WINDOW episodes; None when no row kept its returns."""
    have = [(alg, rows[preset_name(table, alg)]) for alg in ALGS
            if preset_name(table, alg) in rows and rows[preset_name(table, alg)].get("episode_returns")]
    if not have:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(have), figsize=(4.2 * len(have), 3.4), squeeze=False)
    for ax, (alg, row) in zip(axes[0], have):
        r = np.asarray(row["episode_returns"], dtype=float)
        ep = np.arange(1, len(r) + 1)
        ax.plot(ep, r, color="tab:blue", alpha=0.35, label="episode return")
        if len(r) >= MA_WINDOW:
            ma = np.convolve(r, np.ones(MA_WINDOW) / MA_WINDOW, mode="valid")
            ax.plot(ep[MA_WINDOW - 1:], ma, color="tab:red", label=f"moving average ({MA_WINDOW})")
        ax.set_title(f"{alg.upper()}: {row['frames']:,} frames, {row['cpu_s']:.0f} CPU-s", fontsize=9)
        ax.set_xlabel("episode")
        ax.set_ylabel("return")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(f"Table {table}: {TABLES[table][0]} (thesis presets, reduced budget)", fontsize=10)
    fig.tight_layout()
    out = HERE / "results" / f"thesis_tracking_table{table.replace('.', '_')}.png"
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    every = [preset_name(t, a) for t in TABLES for a in ALGS]
    p.add_argument("--rows", default=",".join(every), help="comma-separated presets to train")
    p.add_argument("--seconds", type=float, default=60.0, help="training-loop budget per row [s]")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=TEST_SEED)
    p.add_argument("--no-train", action="store_true", help="rebuild the tables from the saved rows only")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    wanted = [r.strip() for r in args.rows.split(",") if r.strip()]
    bad = [r for r in wanted if r not in every]
    if bad:
        p.error(f"unknown rows {bad}; choose from {every}")
    if not args.no_train:
        for table in TABLES:
            for alg in ALGS:
                if preset_name(table, alg) in wanted:
                    run_row(table, alg, args.seconds, args.episodes, args.seed)
    rows = {q.stem: json.loads(q.read_text()) for q in sorted(ROW_DIR.glob("*.json"))} if ROW_DIR.exists() else {}
    base = baseline_rows(args.episodes, args.seed)
    meta = {"machine": machine(), "commit": git_commit(), "load": load_average(), "seed": args.seed,
            "tuned": tuned_rows()}
    (HERE / "results" / "thesis_tracking.json").write_text(json.dumps({**meta, "baselines": base, "rows": rows}, indent=2))
    curves = [plot_table_curves(t, rows) for t in TABLES]
    lines = section_lines(rows, base, meta)
    drawn = [str(c.relative_to(HERE.parent)) for c in curves if c is not None]
    if drawn:
        lines += ["", "Training curves (thesis figs. 4.x layout: episode return and its moving average): "
                  + ", ".join(f"`{d}`" for d in drawn) + "."]
    write_section("thesis-tracking", lines)
    print(f"wrote the thesis-tracking section of {HERE / 'RESULTS.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
