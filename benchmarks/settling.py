"""Settling on a stopped reference: what the mission's delivery asks of a point follower.

Run:  OMP_NUM_THREADS=1 .venv/bin/python benchmarks/settling.py                 # record
      OMP_NUM_THREADS=1 .venv/bin/python benchmarks/settling.py --candidate pointfollow=CKPT --seed 10000
      .venv/bin/python benchmarks/settling.py --tables                           # RESULTS.md from the JSON
      OMP_NUM_THREADS=1 .venv/bin/python benchmarks/settling.py --missions 0-49 [--mission-follower SPEC ...]
      options: --episodes 100 --seed 900000 --seconds 30 --tasks pointfollow,... --no-record

In the mission the formation phase ends when the leader stands at the delivery point and every
robot is within 10 mm of its slot (`TrackConfig.done_tolerance_mm`); a robot that stops short of
that, or circles its slot, holds the mission until its time limit. The tracking tasks never test
this: their episodes end the step the robots are within 10 mm of a stopped reference.

Here every episode starts on a stopped reference (`TrackConfig.settle_fraction=1`: the leader
stands on its goal, each robot uniformly within `settle_radius_mm` (40) of its reference, with a
uniform heading) and runs ``--seconds`` (30 s = 300 steps) whatever happens: no success ends it
(`hold_steps` beyond the run), and an abort does not stop the stepping. Per episode, the error
of the worst robot (its distance to its reference): at the last step, its mean and max over the
last 10 s; "settled" = within the 10 mm tolerance during the whole last 10 s. The same episodes
(seed ``--seed``, test 900000, never used in training or model selection; validation 10000) for
every controller of a task: Kanayama, HeadingPID (`mrt_envs.baselines`), the role's learned
policy (`benchmarks/trackers.py`'s: runs/best/<role>/best.torchrl, else the shipped bundle) and
any ``--candidate TASK=CHECKPOINT``.

Missions (``--missions A-B``): whole simulated missions (`mrt_envs.mission.run_mission`, seeds A to
B, the bundled planner with the A* fallback and the bundled path follower) with each point follower
in phase 4: Kanayama and the shipped bundles (undisturbed: `formation`, the mission's default, and
`point_follower`; with the disturbance: `point_follower_dist`), plus any ``--mission-follower SPEC``
(`checkpoint:PATH`, e.g. an earlier bundle); success, and the failures by phase.

Results: benchmarks/results/settling.json (candidates: results/settling_candidates/; missions:
results/settling_missions.json), the ``settling`` section of RESULTS.md, results/settling.png (the
median and 90th percentile of the error over time).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import HERE, git_commit, machine, write_section  # noqa: E402
from trackers import TEST_SEED, Controller, build_core, classical, load_learned, load_variant  # noqa: E402


ROOT = HERE.parent
RESULTS = HERE / "results" / "settling.json"
MISSIONS = HERE / "results" / "settling_missions.json"
CANDIDATES_DIR = HERE / "results" / "settling_candidates"
FIGURE = HERE / "results" / "settling.png"
# task -> (kind, disturbance, learned role)
TASKS: dict[str, tuple[str, bool, str]] = {
    "pointfollow": ("point", False, "point_follower"),
    "pointfollow_dist": ("point", True, "point_follower_dist"),
    "formation": ("formation", False, "formation"),
    "formation_dist": ("formation", True, "formation"),
}
LABELS = {"pointfollow": "PointFollow", "pointfollow_dist": "PointFollow + disturbance",
          "formation": "Formation (3 robots)", "formation_dist": "Formation + disturbance"}
TOLERANCE_MM = 10.0  # TrackConfig.done_tolerance_mm: the mission's "settled"
LAST_S = 10.0  # the window of the settled test [s]
NEVER = 10**9  # hold_steps beyond any run: no success ends an episode


def settle_core(kind: str, disturbance: bool, episodes: int, preview_steps: int = 0):
    """A core whose every episode starts on a stopped reference and never ends by success."""
    return build_core(kind, disturbance, episodes, None, preview_steps, settle_fraction=1.0, hold_steps=NEVER)


def settle_rollout(kind: str, disturbance: bool, controller: Controller, episodes: int, seed: int,
                   seconds: float = 30.0) -> dict[str, np.ndarray]:
    """``controller`` on ``episodes`` settle episodes seeded ``seed`` for ``seconds``.

    Returns the worst robot's error [T, B] (``trace``), and per episode ``final``, ``last_mean``,
    ``last_max`` (the last 10 s) [mm] and ``settled`` (within the tolerance all of the last 10 s)."""
    core = settle_core(kind, disturbance, episodes, getattr(controller, "preview_steps", 0))
    core.seed(seed)
    core.reset()
    if hasattr(controller, "reset"):
        controller.reset()
    steps = int(round(seconds / core.robot.dt_s))
    trace = []
    with torch.no_grad():
        for _ in range(steps):
            obs = core.observation()
            action = controller(obs).float().reshape(core.num_envs, core.n, 2)
            core.step(torch.maximum(torch.minimum(action, core.high), core.low))
            trace.append(core.errors().amax(dim=1))
    e = torch.stack(trace).numpy()
    last = e[-max(1, int(round(LAST_S / core.robot.dt_s))):]
    return {"trace": e, "final": e[-1], "last_mean": last.mean(0), "last_max": last.max(0),
            "settled": (last < TOLERANCE_MM).all(0)}


def summarize(r: dict[str, np.ndarray]) -> dict[str, Any]:
    from mrt_train.common import bootstrap_ci, wilson_interval

    n = len(r["final"])
    k = int(r["settled"].sum())
    return {"episodes": n, "settled": k / n, "settled_ci": [float(x) for x in wilson_interval(k, n)],
            "final_mean_mm": float(r["final"].mean()), "final_ci": [float(x) for x in bootstrap_ci(r["final"])],
            "final_median_mm": float(np.median(r["final"])), "last_mean_mm": float(r["last_mean"].mean()),
            "last_max_worst_mm": float(r["last_max"].max())}


def controllers(task: str, best_dir: Path, bundles: bool = True) -> tuple[dict[str, Controller], dict[str, Any]]:
    from mrt_envs.dynamics import RobotConfig

    kind, _, role = TASKS[task]
    ctrls: dict[str, Controller] = dict(classical(kind, RobotConfig()))
    info: dict[str, Any] = {}
    learned = load_learned(best_dir, role, bundles)
    if learned is not None:
        ctrls["learned"], info = learned
    return ctrls, info


def run(tasks: list[str], episodes: int, seed: int, seconds: float, best_dir: Path,
        bundles: bool = True) -> dict[str, Any]:
    out: dict[str, Any] = {"machine": machine(), "commit": git_commit(), "seed": seed, "episodes": episodes,
                           "seconds": seconds, "tasks": {}}
    for task in tasks:
        kind, dist, role = TASKS[task]
        ctrls, learned = controllers(task, best_dir, bundles)
        figures, traces = {}, {}
        for name, ctrl in ctrls.items():
            r = settle_rollout(kind, dist, ctrl, episodes, seed, seconds)
            figures[name] = summarize(r)
            traces[name] = r["trace"]
            f = figures[name]
            print(f"{task:17s} {name:10s} settled {f['settled']:.2f}, final {f['final_mean_mm']:.2f} mm "
                  f"(median {f['final_median_mm']:.2f}), worst of the last 10 s {f['last_max_worst_mm']:.1f} mm",
                  flush=True)
        out["tasks"][task] = {"role": role, "learned": learned, "controllers": figures,
                              "median_trace_mm": {k: np.median(v, axis=1).round(3).tolist() for k, v in traces.items()},
                              "p90_trace_mm": {k: np.percentile(v, 90, axis=1).round(3).tolist() for k, v in traces.items()}}
    return out


def score_candidate(task: str, checkpoint: Path, episodes: int, seed: int, seconds: float,
                    record: bool = True) -> dict[str, Any]:
    """A trainer checkpoint of the task's role on the settle episodes -> CANDIDATES_DIR (unless not ``record``)."""
    kind, dist, role = TASKS[task]
    follower, meta, base, overrides, tag = load_variant(f"settling.py: --candidate {task}={checkpoint}", kind, role,
                                                        checkpoint)
    label = " ".join([base, *overrides])
    f = summarize(settle_rollout(kind, dist, follower, episodes, seed, seconds))
    row = {"task": task, "checkpoint": str(checkpoint), "label": label, "best_at_frames": meta.get("frames"),
           "training_seed": int(meta["config"]["experiment"]["seed"]), "seed": seed, "episodes": episodes,
           "seconds": seconds, "commit": git_commit(), "figures": f}
    print(f"{task} {label} (training seed {row['training_seed']}): settled {f['settled']:.2f}, final "
          f"{f['final_mean_mm']:.2f} mm, worst of the last 10 s {f['last_max_worst_mm']:.1f} mm")
    if record:
        CANDIDATES_DIR.mkdir(parents=True, exist_ok=True)
        name = f"{task}_seed{seed}_{base}_s{row['training_seed']}_{tag}.json"
        (CANDIDATES_DIR / name).write_text(json.dumps(row, indent=2))
    return row


