"""The benchmark runner: algorithms x tasks x seeds from the experiment presets, each run under the
same wall-clock budget, aggregated over seeds (mean and 95 % bootstrap interval).

    .venv/bin/python -m benchmarks.bench --algorithms ddpg,sac --tasks pathfollow,pointfollow \\
        --seeds 0,1,2 --max-seconds 60                      # train, then write tables and PNGs
    .venv/bin/python -m benchmarks.bench --from-logs        # rewrite them from the saved logs only

A run is the preset ``<task>_<algorithm>`` of ``mrt_train/configs`` (``pointfollow_sac``, ...)
with ``experiment.seed``, ``collector.max_seconds`` (the budget that makes methods comparable:
equal time, whatever their frames per second), ``--frames`` (``collector.total_frames``; the
preset's own budget otherwise), periodic held-out evaluations every ``--eval-every`` frames and a
final evaluation of ``--final-episodes`` episodes, plus any ``--set KEY=VALUE``. Runs go one after
another, each in its own process on one torch thread (``OMP_NUM_THREADS=1``,
``experiment.torch_threads=1``), through ``mrt_train.train.train``. Each writes
``<out>/logs/<task>_<algorithm>_s<seed>.json``: the config overrides, every evaluation (frames,
elapsed training seconds, mean return with its interval, success rate), the final evaluation, the
stop reason, the machine and its load average before and after; its checkpoints (``best.torchrl``
chosen by the held-out evaluations) are in ``<out>/checkpoints/<run>/`` for ``mrt-eval``.

The aggregation reads only those JSON files (``--from-logs`` does nothing else): per task one
table (rows: algorithms; the final evaluation's mean return and success rate, the best periodic
evaluation, frames reached, each as the mean over seeds with a 95 % percentile-bootstrap interval
over seeds) in the ``Benchmark runner`` section of ``benchmarks/RESULTS.md``, and per task one PNG
``<out>/<task>.png`` with the sample-efficiency curves (mean eval return over seeds with the
interval band) against frames and against wall-clock seconds. With 3 seeds a bootstrap interval
is coarse (it can only take values of the seeds' means); it says how far apart the seeds were.
Wall-clock figures are only comparable between runs on the same, equally loaded machine.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

try:  # python -m benchmarks.bench (the documented way) or python benchmarks/bench.py
    from benchmarks._common import HERE, RESULTS_MD, git_commit, load_average, machine, write_section
except ImportError:  # pragma: no cover - run as a script: benchmarks/ is sys.path[0]
    from _common import HERE, RESULTS_MD, git_commit, load_average, machine, write_section  # type: ignore[no-redef]

SECTION = "bench"
DEFAULT_OUT = HERE / "results" / "bench"
POINTS = 50  # grid points of the aggregated curves
METRICS = (  # (key of a run summary, column label, format)
    ("final_reward", "final eval return", "{:.1f}"),
    ("final_success", "final success rate", "{:.2f}"),
    ("best_eval_reward", "best periodic eval return", "{:.1f}"),
    ("frames", "frames", "{:.0f}"),
)


# -- one run (child process) ---------------------------------------------------------------------
def run_overrides(args: argparse.Namespace, seed: int, checkpoint_dir: Path) -> list[str]:
    """The dot-list overrides every run of this benchmark gets on top of its preset."""
    out = [f"experiment.seed={seed}", "experiment.torch_threads=1", f"collector.max_seconds={args.max_seconds}",
           "logger.backend=''", "logger.progress_bar=false", f"logger.eval_interval_frames={args.eval_every}",
           f"logger.eval_episodes={args.eval_episodes}", f"logger.eval_num_envs={min(args.eval_episodes, 8)}",
           f"eval.final_episodes={args.final_episodes}", f"eval.final_num_envs={max(1, min(args.final_episodes, 25))}",
           f"checkpoint.dir={checkpoint_dir}", "checkpoint.best_by=eval"]
    if args.frames:
        out += [f"collector.total_frames={args.frames}", "collector.total_episodes=-1"]
    return out + list(args.set)


def run_one(spec: dict[str, Any]) -> dict[str, Any]:
    """Trains ``spec["preset"]`` with ``spec["overrides"]`` in this process; returns the run's log."""
    from mrt_train.config import load_config
    from mrt_train.train import train

    load_before = load_average()
    cfg = load_config(spec["preset"], spec["overrides"])
    result = train(cfg)
    keep = ("frames", "elapsed_s", "episodes", "reward_mean", "reward_ci_low", "reward_ci_high", "success_rate",
            "success_ci_low", "success_ci_high", "distance_error_mean_mm", "tracking_error_mean_mm", "optimality_gap")
    return {**spec, "frames": result.frames, "updates": result.updates, "seconds": result.seconds,
            "cpu_seconds": result.cpu_seconds, "stop_reason": result.stop_reason,
            "episodes": len(result.episode_returns),
            "evaluations": [{k: e[k] for k in keep if k in e} for e in result.evaluations],
            "final_eval": result.final_eval, "machine": machine(), "commit": git_commit(),
            "load_average_before": load_before, "load_average_after": load_average()}


