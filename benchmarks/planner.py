"""The GridPath planner against A* on held-out maps, and what each of its ingredients contributes.

Run:  .venv/bin/python benchmarks/planner.py --train                 # train gridpath_best, then evaluate
      .venv/bin/python benchmarks/planner.py --checkpoint runs/checkpoints/gridpath_best/best.torchrl
      .venv/bin/python benchmarks/planner.py --ablation-rows 0,4 --no-record   # rows 0 and 4 alone
      .venv/bin/python benchmarks/planner.py --no-ablation            # only rewrite the table from saved rows
      .venv/bin/python benchmarks/planner.py --train --seeds 1,2 --no-ablation   # more training seeds
      .venv/bin/python benchmarks/planner.py --no-ablation --seed-run 3=JOB_DIR   # a seed that mrt-train trained
      .venv/bin/python benchmarks/planner.py --no-ablation --seed-checkpoint 1=runs/checkpoints/gridpath_best_s1/best.torchrl
                                                                     # a seed's saved best model, tested again
                                                                     # (seed 0: the main table too)
      .venv/bin/python benchmarks/planner.py --no-ablation --validate 1=PATH  # a seed on the validation maps
      .venv/bin/python benchmarks/planner.py --no-ablation --validate-variant 1=PATH  # a run with overrides, there
      .venv/bin/python benchmarks/planner.py --no-ablation --ensemble-run 0=JOB_DIR  # a gridpath_best_ensemble job
      .venv/bin/python benchmarks/planner.py --no-ablation --validate-ensemble A.torchrl,B.torchrl  # seeds' mean Q
      options: --episodes 1000 --ablation-frames 163840 --ablation-episodes 300 --no-record

(a) The policy (the preset's best.torchrl, chosen by the periodic held-out evaluation) plays
deterministically on held-out maps, and A* (the env's optimal return from the same start) is the
reference on the same episodes: success rate with its 95 % Wilson interval, mean return beside
A*'s, mean optimality gap R* - R with a 95 % bootstrap interval, the fraction of episodes exactly
as good as A* (gap <= 1e-3) and the worst return. Three sets: the thesis task (24 x 40, 3
obstacles of 2-4 cells, start-goal >= 32 cells, 1,000 steps) and two harder ones the planner never
trained on (5 obstacles; obstacles of 2-6 cells). Each set twice, with the same network: greedy
decoding (argmax Q in every state, the thesis's test) and loop-free decoding (argmax Q over the
moves to the cells visited least often in the episode, ``mrt_train.decoding.LoopFreeQ``: a
planner remembers where it has been; the two differ only where greedy would step back onto its
own trail, which is where all of greedy's failures are); and both again on the Q-values
averaged over the arena's 4 reflections of the crop (``mirrored``, ``mirrored_loop_free``:
``mrt_train.decoding.MirroredQ``). Every set plays one world per episode, so every policy and
decoding meets the same maps.
(b) The ablation: the preset with one ingredient removed at a time (and the thesis's 43 x 75 crop
instead of 47 x 79), each trained on a shorter budget (``--ablation-frames``) and evaluated on
``--ablation-episodes`` maps of its own seed.
(c) Training seeds (``--train --seeds 0,1,2``): the preset trained once per ``experiment.seed``,
each run's best.torchrl on the same test sets; the table gives every seed and the mean over seeds
with a 95 % percentile-bootstrap interval over the seeds (with 3 seeds a coarse interval: the
min-max is beside it). Each seed's figures land in results/planner_seeds/seed<S>.json, so seeds
may run in separate processes.
(d) Q-ensembles: ``--validate-ensemble A,B`` plays the mean-Q ensemble (``mrt_train.ensemble.EnsembleQ``)
of separately trained runs on the validation maps, where its size and decoding are chosen;
``--ensemble-run S=JOB_DIR`` tests a ``gridpath_best_ensemble`` run (one ``mrt-train`` command
training two members side by side) on the test sets, greedy and mirrored, into
results/planner_ensemble/seed<S>.json.

Seeds (a batched env seeded with s draws its maps from one stream; disjoint seeds, disjoint streams):
  training           experiment.seed = S (0, 1, 2; worker collectors: + 1000 * (i + 1))
  model selection    S + 10_000 (the periodic held-out evaluation that picks best.torchrl)
  runner's final     S + 20_000 (eval.final_episodes)
  ablation           740_000 (the ablation's own maps: it guided the choice of ingredients)
  validation         600_000 (--validate: where a decoding or preset variant is chosen)
  test (this table)  700_000 thesis task, 710_000 5 obstacles, 720_000 obstacles up to 6 cells
Results: benchmarks/results/planner.json, planner_eval_curve.png and the ``planner`` section of
RESULTS.md. Timings are CPU seconds of this process on one torch thread (``time.process_time``)
and frames: wall-clock seconds on a machine shared with other jobs are not the figure to quote.
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import HERE, PRESET_SECTIONS, git_commit, load_average, machine, variant_label, write_section  # noqa: E402

from mrt_train.config import DECODINGS as MRT_DECODINGS  # noqa: E402

PRESET = "gridpath_best"
THESIS_TASK = {"max_steps": 1000, "min_start_goal_cells": 32}  # the preset's own task, stated for the test sets
TEST_SETS: dict[str, tuple[dict[str, Any], int]] = {  # name -> (env kwargs over the preset's, seed)
    "thesis task (3 obstacles of 2-4 cells)": ({**THESIS_TASK}, 700_000),
    "harder: 5 obstacles": ({**THESIS_TASK, "num_obstacles": 5}, 710_000),
    "harder: obstacles of 2-6 cells": ({**THESIS_TASK, "obstacle_max_cells": 6}, 720_000),
}
TARGETS = {"thesis task (3 obstacles of 2-4 cells)": 0.995, "harder: 5 obstacles": 0.97,
           "harder: obstacles of 2-6 cells": 0.97}
ABLATION_SEED = 740_000
VALIDATION_SEED = 600_000  # the thesis task's validation maps: choices between variants, never the test maps
# (label, overrides of the preset); each row removes one ingredient
ABLATION: list[tuple[str, list[str]]] = [
    ("gridpath_best (all ingredients)", []),
    ("- margin on every state (DQfD margin on the A* episodes only)", ["demo.margin_states=demo"]),
    ("- A*'s tied moves (the margin against its one tie-broken move)", ["demo.margin_ties=false"]),
    ("- margin loss altogether (TD loss only, A* episodes kept)", ["demo.margin_loss=false"]),
    ("- A* demonstration episodes (demo.ratio=0)", ["demo.ratio=0.0"]),
    ("- dueling head", ["network.dueling=false"]),
    ("- double DQN (DQN target with the target net)", ["loss.double_dqn=false"]),
    ("43 x 75 crop (thesis) instead of 47 x 79", ["env.kwargs.crop=[43,75]"]),
    ("- cosine lr schedule (constant lr)", ["optim.lr_schedule=constant"]),
    ("- newest frame only (all 4 frames into the net)", ["network.frames=0"]),
    ("- reflected batches (buffer.mirror=false)", ["buffer.mirror=false"]),
]
QUIET = ["logger.backend=csv", "logger.progress_bar=false"]


def figures_vs_astar(episodes: list[dict[str, float]]) -> dict[str, Any]:
    """``summarize_episodes`` plus the planner's figures: Wilson interval of the success rate,
    bootstrap interval of the mean optimality gap, the worst return and its A* return."""
    from mrt_train.common import bootstrap_ci, summarize_episodes, wilson_interval

    out = summarize_episodes(episodes)
    r = np.array([e["return"] for e in episodes])
    opt = np.array([e["optimal_return"] for e in episodes])
    gap = opt - r
    out["success_ci"] = list(wilson_interval(float(np.sum([e["success"] for e in episodes])), len(episodes)))
    out["gap_ci"] = list(bootstrap_ci(gap))
    worst = int(np.argmin(r))
    out["worst_return"], out["worst_optimal_return"] = float(r[worst]), float(opt[worst])
    out["failures"] = int(len(episodes) - np.sum([e["success"] for e in episodes]))
    return out


def evaluate_on(policy, cfg, env_kwargs: dict[str, Any], seed: int, episodes: int, num_envs: int | None = None,
                decoding: str = "greedy", per_episode: bool = False) -> dict:
    """``episodes`` deterministic episodes of ``policy`` on ``num_envs`` fresh envs of the
    preset's env with ``env_kwargs`` over its kwargs, seeded ``seed`` (mrt_train's rollout),
    the actions decoded by ``decoding`` (``mrt_train.decoding``: greedy argmax Q or loop-free);
    ``per_episode``: also each episode's return and A*'s (``returns``, ``optimal_returns``, in
    the order the episodes ended).

    ``num_envs`` None: one world per episode, so that every policy plays the same maps (a world's
    first map is fixed by the seed; its later ones are drawn from a stream that all worlds share,
    in the order their episodes end, which depends on the policy)."""
    from omegaconf import OmegaConf

    from mrt_train.common import evaluate_episodes, make_env
    from mrt_train.decoding import decode

    env_cfg = OmegaConf.merge(cfg.env, {"kwargs": env_kwargs})
    env = make_env(env_cfg, seed, num_envs=num_envs or episodes)
    t = time.process_time()
    eps = evaluate_episodes(decode(policy, env, decoding), env, episodes)
    out = figures_vs_astar(eps)
    out.update(seed=seed, env_kwargs=dict(OmegaConf.to_container(env_cfg.kwargs)), eval_cpu_s=time.process_time() - t,
               decoding=decoding)
    if per_episode:
        out.update(returns=[float(e["return"]) for e in eps], optimal_returns=[float(e["optimal_return"]) for e in eps])
    env.close()
    return out


def load_policy(path: str | Path):
    """The checkpoint's config and deterministic policy, read through mrt-eval's safe loader."""
    from mrt_train.checkpointing import load_components, read_metadata, run_signature
    from mrt_train.common import make_env
    from mrt_train.evaluate import build_policy, checkpoint_config

    meta = read_metadata(path)
    cfg = checkpoint_config(path, meta)
    env = make_env(cfg.env, 0, num_envs=1)
    policy = build_policy(cfg, env)
    load_components(path, {"policy": policy}, run_signature(cfg, env))
    env.close()
    return cfg, policy, meta


def train_preset(overrides: list[str], name: str) -> tuple[Any, dict[str, Any], Path]:
    """Trains the preset (+ overrides) in this process; returns (cfg, run record, best checkpoint)."""
    from mrt_train.config import load_config
    from mrt_train.train import train

    cfg = load_config(PRESET, [*QUIET, f"experiment.name={name}", f"checkpoint.dir=runs/checkpoints/{name}",
                               *overrides])
    torch.set_num_threads(1)
    cpu = time.process_time()
    wall = time.perf_counter()
    result = train(cfg)
    record = {"overrides": overrides, "frames": result.frames, "updates": result.updates,
              "cpu_s": time.process_time() - cpu, "wall_s": time.perf_counter() - wall,
              "loop_cpu_s": result.cpu_seconds, "run_dir": result.run_dir,
              "evaluations": [{k: v for k, v in e.items() if isinstance(v, (int, float))}
                              for e in getattr(result, "evaluations", [])],
              "counts": result.counts}
    return cfg, record, Path(cfg.checkpoint.dir) / "best.torchrl"


def plot_curve(evaluations: list[dict[str, Any]], out: Path, title: str) -> Path:
    """Held-out success rate and mean return vs frames, with their 95 % intervals, best marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    f = np.array([e["frames"] for e in evaluations], dtype=float)
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
    s = np.array([e["success_rate"] for e in evaluations])
    a1.plot(f, s, "o-", color="tab:green", label="success rate")
    a1.fill_between(f, [e["success_ci_low"] for e in evaluations], [e["success_ci_high"] for e in evaluations],
                    color="tab:green", alpha=0.25, label="95 % Wilson interval")
    a1.set_ylim(0, 1.02)
    r = np.array([e["reward_mean"] for e in evaluations])
    a2.plot(f, r, "o-", color="tab:blue", label="mean return")
    a2.fill_between(f, [e["reward_ci_low"] for e in evaluations], [e["reward_ci_high"] for e in evaluations],
                    color="tab:blue", alpha=0.25, label="95 % bootstrap interval")
    if "optimal_return_mean" in evaluations[0]:
        a2.plot(f, [e["optimal_return_mean"] for e in evaluations], "--", color="k", label="A* (optimal)")
    best = int(np.argmax(r))
    a2.plot(f[best], r[best], "r*", markersize=14, label=f"best (model selection): {r[best]:.2f}")
    a2.set_yscale("symlog", linthresh=10)
    return _finish(fig, ((a1, "success rate"), (a2, "return")), title, out)