MISSION_FOLLOWERS = {False: ("kanayama", "bundled:formation", "bundled:point_follower"),
                     True: ("kanayama", "bundled:point_follower_dist")}


def run_missions(seeds: list[int], extra: list[str]) -> dict[str, Any]:
    """Each point follower (``MISSION_FOLLOWERS`` + ``extra``) in the missions of ``seeds``, with and
    without the disturbance."""
    from tqdm import tqdm

    from mrt_deploy.policies import make_policy
    from mrt_envs.mission import run_mission

    out: dict[str, Any] = {"machine": machine(), "commit": git_commit(), "seeds": [seeds[0], seeds[-1]], "rows": []}
    for dist in (False, True):
        planner = make_policy("planner", "bundled", planner_fallback="astar")
        path_follower = make_policy("path_follower", "bundled", disturbance=dist)
        for spec in (*MISSION_FOLLOWERS[dist], *extra):
            follower = make_policy("point_follower", spec, disturbance=dist)
            failures: dict[str, list[int]] = {}
            ok = 0
            for seed in tqdm(seeds, desc=f"{spec}{' + disturbance' if dist else ''}", unit="mission", leave=False):
                r = run_mission(seed, disturbance=dist, point_follower=follower, planner=planner,
                                path_follower=path_follower)
                ok += bool(r.success)
                if not r.success:
                    failures.setdefault(str(r.failure).split(":")[0], []).append(seed)
            row = {"follower": spec, "disturbance": dist, "missions": len(seeds), "succeeded": ok, "failures": failures}
            print(f"missions {'+ disturbance ' if dist else ''}{spec}: {ok}/{len(seeds)}; failures {failures}", flush=True)
            out["rows"].append(row)
    return out


