"""Variants of a fast preset, on the clock: time to quality on validation episodes.

The peers benchmark (``peers.py``) scores our fast presets on held-out episodes: GridPath 500 of
seed ``GRID_TEST_SEED`` (750000), PathFollow 100 of ``PATH_TEST_SEED`` (760000). Choosing a
preset's settings on those episodes would be selection on the test set, so this script scores
each variant on *validation* episodes of another seed (``--task gridpath``: 745000, never the
peers' test seed nor ``planner.py``'s 700000-740000; ``--task pathfollow``: 765000, never the
peers' 760000 nor ``trackers.py``'s 900000 / 10000). Each variant (the task's preset plus Hydra
overrides) trains for ``--seconds`` of wall-clock in this process, one torch thread, with weight
snapshots every ``--snapshot`` CPU seconds that are scored after training (off the clock)
exactly as ``peers.py`` scores its runs; the table gives, seed by seed, the CPU seconds to the
peers' quality targets (GridPath: held-out success 0.90 and 0.95; PathFollow: success 0.95, and
that with a cross-track error <= 3 mm) and the final success; the PNG the success curves.

Variants run one after the other for one seed, in reverse order for the next seed (so no variant
always runs last, when the machine has been warm longest). Several processes may run different
``--seeds`` side by side: each writes its runs into the shared JSON under a file lock, and
``--report`` redraws the section and PNG from the JSON alone.

    OMP_NUM_THREADS=1 python benchmarks/fast_ablation.py --seeds 0 &
    OMP_NUM_THREADS=1 python benchmarks/fast_ablation.py --seeds 1
    python benchmarks/fast_ablation.py --report
    OMP_NUM_THREADS=1 python benchmarks/fast_ablation.py --task pathfollow --seeds 0,1
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import fcntl
import json
import shlex
import statistics
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import HERE, git_commit, load_average, machine, write_section  # noqa: E402
from peers import GRID_TARGETS, PATH_TARGETS, target_text, time_to, train_and_score  # noqa: E402

VALIDATION_SEED = 745_000  # validation episodes: not peers.py's test seed 750000, not planner.py's 700000-740000
PATH_VALIDATION_SEED = 765_000  # not peers.py's PathFollow test seed 760000, not trackers.py's 900000 / 10000
PRESET = "gridpath_fast_margin"
# gridpath_fast_margin's settings before this ablation chose lr 1e-3 and 6 updates of 64 (commit
# 2169bd9): every built-in variant starts from them, so a rerun compares the same configurations
BEFORE = ["optim.lr=0.0005", "buffer.batch_size=32", "optim.updates_per_batch=12"]
PATH_PRESET = "pathfollow_best_fast"
# pathfollow_best_fast is pathfollow_best with 64 envs, chosen here: these overrides give
# pathfollow_best's training (16 envs), the configuration every PathFollow variant changes
PATH_BEFORE = ["env.num_envs=16"]


def merged(*groups: list[str]) -> list[str]:
    """Hydra overrides, one per key, a later group's value replacing an earlier one's."""
    out: dict[str, str] = {}
    for group in groups:
        for o in group:
            out[o.split("=", 1)[0]] = o
    return list(out.values())


# name -> overrides of the preset; the first is the configuration the others change
VARIANTS: dict[str, list[str]] = {
    "before (lr 5e-4, 12 updates of 32)": BEFORE,
    "no A* episodes": merged(BEFORE, ["demo.ratio=0"]),
    "epsilon to 0.05 in ~100k frames": merged(BEFORE, ["exploration.eps_decay=0.99997"]),
    "epsilon ~100k, no A* episodes": merged(BEFORE, ["exploration.eps_decay=0.99997", "demo.ratio=0"]),
    "lr 1e-3": merged(BEFORE, ["optim.lr=0.001"]),
    "learning_starts 1024": merged(BEFORE, ["collector.learning_starts=1024"]),
    "lr 2e-3": merged(BEFORE, ["optim.lr=0.002"]),
    "lr 1e-3, A* episodes 50 %": merged(BEFORE, ["optim.lr=0.001", "demo.ratio=0.5"]),
    "lr 1e-3, batch 64 x 6 updates (the preset now)": merged(BEFORE, ["optim.lr=0.001", "buffer.batch_size=64",
                                                                     "optim.updates_per_batch=6"]),
}
PATH_VARIANTS: dict[str, list[str]] = {
    "16 envs (pathfollow_best)": PATH_BEFORE,
    "10 epochs": merged(PATH_BEFORE, ["loss.epochs=10"]),
    "10 epochs of 64 (SB3's)": merged(PATH_BEFORE, ["loss.epochs=10", "buffer.batch_size=64"]),
    "32 envs": merged(PATH_BEFORE, ["env.num_envs=32"]),
    "64 envs": merged(PATH_BEFORE, ["env.num_envs=64"]),
    "64 envs, 10 epochs": merged(PATH_BEFORE, ["env.num_envs=64", "loss.epochs=10"]),
    "128 envs": merged(PATH_BEFORE, ["env.num_envs=128"]),
}


@dataclasses.dataclass(frozen=True)
class Task:
    """What one task's ablation trains, scores and writes."""

    name: str
    env_id: str
    algorithm: str
    preset: str  # the preset the variants change
    before: list[str]  # the overrides that every built-in variant starts from
    before_text: str  # what ``before`` is, for the section
    variants: dict[str, list[str]]
    chosen: str  # the built-in variant equal to the preset as it stands
    validation_seed: int
    episodes: int
    targets: tuple
    seconds: float  # defaults of --seconds and --snapshot: the peers' budgets for the task
    snapshot: float
    section: str  # RESULTS.md markers; the JSON and PNG are named after it
    title: str

    @property
    def json(self) -> Path:
        return HERE / "results" / f"{self.section}.json"

    @property
    def figure(self) -> Path:
        return HERE / "results" / f"{self.section}.png"