def _finish(fig, axes_labels, title: str, out: Path) -> Path:
    """Frames on x, the label on y, grid and legend on each axis; title; saved to ``out``."""
    import matplotlib.pyplot as plt

    for ax, label in axes_labels:
        ax.set_xlabel("frames")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right", fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_seed_curves(rows: list[dict[str, Any]], out: Path) -> Path:
    """Each training seed's periodic held-out evaluation (seed S + 10000): success rate and mean
    return against frames, A*'s mean return dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
    for r in rows:
        ev = r.get("evaluations") or []
        if not ev:
            continue
        f = [e["frames"] for e in ev]
        a1.plot(f, [e["success_rate"] for e in ev], "o-", label=f"seed {r['seed']}")
        a2.plot(f, [e["reward_mean"] for e in ev], "o-", label=f"seed {r['seed']}")
        if "optimal_return_mean" in ev[0]:
            a2.plot(f, [e["optimal_return_mean"] for e in ev], "--", color="k", alpha=0.4)
    a1.set_ylim(0, 1.02)
    a2.set_yscale("symlog", linthresh=10)
    return _finish(fig, ((a1, "held-out success rate"), (a2, "held-out mean return (A* dashed)")),
                   f"{PRESET}: periodic held-out evaluation of each training seed", out)


ABLATION_DIR = HERE / "results" / "planner_ablation"  # one JSON per row: rows may run in parallel processes
SEEDS_DIR = HERE / "results" / "planner_seeds"  # one JSON per training seed
VALIDATION_DIR = HERE / "results" / "planner_validation"  # one JSON per training seed: its best model on VALIDATION_SEED
VARIANTS_DIR = VALIDATION_DIR / "variants"  # one JSON per (variant of the preset, training seed) on VALIDATION_SEED
VARIANT_SECTIONS = (*PRESET_SECTIONS, "demo", "collector")  # what makes a gridpath_best run a variant of it
DECODINGS = MRT_DECODINGS  # greedy, loop_free, mirrored, mirrored_loop_free (mrt_train.decoding)
TEST_KEYS = {d: "test" if d == "greedy" else f"test_{d}" for d in DECODINGS}  # decoding -> key of its figures
LOOP_FREE_TEXT = ("argmax Q over the moves to the cells visited least often in the episode, so never back onto the "
                  "trail while a new cell is next to the robot: `mrt_train.decoding.LoopFreeQ`")
MIRRORED_TEXT = ("the net's Q-values averaged over the arena's 4 reflections of the crop, each view's moves mapped "
                 "back: `mrt_train.decoding.MirroredQ`, 4 forward passes a step")
ENSEMBLE_PRESET = "gridpath_best_ensemble"  # two gridpath_best nets trained by one command, their mean Q (mrt_train.ensemble)
ENSEMBLE_DIR = HERE / "results" / "planner_ensemble"  # one JSON per ensemble run (its experiment.seed)
ENSEMBLE_DECODINGS = ("greedy", "mirrored")  # the stateless ones: a policy of the state alone
ENSEMBLE_VALIDATION_DIR = HERE / "results" / "planner_validation" / "ensembles"  # ensembles of seeds' runs, validation maps
DECODING_TEXT = {"greedy": "greedy decoding (argmax Q in every state, the thesis's test)",
                 "loop_free": f"loop-free decoding ({LOOP_FREE_TEXT})",
                 "mirrored": f"mirrored greedy decoding (argmax of {MIRRORED_TEXT})",
                 "mirrored_loop_free": f"mirrored loop-free decoding (the loop-free rule on {MIRRORED_TEXT})"}


def test_all_sets(policy, cfg, episodes: int, decoding: str = "greedy") -> dict[str, dict[str, Any]]:
    """The policy on every TEST_SETS set, ``episodes`` each, printed as it goes."""
    test = {}
    for name, (kwargs, seed) in TEST_SETS.items():
        print(f"test ({decoding}): {name} ...", flush=True)
        f = evaluate_on(policy, cfg, kwargs, seed, episodes, decoding=decoding)
        test[name] = f
        print(f"  success {f['success_rate']:.4f} {f['success_ci']}, return {f['reward_mean']:.3f} vs A* "
              f"{f['optimal_return_mean']:.3f}, as good as A* {f['optimal_rate']:.3f}, worst {f['worst_return']:.1f}",
              flush=True)
    return test


def save_seed_row(seed: int, training: dict[str, Any], tests: dict[str, dict[str, Any]], best_frames: Any,
                  commit: str, checkpoint: str | None = None) -> Path:
    """One training seed's run and test figures (``tests``: decoding -> figures) -> SEEDS_DIR/seed<seed>.json."""
    SEEDS_DIR.mkdir(parents=True, exist_ok=True)
    path = SEEDS_DIR / f"seed{seed}.json"
    row = {"seed": seed, "training": {k: v for k, v in training.items() if k != "evaluations"},
           "evaluations": training.get("evaluations"), "best_frames": best_frames,
           **{TEST_KEYS[d]: t for d, t in tests.items()}, "commit": commit, "checkpoint": checkpoint}
    path.write_text(json.dumps(row, indent=2))
    return path