def mission_lines(data: dict[str, Any]) -> list[str]:
    from mrt_train.common import wilson_interval

    a, b = data["seeds"]
    lines = [f"Whole missions (`benchmarks/settling.py --missions {a}-{b}`; commit {data['commit']}): mission seeds "
             f"{a}-{b}, the bundled planner (A* fallback) and path follower, the point follower of each row in "
             "phase 4; a `checkpoint:` row names its file, here the earlier bundles NAME@COMMIT.torchrl (`git show "
             "COMMIT:mrt_deploy/bundled/NAME.torchrl > NAME@COMMIT.torchrl`, then `--mission-follower "
             "checkpoint:NAME@COMMIT.torchrl`).", "",
             "| point follower | disturbance | missions succeeded [95 % CI] | failed seeds by phase |", "|---|---|---|---|"]
    for r in data["rows"]:
        lo, hi = wilson_interval(r["succeeded"], r["missions"])
        fails = "; ".join(f"{k}: {', '.join(map(str, v))}" for k, v in r["failures"].items()) or "-"
        spec = r["follower"]
        shown = f"checkpoint:{Path(spec.split(':', 1)[1]).name}" if spec.startswith("checkpoint:") else spec
        lines.append(f"| {shown} | {'yes' if r['disturbance'] else 'no'} | {r['succeeded']}/{r['missions']} "
                     f"[{lo:.2f}, {hi:.2f}] | {fails} |")
    return lines + [""]


