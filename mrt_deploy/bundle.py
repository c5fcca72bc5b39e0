"""``python -m mrt_deploy.bundle``: put a trained checkpoint into the package's bundle (``mrt_deploy/bundled/``).

    python -m mrt_deploy.bundle --role planner --checkpoint runs/checkpoints/gridpath_best/best.torchrl
    python -m mrt_deploy.bundle --role path_follower_dist --checkpoint runs/best/path_follower_dist/best.torchrl \\
        --provenance runs/best/path_follower_dist/provenance.json
    python -m mrt_deploy.bundle --list

For bundle ``--role`` (a name of ``mrt_deploy.bundled.BUNDLES``) it

1. reads the checkpoint's manifest and refuses one of another env, or trained with the
   disturbance on where the bundle has it off (or the reverse);
2. loads it through the deploy loader (``mrt_deploy.policies.load_trainer_checkpoint``: the same
   safe reader as every ``checkpoint:PATH``, the run signature compared, the observation checked
   against what the mission builds; a formation policy must be for the mission's three robots);
3. evaluates it, deterministically, on ``--episodes`` episodes of its own env seeded
   ``experiment.seed + 20000`` (``HELD_OUT_OFFSET``: neither a training seed, ``seed``, nor the
   model-selection one, ``seed + 10000``; the trainer's final report uses it too), and on ``--check-episodes`` episodes seeded
   ``CHECK_SEED`` that ``tests/test_bundled.py`` replays; it refuses a policy whose held-out
   success rate is under ``--min-success`` (default 0.9) or that fails a check episode, so an
   untrained policy is never bundled;
4. runs ``--missions`` simulated transport missions (seeds 0, 1, ...; with the disturbance for a
   ``_dist`` bundle) with the policy in its role and, in the others, what ``mrt demo`` would put
   there: the bundles already in ``--out`` for the same disturbance, else the classical
   controllers (``mrt_envs.mission.run_mission``); it records success, time, formation errors and
   the learned planner's A* fallbacks, and refuses the policy if fewer than
   ``--min-mission-success`` (default all) of them succeed, so ``make demo`` keeps working;
5. copies the file to ``<out>/<role>.torchrl`` and writes ``<out>/<role>.json``: the run config,
   seed, commit, the ``mrt-train`` command that retrains it (the preset plus the overrides that
   turn it into the checkpoint's config, verified to reproduce it), the figures of 3 and 4, the
   checkpoint's own manifest figures, the SHA-256 of the copied file, and ``--provenance``
   (the trainer's provenance JSON, e.g. ``runs/best/<role>/provenance.json``, kept as
   ``training``; its ``commit`` and ``retrain`` (or ``command``) win over what this command infers),
   and, for a planner, ``--decoding``: how the mission decodes it unless told otherwise.

Exit status 0 written; 2 bad input or a refused checkpoint (one line on stderr says why).
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import shutil
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from mrt_deploy import bundled as bundles

HELD_OUT_OFFSET = 20_000  # held-out evaluation seed = experiment.seed + this (model selection used + 10000)
CHECK_SEED = 31_337  # the few episodes tests/test_bundled.py replays


class BundleError(ValueError):
    """A checkpoint that cannot be bundled for the role (main prints it and returns 2)."""


def _flatten(node: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(node, dict):
        out: dict[str, Any] = {}
        for k, v in node.items():
            out.update(_flatten(v, f"{prefix}{k}."))
        return out if node or not prefix else {prefix[:-1]: {}}
    return {prefix[:-1]: node}


def _override(key: str, value: Any) -> str:
    """``key=value`` as a dot-list override reads it back: JSON for non-strings, a string quoted
    where it would otherwise read as something else (empty, a number, a list, ...)."""
    import yaml

    if not isinstance(value, str):
        return f"{key}={json.dumps(value, separators=(',', ':'))}"
    plain = value and not any(c in value for c in " ,[]{}=:'\"#") and yaml.safe_load(value) == value
    return f"{key}={value}" if plain else f"{key}='{value}'"


def retrain_command(config: dict) -> tuple[str, list[str]]:
    """The ``mrt-train`` command that trains ``config`` again: its preset (``experiment.name``)
    plus the overrides that turn the preset into it, checked to reproduce it exactly."""
    from omegaconf import OmegaConf

    from mrt_train.config import ConfigError, available_presets, from_dict, load_config

    preset = str(config.get("experiment", {}).get("name"))
    if preset not in available_presets():
        raise BundleError(f"experiment.name {preset!r} is not a preset, so no retraining command can be derived; "
                          "pass the trainer's --provenance (its \"command\") or --retrain")
    base = _flatten(OmegaConf.to_container(load_config(preset), resolve=True))
    want = _flatten(OmegaConf.to_container(from_dict(config), resolve=True))
    overrides = [_override(k, v) for k, v in want.items() if k not in base or base[k] != v]
    gone = sorted(set(base) - set(want))
    try:
        again = _flatten(OmegaConf.to_container(load_config(preset, overrides), resolve=True))
    except ConfigError as err:
        raise BundleError(f"the overrides of preset {preset} do not load ({err}); pass --retrain") from err
    if gone or again != want:
        raise BundleError(f"preset {preset} plus overrides does not reproduce the checkpoint's config "
                          f"(keys only in the preset: {gone}); pass --retrain")
    return " ".join(["mrt-train", f"experiment={preset}", *overrides]), overrides


def _git_commit() -> dict[str, Any]:
    root = Path(__file__).resolve().parent.parent
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, check=True).stdout.strip()
        dirty = bool(subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                                    capture_output=True, text=True, check=True).stdout.strip())
    except (OSError, subprocess.CalledProcessError):
        return {"commit": None, "dirty": None}
    return {"commit": head, "dirty": dirty}


def _others(name: str, folder: Path) -> tuple[dict[str, Any], dict[str, str]]:
    """The other roles as ``mrt demo`` fills them beside bundle ``name``: their bundle for its
    disturbance where ``folder`` ships one, else the classical controller (policies, specs)."""
    from mrt_deploy.policies import CLASSICAL_SPECS, PolicyLoadError, load_bundled

    bundle = bundles.BUNDLES[name]
    policies, specs = {}, {}
    for role in CLASSICAL_SPECS:
        other = bundles.bundle_for(role, bundle.disturbance, folder)
        if role == bundle.role:
            continue
        if bundles.is_bundled(other, folder):
            try:
                policies[role] = load_bundled(role, other, planner_fallback="astar", folder=folder)
            except PolicyLoadError as err:
                raise BundleError(f"the shipped {other} bundle, which the missions run beside it, does not load: {err}") from err
            specs[role] = f"bundled:{other}"
        else:
            specs[role] = CLASSICAL_SPECS[role]
    return policies, specs


def _missions(name: str, policy: Any, count: int, folder: Path) -> dict[str, Any]:
    from mrt_envs.mission import run_mission

    bundle = bundles.BUNDLES[name]
    others, specs = _others(name, folder)
    planner = policy if bundle.role == "planner" else others.get("planner")
    rows = []
    for seed in range(count):
        t0 = time.perf_counter()
        result = run_mission(seed, disturbance=bundle.disturbance, **others, **{bundle.role: policy})
        m = result.metrics()
        row = {"seed": seed, "success": m["success"], "failure": m["failure"], "duration_s": m["duration_s"],
               "formation_max_abs_mm": m["formation_line_error_mm"]["max_abs"],
               "formation_mean_abs_mm": m["formation_line_error_mm"]["mean_abs"],
               "wall_s": round(time.perf_counter() - t0, 1)}
        if planner is not None:
            row["planner_queries"], row["astar_fallbacks"] = planner.queries, planner.fallbacks
            planner.queries = planner.fallbacks = 0
        rows.append(row)
    wins = sum(r["success"] for r in rows)
    return {"seeds": list(range(count)), "disturbance": bundle.disturbance, "success": f"{wins}/{count}",
            "success_rate": wins / count, "others": specs, "per_seed": rows}


def build(name: str, checkpoint: Path, out: Path | None = None, episodes: int = 100, check_episodes: int = 5,
          missions: int = 3, min_success: float = 0.9, min_mission_success: float = 1.0,
          provenance: Path | None = None,
          retrain: str | None = None, progress: bool = True, decoding: str | None = None) -> dict[str, Any]:
    """Steps 1-5 of the module docstring; returns the provenance written. ``decoding`` (planner
    only): how the mission plays the planner's Q-values unless ``--planner-decoding`` says
    otherwise (``mrt_train.decoding``; default greedy); the held-out figures are the trainer's
    greedy ones whatever it is."""
    from mrt_train.config import DECODINGS

    from mrt_deploy.policies import PolicyLoadError, load_trainer_checkpoint
    from mrt_envs.dynamics import DisturbanceConfig
    from mrt_train.checkpointing import CheckpointCorrupt, CheckpointMismatch, read_metadata
    from mrt_train.evaluate import evaluate_checkpoint

    bundle = bundles.BUNDLES[name]
    out = out or bundles.BUNDLE_DIR
    if decoding is not None and bundle.role != "planner":
        raise BundleError(f"--decoding {decoding}: only a planner's Q-values are decoded; bundle {name} is a "
                          f"{bundle.role.replace('_', ' ')}")
    if decoding is not None and decoding not in DECODINGS:
        raise BundleError(f"--decoding {decoding!r}: use one of {', '.join(DECODINGS)}")
    if not checkpoint.is_file():
        raise BundleError(f"--checkpoint {checkpoint}: no such file")
    digest = bundles.sha256(checkpoint)  # what is evaluated must be what is shipped (see the copy below)
    try:
        meta = read_metadata(checkpoint)
    except CheckpointCorrupt as err:
        raise BundleError(f"--checkpoint {err}") from err
    config, signature = meta.get("config"), meta.get("signature")
    if not isinstance(config, dict) or not isinstance(signature, dict):
        raise BundleError(f"--checkpoint {checkpoint}: no run config or signature (not written by mrt_train?)")
    if signature.get("env_id") != bundle.env_id:
        raise BundleError(f"--checkpoint {checkpoint} was trained on {signature.get('env_id')}; bundle {name} "
                          f"holds a {bundle.env_id} policy")
    try:
        trained_dist = DisturbanceConfig.coerce((config.get("env", {}).get("kwargs") or {}).get("disturbance")).enabled
    except (TypeError, ValueError) as err:
        raise BundleError(f"--checkpoint {checkpoint}: env.kwargs.disturbance does not read ({err})") from err
    if bundle.role != "planner" and trained_dist != bundle.disturbance:
        raise BundleError(f"--checkpoint {checkpoint} was trained with the disturbance {'on' if trained_dist else 'off'}; "
                          f"bundle {name} holds one trained with it {'on' if bundle.disturbance else 'off'}")
    try:
        policy = load_trainer_checkpoint(bundle.role, checkpoint, planner_fallback="astar")  # missions count fallbacks
        if decoding is not None:  # the missions plan as the bundle will
            policy.set_decoding(decoding)
    except PolicyLoadError as err:
        raise BundleError(str(err)) from err
    if getattr(policy, "num_robots", None) not in (None, 3):
        raise BundleError(f"--checkpoint {checkpoint}: a formation policy of {policy.num_robots} robots; the "
                          "mission has 3")
    seed = int(config["experiment"]["seed"])
    try:
        held_out = evaluate_checkpoint(checkpoint, episodes=episodes, seed=seed + HELD_OUT_OFFSET, progress=progress)
        check = evaluate_checkpoint(checkpoint, episodes=check_episodes, seed=CHECK_SEED, num_envs=check_episodes)
    except (CheckpointCorrupt, CheckpointMismatch) as err:
        raise BundleError(str(err)) from err
    rate = held_out.get("success_rate")
    if rate is None or rate < min_success:
        raise BundleError(f"--checkpoint {checkpoint}: held-out success rate {rate} on {episodes} episodes "
                          f"(seed {seed + HELD_OUT_OFFSET}) is under --min-success {min_success}; not bundled")
    if check.get("success_rate") != 1.0 and min_success > 0:
        raise BundleError(f"--checkpoint {checkpoint}: success rate {check.get('success_rate')} on the "
                          f"{check_episodes} check episodes (seed {CHECK_SEED}); a bundled policy must solve them")
    training: dict[str, Any] = {}
    if provenance is not None:
        try:
            training = json.loads(provenance.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            raise BundleError(f"--provenance {provenance}: not a readable JSON file ({err})") from err
        if not isinstance(training, dict):
            raise BundleError(f"--provenance {provenance}: expected a JSON object")
    command = retrain or training.get("retrain") or training.get("command")
    overrides = None
    if command is None:
        command, overrides = retrain_command(config)
    git = _git_commit()
    mission = _missions(name, policy, missions, out) if missions else None
    if mission is not None and mission["success_rate"] < min_mission_success:
        failed = [f"seed {r['seed']} ({r['failure']})" for r in mission["per_seed"] if not r["success"]]
        raise BundleError(f"--checkpoint {checkpoint}: {mission['success']} missions succeeded beside "
                          f"{mission['others']}, under --min-mission-success {min_mission_success}: "
                          + "; ".join(failed) + "; not bundled")
    out.mkdir(parents=True, exist_ok=True)
    target = bundles.policy_path(name, out)
    shutil.copyfile(checkpoint, target)
    if bundles.sha256(target) != digest:
        target.unlink()
        raise BundleError(f"--checkpoint {checkpoint} changed while it was being bundled (a training run still "
                          "writing it?); nothing was bundled, run the command again")
    prov = {
        "format": bundles.PROVENANCE_FORMAT,
        "name": name,
        "role": bundle.role,
        "env_id": bundle.env_id,
        "disturbance": bundle.disturbance,
        "source": str(checkpoint),
        "sha256": digest,
        "bytes": target.stat().st_size,
        "seed": seed,
        "commit": training.get("commit") or git["commit"],
        "commit_is": "the trainer's (its provenance)" if training.get("commit") else
                     "HEAD when bundled (the checkpoint's manifest records no training commit)",
        "bundled_at": {**git, "utc": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds")},
        "retrain": command,
        "retrain_overrides": overrides,
        **({"decoding": decoding} if decoding is not None else {}),
        "bundle_command": " ".join(["python -m mrt_deploy.bundle", "--role", name, "--checkpoint", str(checkpoint)]
                                   + (["--provenance", str(provenance)] if provenance else [])
                                   + (["--decoding", decoding] if decoding else [])),
        "checkpoint_frames": meta.get("frames"),
        "checkpoint_eval": meta.get("eval"),
        "evaluation": {"episodes": episodes, "seed": seed + HELD_OUT_OFFSET, **held_out},
        "check": {"episodes": check_episodes, "num_envs": check_episodes, "seed": CHECK_SEED,
                  "success_rate": check.get("success_rate"), "reward_mean": check.get("reward_mean")},
        "missions": mission,
        "training": training or None,
        "config": config,
        "signature": signature,
    }
    bundles.provenance_path(name, out).write_text(json.dumps(prov, indent=2) + "\n")
    return prov


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m mrt_deploy.bundle", description=__doc__.split("\n\n")[0])
    p.add_argument("--role", choices=list(bundles.BUNDLES), help="the bundle to (re)build")
    p.add_argument("--checkpoint", type=Path, help="an mrt_train .torchrl checkpoint (best.torchrl)")
    p.add_argument("--provenance", type=Path, help="the trainer's provenance JSON (commit, command, figures)")
    p.add_argument("--retrain", help="the command that retrains it (default: the trainer's, else derived from the config)")
    p.add_argument("--decoding", help="planner only: how the mission decodes its Q-values by default (greedy, "
                                      "mirrored, ...; mrt_train.decoding); --planner-decoding overrides it")
    p.add_argument("--episodes", type=int, default=100, help="held-out evaluation episodes (default 100)")
    p.add_argument("--check-episodes", type=int, default=5, help="seeded episodes the tests replay (default 5)")
    p.add_argument("--missions", type=int, default=3, help="simulated missions with the policy in its role (default 3)")
    p.add_argument("--min-success", type=float, default=0.9, help="least held-out success rate to bundle (default 0.9)")
    p.add_argument("--min-mission-success", type=float, default=1.0,
                   help="least fraction of the --missions that must succeed (default 1: all)")
    p.add_argument("--out", type=Path, help="bundle folder (default: the package's, mrt_deploy/bundled/)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--list", action="store_true", help="list the bundles and what is shipped, then exit")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.list:
        for name, b in bundles.BUNDLES.items():
            if bundles.is_bundled(name, args.out):
                prov = bundles.read_provenance(name, args.out)
                ev = prov["evaluation"]
                print(f"{name:20s} {b.role:15s} success {ev.get('success_rate')} on {ev['episodes']} held-out "
                      f"episodes, mean return {ev.get('reward_mean'):.2f}; from {prov['source']}")
            else:
                print(f"{name:20s} {b.role:15s} not bundled")
        return 0
    if args.role is None or args.checkpoint is None:
        parser.error("give --role and --checkpoint (or --list)")
    if (args.episodes < 1 or args.check_episodes < 1 or args.missions < 0
            or not 0.0 <= args.min_success <= 1.0 or not 0.0 <= args.min_mission_success <= 1.0):
        parser.error("--episodes and --check-episodes must be >= 1, --missions >= 0, --min-success and "
                     "--min-mission-success in [0, 1]")
    try:
        prov = build(args.role, args.checkpoint, args.out, args.episodes, args.check_episodes, args.missions,
                     args.min_success, args.min_mission_success, args.provenance, args.retrain,
                     progress=not args.no_progress, decoding=args.decoding)
    except BundleError as err:
        print(f"mrt_deploy.bundle: error: {err}", file=sys.stderr)
        return 2
    ev = prov["evaluation"]
    print(f"bundled {args.role}: {bundles.policy_path(args.role, args.out)} ({prov['bytes']:,} bytes)")
    print(f"  held-out ({ev['episodes']} episodes, seed {ev['seed']}): success {ev.get('success_rate')}, "
          f"mean return {ev.get('reward_mean'):.3f}" + (f", optimality gap {ev['optimality_gap']:.3f}, as good as "
                                                         f"A* {ev['optimal_rate']:.3f}" if "optimality_gap" in ev else ""))
    if prov["missions"]:
        print(f"  missions (seeds {prov['missions']['seeds']}): {prov['missions']['success']} succeeded")
    print(f"  retrain: {prov['retrain']}")
    print(f"  provenance: {bundles.provenance_path(args.role, args.out)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
