"""The `mrt` command line: one seeded transport mission in simulation.

    mrt demo --seed 0 --out out/demo [--disturbance] [--classical | --no-compare] [--no-video]
             [--planner astar|bundled[:NAME]|checkpoint:PATH] [--planner-fallback astar|none]
             [--planner-decoding greedy|loop_free|mirrored|mirrored_loop_free]
             [--path-follower purepursuit|bundled[:NAME]|checkpoint:PATH]
             [--point-follower kanayama|bundled[:NAME]|checkpoint:PATH] [--fps 20] [--quiet]

runs `mrt_envs.mission.run_mission` with the policies of each role, made by the same module as
the hardware loop's (`mrt_deploy.policies`, the `--planner / --path-follower /
--point-follower` specs of `mrt-deploy sim`). A role left out uses its bundled policy
(`mrt_deploy/bundled/`, `mrt_deploy.bundled.PREFERENCE`: phase 4 prefers the formation policy;
with `--disturbance` only followers trained with it) where one is shipped, else its classical
controller, and says so; `--classical` picks A*, pure
pursuit and Kanayama for every role. A learned planner whose rollout does not reach the goal
plans that query with A* (`--planner-fallback astar`, the default here; `none` fails the run)
and every such fallback is printed and written to `metrics.json` (`planner`).

Unless `--classical` or `--no-compare`, the same scenario (same seed, same disturbance draws)
runs again with the classical controllers (the same disturbance seed too), so the figures and metrics compare the two. Written
into the output folder:

- `mission.mp4` (or `mission.gif` where no MP4 encoder works): one frame per control step;
- `phases.png`: the four phases, as thesis fig. 4.41;
- `formation_errors.png`: line1-3 errors over the formation phase, as thesis fig. 4.42;
- `comparison.png` (when compared): formation errors and phase durations of both runs;
- `classical/phases.png`, `classical/formation_errors.png` (when compared): the classical run;
- `metrics.json`: success, phase durations, formation errors, collisions, path lengths, seed,
  `safety` (the least distances between robot centres and to the wall, and the steps that
  broke the deploy loop's stop rules, `mrt_envs.mission.safety_rules`), `policies` (the spec
  of each role, and which were asked for but not bundled), `planner` (a learned planner's
  queries and A* fallbacks), and when compared `classical` (the same metrics of the classical
  run) and `comparison` (the headline figures side by side).

Exit status: 0 the mission succeeded; 1 it failed (a mission that broke the stop rules counts
as failed, as the hardware loop would have stopped it), the classical comparison run does not
change it; 2 bad input (one line on stderr).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from mrt_deploy.figures import save_comparison_figure, save_error_figure, save_phase_figure, write_video
from mrt_deploy.policies import CLASSICAL_SPECS
from mrt_deploy.policies import ROLES as ROLE_OPTIONS
from mrt_envs.mission import MissionResult, run_mission
from mrt_envs.validation import ArgumentError, check_seed
from mrt_train.config import DECODING_HELP, DECODINGS


class DemoError(ValueError):
    """Bad input found after parsing (a policy spec, a checkpoint); main prints it and returns 2."""


def _nonneg_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"{value} must be >= 0")
    return value


def _seed(text: str) -> int:
    value = _nonneg_int(text)
    try:
        return check_seed(value, "", allow_none=False)
    except ArgumentError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"{value} must be a positive finite number")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mrt", description="Multi-robot object transport toolkit.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    demo = sub.add_parser(
        "demo",
        help="run one seeded transport mission in simulation and write a video, figures and metrics",
        description="Run one seeded transport mission (thesis 4.4) with the bundled policies where shipped "
        "(else A*, pure pursuit, the PID leader and Kanayama), beside the classical controllers on the same seed.",
    )
    demo.add_argument("--seed", type=_seed, default=0, help="mission seed (map, points, starts, disturbance); default 0")
    demo.add_argument("--out", type=Path, required=True, help="output folder (created if missing)")
    demo.add_argument("--disturbance", action="store_true",
                      help="simulate the real rig's disturbance (DisturbanceConfig.default_on); `bundled` then "
                           "means the followers trained with it")
    for role in ROLE_OPTIONS:
        demo.add_argument(f"--{role.replace('_', '-')}", dest=role, metavar="SPEC",
                          help=f"{CLASSICAL_SPECS[role]} | bundled[:NAME] | checkpoint:PATH (default: bundled where "
                               f"shipped, else {CLASSICAL_SPECS[role]})")
    demo.add_argument("--planner-fallback", choices=("astar", "none"), default="astar",
                      help="a learned planner that does not reach the goal: astar = plan that query with A* and "
                           "report it (default), none = the mission fails")
    demo.add_argument("--planner-decoding", choices=DECODINGS, default=None, help=DECODING_HELP + "; default: the one a bundled planner names (the shipped "
                        "planner: loop_free), else greedy")
    demo.add_argument("--classical", action="store_true",
                      help="A*, pure pursuit and Kanayama for every role (no learned policy, no comparison run)")
    demo.add_argument("--no-compare", action="store_true",
                      help="skip the classical run on the same seed (no comparison.png, no `classical` metrics)")
    demo.add_argument("--no-video", action="store_true", help="skip the video (the figures and metrics are still written)")
    demo.add_argument("--fps", type=_positive_float, default=20.0, help="video frame rate; one frame per 0.1 s step, so 10 is real time (default 20)")
    demo.add_argument("--quiet", action="store_true", help="no progress bars")
    return parser


def choose_specs(args: argparse.Namespace) -> tuple[dict[str, str], list[str]]:
    """The spec of each role, and a note per role that asked for no policy and has no bundle."""
    from mrt_deploy import bundled

    given = [role for role in ROLE_OPTIONS if getattr(args, role) is not None]
    if args.classical and given:
        flags = ", ".join(f"--{r.replace('_', '-')}" for r in given)
        raise DemoError(f"--classical picks the classical controller of every role; leave out {flags}")
    specs, notes = {}, []
    for role in ROLE_OPTIONS:
        spec = getattr(args, role)
        if spec is None and not args.classical:
            if bundled.is_bundled(bundled.bundle_for(role, args.disturbance)):
                spec = "bundled"
            else:
                names = " or ".join(bundled.PREFERENCE[(role, args.disturbance)])
                notes.append(f"no bundled {names} policy is shipped: the {role.replace('_', ' ')} is "
                             f"{CLASSICAL_SPECS[role]} (classical)")
        specs[role] = spec or CLASSICAL_SPECS[role]
    return specs, notes


def _policies(specs: dict[str, str], fallback: str, disturbance: bool, decoding: str | None = None) -> Any:
    from mrt_deploy.policies import Policies, PolicyLoadError

    try:
        policies = Policies.from_specs(specs["planner"], specs["path_follower"], specs["point_follower"],
                                       planner_fallback=fallback, disturbance=disturbance,
                                       planner_decoding=decoding)
        policies.check_robots(3)  # the mission's formation: three robots (`mrt_envs.mission.default_offsets`)
    except PolicyLoadError as err:
        raise DemoError(str(err)) from err
    return policies


def _run(args: argparse.Namespace, policies: Any, label: str) -> MissionResult:
    """One mission with ``policies``."""
    from tqdm import tqdm

    bar = tqdm(desc=f"mission seed {args.seed} ({label})", unit="step", disable=args.quiet)

    def on_step(seq) -> None:
        bar.update(1)
        bar.set_postfix_str(seq.phase.name, refresh=False)

    try:
        return run_mission(args.seed, disturbance=args.disturbance, planner=policies.planner,
                           path_follower=policies.path_follower, point_follower=policies.point_follower,
                           on_step=on_step)
    finally:
        bar.close()


def _planner_report(policies: Any, result: MissionResult) -> dict:
    """A learned planner's queries and A* fallbacks; the sequencer put each fallback among the
    mission's events as "planner: ..." with the step and phase of the query."""
    planner = policies.planner
    if not hasattr(planner, "queries"):
        return {"learned": False, "spec": policies.specs["planner"]}
    events = [{"step": e.step, "phase": e.phase, "message": e.message[len("planner: "):]}
              for e in result.events if e.message.startswith("planner: ")]
    return {"learned": True, "spec": policies.specs["planner"], "fallback": policies.specs.get("planner_fallback"),
            "queries": planner.queries, "astar_fallbacks": planner.fallbacks, "fallback_events": events}