def _row(name: str, f: dict[str, Any]) -> str:
    lo, hi = f["settled_ci"]
    flo, fhi = f["final_ci"]
    return (f"| {name} | {f['settled']:.2f} [{lo:.2f}, {hi:.2f}] | {f['final_mean_mm']:.2f} [{flo:.2f}, {fhi:.2f}] | "
            f"{f['final_median_mm']:.2f} | {f['last_mean_mm']:.2f} | {f['last_max_worst_mm']:.1f} |")


HEADER = ["| controller | settled (within 10 mm all of the last 10 s) [95 % CI] | error at 30 s [mm] [95 % CI] | "
          "median at 30 s [mm] | mean over the last 10 s [mm] | worst episode's max over the last 10 s [mm] |",
          "|---|---|---|---|---|---|"]


def tables(data: dict[str, Any]) -> list[str]:
    lines = ["## Settling on a stopped reference (the mission's delivery)", "",
             f"Machine: {data['machine']}; commit {data['commit']}. `OMP_NUM_THREADS=1 .venv/bin/python "
             f"benchmarks/settling.py` ({data['episodes']} episodes of seed {data['seed']} per task, "
             f"{data['seconds']:g} s each; the same episodes for every controller of a task). Every episode starts "
             "on a stopped reference, each robot uniformly within 40 mm of it with a uniform heading "
             "(`TrackConfig.settle_fraction=1`), and nothing ends it: the error is the worst robot's distance to "
             "its reference; settled = within the mission's 10 mm tolerance during all of the last 10 s. A "
             "differential-drive robot cannot move sideways, so a point beside it is reached only by turning and "
             "driving: Kanayama's law has no lateral feedback while the reference stands (v_r = 0), and "
             "`mrt_envs.baselines.Kanayama`'s seek turn acts above 5 mm only, so it stops about 5 mm short; "
             "HeadingPID turns to the point, then drives to it. The learned point followers are residuals on "
             "Kanayama: the last millimetres are theirs to learn (`TrackConfig.hold_steps`, `settle_fraction`).", ""]
    for task, t in data["tasks"].items():
        lines += [f"### {LABELS[task]}", ""]
        if t.get("learned"):
            lines.append(f"learned = `{t['learned'].get('checkpoint')}` ({t['learned'].get('config')}).")
            lines.append("")
        lines += HEADER + [_row(name, f) for name, f in t["controllers"].items()] + [""]
        rows = [json.loads(q.read_text()) for q in sorted(CANDIDATES_DIR.glob(f"{task}_seed*.json"))]
        if rows:
            lines += [f"Candidates (`--candidate {task}=CHECKPOINT`; each on its own seed's episodes, named):", "",
                      "| checkpoint | training seed | episodes' seed | " + HEADER[0].split("| ", 2)[2],
                      "|---|---|---|---|---|---|---|---|"]
            lines += [f"| {r['label']} | {r['training_seed']} | {r['seed']} " + _row("", r["figures"])[3:]
                      for r in rows]
            lines.append("")
    if MISSIONS.exists():
        lines += mission_lines(json.loads(MISSIONS.read_text()))
    lines.append(f"Figure: `benchmarks/results/{FIGURE.name}` (median and 90th percentile of the error over time).")
    return lines