def retest_seed_row(seed: int, path: str, episodes: int) -> tuple[Path, dict[str, dict[str, Any]], dict]:
    """Evaluate a training seed's saved best.torchrl again (every decoding) into its existing row:
    the training record stays, the test figures and the commit are this run's. Returns the row's
    path, the figures (decoding -> test) and the checkpoint's metadata."""
    row_path = SEEDS_DIR / f"seed{seed}.json"
    if not row_path.exists():
        raise SystemExit(f"--seed-checkpoint {seed}={path}: no row {row_path}; train the seed first "
                         f"(--train --seeds {seed})")
    row = json.loads(row_path.read_text())
    cfg, policy, meta = load_policy(path)
    if meta.get("frames") != row.get("best_frames") or int(cfg.experiment.seed) != seed:
        raise SystemExit(f"--seed-checkpoint {seed}={path}: the checkpoint (seed {cfg.experiment.seed}, "
                         f"{meta.get('frames')} frames) is not the row's best model (seed {seed}, "
                         f"{row.get('best_frames')} frames)")
    tests = {d: test_all_sets(policy, cfg, episodes, d) for d in DECODINGS}
    training = {**row["training"], "evaluations": row.get("evaluations")}
    return save_seed_row(seed, training, tests, row["best_frames"], git_commit(), str(path)), tests, meta


def on_validation_maps(policy, cfg, episodes: int, decodings: tuple[str, ...], what: str) -> dict[str, dict]:
    """``policy`` on the validation maps (VALIDATION_SEED, the thesis task, one world per
    episode), each of ``decodings`` (``what`` names it in the progress lines)."""
    figures = {}
    for d in decodings:
        print(f"validation ({d}), {what} ...", flush=True)
        figures[d] = evaluate_on(policy, cfg, dict(THESIS_TASK), VALIDATION_SEED, episodes, decoding=d)
    return figures


def validate_seed_row(seed: int, path: str, episodes: int) -> Path:
    """A training seed's saved best.torchrl on the validation maps (seed VALIDATION_SEED, the
    thesis task, one world per episode), every decoding -> VALIDATION_DIR/seed<seed>.json: the
    maps on which a decoding is chosen before the test maps are played."""
    row_path = SEEDS_DIR / f"seed{seed}.json"
    if not row_path.exists():
        raise SystemExit(f"--validate {seed}={path}: no row {row_path}; train or --seed-run the seed first")
    row = json.loads(row_path.read_text())
    cfg, policy, meta = load_policy(path)
    if meta.get("frames") != row.get("best_frames") or int(cfg.experiment.seed) != seed:
        raise SystemExit(f"--validate {seed}={path}: the checkpoint (seed {cfg.experiment.seed}, {meta.get('frames')} "
                         f"frames) is not the row's best model (seed {seed}, {row.get('best_frames')} frames)")
    figures = on_validation_maps(policy, cfg, episodes, DECODINGS, f"seed {seed}")
    VALIDATION_DIR.mkdir(parents=True, exist_ok=True)
    out = VALIDATION_DIR / f"seed{seed}.json"
    out.write_text(json.dumps({"seed": seed, "checkpoint": str(path), "best_frames": meta.get("frames"),
                               "commit": git_commit(), "validation": figures}, indent=2))
    return out


def ensemble_run(seed: int, job: Path, episodes: int, load_during: float | None) -> Path:
    """An ``mrt-train experiment=gridpath_best_ensemble experiment.seed=S`` job folder: its training
    record (``job_training``), the ensemble's best.torchrl on the test sets and on the validation
    maps, each stateless decoding (ENSEMBLE_DECODINGS) -> ENSEMBLE_DIR/seed<S>.json."""
    training, path = job_training(job)
    training.update(load_during=load_during, machine=machine())
    cfg, policy, meta = load_policy(path)
    if int(cfg.network.get("ensemble", 1)) < 2:
        raise SystemExit(f"--ensemble-run {seed}={job}: {path} is one net, not an ensemble (network.ensemble "
                         f"{cfg.network.get('ensemble', 1)}); give a job of mrt-train experiment={ENSEMBLE_PRESET}")
    if int(cfg.experiment.seed) != seed:
        raise SystemExit(f"--ensemble-run {seed}={job}: that job trained experiment.seed={cfg.experiment.seed}")
    tests = {d: test_all_sets(policy, cfg, episodes, d) for d in ENSEMBLE_DECODINGS}
    validation = on_validation_maps(policy, cfg, episodes, ENSEMBLE_DECODINGS, f"ensemble seed {seed}")
    members = [{k: m[k] for k in ("member", "seed", "frames", "sha256")} for m in meta.get("ensemble", [])]
    ENSEMBLE_DIR.mkdir(parents=True, exist_ok=True)
    out = ENSEMBLE_DIR / f"seed{seed}.json"
    out.write_text(json.dumps({"seed": seed, "members": members, "training": training, "checkpoint": str(path),
                               "frames": meta.get("frames"), "commit": git_commit(),
                               "tests": tests, "validation": validation}, indent=2))
    return out


def validate_ensemble(paths: list[str], episodes: int, folder: Path | None = None) -> Path:
    """The mean-Q ensemble of separately trained gridpath_best runs (``paths``: their best.torchrl,
    >= 2, each a run of a different training seed) on the validation maps, each stateless decoding
    -> ``folder`` (default ENSEMBLE_VALIDATION_DIR)/seeds_<a>_<b>....json: where the ensemble (its
    size, its decoding) is chosen, before its test maps are played."""
    from mrt_train.ensemble import EnsembleQ

    if len(paths) < 2:
        raise SystemExit(f"--validate-ensemble {','.join(paths)}: give >= 2 checkpoints, comma-separated")
    loaded = [load_policy(path) for path in paths]
    seeds = [int(cfg.experiment.seed) for cfg, _, _ in loaded]
    if len(set(seeds)) != len(seeds):
        raise SystemExit(f"--validate-ensemble: the checkpoints' training seeds {seeds} repeat; give runs of "
                         "different seeds")
    for path, (_, _, meta) in zip(paths, loaded):
        if variant_label(meta["config"], PRESET, VARIANT_SECTIONS) != (PRESET, []):
            raise SystemExit(f"--validate-ensemble: {path} is not a one-net run of {PRESET} itself")
    cfg = loaded[0][0]
    policy = EnsembleQ([p for _, p, _ in loaded])
    figures = on_validation_maps(policy, cfg, episodes, ENSEMBLE_DECODINGS, f"ensemble of seeds {seeds}")
    folder = folder or ENSEMBLE_VALIDATION_DIR
    folder.mkdir(parents=True, exist_ok=True)
    out = folder / ("seeds_" + "_".join(map(str, sorted(seeds))) + ".json")
    out.write_text(json.dumps({"seeds": sorted(seeds), "checkpoints": list(paths),
                               "best_frames": [m.get("frames") for _, _, m in loaded], "commit": git_commit(),
                               "validation": figures}, indent=2))
    return out