def launch(spec: dict[str, Any], path: Path, timeout_s: float) -> dict[str, Any]:
    """Runs ``spec`` in a child process (one torch thread) that writes ``path``; a failed or
    timed-out run leaves a log with its ``error``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    spec_path = path.with_suffix(".spec.json")
    spec_path.write_text(json.dumps(spec))
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "benchmarks.bench", "--child", str(spec_path), str(path)]
    try:
        proc = subprocess.run(cmd, cwd=HERE.parent, env=env, capture_output=True, text=True, timeout=timeout_s)
        error = None if proc.returncode == 0 and path.exists() else (proc.stderr or proc.stdout)[-2000:]
    except subprocess.TimeoutExpired:
        error = f"no result within {timeout_s:.0f} s"
    spec_path.unlink(missing_ok=True)
    if error is not None:
        log = {**spec, "error": error}
        path.write_text(json.dumps(log, indent=1))
        return log
    return json.loads(path.read_text())


# -- aggregation (from the logs only) ------------------------------------------------------------
def bootstrap(values: list[float], seed: int = 0) -> tuple[float, float, float]:
    """(mean, low, high): the mean over seeds and its 95 % percentile-bootstrap interval."""
    from mrt_train.common import bootstrap_ci

    v = [x for x in values if x is not None and np.isfinite(x)]
    if not v:
        return float("nan"), float("nan"), float("nan")
    low, high = bootstrap_ci(v, seed=seed)
    return float(np.mean(v)), low, high


def run_summary(log: dict[str, Any]) -> dict[str, Any]:
    """The per-seed figures of one run log that the tables aggregate."""
    final = log.get("final_eval") or {}
    evals = log.get("evaluations") or []
    last = evals[-1] if evals else {}
    return {"final_reward": final.get("reward_mean", last.get("reward_mean")),
            "final_success": final.get("success_rate", last.get("success_rate")),
            "best_eval_reward": max((e["reward_mean"] for e in evals if "reward_mean" in e), default=None),
            "frames": log.get("frames"), "seconds": log.get("seconds")}


def step_curve(evals: list[dict[str, Any]], axis: str, grid: np.ndarray) -> np.ndarray:
    """The eval return of the latest evaluation at or before each grid point (NaN before the first)."""
    xs = np.array([e[axis] for e in evals], dtype=float)
    ys = np.array([e.get("reward_mean", np.nan) for e in evals], dtype=float)
    idx = np.searchsorted(xs, grid, side="right") - 1
    return np.where(idx >= 0, ys[np.clip(idx, 0, None)], np.nan)


def curves(logs: list[dict[str, Any]], axis: str) -> dict[str, np.ndarray]:
    """Mean and bootstrap band over seeds of the eval return against ``axis`` (``frames`` or
    ``elapsed_s``), on a grid up to the shortest run's last evaluation (every seed present)."""
    runs = [log["evaluations"] for log in logs if log.get("evaluations")]
    if not runs:
        return {}
    end = min(r[-1][axis] for r in runs)
    grid = np.linspace(0.0, end, POINTS) if end > 0 else np.zeros(1)
    ys = np.stack([step_curve(r, axis, grid) for r in runs])
    stats = np.array([bootstrap(list(col), seed=i) for i, col in enumerate(ys.T)])
    return {"x": grid, "mean": stats[:, 0], "low": stats[:, 1], "high": stats[:, 2]}


def read_logs(out: Path) -> list[dict[str, Any]]:
    return [json.loads(p.read_text()) for p in sorted((out / "logs").glob("*.json")) if not p.name.endswith(".spec.json")]