TASKS = {
    "gridpath": Task("gridpath", "mrt_envs/GridPath-v0", "dqn", PRESET, BEFORE,
                     "its settings before this ablation chose, at 2169bd9", VARIANTS,
                     "lr 1e-3, batch 64 x 6 updates (the preset now)", VALIDATION_SEED, 500, GRID_TARGETS,
                     150.0, 15.0, "fast_ablation", "Fast GridPath preset"),
    "pathfollow": Task("pathfollow", "mrt_envs/PathFollow-v0", "ppo", PATH_PRESET, PATH_BEFORE,
                       "pathfollow_best's training", PATH_VARIANTS, "64 envs",
                       PATH_VALIDATION_SEED, 100, PATH_TARGETS, 90.0, 5.0, "fast_ablation_pathfollow",
                       "Fast PathFollow PPO preset"),
}
RESULTS_JSON = TASKS["gridpath"].json
FIGURE = TASKS["gridpath"].figure


def parse_variant(text: str) -> tuple[str, list[str]]:
    """``name=override;override`` (Hydra overrides separated by ``;``) -> (name, overrides)."""
    name, sep, rest = text.partition("=")
    if not sep or not name.strip():
        raise argparse.ArgumentTypeError(f"--variant {text!r}: give NAME=OVERRIDE;OVERRIDE, e.g. "
                                         "'lr 2e-3=optim.lr=0.002'")
    return name.strip(), [o for o in rest.split(";") if o]


def run_variant(preset: str, overrides: list[str], seed: int, seconds: float, snapshot: float,
                episodes: int, task: Task = TASKS["gridpath"]) -> dict[str, Any]:
    """One training run of ``preset`` + ``overrides`` and its curve on the task's validation episodes."""
    rec = train_and_score(preset, seconds, seed, overrides, snapshot, task.validation_seed, episodes)
    rec.pop("optimal_returns", None)
    return rec