def figure(data: dict[str, Any]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = list(data["tasks"])
    fig, axes = plt.subplots(1, len(tasks), figsize=(4.2 * len(tasks), 3.4), squeeze=False)
    for ax, task in zip(axes[0], tasks):
        t = data["tasks"][task]
        for name, med in t["median_trace_mm"].items():
            time_s = np.arange(1, len(med) + 1) * 0.1
            line, = ax.plot(time_s, med, label=f"{name} (median)")
            ax.plot(time_s, t["p90_trace_mm"][name], ls="--", color=line.get_color(), lw=0.8)
        ax.axhline(TOLERANCE_MM, color="k", lw=0.6, ls=":")
        ax.set_yscale("log")
        ax.set_title(LABELS[task], fontsize=9)
        ax.set_xlabel("time [s]")
    axes[0][0].set_ylabel("worst robot's distance to its reference [mm]")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    FIGURE.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(FIGURE, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", default=",".join(TASKS), help=f"comma-separated subset of {', '.join(TASKS)}")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=TEST_SEED)
    p.add_argument("--seconds", type=float, default=30.0, help="length of every episode [s] (> 10)")
    p.add_argument("--best-dir", default=str(ROOT / "runs" / "best"))
    p.add_argument("--no-bundles", action="store_true", help="a role with no runs/best checkpoint gets no learned row")
    p.add_argument("--no-record", action="store_true", help="print only: no JSON, PNG or RESULTS.md")
    p.add_argument("--tables", action="store_true", help="only rewrite RESULTS.md and the PNG from the saved JSON")
    p.add_argument("--candidate", action="append", default=[], metavar="TASK=CHECKPOINT",
                   help="score a trainer checkpoint of the task's role on --seed's episodes (recorded apart)")
    p.add_argument("--missions", metavar="A-B", help="run whole missions of seeds A to B with each point follower")
    p.add_argument("--mission-follower", action="append", default=[], metavar="SPEC",
                   help="another point follower for --missions (checkpoint:PATH or bundled:NAME)")
    a = p.parse_args(argv)
    tasks = [t for t in a.tasks.split(",") if t]
    unknown = sorted(set(tasks) - set(TASKS))
    if unknown:
        p.error(f"--tasks: unknown {unknown}; choose from {', '.join(TASKS)}")
    if a.episodes < 1:
        p.error("--episodes must be >= 1")
    if a.seconds <= LAST_S:
        p.error(f"--seconds must be above {LAST_S:g} (the settled test looks at the last {LAST_S:g} s)")
    torch.set_num_threads(1)
    if a.missions:
        lo, sep, hi = a.missions.partition("-")
        if not (sep and lo.isdigit() and hi.isdigit() and int(lo) <= int(hi)):
            p.error(f"--missions {a.missions!r}: give A-B with integers A <= B, e.g. 0-49")
        data = run_missions(list(range(int(lo), int(hi) + 1)), a.mission_follower)
        if not a.no_record:
            MISSIONS.parent.mkdir(parents=True, exist_ok=True)
            MISSIONS.write_text(json.dumps(data, indent=1))
            if RESULTS.exists():
                write_section("settling", tables(json.loads(RESULTS.read_text())))
        return 0
    if a.candidate:
        for spec in a.candidate:
            task, sep, path = spec.partition("=")
            if not sep or task not in TASKS:
                p.error(f"--candidate {spec!r}: use TASK=CHECKPOINT with TASK one of {', '.join(TASKS)}")
            score_candidate(task, Path(path), a.episodes, a.seed, a.seconds, record=not a.no_record)
        if not a.no_record and RESULTS.exists():
            write_section("settling", tables(json.loads(RESULTS.read_text())))
        return 0
    if a.tables:
        if not RESULTS.exists():
            p.error(f"--tables: no {RESULTS.relative_to(ROOT)} yet; run without --tables first")
        data = json.loads(RESULTS.read_text())
    else:
        data = run(tasks, a.episodes, a.seed, a.seconds, Path(a.best_dir), bundles=not a.no_bundles)
        if a.no_record:
            return 0
        RESULTS.parent.mkdir(parents=True, exist_ok=True)
        RESULTS.write_text(json.dumps(data, indent=1))
    write_section("settling", tables(data))
    figure(data)
    print(f"wrote {RESULTS.relative_to(ROOT)}, {FIGURE.relative_to(ROOT)} and RESULTS.md's settling section")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