def ensemble_validation_lines(rows: list[dict[str, Any]], folder: Path | None = None) -> list[str]:
    """The validated ensembles (``folder``, default ENSEMBLE_VALIDATION_DIR) beside their members
    alone (the seeds' own validation rows), failures and gap per stateless decoding."""
    folder = folder or ENSEMBLE_VALIDATION_DIR
    found = sorted((json.loads(p.read_text()) for p in folder.glob("seeds_*.json")) if folder.exists() else [],
                   key=lambda r: (len(r["seeds"]), r["seeds"]))
    if not found:
        return []
    alone = validated_seeds(rows, VALIDATION_DIR)
    head = " | ".join(f"{d}: failures | {d}: gap" for d in ENSEMBLE_DECODINGS)
    lines = ["", f"Ensembles of separately trained runs on the validation maps (seed {VALIDATION_SEED}, the thesis "
                 "task, 1000 episodes; `benchmarks/planner.py --no-ablation --validate-ensemble PATH,PATH`): the "
                 "argmax of the members' mean Q (`mrt_train.ensemble.EnsembleQ`), beside each member alone (its "
                 "row above); where the ensemble's size and decoding were chosen, before its test maps were "
                 "played.", "", f"| members (training seeds) | {head} | members alone: failures (greedy / "
                 "mirrored) |", "|---|" + "---:|" * (2 * len(ENSEMBLE_DECODINGS) + 1)]
    for r in found:
        cells = " | ".join(f"{r['validation'][d]['failures']} | {r['validation'][d]['optimality_gap']:.2f}"
                           for d in ENSEMBLE_DECODINGS)
        members = ", ".join(f"{s}: {alone[s]['greedy']['failures']} / {alone[s]['mirrored']['failures']}"
                            if s in alone else f"{s}: -" for s in r["seeds"])
        lines.append(f"| {', '.join(map(str, r['seeds']))} | {cells} | {members} |")
    return lines


def ensemble_rows() -> list[dict[str, Any]]:
    """The ensemble runs found in ENSEMBLE_DIR, by seed."""
    if not ENSEMBLE_DIR.exists():
        return []
    return sorted((json.loads(p.read_text()) for p in ENSEMBLE_DIR.glob("seed*.json")), key=lambda r: r["seed"])


def ensemble_lines(rows: list[dict[str, Any]]) -> list[str]:
    """Each ensemble run: the command's wall-clock, each decoding's test table and target verdicts,
    and its failures on the validation maps."""
    lines = []
    seeds = {row["seed"]: row for row in seed_rows()}
    for r in rows:
        t = r["training"]
        members = ", ".join(str(m["seed"]) for m in r["members"])
        load = f", mean load {t['load_during']:.1f}" if t.get("load_during") is not None else ""
        lines += ["", f"### Q-ensemble: `{ENSEMBLE_PRESET}`, experiment.seed {r['seed']} (members: {PRESET} seeds "
                      f"{members})", "",
                  f"`{t['command']}` trains {len(r['members'])} {PRESET} nets side by side (one process each, "
                  f"seeds 2S and 2S + 1, each with its own model selection) and plays the argmax of their mean Q "
                  f"(`mrt_train.ensemble.EnsembleQ`): a greedy policy of the state alone, no memory. "
                  f"{t['wall_s'] / 60:.1f} wall-minutes ({t.get('timing', '?')}; target <= 30: "
                  + ("met" if t["wall_s"] <= 1800 else f"missed by {(t['wall_s'] - 1800) / 60:.1f} minutes")
                  + f"), {t['cpu_s'] / 60:.1f} CPU-minutes in all{load}, {t.get('machine', '?')}; {r['frames']:,} "
                  f"frames over the members; commit {r['commit']}."]
        for d in ENSEMBLE_DECODINGS:
            test = r["tests"].get(d)
            if not test:
                continue
            lines += ["", f"Held-out test maps, the ensemble, {DECODING_TEXT[d]} (the same maps as above):", "",
                      *sets_table(test)]
            lines += ["", f"Against the targets (the ensemble, {d}): " + target_verdicts(test) + "."]
            alone = [(m["seed"], seeds.get(m["seed"], {}).get(TEST_KEYS[d])) for m in r["members"]]
            if all(t for _, t in alone):  # each member alone on the same test maps (its seed row)
                thesis = next(iter(TEST_SETS))
                lines[-1] += (f" Each member alone, {d}, on the same thesis-task maps: " + "; ".join(
                    f"seed {s} {t[thesis]['failures']} failures, gap {t[thesis]['optimality_gap']:.2f}"
                    for s, t in alone) + f"; the ensemble {test[thesis]['failures']} failures, gap "
                    f"{test[thesis]['optimality_gap']:.2f}.")
        val = r.get("validation") or {}
        if val:
            lines += ["", f"Validation maps (seed {VALIDATION_SEED}, {next(iter(val.values()))['episodes']} episodes): "
                          + "; ".join(f"{d} {f['failures']} failures, gap {f['optimality_gap']:.2f}, as good as A* "
                                      f"{_pct(f['optimal_rate'])}" for d, f in val.items()) + ". A failure is a rare "
                          "event (a few maps in 1,000), so one set of 1,000 maps tells such counts apart only "
                          "loosely (Poisson: with a mean of 1.5 failures, 0 comes up 22 % of the time and 3, 13 %): "
                          "compare the validation and test counts of the ensemble and of its members together."]
    return lines


def validated_seeds(rows: list[dict[str, Any]], folder: Path) -> dict[int, dict[str, Any]]:
    """Training seed -> its figures on the validation maps (``folder``/seed<S>.json), each decoding;
    a seed counts only if its figures are of its row's best model."""
    found = {}
    for r in rows:
        f = folder / f"seed{r['seed']}.json"
        v = json.loads(f.read_text()) if f.exists() else None
        if v and v.get("best_frames") == r.get("best_frames"):
            found[r["seed"]] = v["validation"]
    return found


def validation_lines(rows: list[dict[str, Any]], folder: Path | None = None) -> list[str]:
    """The training seeds' best models on the validation maps (``folder``, default VALIDATION_DIR;
    a seed's figures count only if they are of its row's best model), one column pair per decoding:
    failures and the gap to A*."""
    found = list(validated_seeds(rows, folder or VALIDATION_DIR).items())
    if not found:
        return []
    decodings = [d for d in DECODINGS if all(d in v for _, v in found)]
    n = found[0][1][decodings[0]]["episodes"]
    lines = ["", f"Validation maps (seed {VALIDATION_SEED}, the thesis task, {n} episodes, one world per episode; "
                 "`benchmarks/planner.py --no-ablation --validate S=CHECKPOINT`): where a decoding is chosen, "
                 "before the test maps above are played. Failures (episodes that miss the goal) and the gap "
                 "R* - R to A*, per decoding:", "",
             "| seed | " + " | ".join(f"{d}: failures | {d}: gap" for d in decodings) + " |",
             "|---|" + "---:|" * (2 * len(decodings))]
    for seed, v in found:
        lines.append(f"| {seed} | " + " | ".join(f"{v[d]['failures']} | {v[d]['optimality_gap']:.2f}"
                                                  for d in decodings) + " |")
    totals = " | ".join(f"{sum(v[d]['failures'] for _, v in found)} | "
                        f"{np.mean([v[d]['optimality_gap'] for _, v in found]):.2f}" for d in decodings)
    lines.append(f"| all seeds (failures: sum, gap: mean) | {totals} |")
    return lines


def validate_variant(seed: int, path: str, episodes: int, folder: Path | None = None) -> Path:
    """A run of the preset with overrides (``mrt-train experiment=gridpath_best experiment.seed=S
    KEY=VALUE ...``: a variant it was or could be chosen against) on the validation maps, every
    decoding -> VARIANTS_DIR/<digest of its overrides>_seed<S>.json; its overrides are read from
    its own config (``variant_label``), so the table names them whatever the command was."""
    import hashlib

    if not Path(path).is_file():
        raise SystemExit(f"--validate-variant {seed}={path}: no such checkpoint file")
    cfg, policy, meta = load_policy(path)
    base, overrides = variant_label(meta["config"], PRESET, VARIANT_SECTIONS)
    if base != PRESET:
        raise SystemExit(f"--validate-variant {seed}={path}: a run of {base}, not of {PRESET}")
    if int(cfg.experiment.seed) != seed:
        raise SystemExit(f"--validate-variant {seed}={path}: that run trained experiment.seed={cfg.experiment.seed}")
    if not overrides:
        raise SystemExit(f"--validate-variant {seed}={path}: the preset itself, no override: use --validate {seed}={path}")
    figures = on_validation_maps(policy, cfg, episodes, DECODINGS, f"{' '.join(overrides)}, seed {seed}")
    folder = folder or VARIANTS_DIR
    folder.mkdir(parents=True, exist_ok=True)
    out = folder / f"{hashlib.sha1(' '.join(overrides).encode()).hexdigest()[:8]}_seed{seed}.json"
    out.write_text(json.dumps({"seed": seed, "overrides": overrides, "checkpoint": str(path),
                               "best_frames": meta.get("frames"), "commit": git_commit(), "validation": figures},
                              indent=2))
    return out