HEADLINE = (  # (label, metrics -> value, format)
    ("success", lambda m: m["success"], "{}"),
    ("mission time [s]", lambda m: m["duration_s"], "{:.1f}"),
    ("phase 2 time [s]", lambda m: m["phases"].get("FOLLOW_TO_LOADING", {}).get("duration_s"), "{:.1f}"),
    ("phase 4 time [s]", lambda m: m["phases"].get("FORMATION", {}).get("duration_s"), "{:.1f}"),
    ("formation max |e| [mm]", lambda m: m["formation_line_error_mm"]["max_abs"], "{:.1f}"),
    ("formation mean |e| [mm]", lambda m: m["formation_line_error_mm"]["mean_abs"], "{:.2f}"),
    ("planned robot paths [mm]", lambda m: round(sum(m["path_length_mm"]["robots"]), 1), "{:.0f}"),
    ("group path [mm]", lambda m: m["path_length_mm"]["group"], "{:.0f}"),
    ("travelled [mm]", lambda m: round(sum(m["travelled_mm"]), 1), "{:.0f}"),
    ("min robot distance [mm]", lambda m: m["safety"]["min_robot_distance_mm"], "{:.0f}"),
    ("collision steps", lambda m: m["collisions"]["steps"], "{}"),
)


def _fmt(fmt: str, value: Any) -> str:
    return "-" if value is None else fmt.format(value)