@contextlib.contextmanager
def locked(path: Path):
    """An exclusive lock beside ``path`` (processes running other seeds write the same JSON)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_suffix(".lock"), "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def store(path: Path, head: dict[str, Any], run: dict[str, Any], task: Task = TASKS["gridpath"]) -> dict[str, Any]:
    """Adds ``run`` to the JSON at ``path`` (replacing the same variant and seed), under the lock."""
    with locked(path):
        record = json.loads(path.read_text()) if path.exists() else {}
        if record.get("preset") not in (None, head["preset"]) or record.get("seconds") not in (None, head["seconds"]):
            record = {}  # another preset or budget: the old runs are not comparable
        record.update({k: v for k, v in head.items() if k != "commands"})
        record.setdefault("commands", [])
        if head["commands"][0] not in record["commands"]:
            record["commands"].append(head["commands"][0])
        runs = [r for r in record.get("runs", []) if (r["variant"], r["seed"]) != (run["variant"], run["seed"])]
        record["runs"] = [*runs, run]
        path.write_text(json.dumps(record, indent=2))
        if path == task.json:  # the repo's record: its RESULTS.md section and PNG follow it
            write_section(task.section, section_lines(record, task))
            plot(record, task.figure, task)
        return record


def section_lines(record: dict[str, Any], task: Task = TASKS["gridpath"]) -> list[str]:
    runs, variants = record["runs"], list(dict.fromkeys(r["variant"] for r in record["runs"]))
    seeds = sorted({r["seed"] for r in runs})
    flag = "" if task.name == "gridpath" else f" --task {task.name}"
    played = runs[0].get("eval_kwargs", record["env_kwargs"])
    scored = "" if played == record["env_kwargs"] else (
        f", scored on {played} (a reward-shaping term is training-only: the returns are the task's)")
    lines = [f"## {task.title}: variants on validation episodes (`benchmarks/fast_ablation.py{flag}`)", "",
             f"Machine: {record['machine']}. Runs: " + "; ".join(f"`{c}`" for c in record["commands"])
             + f" (commits {', '.join(sorted({r['commit'] for r in runs}))}; {record['note'] + '; ' if record.get('note') else ''}"
             f"rerun at a later commit: `OMP_NUM_THREADS=1 python benchmarks/fast_ablation.py{flag} --seeds S`, the built-in "
             f"variants, which write those settings out); 1-minute load average "
             f"{min(r['load_before'] for r in runs):.1f}-{max(r['load_after'] for r in runs):.1f} (a process per "
             f"seed, running its variants in turn beside another job on the other core: the times are CPU seconds "
             f"of the training process, and rows run at other times differ by the machine's load"
             + (", as the repeated configurations show" if len({tuple(r["overrides"]) for r in runs}) < len(variants)
                else "") + ").", "",
             f"`{record['preset']}` with `{' '.join(task.before)}` ({task.before_text}) "
             f"and each variant's overrides on top, {record['seconds']:g} s of wall-clock per run, "
             f"task {record['env_kwargs']}{scored}; snapshots every {record['snapshot']:g} CPU-s scored after training on "
             f"{record['episodes']} validation episodes (seed {record['validation_seed']}: not the peers' test "
             f"seed, so a variant chosen here is not chosen on the test episodes), then the final policy.", "",
             "| variant | overrides | seeds | final success (mean) | frames per CPU-s (mean) | "
             + " | ".join(f"CPU-s to {target_text(t)}, by seed (median)" for t in task.targets) + " |",
             "|---|---|---:|---:|---:|" + "---|" * len(task.targets)]
    for v in variants:
        rs = sorted((r for r in runs if r["variant"] == v), key=lambda r: r["seed"])
        cells = []
        for t in task.targets:
            xs = [time_to(r["curve"], t) for r in rs]
            got = [x["cpu_s"] for x in xs if x is not None]
            med = f" ({statistics.median(got):.0f})" if len(got) == len(xs) else ""
            cells.append(", ".join("-" if x is None else f"{x['cpu_s']:.0f}" for x in xs) + med)
        ov = "; ".join(f"`{o}`" for o in rs[0]["overrides"] if o not in task.before) or "(none beyond them)"
        lines.append(f"| {v} | {ov} | {', '.join(str(r['seed']) for r in rs)} | "
                     f"{statistics.mean(r['success_rate'] for r in rs):.3f} | "
                     f"{statistics.mean(r['fps_cpu'] for r in rs):,.0f} | " + " | ".join(cells) + " |")
    lines += ["", f"Seeds {', '.join(map(str, seeds))}; '-': not reached within the run; a median only where every "
                  f"seed reached the target. The first crossing is read at the snapshot cadence "
                  f"({record['snapshot']:g} CPU-s), so times within one interval of each other are a tie. "
                  f"Curves: `benchmarks/results/{task.figure.name}`."]
    return lines


def plot(record: dict[str, Any], path: Path = FIGURE, task: Task = TASKS["gridpath"]) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    variants = list(dict.fromkeys(r["variant"] for r in record["runs"]))
    fig, ax = plt.subplots(figsize=(7.4, 4.4))
    colors = plt.get_cmap("tab20").colors
    for i, v in enumerate(variants):  # the mean over seeds, snapshot by snapshot (the k-th of each run)
        rs = [r for r in record["runs"] if r["variant"] == v]
        k = min(len(r["curve"]) for r in rs)
        xs = [statistics.mean(r["curve"][j]["cpu_s"] for r in rs) for j in range(k)]
        ys = [statistics.mean(r["curve"][j]["success_rate"] for r in rs) for j in range(k)]
        chosen = v in (next(iter(task.variants)), task.chosen)
        ax.plot(xs, ys, marker="os^vD<>ph*X"[i % 11], ms=3, lw=2.2 if chosen else 1.0, color=colors[i % 20],
                label=f"{v} ({len(rs)} seeds)")
    for t in task.targets:
        ax.axhline(t[0][1], color="grey", lw=0.6, ls=":")
    ax.set_ylim(0.5 if task.name == "gridpath" else 0.0, 1.0)
    ax.set_xlabel("training CPU seconds")
    ax.set_ylabel(f"validation success ({record['episodes']} episodes)")
    ax.set_title(f"{record['preset']} variants: mean over seeds", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def report(path: Path, task: Task = TASKS["gridpath"]) -> None:
    if not path.exists():
        raise SystemExit(f"{path}: no runs recorded yet; run without --report first")
    record = json.loads(path.read_text())
    write_section(task.section, section_lines(record, task))
    plot(record, task.figure, task)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", choices=sorted(TASKS), default="gridpath",
                   help="gridpath (a GridPath dqn preset) or pathfollow (a PathFollow ppo preset)")
    p.add_argument("--preset", default=None, help="the preset the variants change (default: the task's, "
                   + ", ".join(f"{t.name}: {t.preset}" for t in TASKS.values()) + ")")
    p.add_argument("--variant", action="append", type=parse_variant, default=None,
                   help="NAME=OVERRIDE;OVERRIDE (repeatable; default: the task's built-in list)")
    p.add_argument("--only", action="append", default=[], help="the name of a built-in variant to run (repeatable)")
    p.add_argument("--seeds", default="0,1", help="comma-separated experiment seeds")
    p.add_argument("--seconds", type=float, default=None, help="wall-clock budget of each run "
                   "(default: the peers' budget, " + ", ".join(f"{t.name} {t.seconds:g}" for t in TASKS.values()) + ")")
    p.add_argument("--snapshot", type=float, default=None, help="CPU seconds between weight snapshots (default: "
                   + ", ".join(f"{t.name} {t.snapshot:g}" for t in TASKS.values()) + ")")
    p.add_argument("--episodes", type=int, default=None, help="validation episodes (default: "
                   + ", ".join(f"{t.name} {t.episodes}" for t in TASKS.values()) + ")")
    p.add_argument("--out", type=Path, default=None, help="the JSON record (default: the task's under results/)")
    p.add_argument("--report", action="store_true", help="redraw the RESULTS.md section and PNG; train nothing")
    args = p.parse_args(argv)
    task = TASKS[args.task]
    out = args.out or task.json
    if args.report:
        report(out, task)
        return 0
    preset = args.preset or task.preset
    seconds = task.seconds if args.seconds is None else args.seconds
    snapshot = task.snapshot if args.snapshot is None else args.snapshot
    episodes = task.episodes if args.episodes is None else args.episodes
    variants = dict(args.variant) if args.variant else dict(task.variants)
    if args.only:
        names = [n.strip() for n in args.only]
        unknown = [n for n in names if n not in variants]
        if unknown:
            p.error(f"--only {unknown}: not variants; the built-in ones are {list(task.variants)}")
        variants = {n: variants[n] for n in names}
    from mrt_train.config import load_config

    base = load_config(preset)
    if base.env.id != task.env_id or base.experiment.algorithm != task.algorithm:
        others = [t.name for t in TASKS.values() if (t.env_id, t.algorithm) == (base.env.id, base.experiment.algorithm)]
        p.error(f"--preset {preset}: {base.experiment.algorithm} on {base.env.id}; the variants, targets and "
                f"validation episodes of --task {task.name} are a {task.algorithm} preset's on {task.env_id} "
                f"(e.g. {task.preset})" + (f"; for this preset give --task {others[0]}" if others else ""))
    env_kwargs = dict(base.env.kwargs)
    head = {"machine": machine(), "preset": preset, "seconds": seconds, "snapshot": snapshot,
            "episodes": episodes, "validation_seed": task.validation_seed, "env_kwargs": env_kwargs,
            "commands": ["OMP_NUM_THREADS=1 python benchmarks/fast_ablation.py " + shlex.join(argv or sys.argv[1:])]}
    for i, seed in enumerate(int(s) for s in args.seeds.split(",")):
        order = list(variants.items()) if i % 2 == 0 else list(variants.items())[::-1]
        for name, overrides in order:
            load = load_average()
            t0 = time.perf_counter()
            rec = run_variant(preset, overrides, seed, seconds, snapshot, episodes, task)
            run = {"variant": name, "overrides": overrides, "seed": seed, "commit": git_commit(),
                   "load_before": load, "load_after": load_average(), **rec}
            store(out, head, run, task)
            reached = ", ".join(f"{target_text(t)} at {x['cpu_s']:.0f} CPU-s" if x else f"{target_text(t)} not reached"
                                for t in task.targets for x in [time_to(rec["curve"], t)])
            print(f"seed {seed} {name}: success {rec['success_rate']:.3f}, {rec['fps_cpu']:,.0f} frames/CPU-s; "
                  f"{reached} ({time.perf_counter() - t0:.0f} s)", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