def variant_groups(rows: list[dict[str, Any]], validation: Path | None = None, variants: Path | None = None
                   ) -> tuple[dict[int, dict[str, Any]], dict[tuple[str, ...], dict[int, dict[str, Any]]]]:
    """The preset's validated seeds and each variant's figures by seed (its overrides -> seed ->
    decoding -> figures), a variant's seed kept only where the preset's run of it was validated on
    as many maps."""
    preset = validated_seeds(rows, validation or VALIDATION_DIR)
    variants = variants or VARIANTS_DIR

    def episodes(figures: dict[str, Any]) -> int:
        return next(iter(figures.values()))["episodes"]

    groups: dict[tuple[str, ...], dict[int, dict[str, Any]]] = {}
    for f in sorted(variants.glob("*_seed*.json")) if variants.is_dir() else []:
        v = json.loads(f.read_text())
        if v["seed"] in preset and episodes(v["validation"]) == episodes(preset[v["seed"]]):
            groups.setdefault(tuple(v["overrides"]), {})[v["seed"]] = v["validation"]
    return preset, groups


def variant_validation_lines(rows: list[dict[str, Any]], validation: Path | None = None,
                             variants: Path | None = None) -> list[str]:
    """Each validated variant (``variants``, default VARIANTS_DIR) beside the preset's own runs of
    the same training seeds (``validation``, default VALIDATION_DIR; a preset seed counts only if
    its figures are of its row's best model): failures summed and gaps averaged over those seeds,
    per decoding. A variant's seeds without a validated preset run on as many maps are left out of both."""
    preset, groups = variant_groups(rows, validation, variants)
    if not groups:
        return []
    lines = ["", f"Variants of {PRESET} on the same validation maps (seed {VALIDATION_SEED}), each beside the "
                 "preset's own runs of the same training seeds: `mrt-train experiment="
                 f"{PRESET} experiment.seed=S KEY=VALUE`, then `benchmarks/planner.py --no-ablation "
                 "--validate-variant S=CHECKPOINT`. Failures summed (each seed's in brackets) and the gap R* - R "
                 "to A* averaged over the seeds, per decoding:", ""]
    for overrides, by_seed in groups.items():
        seeds = sorted(by_seed)
        decodings = [d for d in DECODINGS if all(d in by_seed[s] and d in preset[s] for s in seeds)]
        lines += [f"| {', '.join(f'`{o}`' for o in overrides)} | seeds | "
                  + " | ".join(f"{d}: failures | {d}: gap" for d in decodings) + f" | {decodings[0]}: as good as A* |",
                  "|---|---|" + "---:|" * (2 * len(decodings) + 1)]
        for name, figures in ((f"{PRESET}", preset), ("the variant", by_seed)):
            cells = " | ".join(f"{sum(figures[s][d]['failures'] for s in seeds)} "
                               f"({' / '.join(str(figures[s][d]['failures']) for s in seeds)}) | "
                               f"{np.mean([figures[s][d]['optimality_gap'] for s in seeds]):.2f}" for d in decodings)
            optimal = _pct(float(np.mean([figures[s][decodings[0]]["optimal_rate"] for s in seeds])))
            lines.append(f"| {name} | {', '.join(map(str, seeds))} | {cells} | {optimal} |")
        lines.append("")
    return lines[:-1]


def job_training(job: Path) -> tuple[dict[str, Any], Path]:
    """An ``mrt-train experiment=gridpath_best experiment.seed=S`` job folder (Hydra's output folder:
    summary.json, .hydra/overrides.yaml, the run's scalars and checkpoints) -> its training record
    and its best.torchrl. Timing: the training loop's wall-clock and CPU seconds from summary.json,
    and, where the command ran under GNU ``/usr/bin/time -v`` with its report saved as
    ``time.log`` in the folder, the whole command's wall-clock and CPU time."""
    import csv

    import yaml

    if not (job / "summary.json").is_file():
        raise SystemExit(f"job folder {job} has no summary.json: not a finished mrt-train job folder")
    summary = json.loads((job / "summary.json").read_text())
    over_file = job / ".hydra" / "overrides.yaml"
    overrides = yaml.safe_load(over_file.read_text()) if over_file.is_file() else []
    evals: dict[int, dict[str, Any]] = {}
    run = Path(summary["run_dir"])
    if not run.is_dir():  # the job folder was moved: its run folder moved with it
        run = job / "runs" / run.name
    for f in sorted((run / "scalars" / "eval").glob("*.csv")):
        with f.open() as fh:
            for frames, value in csv.reader(fh):
                evals.setdefault(int(float(frames)), {"frames": int(float(frames))})[f.stem] = float(value)
    best = sorted(job.glob("runs/checkpoints/*/best.torchrl"))
    config = job / ".hydra" / "config.yaml"
    if not best and config.is_file():  # an absolute checkpoint.dir=... keeps them out of the job folder
        where = Path(str((yaml.safe_load(config.read_text()).get("checkpoint") or {}).get("dir", "")))
        best = [where / "best.torchrl"] if where.is_absolute() and (where / "best.torchrl").is_file() else []
    if len(best) != 1:
        raise SystemExit(f"job folder {job}: expected one runs/checkpoints/*/best.torchrl (or one in the absolute "
                         f"checkpoint.dir of its .hydra/config.yaml), found {len(best)}")
    training = {"overrides": overrides, "frames": summary["frames"], "updates": summary["updates"],
                "loop_wall_s": summary["seconds"], "loop_cpu_s": summary.get("cpu_seconds"),
                "run_dir": summary["run_dir"], "counts": summary.get("counts"),
                "evaluations": [evals[k] for k in sorted(evals)], "command": "mrt-train " + " ".join(overrides)}
    timing = job / "time.log"
    if timing.is_file():  # GNU time -v: the whole command, start-up and final evaluation included
        text = timing.read_text()

        def field(name: str) -> str:
            line = next(ln for ln in text.splitlines() if ln.strip().startswith(name))
            return line.rsplit(": ", 1)[1].strip()

        h_m_s = [float(v) for v in field("Elapsed (wall clock) time").split(":")]
        training["wall_s"] = sum(v * 60 ** i for i, v in enumerate(reversed(h_m_s)))
        training["cpu_s"] = float(field("User time (seconds)")) + float(field("System time (seconds)"))
        training["timing"] = "GNU time -v of the whole mrt-train command"
    else:
        training["wall_s"], training["cpu_s"] = summary["seconds"], summary.get("cpu_seconds")
        training["timing"] = "the training loop (summary.json)"
    return training, best[0]


def seed_rows() -> list[dict[str, Any]]:
    """The training seeds found in SEEDS_DIR, by seed."""
    if not SEEDS_DIR.exists():
        return []
    return sorted((json.loads(p.read_text()) for p in SEEDS_DIR.glob("seed*.json")), key=lambda r: r["seed"])


def seeds_lines(rows: list[dict[str, Any]], decoding: str = "greedy") -> list[str]:
    """The training-seeds table of one decoding: each seed, then the mean over seeds with its
    bootstrap interval (the rows that have that decoding's figures)."""
    from mrt_train.common import bootstrap_ci

    key = TEST_KEYS[decoding]
    rows = [{**r, "test": r[key]} for r in rows if key in r]
    if not rows:
        return []

    names = list(TEST_SETS)
    thesis = names[0]
    cols = [("success, thesis task", lambda t: t[thesis]["success_rate"], _pct),
            ("gap R* - R", lambda t: t[thesis]["optimality_gap"], lambda v: f"{v:.2f}"),
            ("as good as A*", lambda t: t[thesis]["optimal_rate"], _pct),
            *((f"success, {n.split(': ', 1)[-1]}", (lambda t, n=n: t[n]["success_rate"]), _pct) for n in names[1:])]
    lines = ["", f"Training seeds ({len(rows)}), {DECODING_TEXT[decoding]}: the preset trained with "
                 "`experiment.seed=S`, each run's best.torchrl (its own model selection, seed S + 10000) on the "
                 f"same test maps as above, {rows[0]['test'][thesis]['episodes']} episodes per set.", "",
             "| seed | " + " | ".join(c[0] for c in cols) + " | CPU-min | wall-min (load) | best at frames | commit |",
             "|---|" + "---:|" * (len(cols) + 4)]
    for r in rows:
        t = r["training"]
        wall = f"{t['wall_s'] / 60:.1f}" if t.get("wall_s") else "-"
        if t.get("load_during") is not None:
            wall += f" ({t['load_during']:.1f})"
        lines.append(f"| {r['seed']} | " + " | ".join(fmt(get(r["test"])) for _, get, fmt in cols)
                     + f" | {t['cpu_s'] / 60:.1f} | {wall} | {r['best_frames']} | {r['commit']} |")
    if len(rows) > 1:
        cells = []
        for _, get, fmt in cols:
            v = [get(r["test"]) for r in rows]
            lo, hi = bootstrap_ci(v)
            cells.append(f"{fmt(float(np.mean(v)))} [{fmt(lo)}, {fmt(hi)}] ({fmt(min(v))} - {fmt(max(v))})")
        lines.append(f"| mean [95 % bootstrap over seeds] (min - max) | " + " | ".join(cells) + " | | | | |")
    return lines