def cmd_demo(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    out: Path = args.out
    if out.exists() and not out.is_dir():
        parser.error(f"--out {out} exists and is not a folder")
    specs, notes = choose_specs(args)
    policies = _policies(specs, args.planner_fallback, args.disturbance, args.planner_decoding)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        parser.error(f"--out {out}: cannot create the folder ({e.strerror or e})")
    for note in notes:
        print(f"mrt demo: {note}")
    learned = [role for role in ROLE_OPTIONS if policies.specs[role] != CLASSICAL_SPECS[role]]
    label = "classical" if not learned else ", ".join(f"{r.replace('_', ' ')} {policies.specs[r]}" for r in learned)

    from mrt_deploy.policies import PlanningError

    try:
        result = _run(args, policies, "learned" if learned else "classical")
    except PlanningError as err:  # --planner-fallback none: a rollout that missed the goal
        print(f"mrt demo: mission failed: {err}", file=sys.stderr)
        return 1
    files = {
        "phases": save_phase_figure(result, out / "phases.png", label),
        "formation_errors": save_error_figure(result, out / "formation_errors.png", label),
    }
    metrics = result.metrics()
    metrics["policies"] = {**policies.specs, "not_bundled": notes}
    metrics["planner"] = _planner_report(policies, result)
    baseline = None
    if learned and not args.no_compare:
        baseline = _run(args, _policies(CLASSICAL_SPECS, "none", args.disturbance), "classical")
        (out / "classical").mkdir(exist_ok=True)
        files["classical_phases"] = save_phase_figure(baseline, out / "classical" / "phases.png", "classical")
        files["classical_formation_errors"] = save_error_figure(baseline, out / "classical" / "formation_errors.png", "classical")
        files["comparison"] = save_comparison_figure({"learned": result, "classical": baseline}, out / "comparison.png")
        base = baseline.metrics()
        metrics["classical"] = {**base, "policies": dict(CLASSICAL_SPECS)}
        metrics["comparison"] = {name: {"learned": get(metrics), "classical": get(base)} for name, get, _ in HEADLINE}
    if not args.no_video:
        files["video"] = write_video(result, out, args.fps, progress=not args.quiet)
    files["metrics"] = out / "metrics.json"
    metrics["files"] = {k: str(v) for k, v in files.items()}
    files["metrics"].write_text(json.dumps(metrics, indent=2) + "\n")

    _print_summary(args, result, metrics, baseline, files)
    if not result.success:
        print(f"mrt demo: mission failed: {result.failure}", file=sys.stderr)
        return 1
    return 0


def _print_summary(args, result: MissionResult, metrics: dict, baseline: MissionResult | None, files: dict) -> None:
    print(f"mission seed {args.seed}: {'success' if result.success else 'FAILED'} in {metrics['duration_s']:.1f} s simulated")
    for role in ROLE_OPTIONS:
        print(f"  {role.replace('_', ' '):14s} {metrics['policies'][role]}")
    pl = metrics["planner"]
    if pl["learned"]:
        print(f"  learned planner: {pl['queries']} queries, {pl['astar_fallbacks']} planned by A* instead")
        for e in pl["fallback_events"]:
            print(f"    step {e['step']} [{e['phase']}] {e['message']}")
    fe = metrics["formation_line_error_mm"]
    if fe["max_abs"] is not None:
        print(f"  formation line errors: max |e| {fe['max_abs']:.1f} mm, mean |e| {fe['mean_abs']:.1f} mm")
    print(f"  robot-robot collision steps: {metrics['collisions']['steps']}")
    sf = metrics["safety"]
    obstacle = "" if sf["min_obstacle_distance_mm"] is None else f", min obstacle distance {sf['min_obstacle_distance_mm']:.0f} mm"
    print(f"  min robot distance {sf['min_robot_distance_mm']:.0f} mm, min wall distance {sf['min_wall_distance_mm']:.0f} mm{obstacle} (robot centres)")
    if baseline is not None:
        print(f"  same seed, learned vs classical{' (classical FAILED: ' + str(baseline.failure) + ')' if not baseline.success else ''}:")
        for name, _, fmt in HEADLINE:
            row = metrics["comparison"][name]
            print(f"    {name:26s} {_fmt(fmt, row['learned']):>10s} {_fmt(fmt, row['classical']):>10s}")
    for name, path in files.items():
        print(f"  {name:26s} {path}")


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the `mrt` console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command == "demo":
        try:
            return cmd_demo(args, parser)
        except DemoError as err:
            print(f"mrt demo: error: {err}", file=sys.stderr)
            return 2
    parser.error(f"unknown command {args.command!r}")
    return 2


if __name__ == "__main__":
    sys.exit(main())