def aggregate(logs: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """{task: {algorithm: {"seeds": [...], metric: (mean, low, high), "failed": [...]}}}."""
    table: dict[str, dict[str, Any]] = {}
    for log in logs:
        row = table.setdefault(log["task"], {}).setdefault(log["algorithm"], {"seeds": [], "failed": [], "logs": []})
        if "error" in log:
            row["failed"].append(log["seed"])
            continue
        row["seeds"].append(log["seed"])
        row["logs"].append(log)
    for rows in table.values():
        for row in rows.values():
            summaries = [run_summary(log) for log in row["logs"]]
            for key, _, _ in (*METRICS, ("seconds", "", "")):
                row[key] = bootstrap([s[key] for s in summaries])
            row["stop_reasons"] = sorted({log["stop_reason"] for log in row["logs"]})
    return table


def fmt(stat: tuple[float, float, float], pattern: str) -> str:
    mean, low, high = stat
    if not np.isfinite(mean):
        return "-"
    return f"{pattern.format(mean)} [{pattern.format(low)}, {pattern.format(high)}]"


def plot_task(task: str, rows: dict[str, Any], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, axis, label in ((axes[0], "frames", "frames"), (axes[1], "elapsed_s", "wall-clock [s]")):
        for alg, row in sorted(rows.items()):
            c = curves(row["logs"], axis)
            if not c:
                continue
            line, = ax.plot(c["x"], c["mean"], label=f"{alg} ({len(row['logs'])} seeds)")
            ax.fill_between(c["x"], c["low"], c["high"], color=line.get_color(), alpha=0.2)
        ax.set_xlabel(label)
        ax.set_ylabel("held-out eval return")
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right")
    fig.suptitle(f"{task}: mean over seeds, 95 % bootstrap band")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def report(out: Path, results_md: Path | None, label: str) -> dict[str, Any]:
    """Tables, PNGs and ``<out>/summary.json`` from ``<out>/logs/*.json`` alone."""
    logs = read_logs(out)
    if not logs:
        raise SystemExit(f"bench: no run logs in {out / 'runs'} (train first, without --from-logs)")
    table = aggregate(logs)
    ok = [log for log in logs if "error" not in log]
    loads = [x for log in ok for x in (log.get("load_average_before"), log.get("load_average_after")) if x is not None]
    budget = sorted({log.get("max_seconds") for log in logs})
    lines = [f"{label}", "",
             f"Machine: {ok[0]['machine'] if ok else '?'}; commit {ok[0]['commit'] if ok else '?'}; load average "
             f"(1 min) during the runs {min(loads, default=float('nan')):.2f}-{max(loads, default=float('nan')):.2f} "
             f"(a loaded machine: the wall-clock figures are not performance figures). "
             f"Budget per run: {', '.join(f'{b:g} s' for b in budget if b is not None)} wall-clock"
             f"{'' if not ok or not ok[0].get('frames_budget') else ', ' + str(ok[0]['frames_budget']) + ' frames'}. "
             f"Cells: mean over seeds [95 % bootstrap interval over seeds]. Regenerate: "
             f"`python -m benchmarks.bench --from-logs --out {out.relative_to(HERE.parent) if out.is_relative_to(HERE.parent) else out}`.",
             ""]
    summary: dict[str, Any] = {}
    for task in sorted(table):
        rows = table[task]
        png = plot_task(task, rows, out / f"{task}.png")
        lines += [f"**{task}** (curves: `{png.relative_to(HERE.parent) if png.is_relative_to(HERE.parent) else png}`)", "",
                  "| algorithm | seeds | " + " | ".join(label for _, label, _ in METRICS) + " | stop |",
                  "|---|---|" + "---|" * len(METRICS) + "---|"]
        summary[task] = {}
        for alg in sorted(rows):
            row = rows[alg]
            failed = f" ({len(row['failed'])} failed)" if row["failed"] else ""
            cells = [fmt(row[key], pattern) for key, _, pattern in METRICS]
            lines.append(f"| {alg} | {len(row['seeds'])}{failed} | " + " | ".join(cells)
                         + f" | {', '.join(row['stop_reasons']) or '-'} |")
            summary[task][alg] = {"seeds": row["seeds"], "failed": row["failed"],
                                  **{key: list(row[key]) for key, _, _ in (*METRICS, ("seconds", "", ""))}}
        lines.append("")
    (out / "summary.json").write_text(json.dumps(summary, indent=1, sort_keys=True))
    (out / "tables.md").write_text("\n".join(lines) + "\n")
    if results_md is not None:
        write_section(SECTION, ["## Benchmark runner", "", *lines], results_md)
    return summary


# -- command line --------------------------------------------------------------------------------
def _csv(text: str) -> list[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


def _seeds(text: str) -> list[int]:
    try:
        return [int(t) for t in _csv(text)]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--seeds: integers separated by commas, got {text!r}") from None


def _positive(kind: type) -> Any:
    def parse(text: str) -> Any:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
        if value < 0:
            raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
        return value
    return parse


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algorithms", type=_csv, default=["ddpg", "sac"], help="comma-separated: ppo, ddpg, sac, dqn")
    parser.add_argument("--tasks", type=_csv, default=["pathfollow", "pointfollow"],
                        help="comma-separated task prefixes of the presets (pathfollow, pointfollow, gridpath)")
    parser.add_argument("--seeds", type=_seeds, default=[0, 1, 2], help="comma-separated experiment seeds")
    parser.add_argument("--max-seconds", type=_positive(float), default=60.0,
                        help="wall-clock budget per run [s] (collector.max_seconds; 0: none)")
    parser.add_argument("--frames", type=_positive(int), default=0,
                        help="frame budget per run (collector.total_frames; 0: the preset's budget)")
    parser.add_argument("--eval-every", type=_positive(int), default=2000, help="frames between held-out evaluations")
    parser.add_argument("--eval-episodes", type=_positive(int), default=8, help="episodes per periodic evaluation")
    parser.add_argument("--final-episodes", type=_positive(int), default=25, help="episodes of the final evaluation")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="a config override for every run (repeatable)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="folder of the run logs, PNGs and summary")
    parser.add_argument("--results-md", type=Path, default=RESULTS_MD,
                        help="the RESULTS.md whose 'bench' section is rewritten")
    parser.add_argument("--no-record", action="store_true", help="do not touch RESULTS.md")
    parser.add_argument("--label", default="Benchmark runner demonstration.", help="the first line of the section")
    parser.add_argument("--from-logs", action="store_true", help="only regenerate tables and PNGs from --out/logs")
    parser.add_argument("--child", nargs=2, metavar=("SPEC", "LOG"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:  # one run, in this process
        spec = json.loads(Path(args.child[0]).read_text())
        Path(args.child[1]).write_text(json.dumps(run_one(spec), indent=1))
        return 0
    args.out = args.out.resolve()
    results_md = None if args.no_record else args.results_md
    if not args.from_logs:
        from tqdm.auto import tqdm

        from mrt_train.config import ConfigError, available_presets, load_config

        presets = set(available_presets())
        plan = [(t, a, s) for t in args.tasks for a in args.algorithms for s in args.seeds]
        for task, alg, _ in plan:
            if f"{task}_{alg}" not in presets:
                parser.error(f"no preset {task}_{alg} in mrt_train/configs (presets: {', '.join(sorted(presets))})")
        if not args.max_seconds and not args.frames:
            parser.error("give --max-seconds or --frames, or a run trains for the preset's whole budget")
        for task, alg, seed in plan:  # refuse a bad --set before any run
            try:
                load_config(f"{task}_{alg}", run_overrides(args, seed, args.out / "checkpoints" / "x"))
            except ConfigError as err:
                parser.error(f"{task}_{alg}: {err}")
        timeout_s = (args.max_seconds or 3600) * 3 + 300  # the budget, evaluations and start-up
        bar = tqdm(plan, unit="run", dynamic_ncols=True)
        for task, alg, seed in bar:
            name = f"{task}_{alg}_s{seed}"
            bar.set_description(name)
            spec = {"task": task, "algorithm": alg, "seed": seed, "preset": f"{task}_{alg}",
                    "max_seconds": args.max_seconds, "frames_budget": args.frames,
                    "overrides": run_overrides(args, seed, args.out / "checkpoints" / name)}
            log = launch(spec, args.out / "logs" / f"{name}.json", timeout_s)
            bar.set_postfix(frames=log.get("frames", "-"), stop=log.get("stop_reason", "error"), refresh=False)
            if "error" in log:
                tqdm.write(f"{name}: failed: {log['error'].strip().splitlines()[-1] if log['error'].strip() else '?'}")
    started = time.perf_counter()
    report(args.out, results_md, args.label)
    print(f"tables: {args.out / 'tables.md'}; PNGs: {args.out}/*.png ({time.perf_counter() - started:.1f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