def scaled_eps_decay(frames: int) -> float:
    """The per-frame epsilon decay that reaches eps_min at the same fraction of ``frames`` as the
    preset does of its own budget (a shorter run explores as long, relatively)."""
    from mrt_train.config import eps_annealing_steps, load_config

    cfg = load_config(PRESET)
    e = cfg.exploration
    fraction = min(1.0, eps_annealing_steps(e.eps_start, e.eps_min, e.eps_decay) / cfg.collector.total_frames)
    return float((e.eps_min / e.eps_start) ** (1.0 / (fraction * frames)))


# keys the config schema gained after ablation rows were trained, with the value that plays as
# the code did before them: left out of the digest at that value, so that a new option, off,
# does not mark every saved row as trained on another preset
LATER_SCHEMA_KEYS = {("exploration", "greedy_envs"): 0, ("env", "residual_smoothing"): 1.0}


def preset_digest(config: Any = None) -> str:
    """A digest of the preset's resolved config (``config``: another one, for tests): an ablation
    row trained on another version of the preset is marked as such in the table."""
    import hashlib

    from omegaconf import OmegaConf

    resolved = OmegaConf.to_container(preset_config() if config is None else config, resolve=True)
    for (section, key), off in LATER_SCHEMA_KEYS.items():
        if resolved.get(section, {}).get(key, off) == off:
            resolved.get(section, {}).pop(key, None)
    text = json.dumps(resolved, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


@functools.cache
def preset_config():
    """Today's preset, loaded once per process (the digest and the table's budget both read it)."""
    from mrt_train.config import load_config

    return load_config(PRESET)


def preset_frames() -> int:
    """The preset's own training budget (collector.total_frames)."""
    return int(preset_config().collector.total_frames)


def run_ablation(frames: int, episodes: int, rows: list[int] | None = None) -> None:
    """Trains and evaluates the rows of ABLATION numbered ``rows`` (None: all); each lands in ABLATION_DIR."""
    ABLATION_DIR.mkdir(parents=True, exist_ok=True)
    for i, (label, overrides) in enumerate(ABLATION):
        if rows is not None and i not in rows:
            continue
        print(f"ablation: {label} ...", flush=True)
        budget = [f"collector.total_frames={frames}", f"logger.eval_interval_frames={max(frames // 4, 1024)}",
                  f"exploration.eps_decay={scaled_eps_decay(frames)}", "logger.eval_episodes=100"]
        cfg, record, best = train_preset([*budget, "eval.final_episodes=0", *overrides],
                                         f"gridpath_best_ablation{i}")
        _, policy, meta = load_policy(best)
        held = evaluate_on(policy, cfg, {}, ABLATION_SEED, episodes)
        row = {"label": label, **record, "best_frames": meta.get("frames"), "held_out": held,
               "settings": {"frames": frames, "episodes": episodes}, "commit": git_commit(),
               "preset_digest": preset_digest()}
        (ABLATION_DIR / f"row{i}.json").write_text(json.dumps(row, indent=2))
        print(f"  success {held['success_rate']:.3f}, return {held['reward_mean']:.2f} (A* "
              f"{held['optimal_return_mean']:.2f}), as good as A* {held['optimal_rate']:.3f}, "
              f"{record['cpu_s']:.0f} CPU-s", flush=True)


def ablation_rows() -> dict[str, dict[str, Any]]:
    """The rows of ABLATION found in ABLATION_DIR, in table order."""
    rows = {}
    for i, (label, _) in enumerate(ABLATION):
        path = ABLATION_DIR / f"row{i}.json"
        if path.exists():
            rows[label] = json.loads(path.read_text())
    return rows


def target_verdicts(test: dict[str, dict[str, Any]]) -> str:
    """Each target of issue 10 met or missed, and by how much, from the test figures."""
    out = []
    for name, f in test.items():
        miss = TARGETS[name] - f["success_rate"]
        out.append(f"{name}: success {'met' if miss <= 0 else f'missed by {100 * miss:.1f} points'}")
    thesis = test.get(next(iter(TARGETS)))
    if thesis:
        gap = thesis["optimality_gap"] - 0.5
        opt = 0.90 - thesis["optimal_rate"]
        fails = thesis.get("failures", 0)
        gap_text = "met" if gap <= 0 else f"missed: the gap is {thesis['optimality_gap']:.2f}"
        out.append(f"mean return within 0.5 of A*'s {gap_text} ({fails} of {thesis['episodes']} episodes failed)")
        out.append(f"as good as A* in >= 90 % {'met' if opt <= 0 else f'missed by {100 * opt:.1f} points'}")
    return "; ".join(out)


def gap_miss_reason(test: dict[str, dict[str, Any]], variants: tuple[dict, dict], decoding: str = "greedy",
                    loop_free_failures: int | None = None) -> str:
    """Why the gap target is missed under ``decoding``, where failures miss it: what a failure
    costs, and each variant of the preset tried (``variants``: ``variant_groups``' pair), its
    failures under the same decoding on the validation maps beside the preset's on the same seeds
    (the variants tables), and the failures of the loop-free decoding on the same test maps where
    given; "" where the gap is met or nothing failed."""
    thesis = test.get(next(iter(TARGETS)))
    if not thesis or thesis["optimality_gap"] <= 0.5 or not thesis.get("failures"):
        return ""
    preset, groups = variants
    tried = []
    for overrides, by_seed in groups.items():
        seeds = sorted(s for s in by_seed if decoding in by_seed[s] and decoding in preset[s])
        if seeds:
            ours, theirs = (sum(f[s][decoding]["failures"] for s in seeds) for f in (by_seed, preset))
            tried.append(f"{', '.join(f'`{o}`' for o in overrides)} {ours} against {theirs} "
                         f"(seeds {', '.join(map(str, seeds))})")
    return ("Why: a failed episode is the deterministic policy looping until the 1,000-step limit, "
            "~1,000-3,000 below A*'s return, so a mean within 0.5 of A*'s over 1,000 maps allows no failure "
            "at all" + (f"; {decoding} failures on the validation maps of the training settings tried "
                        "against them, beside the preset's runs of the same seeds: " + "; ".join(tried) if tried else "")
            + (f"; the loop-free decoding, which never steps back onto the episode's trail while a new cell "
               f"is next, fails on {loop_free_failures} of these maps (its table)" if loop_free_failures is not None else "")
            + ".")


def _pct(v: float) -> str:
    return f"{100 * v:.1f} %"


def sets_table(test: dict[str, dict[str, Any]]) -> list[str]:
    """The markdown table of one policy's test sets against A* (one row per set)."""
    lines = ["| set (seed) | success [95 % CI] | target | mean return | A* mean return | gap R* - R [95 % CI] | "
             "as good as A* | worst return (its A*) |", "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for name, f in test.items():
        lo, hi = f["success_ci"]
        glo, ghi = f["gap_ci"]
        lines.append(f"| {name} ({f['seed']}) | {_pct(f['success_rate'])} [{_pct(lo)}, {_pct(hi)}] | "
                     f">= {_pct(TARGETS[name])} | {f['reward_mean']:.2f} | {f['optimal_return_mean']:.2f} | "
                     f"{f['optimality_gap']:.2f} [{glo:.2f}, {ghi:.2f}] | {_pct(f['optimal_rate'])} | "
                     f"{f['worst_return']:.1f} ({f['worst_optimal_return']:.1f}) |")
    return lines


def section_lines(record: dict[str, Any]) -> list[str]:
    lines = ["## Planner: gridpath_best against A* (`benchmarks/planner.py`)", "",
             f"Machine: {record['machine']}; commit {record['commit']}; 1-minute load average "
             f"{record['load_before']:.1f} before, {record['load_after']:.1f} after (other jobs shared the 2 cores: "
             "CPU seconds of the training process on one torch thread are the timing to quote)."]
    rows = seed_rows()
    variants = variant_groups(rows)
    timed = [r for r in rows if "GNU time" in str(r["training"].get("timing", ""))]
    if timed:  # issue 10's target: one mrt-train command in <= 30 minutes wall-clock on this 2-core machine
        lines += ["", "Wall-clock of one training command (target <= 30 minutes on a 2-core machine), timed by GNU "
                      "`time -v`, start-up and the final evaluation included: " + "; ".join(
                          f"seed {r['seed']}, `{r['training']['command']}`: {r['training']['wall_s'] / 60:.1f} "
                          f"wall-minutes, {r['training']['cpu_s'] / 60:.1f} CPU-minutes, "
                          + (f"mean load {r['training']['load_during']:.1f}, " if r["training"].get("load_during")
                             is not None else "")
                          + (f"{r['training']['load_note']}, " if r["training"].get("load_note") else "")
                          + f"{r['training'].get('machine', '?')}" for r in timed) + "."]
    else:
        lines += ["", "The 30-minute wall-clock target of one training command is not measured on a quiet machine."]
    tr = record.get("training")
    if tr:
        how = (f"`{tr['command']}` ({tr.get('timing', 'the training loop')})" if tr.get("command")
               else f"`mrt-train experiment={PRESET}` equivalent in-process")
        lines += ["", f"Training: {how}, {tr['frames']:,} frames, "
                      f"{tr['updates']:,} updates, {tr['cpu_s'] / 60:.1f} CPU-minutes, {tr['wall_s'] / 60:.1f} wall-"
                      f"minutes; best.torchrl picked by the periodic held-out evaluation at "
                      f"{record.get('best_frames')} frames."]
    if record.get("test") and not tr:
        lines += ["", f"Checkpoint evaluated: `{record.get('checkpoint')}` (its best.torchrl at {record.get('best_frames')} "
                      "frames; not a full-budget run of the preset when it names an ablation row)."]
    for decoding in DECODINGS:
        test = record.get(TEST_KEYS[decoding])
        if not test:
            continue
        lines += ["", f"Held-out test maps, {DECODING_TEXT[decoding]} ({record['episodes']} episodes per set, seeds "
                      "in the table; never used in training or model selection), the same policy vs A* on the "
                      "same episodes:", "", *sets_table(test)]
        lines += ["", f"Against the targets ({decoding}): " + target_verdicts(test) + "."]
        loop_free = (record.get(TEST_KEYS["loop_free"]) or {}).get(next(iter(TARGETS)), {}).get("failures")
        why = gap_miss_reason(test, variants, decoding, loop_free)
        if why:
            lines[-1] += " " + why
    if record.get("test"):
        lines += ["", "Targets (issue 10) on the thesis task: success >= 99.5 %, mean return within 0.5 of A*'s, "
                      ">= 90 % of the episodes as good as A*. Thesis table 4.3's best (DDQN, 25 % A*): test mean "
                      "return -10.23 over 100 episodes, min -591.91. The decodings play the same network: "
                      "loop-free differs from greedy only in the steps where greedy would step back onto a cell "
                      "it has visited (the failures of greedy decoding are all such loops), so the difference "
                      "between the two tables is what the decoding contributes; the mirrored ones act on the "
                      "mean of the net's Q over the 4 reflections of the same state (a reflection-invariant "
                      "Q-function built from the same weights; chosen on the validation maps, before these test "
                      "maps were played: the table below the seed tables)."]
    lines += ensemble_lines(ensemble_rows())
    for decoding in DECODINGS:
        lines += seeds_lines(rows, decoding)
    lines += validation_lines(rows)
    lines += ensemble_validation_lines(rows)
    lines += variant_validation_lines(rows)
    if record.get("ablation"):
        settings = sorted({(r["settings"]["frames"], r["settings"]["episodes"]) for r in record["ablation"].values()})
        full = preset_frames()
        budgets = "; ".join(f"{f:,} frames" + (" (the preset's full budget)" if f >= full else " (shorter than the "
                            "preset's budget)") + f", {e} episodes" for f, e in settings)
        short = [f for f, _ in settings if f < full]
        lines += ["", f"Ablation ({budgets}): each row is the preset with one "
                      "ingredient removed, trained on the thesis task (epsilon annealed over the same fraction of "
                      "the budget, 100-episode periodic evaluations every quarter of it), best model by the periodic "
                      f"held-out evaluation, then greedy deterministic episodes on the ablation's own maps (seed "
                      f"{ABLATION_SEED}); compare rows of one budget and one preset version only."
                  + (" The cosine learning rate anneals over each row's own budget, so at a fraction of the "
                     "preset's frames it falls while the net is still learning fast: a shorter row measures that "
                     "short schedule, not the full budget's (the full-budget choice, on validation maps, is in the "
                     "preset's header, mrt_train/configs/gridpath_best.yaml)." if short else ""),
                  "", "| variant | success [95 % CI] | mean return | A* | as good as A* | worst | CPU-s | frames | "
                      "best at frames |", "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
        today, stale = preset_digest(), []
        for label, row in record["ablation"].items():
            f = row["held_out"]
            lo, hi = f["success_ci"]
            if row.get("preset_digest") != today:
                stale.append(label)
                label = f"{label} (an older {PRESET}, commit {row.get('commit', '?')})"
            lines.append(f"| {label} | {_pct(f['success_rate'])} [{_pct(lo)}, {_pct(hi)}] | {f['reward_mean']:.2f} | "
                         f"{f['optimal_return_mean']:.2f} | {_pct(f['optimal_rate'])} | {f['worst_return']:.1f} | "
                         f"{row['cpu_s']:.0f} | {row['frames']:,} | {row.get('best_frames')} |")
        reading = ablation_reading(record["ablation"])
        if reading:
            lines += ["", reading]
        if stale:
            lines += ["", f"{len(stale)} row(s) were trained on an older version of the preset than today's: compare "
                          "them with the row of their own version only (rerun: `--ablation-rows`)."]
        missing = [label for label, _ in ABLATION if label not in record["ablation"]]
        if missing:
            lines += ["", "Not measured yet (run `benchmarks/planner.py --ablation-rows N`): " + "; ".join(missing) + "."]
    if record.get("curve_png"):
        lines += ["", f"Held-out evaluation curve of the training run: `{record['curve_png']}`."]
    if record.get("seeds_curve_png"):
        lines += ["", f"Held-out evaluation curves of every training seed: `{record['seeds_curve_png']}`."]
    return lines


def ablation_reading(rows: dict[str, dict[str, Any]]) -> str:
    """What each ablation row changed against the all-ingredients row of the same budget and preset
    version, on its one training seed: a difference counts only where the two rows' 95 % Wilson
    intervals (success; as good as A*) do not overlap."""
    from mrt_train.common import wilson_interval

    base_label = ABLATION[0][0]
    base = rows.get(base_label)
    if base is None:
        return ""

    def interval(row: dict[str, Any], key: str) -> tuple[float, float]:
        n = row["held_out"]["episodes"]
        return wilson_interval(row["held_out"][key] * n, n)

    clear, noise = [], []
    for label, row in rows.items():
        if label == base_label or row["frames"] != base["frames"] or row.get("preset_digest") != base.get("preset_digest"):
            continue
        changed = []
        for key, what in (("success_rate", "success"), ("optimal_rate", "as good as A*")):
            (lo, hi), (blo, bhi) = interval(row, key), interval(base, key)
            if hi < blo or lo > bhi:
                word = "lower" if hi < blo else "higher"
                changed.append(f"{what} {word}, {_pct(row['held_out'][key])} against {_pct(base['held_out'][key])}")
        name = f"without {label[2:]}" if label.startswith("- ") else label
        (clear if changed else noise).append(f"{name}: {'; '.join(changed)}" if changed else name)
    if not clear and not noise:
        return ""
    out = "Reading (one training seed per row; a difference counts where the 95 % intervals do not overlap):"
    if clear:
        out += " " + "; ".join(clear) + "."
    if noise:
        out += " Within the intervals of the all-ingredients row: " + "; ".join(noise) + "."
    return out


def set_main_table(record: dict[str, Any], path: str | Path, meta: dict, tests: dict[str, dict[str, Any]],
                   episodes: int, load_before: float) -> None:
    """The main table's checkpoint and test figures (every decoding), with this run's machine and commit."""
    record.update(machine=machine(), commit=git_commit(), load_before=load_before, checkpoint=str(path),
                  best_frames=meta.get("frames"), episodes=episodes)
    record.update({TEST_KEYS[d]: t for d, t in tests.items()})


def seed_item(p: argparse.ArgumentParser, flag: str, item: str, what: str, example: str) -> tuple[str, str]:
    """An ``S=VALUE`` argument of ``flag`` -> (S, VALUE); exits with status 2 naming it otherwise."""
    seed_text, sep, value = item.partition("=")
    if not sep or not seed_text.strip().isdigit() or not value:
        p.error(f"{flag} {item!r}: expected S={what}, e.g. {example}")
    return seed_text, value


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    src = p.add_mutually_exclusive_group()
    src.add_argument("--checkpoint", help="evaluate this checkpoint (a gridpath_best best.torchrl)")
    src.add_argument("--train", action="store_true", help="train the preset in this process first")
    p.add_argument("--train-overrides", nargs="*", default=[], help="key=value overrides of the preset (--train)")
    p.add_argument("--seeds", default="0", help="training seeds for --train, e.g. 0,1,2 (seed 0 is the main table's run)")
    p.add_argument("--seed-checkpoint", action="append", default=[], metavar="S=PATH",
                   help="evaluate training seed S's saved best.torchrl again into its row (every decoding); repeatable")
    p.add_argument("--seed-run", action="append", default=[], metavar="S=JOB_DIR",
                   help="training seed S trained by `mrt-train experiment=gridpath_best experiment.seed=S`: its "
                        "Hydra job folder (summary.json; GNU time -v in time.log for the command's wall-clock), "
                        "tested into a new row (every decoding); repeatable")
    p.add_argument("--validate", action="append", default=[], metavar="S=PATH",
                   help=f"training seed S's saved best.torchrl on the validation maps (seed {VALIDATION_SEED}), every "
                        "decoding, into its row; repeatable")
    p.add_argument("--validate-variant", action="append", default=[], metavar="S=PATH",
                   help=f"a run of {PRESET} with overrides (training seed S) on the validation maps, every decoding, "
                        "beside the preset's runs of the same seeds; repeatable")
    p.add_argument("--ensemble-run", action="append", default=[], metavar="S=JOB_DIR",
                   help=f"an `mrt-train experiment={ENSEMBLE_PRESET} experiment.seed=S` job folder: the ensemble on the "
                        f"test sets and the validation maps ({', '.join(ENSEMBLE_DECODINGS)}); repeatable")
    p.add_argument("--validate-ensemble", action="append", default=[], metavar="PATH,PATH[,...]",
                   help=f"the mean-Q ensemble of these {PRESET} runs (best.torchrl of different training seeds) on the "
                        "validation maps; repeatable")
    p.add_argument("--load-during", type=float, default=None,
                   help="--seed-run: the machine's mean load while it trained (recorded beside its wall-clock)")
    p.add_argument("--episodes", type=int, default=1000, help="held-out episodes per test set")
    p.add_argument("--no-ablation", action="store_true", help="train no ablation row (the table shows the saved rows)")
    p.add_argument("--ablation-frames", type=int, default=163_840, help="training frames of each ablation row")
    p.add_argument("--ablation-episodes", type=int, default=300, help="held-out episodes of each ablation row")
    p.add_argument("--ablation-rows", default="", help="train only these ablation rows, e.g. 0,3 (0 = the preset)")
    p.add_argument("--no-record", action="store_true", help="do not write the JSON, PNG or RESULTS.md")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    out = HERE / "results" / "planner.json"
    record: dict[str, Any] = json.loads(out.read_text()) if out.exists() else {}
    measuring = bool(args.train or args.checkpoint)
    try:
        seeds = [int(v) for v in args.seeds.split(",")]
    except ValueError:
        p.error(f"--seeds {args.seeds!r}: give comma-separated integers, e.g. 0,1,2")
    if any(not 0 <= v < 2**31 for v in seeds) or len(set(seeds)) != len(seeds):
        p.error(f"--seeds {args.seeds!r}: distinct seeds in [0, 2**31)")
    main_measured = False
    if measuring:  # the machine, commit and load of the test figures (an ablation row keeps its own commit)
        load_before = load_average()
        if args.checkpoint:
            seeds = [None]
        for seed in seeds:
            path = args.checkpoint
            if args.train:
                name = PRESET if seed == 0 else f"{PRESET}_s{seed}"
                _, training, path = train_preset([*args.train_overrides, f"experiment.seed={seed}"], name)
            cfg, policy, meta = load_policy(path)
            tests = {d: test_all_sets(policy, cfg, args.episodes, d) for d in DECODINGS}
            if args.train and not args.train_overrides and not args.no_record:
                row = save_seed_row(seed, training, tests, meta.get("frames"), git_commit(), str(path))
                print(f"seed {seed} -> {row}")
            if seed in (0, None):  # the main table: seed 0's run, or the checkpoint given
                if args.train:
                    record["training"] = training
                set_main_table(record, path, meta, tests, args.episodes, load_before)
                main_measured = True
    for item in args.seed_checkpoint:
        seed_text, path = seed_item(p, "--seed-checkpoint", item, "PATH", f"1=runs/checkpoints/{PRESET}_s1/best.torchrl")
        load_before = load_average()
        row, tests, meta = retest_seed_row(int(seed_text), path, args.episodes)
        print(f"seed {seed_text} -> {row}")
        if int(seed_text) == 0:  # seed 0's run is the main table's
            set_main_table(record, path, meta, tests, args.episodes, load_before)
            main_measured = True
    for item in args.seed_run:
        seed_text, job = seed_item(p, "--seed-run", item, "JOB_DIR", f"3=runs/{PRESET}_s3/20261221-233754_s3")
        training, path = job_training(Path(job))
        training.update(load_during=args.load_during, machine=machine())
        load_before = load_average()
        cfg, policy, meta = load_policy(path)
        if int(cfg.experiment.seed) != int(seed_text):
            p.error(f"--seed-run {item!r}: that job trained experiment.seed={cfg.experiment.seed}")
        tests = {d: test_all_sets(policy, cfg, args.episodes, d) for d in DECODINGS}
        if not args.no_record:
            print(f"seed {seed_text} -> {save_seed_row(int(seed_text), training, tests, meta.get('frames'), git_commit(), str(path))}")
        if int(seed_text) == 0:  # seed 0's job is the main table's, its evaluations the curve's
            record["training"] = training
            set_main_table(record, path, meta, tests, args.episodes, load_before)
            main_measured = True
    for item in args.ensemble_run:
        seed_text, job = seed_item(p, "--ensemble-run", item, "JOB_DIR", f"0=runs/{ENSEMBLE_PRESET}/20261224-103000_s0")
        print(f"ensemble seed {seed_text} -> {ensemble_run(int(seed_text), Path(job), args.episodes, args.load_during)}")
    for item in args.validate_ensemble:
        print(f"ensemble -> {validate_ensemble([v for v in item.split(',') if v], args.episodes)}")
    for item in args.validate:
        seed_text, path = seed_item(p, "--validate", item, "PATH", f"1=runs/checkpoints/{PRESET}_s1/best.torchrl")
        print(f"seed {seed_text} -> {validate_seed_row(int(seed_text), path, args.episodes)}")
    for item in args.validate_variant:
        seed_text, path = seed_item(p, "--validate-variant", item, "PATH", f"1=runs/checkpoints/{PRESET}/best.torchrl")
        print(f"seed {seed_text} -> {validate_variant(int(seed_text), path, args.episodes)}")
    if not args.no_ablation:
        rows = [int(v) for v in args.ablation_rows.split(",")] if args.ablation_rows else None
        run_ablation(args.ablation_frames, args.ablation_episodes, rows)
    record["ablation"] = ablation_rows()
    # the eval curve: the preset's training run, else the ablation's all-ingredients row (shorter budget)
    source, evaluations = "the training run", (record.get("training") or {}).get("evaluations")
    if not evaluations and ABLATION[0][0] in record["ablation"]:
        source, evaluations = "ablation row 0, shorter budget", record["ablation"][ABLATION[0][0]].get("evaluations")
    if evaluations and not args.no_record:
        png = plot_curve(evaluations, HERE / "results" / "planner_eval_curve.png",
                         f"{PRESET} ({source}): periodic held-out evaluation (seed 10000)")
        record["curve_png"] = f"{png.relative_to(HERE.parent)} ({source})"
    if len(seed_rows()) > 1 and not args.no_record:
        png = plot_seed_curves(seed_rows(), HERE / "results" / "planner_seeds_curve.png")
        record["seeds_curve_png"] = str(png.relative_to(HERE.parent))
    if main_measured:
        record["load_after"] = load_average()
    if args.no_record:
        return 0
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(record, indent=2))
    write_section("planner", section_lines(record))
    print(f"wrote {out} and the planner section of {HERE / 'RESULTS.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
