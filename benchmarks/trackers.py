"""Learned trackers and formation against the classical controllers on the same held-out episodes.

Run:  OMP_NUM_THREADS=1 .venv/bin/python benchmarks/trackers.py            # every task, record
      OMP_NUM_THREADS=1 .venv/bin/python benchmarks/trackers.py --tasks pointfollow --no-record
      OMP_NUM_THREADS=1 .venv/bin/python benchmarks/trackers.py --seed-checkpoint pointfollow:1=CKPT   # a training seed
      OMP_NUM_THREADS=1 .venv/bin/python benchmarks/trackers.py --variant formation=CKPT --seed 10000  # a variant
      .venv/bin/python benchmarks/trackers.py --tables        # only rewrite RESULTS.md from the saved results
      options: --episodes 100 --best-dir runs/best --seed 900000 --no-bundles

Five tasks: PathFollow, PathFollow with disturbance, PointFollow, PointFollow with disturbance
and the formation (3 robots, the triangle) with and without disturbance, each at its registered
time limit (400, 400, 600 steps). On each task every controller drives the same episodes: one
batched core of ``--episodes`` worlds seeded ``--seed``, the first episode of every world (same
maps, start poses, wheel gains / biases, camera noise and slip draws for every controller: the
disturbance draws do not depend on the actions).

Seeds: training uses ``experiment.seed`` (0) and its workers, model selection the periodic
evaluation at seed + 10_000, the runner's final evaluation seed + 20_000; the test episodes here
use 900_000, which no preset, tuning run or model selection touched.

Tracking error, measured against the reference itself:
  PathFollow   the cross-track distance to the reference path polyline (start, waypoints;
               `PathFollowCore.cross_track_errors`), not the distance to the next waypoint;
  PointFollow  the distance to the moving reference point (`TrackCore.errors`);
  formation    the RMS of the three line errors (`TrackCore.rms_line_errors`); per episode the
               RMS over its steps and lines, and the largest |line error|.
Per episode: mean and max of that error over the steps until the episode ends, success (the
env's own rule: goal reached / leader stopped with every robot within 10 mm, no abort) and the
time to goal (steps x 0.1 s, successful episodes). Figures: the mean over episodes with a 95 %
bootstrap interval (success: Wilson), and the worst episode.

Controllers: PurePursuit (PathFollow; plain, and with its final approach to the goal,
``final_approach_mm=30``), Kanayama (PointFollow, formation), HeadingPID (the leader's PID law,
every task) from `mrt_envs.baselines`, and the learned policy of each role under
``--best-dir`` (``<role>/best.torchrl``; a role with none there: its shipped bundle, unless
``--no-bundles``), loaded by `mrt_deploy.policies.load_trainer_checkpoint`, the same safe loader
and transforms as the mission. Training seeds (``--seed-checkpoint TASK:S=CHECKPOINT``): each
seed's own best model on the same test episodes, a table per task with the mean over seeds. A learned policy trained on a "basic"
observation gets those columns of the extended one. Variants (``--variant TASK=CHECKPOINT``): any
trainer checkpoint of the role, e.g. a preset's run with overrides, beside the classical
controllers on ``--seed``'s episodes (the validation seed 10000, where presets were chosen), a
table per task labelled with the overrides read from the checkpoint's own config.

Results: benchmarks/results/trackers.json, trackers_error_over_time.png, formation_errors.png
(thesis fig. 4.42: the three line errors of one episode) and the ``trackers`` section of
RESULTS.md. Timings of training are not measured here (see each runs/best/<role>/provenance.json).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import (HERE, PRESET_SECTIONS, git_commit, load_average, machine, matching_preset,  # noqa: E402
                     variant_label, write_section)

from mrt_envs.baselines import HeadingPID, Kanayama, PurePursuit  # noqa: E402
from mrt_envs.envs.factories import path_follow_core, point_follow_core  # noqa: E402
from mrt_envs.formation_v0 import build_formation_core  # noqa: E402

TEST_SEED = 900_000
ROOT = HERE.parent
# task -> (kind, disturbance, learned role, time limit [steps])
TASKS: dict[str, tuple[str, bool, str, int]] = {
    "pathfollow": ("path", False, "path_follower", 400),
    "pathfollow_dist": ("path", True, "path_follower_dist", 400),
    "pointfollow": ("point", False, "point_follower", 400),
    "pointfollow_dist": ("point", True, "point_follower_dist", 400),
    "formation": ("formation", False, "formation", 600),
    "formation_dist": ("formation", True, "formation", 600),
}
LABELS = {"pathfollow": "PathFollow", "pathfollow_dist": "PathFollow + disturbance", "pointfollow": "PointFollow",
          "pointfollow_dist": "PointFollow + disturbance", "formation": "Formation (3 robots)",
          "formation_dist": "Formation + disturbance"}
ERROR_NAME = {"path": "cross-track error", "point": "distance to the reference", "formation": "RMS line error"}
# issue 10: formation RMS line error targets [mm]
FORMATION_TARGET_MM = {"formation": 5.0, "formation_dist": 30.0}

Controller = Callable[[torch.Tensor], torch.Tensor]
# What would close a gap, where the learned policy misses the best classical controller or a target
# (an assessment written beside the measured figures, not a measurement)
CLOSE_THE_GAP: dict[str, str] = {
    "pointfollow": (
        "the table's policy is `pointfollow_best` with `env.reward_shift: -1`: the env's step reward "
        "1 - e / 10 mm is positive near the point, so the success that ends an episode (leader stopped, "
        "robot within 10 mm) forgoes reward to come, and the unshifted policy learned to hover 5-10 mm off "
        "the point while the leader slowed down (1.19 mm here, 7.07 mm at the last step of its "
        "model-selection evaluation); shifted, each step costs e / 10 mm and the ending is never a loss. "
        "One training seed (0, 570 CPU-s); seeds 1-3 of the unshifted preset scored 1.53-2.21 mm on their "
        "own evaluations."),
    "pointfollow_dist": (
        "the disturbance delays every command by one period (`DisturbanceConfig.delay_steps`); with no record "
        "of the command still in flight in the observation the task is not Markov for a memoryless policy, and "
        "no policy beat Kanayama: `pointfollow_best_dist` (DDPG) 13.97 mm here at ccf7d56, 11.3 mm on model "
        "selection with `env.reward_shift=-1`; the residual on Kanayama got worse than Kanayama as it learned "
        "(3.57 mm at zero correction, then 4.15-4.40 mm). The env's `last_command` observation (the (v, w) "
        "sent on the previous step) is what the presets use now: on model selection 3.43 mm for the residual "
        "(Kanayama 3.57) and 4.17 mm for `pointfollow_best_dist`. Where it still misses: more than 10 "
        "minutes, a filter of the camera noise (a frame stack or a recurrent policy)."),
    "formation": (
        "the learned policy is a residual with a preview and smoothed actions (`formation_residual_smooth`: "
        "IPPO's correction, up to the whole action box, on top of Kanayama, each robot seeing where its "
        "reference will be over the next 4 steps, CAPS's temporal smoothness term on the actor; 570 CPU-s). "
        "Most of the classical controllers' error is the lag behind the offset references in the leader's "
        "turns (benchmarks/results/formation_errors.png); the preview removes most of it (validation "
        "episodes: 4.52 mm against 7.74 without it, the variants table). Where it misses: the seed (the seeds "
        "table), then a longer budget, the neighbours in the observation with a centralised critic (MAPPO)."),
    "formation_dist": (
        "Kanayama has the lowest mean error but does not finish every episode (its success column), so it is "
        "not the best classical controller by this table's rule; the residual policy is behind it on the "
        "per-episode maximum; the 30 mm RMS target is met."),
}


def build_core(kind: str, disturbance: bool, episodes: int, max_steps: int | None, preview_steps: int = 0,
               **settings: Any):
    """The task's core with the "extended" observation; ``preview_steps`` for a follower trained with
    it (the episodes do not change: the preview draws no random numbers); ``settings``: more env
    keywords (the point tasks' `TrackConfig` fields, e.g. benchmarks/settling.py's)."""
    if kind == "path":
        return path_follow_core(episodes, obs_mode="extended", disturbance=disturbance, max_steps=max_steps, **settings)
    if kind == "point":
        return point_follow_core(episodes, obs_mode="extended", disturbance=disturbance, max_steps=max_steps,
                                 preview_steps=preview_steps, **settings)
    kwargs = {"obs_mode": "extended", "disturbance": disturbance, "preview_steps": preview_steps, **settings}
    return build_formation_core(episodes, 3, None, None, max_steps, "cpu", kwargs)[0]


def classical(kind: str, robot) -> dict[str, Controller]:
    if kind == "path":
        # the plain rule first (thesis_tracking.py's baseline), then with the final approach within
        # 30 mm of the goal (radius and share chosen on the validation episodes, seed 10000)
        return {"PurePursuit": PurePursuit(robot=robot), "HeadingPID": HeadingPID(robot=robot, task="path"),
                "PurePursuit + final approach": PurePursuit(robot=robot, final_approach_mm=30.0, final_speed_share=0.3)}
    return {"Kanayama": Kanayama(robot=robot), "HeadingPID": HeadingPID(robot=robot, task="point")}


def load_learned(best_dir: Path, role: str, bundles: bool = True) -> tuple[Controller, dict[str, Any]] | None:
    """The role's learned policy: ``best_dir/<role>/best.torchrl`` where there is one (a local
    training or --install), else (``bundles``) the policy shipped in mrt_deploy/bundled/ (a fresh
    clone: the table of RESULTS.md again), else None."""
    from mrt_deploy import bundled
    from mrt_deploy.policies import load_trainer_checkpoint

    path = best_dir / role / "best.torchrl"
    prov_path = best_dir / role / "provenance.json"
    if not path.exists():
        if not (bundles and bundled.is_bundled(role)):
            return None
        path, prov_path = bundled.policy_path(role), bundled.provenance_path(role)
    deploy_role = "path_follower" if role.startswith("path") else "point_follower"
    follower = load_trainer_checkpoint(deploy_role, path)
    prov = json.loads(prov_path.read_text()) if prov_path.exists() else {}
    if "retrain_overrides" in prov:  # a bundle's provenance: its trainer's record (the preset), else the run's name
        trainer = prov.get("training") or {}
        prov = {"config": trainer.get("config") or prov["config"]["experiment"]["name"],
                "overrides": trainer.get("overrides") or prov["retrain_overrides"] or []}
    return follower, {"checkpoint": str(path.relative_to(ROOT) if path.is_relative_to(ROOT) else path),
                      "config": prov.get("config"), "overrides": prov.get("overrides")}


def rollout(core, controller: Controller, kind: str, max_steps: int) -> dict[str, np.ndarray]:
    """The first episode of every world of a freshly seeded core under ``controller``.

    Returns per-world arrays: err_mean, err_max, success, steps (episode length), time_to_goal_s
    (NaN unless successful), return (the env's reward summed over the episode and the robots),
    the per-step error trace [T, B] (NaN once a world's episode ended),
    and for the formation the line errors of world 0 [T, 3] and the mean point error.
    """
    b = core.num_envs
    if hasattr(controller, "reset"):
        controller.reset()
    done = torch.zeros(b, dtype=torch.bool)
    success = torch.zeros(b, dtype=torch.bool)
    steps = torch.zeros(b)
    err_sum = torch.zeros(b)  # sum of the error (path, point) or of the squared RMS line error (formation)
    err_max = torch.zeros(b)
    point_sum = torch.zeros(b)
    ret = torch.zeros(b)  # episode return (the formation: the team's, summed over robots)
    dv_sum, dw_sum = torch.zeros(b), torch.zeros(b)  # |change of the command| per step, mean over robots
    previous = None
    trace, lines0 = [], []
    low, high = core.low, core.high
    with torch.no_grad():
        for _ in range(max_steps):
            obs = core.observation()
            action = controller(obs).float()
            action = torch.maximum(torch.minimum(action.reshape(*obs.shape[:-1], 2), high), low)
            reward, term, trunc, succ = core.step(action)
            live = ~done
            change = (action - (previous if previous is not None else torch.zeros_like(action))).abs().reshape(b, -1, 2)
            previous = action
            dv_sum += torch.where(live, change[..., 0].mean(-1), 0.0)
            dw_sum += torch.where(live, change[..., 1].mean(-1), 0.0)
            ret += torch.where(live, reward.reshape(b, -1).sum(-1), 0.0)
            if kind == "path":
                err = core.cross_track_errors()
                peak = err
            elif kind == "point":
                err = core.errors()[:, 0]
                peak = err
            else:
                le = core.line_errors()
                err = le.square().mean(-1)  # squared RMS of this step
                peak = le.abs().amax(-1)
                point_sum += torch.where(live, core.errors().mean(-1), 0.0)
                lines0.append(le[0].clone() if bool(live[0]) else torch.full_like(le[0], float("nan")))
            err_sum += torch.where(live, err, 0.0)
            err_max = torch.where(live, torch.maximum(err_max, peak), err_max)
            steps += live.float()
            trace.append(torch.where(live, err.sqrt() if kind == "formation" else err, float("nan")))
            success |= succ & live
            done |= term | trunc
            if bool(done.all()):
                break
    n = steps.clamp_min(1)
    mean = err_sum / n
    if kind == "formation":
        mean = mean.sqrt()  # RMS over the episode's steps and lines
    dt = core.robot.dt_s
    out = {"err_mean": mean.numpy(), "err_max": err_max.numpy(), "success": success.numpy(), "steps": steps.numpy(),
           "time_to_goal_s": torch.where(success, steps * dt, float("nan")).numpy(),
           "trace": torch.stack(trace).numpy(), "return": ret.numpy(),
           "dv_mean": (dv_sum / n).numpy(), "dw_mean": (dw_sum / n).numpy()}
    if kind == "formation":
        out["lines0"] = torch.stack(lines0).numpy()
        out["point_err_mean"] = (point_sum / n).numpy()
    return out


def rollout_on(task: str, controller: Controller, episodes: int, seed: int) -> dict[str, np.ndarray]:
    """``rollout`` of ``controller`` on the task's ``episodes`` worlds seeded ``seed`` (a core built
    for the controller's preview), the episodes every controller of the task shares."""
    kind, dist, _, max_steps = TASKS[task]
    core = build_core(kind, dist, episodes, max_steps, getattr(controller, "preview_steps", 0))
    core.seed(seed)
    core.reset()
    return rollout(core, controller, kind, max_steps)


def _boot(values: np.ndarray) -> list[float]:
    from mrt_train.common import bootstrap_ci

    v = values[np.isfinite(values)]
    return [float(x) for x in bootstrap_ci(v)] if len(v) else [float("nan"), float("nan")]


def summarize(r: dict[str, np.ndarray]) -> dict[str, Any]:
    from mrt_train.common import wilson_interval

    n = len(r["success"])
    s = int(r["success"].sum())
    ttg = r["time_to_goal_s"]
    f = {
        "episodes": n,
        "err_mean_mm": float(np.mean(r["err_mean"])), "err_mean_ci": _boot(r["err_mean"]),
        "err_max_mean_mm": float(np.mean(r["err_max"])), "err_max_ci": _boot(r["err_max"]),
        "err_max_worst_mm": float(np.max(r["err_max"])),
        "success_rate": s / n, "success_ci": [float(x) for x in wilson_interval(s, n)],
        "time_to_goal_s": float(np.nanmean(ttg)) if s else float("nan"), "time_to_goal_ci": _boot(ttg),
        "length_mean": float(np.mean(r["steps"])),
        "reward_mean": float(np.mean(r["return"])), "reward_max": float(np.max(r["return"])),
        "reward_min": float(np.min(r["return"])),
        "err_mean_max_mm": float(np.max(r["err_mean"])), "err_mean_min_mm": float(np.min(r["err_mean"])),
    }
    if "dv_mean" in r:  # how much the command changes from one step to the next (chatter)
        f["command_dv_mm_s"], f["command_dw_rad_s"] = float(np.mean(r["dv_mean"])), float(np.mean(r["dw_mean"]))
    if "point_err_mean" in r:
        f["point_err_mean_mm"] = float(np.mean(r["point_err_mean"]))
    return f


def paired_time(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> dict[str, Any]:
    """Time to goal on the episodes both controllers completed (a fair comparison of speed)."""
    both = a["success"] & b["success"]
    if not both.any():
        return {"episodes": 0}
    d = a["time_to_goal_s"][both] - b["time_to_goal_s"][both]
    return {"episodes": int(both.sum()), "mean_diff_s": float(d.mean()), "ci": _boot(d)}


def run_task(task: str, episodes: int, seed: int, best_dir: Path,
             bundles: bool = True) -> tuple[dict[str, Any], dict[str, Any]]:
    kind, dist, role, max_steps = TASKS[task]
    probe = build_core(kind, dist, 1, max_steps)
    controllers: dict[str, Controller] = classical(kind, probe.robot)
    learned = load_learned(best_dir, role, bundles)
    info: dict[str, Any] = {"kind": kind, "disturbance": dist, "max_steps": max_steps, "seed": seed,
                            "error": ERROR_NAME[kind], "role": role}
    if learned is not None:
        controllers["learned"], info["learned"] = learned
    raw, figures = {}, {}
    for name, ctrl in controllers.items():
        t0 = time.process_time()
        raw[name] = rollout_on(task, ctrl, episodes, seed)
        figures[name] = {**summarize(raw[name]), "cpu_s": round(time.process_time() - t0, 2)}
        f = figures[name]
        print(f"{task:18s} {name:12s} err {f['err_mean_mm']:7.2f} mm (max {f['err_max_mean_mm']:6.1f}, worst "
              f"{f['err_max_worst_mm']:6.1f}) success {f['success_rate']:.2f} time {f['time_to_goal_s']:.1f} s", flush=True)
    names = [n for n in controllers if n != "learned"]
    best = min(names, key=lambda n: (-figures[n]["success_rate"], figures[n]["err_mean_mm"]))
    info["best_classical"] = best
    if "learned" in figures:
        info["learned_vs_best_time"] = paired_time(raw["learned"], raw[best])
    info["controllers"] = figures
    return info, raw


SEEDS_DIR = HERE / "results" / "tracker_seeds"  # one JSON per (task, preset, training seed)


def checkpoint_preset(config: dict[str, Any], role_preset: str) -> str | None:
    """The preset a checkpoint's run config was trained from: the first preset (``role_preset``,
    the run's experiment.name, then the others) whose env and algorithm sections the run's equal
    (``matching_preset``); else its experiment.name where that is a preset (a run of a preset
    whose settings changed since); else None."""
    from mrt_train.config import available_presets

    name = config["experiment"]["name"]
    found = matching_preset(config, [role_preset, name])
    return found or (name if name in available_presets() else None)


def test_seed(task: str, seed: int, checkpoint: Path, episodes: int, test_seed: int, record: bool = True) -> dict[str, Any]:
    """A training seed's best.torchrl (``mrt-train experiment=<the role's preset> experiment.seed=S``,
    its own model selection) on the task's held-out episodes, as the table's learned row is
    scored -> SEEDS_DIR/<task>_<preset>_seed<S>.json (unless not ``record``)."""
    from mrt_deploy.policies import load_trainer_checkpoint
    from mrt_train.checkpointing import read_metadata

    kind, _, role, _ = TASKS[task]
    if not checkpoint.is_file():
        raise SystemExit(f"trackers.py: --seed-checkpoint {task}:{seed}={checkpoint}: no such checkpoint file")
    meta = read_metadata(checkpoint)
    exp = meta["config"]["experiment"]
    if int(exp["seed"]) != seed:
        raise SystemExit(f"trackers.py: --seed-checkpoint {task}:{seed}={checkpoint}: trained with "
                         f"experiment.seed={exp['seed']}, not {seed}")
    config = checkpoint_preset(meta["config"], PRESETS[role])
    if config is None:
        raise SystemExit(f"trackers.py: --seed-checkpoint {task}:{seed}={checkpoint}: trained as "
                         f"{exp['name']!r}, which is no preset, and its env / algorithm settings are no preset's "
                         f"(the role's is {PRESETS[role]!r}): train it with mrt-train experiment=PRESET")
    follower = load_trainer_checkpoint("path_follower" if kind == "path" else "point_follower", checkpoint)
    row = {"task": task, "seed": seed, "checkpoint": str(checkpoint), "config": config,
           "best_at_frames": meta.get("frames"), "commit": git_commit(), "test_seed": test_seed,
           **summarize(rollout_on(task, follower, episodes, test_seed))}
    print(f"{task} seed {seed}: err {row['err_mean_mm']:.2f} mm (max {row['err_max_mean_mm']:.1f}) "
          f"success {row['success_rate']:.2f}", flush=True)
    if record:
        SEEDS_DIR.mkdir(parents=True, exist_ok=True)
        (SEEDS_DIR / f"{task}_{config}_seed{seed}.json").write_text(json.dumps(row, indent=2))
    return row


VARIANTS_DIR = HERE / "results" / "tracker_variants"  # one JSON per (task, episodes' seed, variant)


# what makes a run a variant of its preset: its settings, and its budget (a run of the preset at twice
# its CPU-seconds is not the preset's run: its row and file must not stand for the preset's own)
VARIANT_SECTIONS = (*PRESET_SECTIONS, "collector")


def load_variant(flag: str, kind: str, role: str, checkpoint: Path) -> tuple[Controller, dict[str, Any], str, list[str], str]:
    """A trainer checkpoint of ``role`` as a follower, read through the deploy loader: (follower, its
    metadata, its preset and overrides (``variant_label``), a file tag for them); a missing or
    unservable file exits with one line that starts with ``flag``."""
    from mrt_deploy.policies import PolicyLoadError, load_trainer_checkpoint
    from mrt_train.checkpointing import read_metadata

    if not checkpoint.is_file():
        raise SystemExit(f"{flag}: no such checkpoint file")
    try:
        follower = load_trainer_checkpoint("path_follower" if kind == "path" else "point_follower", checkpoint)
    except PolicyLoadError as err:  # another role's checkpoint, a corrupt file: one line, no traceback
        raise SystemExit(f"{flag}: {err}") from err
    meta = read_metadata(checkpoint)
    base, overrides = variant_label(meta["config"], PRESETS[role], VARIANT_SECTIONS)
    tag = hashlib.sha1(" ".join(overrides).encode()).hexdigest()[:8] if overrides else "preset"
    return follower, meta, base, overrides, tag


def score_variant(task: str, checkpoint: Path, episodes: int, seed: int, record: bool = True) -> dict[str, Any]:
    """Any trainer checkpoint of the task's role (a preset's run or a run with overrides: the
    variants a preset was chosen among) and the classical controllers on the same ``episodes``
    episodes of ``seed`` -> VARIANTS_DIR/<task>_seed<seed>_<preset>[_<overrides>].json (unless not
    ``record``). Meant for the validation episodes (seed 10000), where the choices were made. A file
    that holds another checkpoint's scores (another run of the same settings and training seed,
    told apart by the file's SHA-256) is never overwritten: SystemExit before any rollout."""
    kind, dist, role, max_steps = TASKS[task]
    flag = f"trackers.py: --variant {task}={checkpoint}"
    follower, meta, base, overrides, tag = load_variant(flag, kind, role, checkpoint)
    digest = hashlib.sha256(checkpoint.read_bytes()).hexdigest()
    out = VARIANTS_DIR / f"{task}_seed{seed}_{base}_s{int(meta['config']['experiment']['seed'])}_{tag}.json"
    if record and out.exists():  # another run of the same settings and seed: never overwrite its scores
        old = json.loads(out.read_text())
        same = (old.get("checkpoint_sha256") == digest if "checkpoint_sha256" in old
                else (old.get("checkpoint"), old.get("best_at_frames")) == (str(checkpoint), meta.get("frames")))
        if not same:
            raise SystemExit(f"{flag}: {out} holds the scores of another checkpoint of "
                             f"these settings and training seed ({old.get('checkpoint')}); score this one with "
                             "--no-record, or move that file away first")
    probe = build_core(kind, dist, 1, max_steps)
    figures = {name: summarize(rollout_on(task, ctrl, episodes, seed))
               for name, ctrl in {**classical(kind, probe.robot), "learned": follower}.items()}
    f = figures["learned"]
    row = {"task": task, "preset": base, "overrides": overrides, "training_seed": int(meta["config"]["experiment"]["seed"]),
           "checkpoint": str(checkpoint), "checkpoint_sha256": digest, "best_at_frames": meta.get("frames"),
           "commit": git_commit(),
           "test_seed": seed, "episodes": episodes, "learned": f,
           "classical": {k: v for k, v in figures.items() if k != "learned"}}
    print(f"{task} {base} {' '.join(overrides) or '(the preset)'}: err {f['err_mean_mm']:.2f} mm "
          f"(max {f['err_max_mean_mm']:.1f}) success {f['success_rate']:.2f}, command change a step {_change(f)} "
          f"(best at {meta.get('frames')} frames)", flush=True)
    if record:
        VARIANTS_DIR.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(row, indent=2))
    return row


def _change(f: dict[str, Any]) -> str:
    """The mean |change of the command| a step, "dv / dw", or "-" for figures saved before it was measured."""
    return f"{f['command_dv_mm_s']:.1f} / {f['command_dw_rad_s']:.3f}" if "command_dv_mm_s" in f else "-"


def variant_lines(task: str) -> list[str]:
    """The task's scored variants (VARIANTS_DIR), one table per set of episodes: the classical
    controllers, then each variant by mean error."""
    rows = [json.loads(q.read_text()) for q in sorted(VARIANTS_DIR.glob(f"{task}_seed*.json"))]
    rows = [r for r in rows if r.get("task") == task]
    lines: list[str] = []
    for seed, episodes in sorted({(r["test_seed"], r["episodes"]) for r in rows}):
        group = sorted((r for r in rows if (r["test_seed"], r["episodes"]) == (seed, episodes)),
                       key=lambda r: r["learned"]["err_mean_mm"])
        where = ("the test episodes above" if seed == TEST_SEED
                 else f"{episodes} validation episodes (seed {seed}; not the test episodes above)")
        lines += ["", f"Variants on {where}, each "
                      f"scored by `benchmarks/trackers.py --variant {task}=CHECKPOINT --seed {seed}` beside the "
                      "classical controllers on the same episodes (`results/tracker_variants/`):", "",
                  "| controller | training seed | mean error [mm] [95 % CI] | max error per episode [mm] | success | "
                  "command change per step, \\|dv\\| [mm/s] / \\|dw\\| [rad/s] | scored at commit |",
                  "|---|---:|---:|---:|---:|---:|---|"]

        for name, f in group[-1]["classical"].items():
            lines.append(f"| {name} | | {_ci(f, 'err_mean_mm', 'err_mean_ci')} | {f['err_max_mean_mm']:.1f} | "
                         f"{100 * f['success_rate']:.0f} % | {_change(f)} | |")

        def what(r: dict[str, Any]) -> str:
            return f"`{r['preset']}`" + (" with " + ", ".join(f"`{o}`" for o in r["overrides"]) if r["overrides"] else "")

        for r in group:
            f = r["learned"]
            lines.append(f"| {what(r)} | {r['training_seed']} | {_ci(f, 'err_mean_mm', 'err_mean_ci')} | {f['err_max_mean_mm']:.1f} | "
                         f"{100 * f['success_rate']:.0f} % | {_change(f)} | {r['commit']} |")
        lines += variant_means(group, what, _change)
    return lines


def variant_means(group: list[dict[str, Any]], what: Callable[[dict[str, Any]], str],
                  change: Callable[[dict[str, Any]], str]) -> list[str]:
    """One row per variant scored with more than one training seed: the mean over its seeds of
    each column (no interval: 2-3 seeds; the seeds' own rows are above)."""
    by: dict[str, list[dict[str, Any]]] = {}
    for r in group:
        by.setdefault(what(r), []).append(r)
    out = []
    for name, rs in by.items():
        if len({r["training_seed"] for r in rs}) < 2:
            continue
        mean = {k: float(np.mean([r["learned"][k] for r in rs])) for k in rs[0]["learned"]
                if all(isinstance(r["learned"].get(k), (int, float)) for r in rs)}
        seeds = ", ".join(str(r["training_seed"]) for r in sorted(rs, key=lambda r: r["training_seed"]))
        out.append(f"| {name}, mean of seeds {seeds} | | {mean['err_mean_mm']:.2f} | {mean['err_max_mean_mm']:.1f} | "
                   f"{100 * mean['success_rate']:.0f} % | {change(mean)} | |")
    return out


# what a reader needs beside a task's seeds table (measured; see the closing notes of issue 10)
SEED_NOTES: dict[str, str] = {
    "pointfollow_dist": (
        "The role's preset is `pointfollow_residual_dist_smooth_settle`: `pointfollow_residual_dist_smooth` "
        "(below) trained with `env.kwargs.hold_steps=100` and `env.kwargs.settle_fraction=0.25` (as the "
        "undisturbed point follower's, whose note says why): `pointfollow_residual_dist_smooth`'s bundle settled "
        "within 10 mm in 8 of 100 test episodes on a stopped reference, Kanayama in 91 (benchmarks/RESULTS.md, "
        "\"Settling\"). The settle preset's seeds 0 / 1 / 2 on the validation episodes: 3.44 / 3.74 / 3.65 mm "
        "(mean 3.61, against `pointfollow_residual_dist_smooth`'s 3.03 / 3.05 / 3.11 and Kanayama's 3.88), "
        "settled in 83 / 93 / 88 of 100 validation settle episodes; with `settle_fraction=0.1` (seed 0) "
        "3.38 mm but 47 settled; with `hold_steps=30` (seeds 0-2) 3.55 / 3.35 / 3.83 mm, settled 78 / 89 / 33: "
        "no better tracking, worse settling. Half a millimetre of tracking for a follower that settles about as often as "
        "Kanayama: taken, since the delivery waits for every robot. No seed settled in >= 95 % of the "
        "validation settle episodes, so the bundle is the one that settled most, seed 1. "
        "`pointfollow_residual_dist_smooth`: `pointfollow_residual_dist` (DDPG's correction "
        "on top of Kanayama, the last command in the observation) plus CAPS's temporal smoothness term on the "
        "actor (`loss.smooth_temporal=0.1`, `mrt_train/smoothness.py`; Mysore et al. 2021, arXiv:2012.06644), "
        "chosen on the validation episodes (the variants table below): seeds 0-2 3.03 / 3.05 / 3.11 mm and "
        "12.7 mm/s of command change a step, against the earlier preset's seed 0 3.47 mm and 28.4 mm/s; 0.3 is "
        "smoother still (7.5 mm/s) at the earlier preset's error. The earlier preset's commands changed 5x as "
        "much a step as Kanayama's; on these test episodes the new seeds are both more accurate (3.10 mm, mean "
        "of seeds 0-2, against 3.45) and smoother. Its three runs were trained as `experiment="
        "pointfollow_residual_dist +loss.smooth_temporal=0.1` (the same settings; the provenance says so)."),
    "pathfollow_dist": (
        "The learned path follower changes its command about twice as much a step as pure pursuit (the main "
        "table's last column). CAPS's smoothness terms on PPO's actor (`mrt_train/smoothness.py`; the variants "
        "table below; 570 CPU-s each, `collector.max_cpu_seconds=570`, for every run there but the preset's "
        "seed 0, the bundle, trained with its 570 wall-s alone on the machine): the temporal term at 0.1 barely "
        "changes it (seed 0: 2.59 mm, 9.9 mm/s against the preset's 2.71, 10.1), at 0.5 it costs accuracy "
        "(3.15 mm, 8.3 mm/s); the temporal term at 0.1 with the "
        "spatial term at 0.5 (sigma 0.02, the camera's pose noise in the scaled observation) over seeds 0-2: "
        "2.52 mm, 7.9 mm/s / 0.374 rad/s against the preset's 2.46 mm, 9.6 / 0.423: a sixth less command "
        "change for 0.06 mm, within the seeds' spread. Not a clear gain, so the role keeps its preset; most "
        "of the command change answers the disturbance itself (pure pursuit's own is 4.8 mm/s here, against "
        "3.0 undisturbed). The plain pure pursuit's 15 unfinished episodes all ran out of time 2.4-12.5 mm from "
        "the goal (as measured), turning in place at the bound in 84 % of their last 100 steps: a few mm off, the goal's bearing swings round with the "
        "slip and the camera's noise, so the stop-and-turn rule never lets the robot into PathFollow's 2 mm "
        "tolerance. `PurePursuit(final_approach_mm=30)` drops the turn in place within 30 mm of the goal "
        "(forward or backing up, turning the robot's axis onto the goal; radius 30 mm and share 0.3 of the "
        "distance a period chosen on the validation episodes, seed 10000, from 20 / 30 / 50 mm and 0.2 / 0.3 / "
        "0.5: 100 % there for each, 2.82-2.98 mm) and finishes every episode: the stronger baseline, which the "
        "learned follower still beats on every column, its mean error by 0.3 mm with overlapping intervals. "
        "The thesis tables (`benchmarks/thesis_tracking.py`) keep the plain rule."),
    "pathfollow": (
        "Both seeds with the preset's `env.reward_shift: -1`. Before it, seed 1 tracked the path (1.56 mm) but "
        "stopped 94 mm before the goal, on its last waypoint, in every test episode (success 0; none of its "
        "periodic evaluations succeeded, and model selection took the highest return, 87.5): standing still "
        "cost nothing. Shifted, seed 1 succeeded from 82k frames on, and seed 0's model-selection error went "
        "from 1.12 to 0.86 mm. The learned follower changes its command about twice as much a step as pure "
        "pursuit; CAPS's smoothness terms on PPO's actor (the variants table below; seed 0, 570 CPU-s, "
        "`collector.max_cpu_seconds=570`): the temporal term at 0.1 1.06 mm, 5.1 mm/s / 0.223 rad/s, with the "
        "spatial term at 0.5 (sigma 0.02) 1.01 mm, 7.0 / 0.204, against the preset's (the bundle) 0.93 mm, "
        "6.9 / 0.280: smoother turns for a tenth of a millimetre; the role keeps its preset."),
    "pointfollow": (
        "The role's preset is `pointfollow_residual_settle`: `pointfollow_residual` (DDPG's correction on top "
        "of Kanayama, at most 0.25 of the action box; 570 CPU-s each) trained with `env.kwargs.hold_steps=100` "
        "and `env.kwargs.settle_fraction=0.25` (success only after the leader has stood 10 s; a quarter of the "
        "episodes start on a stopped reference, the robot within 40 mm with any heading; "
        "`mrt_envs.core.drive.TrackConfig`). Why: on a stopped reference every earlier learned point follower "
        "stopped short of it or circled it (benchmarks/RESULTS.md, \"Settling\": `pointfollow_residual`'s "
        "bundle settled within 10 mm in 40 of 100 test episodes, Kanayama in all): the thesis task's episodes "
        "end the step the robot is within 10 mm of the stopped point, so no policy ever learned the last 10 mm, "
        "nor a stop with the reference beside it. That was `pointfollow_residual_smooth`'s mission failure "
        "(mission seed 0, `mrt demo --seed 0 --point-follower checkpoint:PATH`: one robot stood 11 mm beside its "
        "stopped slot, crept away to 25 mm, came back, and again, until the 200 s limit). The settle preset's "
        "seeds 0 / 1 / 2 on the validation episodes (seed 10000): 0.51 / 0.41 / 0.38 mm against "
        "`pointfollow_residual`'s 0.29 / 0.27 / 0.31 (Kanayama 1.02), and settled in 92 / 100 / 100 of 100 "
        "validation settle episodes: a tenth to a fifth of a millimetre of tracking for a robot that settles. "
        "The bundle is seed 1, the lowest-numbered seed that settled in >= 95 % of the validation settle "
        "episodes. `pointfollow_residual_smooth` (CAPS's temporal term, `loss.smooth_temporal=0.1`: as "
        "accurate as `pointfollow_residual`, a third of its turning change a step; the variants table below) "
        "was trained before the settle episodes existed and settles no better (37 of 100)."),
    "formation": (
        "The role's preset is `formation_residual_smooth_settle`: `formation_residual_smooth` (below) trained "
        "with `env.kwargs.hold_steps=100` and `env.kwargs.settle_fraction=0.25` (success only after the leader "
        "has stood 10 s; a quarter of the episodes start on a stopped leader, each robot within 40 mm of its slot "
        "with any heading): `formation_residual_smooth`'s bundle, the mission's default point follower, "
        "settled within 10 mm in 20 of 100 test episodes on a stopped leader (benchmarks/RESULTS.md, "
        "\"Settling\"). The settle preset's seeds 0 / 1 / 2 on the validation episodes: 4.61 / 4.53 / 4.70 mm "
        "RMS (`formation_residual_smooth`'s 4.61 / 4.89 / 4.67), each settled in all 100 validation settle "
        "episodes: no cost. The bundle is its seed 0. `formation_residual_smooth`: `formation_residual_preview` (IPPO's correction on "
        "top of Kanayama over the whole action box, each robot seeing where its reference will be after each of "
        "the next 4 steps: env `preview_steps`; the virtual leader is the mission's own PID, so its coming "
        "motion is known; without it the observation's reference motion is the leader's last twist, one step "
        "late at the start of every turn, where the line errors peak) plus CAPS's temporal smoothness term on "
        "the actor (`loss.smooth_temporal=0.1`, `mrt_train/smoothness.py`; Mysore et al. 2021, "
        "arXiv:2012.06644: 0.1 x the distance between the policy's actions in consecutive states, beside the "
        "PPO objective; the reward and the critic unchanged). Both were chosen on the validation episodes "
        "(seed 10000) among the variants of the tables below (570 CPU-s each; each retrained by "
        "`mrt-train experiment=PRESET [+OVERRIDE]` and scored by `--variant`). The preview: `formation_residual` "
        "(no preview, correction 0.25), the preview with corrections 0.25 and 0.5 (`env.residual_scale`) and "
        "1.0 (the preview preset: 4.36 mm RMS, mean of seeds 0-2). Its commands chattered "
        "(about 2 mm of one-step oscillation in the line errors; 23.1 mm/s of command change a step, "
        "Kanayama's 6.3). What was tried against it, seed 0 unless said: a cost on the command change in the "
        "reward (`+env.kwargs.command_change_cost=C`; 0.2: 5.10 mm, 17.1 mm/s; 0.5: 6.07 mm, 15.3 mm/s), the "
        "last command in the observation (`+env.kwargs.last_command=true`, seeds 0-2: 4.56 mm, 18.8 mm/s), a "
        "low-pass filter on the correction (`env.residual_smoothing=alpha`, the filter's state in the "
        "observation; 0.75: 4.72 mm, 18.6 mm/s; 0.5, seeds 0-1: 5.37 mm, 21.2 mm/s; 0.25: 6.78 mm: the policy "
        "learns to drive through the filter, as lag, and v is no smoother), and CAPS's term at 0.05 / 0.1 / 0.2 "
        "/ 1.0 (4.66 / 4.61 / 5.10 / 8.35 mm; 15.1 / 12.0 / 9.7 / 6.4 mm/s; at 1.0 the correction is gone: "
        "Kanayama's error and smoothness). CAPS 0.1 over seeds 0-2: 4.72 mm, 12.1 mm/s / 0.174 rad/s a step, "
        "against the preview preset's 4.36 mm, 23.1 / 0.362: half the command change for 0.36 mm of RMS "
        "error, the best trade of every setting tried, and under the disturbance (the next task's variants) "
        "both smoother and more accurate (7.29 mm against the preview preset's 7.96 on seed 0). The CAPS term "
        "costs two more actor passes per minibatch, ~1.1M frames in the budget against ~1.3M. Retrained the "
        "same day (2026-12-25, seeds 0-1, 570 CPU-s: 1.5-1.6M frames that day, against ~1.1M when the bundle "
        "was trained), the preset scores 4.39 mm, 14.0 mm/s undisturbed and 7.25 mm, 18.6 mm/s disturbed "
        "(printed, not recorded, by `--variant TASK=CKPT --seed 10000 --no-record`: its file would be the one of "
        "the preset's rows above, which `--variant` does not overwrite with another checkpoint's scores). Against that, on the same day and seeds: CAPS's spatial term on top "
        "(`+loss.smooth_spatial=S +loss.smooth_sigma=0.02`, 2 mm / 0.02 rad in the scaled observation) at S "
        "0.1: 5.09 mm, 12.8 mm/s; at 0.5: 7.22 mm, 10.8 mm/s; disturbed 7.75 and 9.89 mm: smoother only at an "
        "accuracy cost. Twice the budget (`collector.max_cpu_seconds=1140`, 3.2-3.4M frames) is both more "
        "accurate and smoother undisturbed: 4.10 mm, 10.9 mm/s, though still above Kanayama's 6.3 mm/s; "
        "disturbed it gains nothing (7.45 mm, 20.4 mm/s). So part of the chatter is under-training; smoothing "
        "without any accuracy cost within the 10-minute budget is still open (more cores per run, a "
        "recurrent policy)."),
    "formation_dist": (
        "One formation policy serves both formation tasks, trained without the disturbance. The preview preset "
        "trained under it (`+env.kwargs.disturbance=true`, seed 0, 570 CPU-s) is in the variants table below: "
        "on the validation episodes it is no more accurate than the undisturbed policy (8.13 mm against "
        "7.96 mm RMS), with smoother commands. CAPS's smoothness term (`loss.smooth_temporal=0.1`, what "
        "`formation_residual_smooth` adds; training seeds 0-2, trained without the disturbance) is both: "
        "7.21-7.36 mm, 19.2 mm/s of command change a step against 28.2 (the preview preset's seed 0; its "
        "seeds 1-2 were not kept to score here)."),
}


def seed_lines(task: str, test_seed: int, episodes: int) -> list[str]:
    """The task's training seeds (SEEDS_DIR rows on these test episodes), per preset (the role's
    own first, then earlier ones): each seed, and the mean over seeds with a 95 % bootstrap
    interval over the seeds (never over two presets)."""
    from mrt_train.common import bootstrap_ci

    rows = [json.loads(p.read_text()) for p in SEEDS_DIR.glob(f"{task}_*seed*.json")]
    rows = [r for r in rows if r.get("task") == task and r["test_seed"] == test_seed and r["episodes"] == episodes]
    if not rows:
        return []
    current = PRESETS.get(TASKS[task][2])
    configs = sorted({r["config"] for r in rows}, key=lambda c: (c != current, c))
    cols = (("mean error [mm]", "err_mean_mm", 2), ("max error per episode [mm]", "err_max_mean_mm", 1),
            ("success", "success_rate", 2))
    lines = ["", f"Training seeds (each run's own best.torchrl, picked on its model-selection seed S + 10000; the "
                 f"same {episodes} test episodes), the role's preset `{current}` first:", "",
             "| seed | config | " + " | ".join(c[0] for c in cols) + " | best at frames | commit |",
             "|---|---|" + "---:|" * (len(cols) + 2)]
    for config in configs:
        group = sorted((r for r in rows if r["config"] == config), key=lambda r: r["seed"])
        for r in group:
            lines.append(f"| {r['seed']} | {r['config']} | " + " | ".join(f"{r[k]:.{d}f}" for _, k, d in cols)
                         + f" | {r['best_at_frames']} | {r['commit']} |")
        if len(group) > 1:
            cells = []
            for _, k, d in cols:
                v = [r[k] for r in group]
                lo, hi = bootstrap_ci(v)
                cells.append(f"{np.mean(v):.{d}f} [{lo:.{d}f}, {hi:.{d}f}]")
            lines.append(f"| mean of {config} [95 % bootstrap over seeds] | | " + " | ".join(cells) + " | | |")
    if task in SEED_NOTES:
        lines += ["", SEED_NOTES[task]]
    return lines


def plot_error_over_time(raws: dict[str, dict[str, Any]], out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = list(raws)
    fig, axes = plt.subplots(1, len(tasks), figsize=(3.6 * len(tasks), 3.4), squeeze=False)
    for ax, task in zip(axes[0], tasks):
        kind = TASKS[task][0]
        for name, r in raws[task].items():
            tr = r["trace"]
            t = np.arange(1, tr.shape[0] + 1) * 0.1
            with np.errstate(all="ignore"):
                ax.plot(t, np.nanmean(tr, axis=1), label=name, linewidth=1.4)
        ax.set_title(LABELS[task], fontsize=9)
        ax.set_xlabel("time [s]")
        ax.set_ylabel(f"mean {ERROR_NAME[kind]} [mm]", fontsize=8)
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(f"Tracking error over time, mean over the episodes still running (seed {TEST_SEED})", fontsize=10)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_formation(raws: dict[str, dict[str, Any]], out: Path) -> Path:
    """Thesis fig. 4.42: the three formation line errors of one episode (world 0), per controller."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [(task, name, r) for task in raws for name, r in raws[task].items() if "lines0" in r]
    fig, axes = plt.subplots(len(rows), 1, figsize=(8, 2.2 * len(rows)), squeeze=False, sharex=True)
    for ax, (task, name, r) in zip(axes[:, 0], rows):
        le = r["lines0"]
        t = np.arange(1, le.shape[0] + 1) * 0.1
        for k in range(le.shape[1]):
            ax.plot(t, le[:, k], linewidth=1.0, label=f"line{k + 1}")
        ax.axhline(0.0, color="k", linewidth=0.5)
        ax.set_ylabel("error [mm]")
        ax.set_title(f"{LABELS[task]}: {name} (episode 0 of seed {TEST_SEED})", fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=3, loc="upper right")
    axes[-1, 0].set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def _ci(f: dict[str, Any], key: str, ci: str, digits: int = 2) -> str:
    lo, hi = f[ci]
    return f"{f[key]:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


def verdict(task: str, info: dict[str, Any]) -> str:
    c = info["controllers"]
    if "learned" not in c:
        return "no learned policy in runs/best"
    ln, cl = c["learned"], c[info["best_classical"]]
    parts = []
    for key, label in (("err_mean_mm", "mean error"), ("err_max_mean_mm", "max error")):
        gap = ln[key] - cl[key]
        parts.append(f"{label} {'met' if gap <= 0 else f'misses by {gap:.2f} mm'}")
    sgap = ln["success_rate"] - cl["success_rate"]
    parts.append(f"completion {'met' if sgap >= 0 else f'misses by {-100 * sgap:.0f} points'}")
    pt = info.get("learned_vs_best_time", {})
    if pt.get("episodes"):
        lo, hi = pt["ci"]
        parts.append(f"time to goal {pt['mean_diff_s']:+.1f} s [{lo:+.1f}, {hi:+.1f}] on {pt['episodes']} episodes both finished")
    if task in FORMATION_TARGET_MM:
        t = FORMATION_TARGET_MM[task]
        miss = ln["err_mean_mm"] - t
        parts.append(f"RMS target <= {t:g} mm {'met' if miss <= 0 else f'missed by {miss:.2f} mm'}")
    return "; ".join(parts)


def section_lines(record: dict[str, Any]) -> list[str]:
    lines = ["## Trackers and formation: learned against classical (`benchmarks/trackers.py`)", "",
             f"Machine: {record['machine']}; commit {record['commit']}; 1-minute load average "
             f"{record['load_before']:.1f} before, {record['load_after']:.1f} after (the 2 cores were shared with other "
             "jobs). Command: `OMP_NUM_THREADS=1 .venv/bin/python benchmarks/trackers.py`.", "",
             f"{record['episodes']} held-out episodes per task, the same for every controller: one batched core "
             f"seeded {record['seed']} (never used in training or model selection: training seeds 0.., model "
             "selection 10_000.., the runner's final evaluation 20_000..), the first episode of each world. "
             "Tracking error against the reference itself: PathFollow the cross-track distance to the reference "
             "path polyline, PointFollow the distance to the moving reference point, the formation the RMS of its "
             "three line errors (per episode: RMS over its steps and lines; max = its largest |line error|). "
             "Mean over episodes [95 % bootstrap interval]; success [95 % Wilson]; time to goal over the "
             "successful episodes. Best classical: the highest completion, then the lowest mean error. Learned "
             "policies: `runs/best/<role>/best.torchrl` where present (each role's preset, command, seed, CPU seconds "
             "and machine load in `runs/best/<role>/provenance.json`; retrain with `benchmarks/trackers.py --train "
             "ROLE`), else the shipped `mrt_deploy/bundled/<role>.torchrl` (its provenance beside it).", ""]
    for task, info in record["tasks"].items():
        lines += [f"**{LABELS[task]}** ({info['error']}; {info['max_steps']} steps)", "",
                  "| controller | mean error [mm] | max error per episode [mm] | worst [mm] | success | "
                  "time to goal [s] | command change per step, \\|dv\\| [mm/s] / \\|dw\\| [rad/s] |",
                  "|---|---:|---:|---:|---:|---:|---:|"]
        for name, f in info["controllers"].items():
            label = name
            if name == "learned":
                label = f"learned (`{info['learned']['checkpoint']}`)"
            elif name == info["best_classical"]:
                label = f"{name} (best classical)"
            lo, hi = f["success_ci"]
            lines.append(f"| {label} | {_ci(f, 'err_mean_mm', 'err_mean_ci')} | {_ci(f, 'err_max_mean_mm', 'err_max_ci', 1)} "
                         f"| {f['err_max_worst_mm']:.1f} | {100 * f['success_rate']:.0f} % [{100 * lo:.0f}, {100 * hi:.0f}] "
                         f"| {f['time_to_goal_s']:.1f} | {_change(f)} |")
        lines += ["", f"Learned against the best classical: {verdict(task, info)}."]
        lines += seed_lines(task, record["seed"], record["episodes"])
        lines += variant_lines(task)
        if ("misse" in verdict(task, info) or "no learned policy" in verdict(task, info)) and task in CLOSE_THE_GAP:
            lines += ["", f"What would close it: {CLOSE_THE_GAP[task]}"]
        lines += [""]
    if record.get("pngs"):
        lines += ["Figures: " + ", ".join(f"`{p}`" for p in record["pngs"]) + "."]
    return lines


# role -> the preset that trains it (mrt_train/configs/<preset>.yaml)
PRESETS = {"path_follower": "pathfollow_best", "path_follower_dist": "pathfollow_best_dist",
           "point_follower": "pointfollow_residual_settle", "point_follower_dist": "pointfollow_residual_dist_smooth_settle",
           "formation": "formation_residual_smooth_settle"}
QUIET = ["logger.progress_bar=false"]


def train_role(role: str, overrides: list[str], best_dir: Path) -> dict[str, Any]:
    """Trains the role's preset in this process (one torch thread), copies its best.torchrl (picked by
    the periodic held-out evaluation, seed + 10_000) to ``best_dir/<role>/`` and writes provenance.json."""
    import shutil

    from mrt_train.config import load_config
    from mrt_train.train import train

    preset = PRESETS[role]
    cfg = load_config(preset, [*QUIET, *overrides])
    torch.set_num_threads(1)
    load0, cpu, wall = load_average(), time.process_time(), time.perf_counter()
    result = train(cfg)
    cpu_s, wall_s = time.process_time() - cpu, time.perf_counter() - wall
    src = Path(cfg.checkpoint.dir) / "best.torchrl"  # relative to the working directory, as the trainer writes it
    dest = best_dir / role
    dest.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(src, dest / "best.torchrl")
    from mrt_train.checkpointing import read_metadata

    meta = read_metadata(dest / "best.torchrl")
    over = " ".join(overrides)
    prov = {
        "role": role, "config": preset, "overrides": overrides, "seed": int(cfg.experiment.seed),
        "commit": git_commit(), "machine": machine(),
        "retrain": f"OMP_NUM_THREADS=1 .venv/bin/python benchmarks/trackers.py --train {role}"
                   + (f" --train-overrides {over}" if over else "")
                   + f"   (or: mrt-train experiment={preset} {over}, then copy {cfg.checkpoint.dir}/best.torchrl)",
        "training": {"frames": result.frames, "updates": result.updates, "cpu_s": round(cpu_s, 1),
                     "wall_s": round(wall_s, 1), "load_before": load0, "load_after": load_average(),
                     "best_at_frames": meta.get("frames"), "model_selection": "best periodic held-out evaluation "
                     f"(seed {int(cfg.experiment.seed) + 10_000}, {cfg.logger.eval_episodes} episodes)",
                     "final_eval_seed_20000": result.final_eval, "run_dir": result.run_dir},
    }
    (dest / "provenance.json").write_text(json.dumps(prov, indent=2))
    print(f"{role}: {result.frames} frames, {cpu_s:.0f} CPU-s ({wall_s:.0f} s wall), best at {meta.get('frames')} "
          f"frames -> {dest / 'best.torchrl'}", flush=True)
    return prov


def install(role: str, checkpoint: Path, best_dir: Path) -> dict[str, Any]:
    """A checkpoint trained outside this script (``mrt-train experiment=<preset>``) serves ``role``:
    copied to ``best_dir/<role>/best.torchrl`` with a provenance.json built from its metadata (its
    preset, seed and frames; the run's timing is in its own run directory, not here)."""
    import shutil

    from mrt_train.checkpointing import read_metadata

    if not checkpoint.is_file():
        raise SystemExit(f"trackers.py: --install {role}={checkpoint}: no such checkpoint file")
    meta = read_metadata(checkpoint)
    exp = meta["config"]["experiment"]
    preset = checkpoint_preset(meta["config"], PRESETS.get(role, exp["name"])) or exp["name"]
    dest = best_dir / role
    dest.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(checkpoint, dest / "best.torchrl")
    training = {"best_at_frames": meta.get("frames"), "model_selection": "best periodic held-out evaluation "
                f"(seed {int(exp['seed']) + 10_000}, {meta['config']['logger']['eval_episodes']} episodes)"}
    # the run's own summary (mrt-train writes it beside runs/ in its job folder): frames, CPU and wall seconds
    for parent in checkpoint.parents:
        summary = parent / "summary.json"
        if summary.is_file():
            run = json.loads(summary.read_text())
            training.update({mine: run[k] for k, mine in (("frames", "frames"), ("cpu_seconds", "cpu_s"),
                                                           ("seconds", "wall_s")) if k in run})
            break
    prov = {"role": role, "config": preset, "overrides": [], "seed": int(exp["seed"]), "installed_from": str(checkpoint),
            "commit": git_commit(), "machine": machine(),
            "retrain": f"mrt-train experiment={preset} experiment.seed={int(exp['seed'])}, then OMP_NUM_THREADS=1 "
                       f".venv/bin/python benchmarks/trackers.py --install {role}=<its checkpoint.dir>/best.torchrl",
            "training": training}
    if preset != exp["name"]:
        prov["trained_as"] = f"experiment.name={exp['name']} (the settings of {preset})"
    (dest / "provenance.json").write_text(json.dumps(prov, indent=2))
    print(f"{role}: {checkpoint} ({preset}, best at {meta.get('frames')} frames) -> {dest / 'best.torchrl'}")
    return prov


def promote(role: str, source_role: str, best_dir: Path) -> None:
    """``role`` served by ``source_role``'s checkpoint (the formation: the thesis's one point follower
    copied to every robot, thesis 3.5); its provenance says so."""
    import shutil

    dest = best_dir / role
    dest.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(best_dir / source_role / "best.torchrl", dest / "best.torchrl")
    prov = json.loads((best_dir / source_role / "provenance.json").read_text())
    prov.pop("test", None)
    prov.update(role=role, same_checkpoint_as=source_role,
                note=f"the {source_role} policy applied to every robot of the formation (thesis 3.5)")
    (dest / "provenance.json").write_text(json.dumps(prov, indent=2))


def record_in_provenance(record: dict[str, Any], best_dir: Path) -> None:
    """Each learned role's provenance.json gets the test figures of the tasks it served."""
    by_role: dict[str, dict[str, Any]] = {}
    for task, info in record["tasks"].items():
        if "learned" in info["controllers"]:
            by_role.setdefault(info["role"], {})[task] = {
                "learned": info["controllers"]["learned"], "best_classical": info["best_classical"],
                info["best_classical"]: info["controllers"][info["best_classical"]],
                "seed": info["seed"], "commit": record["commit"]}
    for role, tests in by_role.items():
        path = best_dir / role / "provenance.json"
        if path.exists():
            prov = json.loads(path.read_text())
            prov["test"] = {**prov.get("test", {}), **tests}
            path.write_text(json.dumps(prov, indent=2))


def rewrite_section() -> Path | None:
    """The trackers section of RESULTS.md from the saved results (results/trackers.json and the
    seeds' and variants' JSONs); None where nothing is saved yet."""
    out = HERE / "results" / "trackers.json"
    if not out.exists():
        return None
    return write_section("trackers", section_lines(json.loads(out.read_text())))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", default=",".join(TASKS), help=f"comma-separated subset of {', '.join(TASKS)}")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=TEST_SEED)
    p.add_argument("--best-dir", default=str(ROOT / "runs" / "best"))
    p.add_argument("--no-record", action="store_true", help="print only: no JSON, PNG or RESULTS.md")
    p.add_argument("--no-bundles", action="store_true",
                   help="a role with no --best-dir checkpoint gets no learned row (default: the shipped bundle)")
    p.add_argument("--train", choices=list(PRESETS), help="train this role's preset and install its best.torchrl")
    p.add_argument("--train-overrides", nargs="*", default=[], help="key=value overrides of the preset (--train)")
    p.add_argument("--promote", metavar="ROLE=SOURCE_ROLE", help="serve ROLE with SOURCE_ROLE's checkpoint")
    p.add_argument("--install", metavar="ROLE=CHECKPOINT", help="serve ROLE with a checkpoint trained by mrt-train")
    p.add_argument("--tables", action="store_true",
                   help="rewrite the RESULTS.md section from the saved results (results/*.json), no rollout")
    p.add_argument("--variant", action="append", default=[], metavar="TASK=CHECKPOINT",
                   help="score any trainer checkpoint of TASK's role (e.g. a preset run with overrides) and the "
                        "classical controllers on --seed's episodes into results/tracker_variants/; repeatable")
    p.add_argument("--seed-checkpoint", action="append", default=[], metavar="TASK:S=CHECKPOINT",
                   help="score training seed S's best.torchrl on TASK's test episodes into its seeds row "
                        "(results/tracker_seeds/); repeatable; then the section is rewritten from the saved figures")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    best_dir = Path(args.best_dir)
    if args.train:
        train_role(args.train, args.train_overrides, best_dir)
        return 0
    if args.install:
        role, _, path = args.install.partition("=")
        if role not in PRESETS or not path:
            p.error(f"--install {args.install!r}: give ROLE=CHECKPOINT with ROLE one of {list(PRESETS)}")
        install(role, Path(path), best_dir)
        return 0
    if args.tables:
        written = rewrite_section()
        if written is None:
            p.error(f"--tables: no saved results in {HERE / 'results' / 'trackers.json'}: run the benchmark first")
        print(f"wrote the trackers section of {written}")
        return 0
    if args.promote:
        role, _, source = args.promote.partition("=")
        promote(role, source, best_dir)
        return 0
    if args.variant:
        for item in args.variant:
            task, sep, path = item.partition("=")
            if not sep or task not in TASKS or not path:
                p.error(f"--variant {item!r}: give TASK=CHECKPOINT with TASK one of {list(TASKS)}")
            score_variant(task, Path(path), args.episodes, args.seed, record=not args.no_record)
        if not args.no_record:
            rewrite_section()
        return 0
    if args.seed_checkpoint:
        for item in args.seed_checkpoint:
            head, sep, path = item.partition("=")
            task, _, seed = head.partition(":")
            if not sep or task not in TASKS or not seed.isdigit() or not path:
                p.error(f"--seed-checkpoint {item!r}: give TASK:S=CHECKPOINT with TASK one of {list(TASKS)}")
            test_seed(task, int(seed), Path(path), args.episodes, args.seed, record=not args.no_record)
        if not args.no_record:
            rewrite_section()
        return 0
    tasks = [t.strip() for t in args.tasks.split(",") if t.strip()]
    unknown = [t for t in tasks if t not in TASKS]
    if unknown:
        p.error(f"unknown tasks {unknown}; choose from {list(TASKS)}")
    record: dict[str, Any] = {"machine": machine(), "commit": git_commit(), "load_before": load_average(),
                              "episodes": args.episodes, "seed": args.seed, "tasks": {}}
    raws = {}
    for task in tasks:
        record["tasks"][task], raws[task] = run_task(task, args.episodes, args.seed, best_dir, not args.no_bundles)
    record["load_after"] = load_average()
    if args.no_record:
        return 0
    res = HERE / "results"
    res.mkdir(exist_ok=True)
    out = res / "trackers.json"
    if out.exists() and set(tasks) != set(TASKS):  # a subset: keep the other tasks' saved figures
        old = json.loads(out.read_text())
        record["tasks"] = {**{t: v for t, v in old.get("tasks", {}).items() if t not in record["tasks"]},
                           **record["tasks"]}
        record["tasks"] = {t: record["tasks"][t] for t in TASKS if t in record["tasks"]}
    pngs = [plot_error_over_time(raws, res / "trackers_error_over_time.png")]
    form = {t: raws[t] for t in raws if TASKS[t][0] == "formation"}
    if form:
        pngs.append(plot_formation(form, res / "formation_errors.png"))
    record["pngs"] = [str(q.relative_to(ROOT)) for q in pngs]
    out.write_text(json.dumps(record, indent=2))
    record_in_provenance(record, best_dir)
    write_section("trackers", section_lines(record))
    print(f"wrote {out} and the trackers section of {HERE / 'RESULTS.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
