"""The `mrt` command line.

    mrt demo --seed 0 --out out/demo [--disturbance] [--no-video] [--fps 20]

runs one seeded transport mission (`mrt_envs.mission.run_mission`) with the classical
controllers and writes into the output folder:

- `mission.mp4` (or `mission.gif` where no MP4 encoder works): one frame per control step;
- `phases.png`: the four phases, as thesis fig. 4.41;
- `formation_errors.png`: line1-3 errors over the formation phase, as thesis fig. 4.42;
- `metrics.json`: success, phase durations, formation errors, collisions, path lengths, seed,
  and `safety`: the least distances between robot centres and to the wall, and the steps that
  broke the deploy loop's stop rules (`mrt_envs.mission.safety_rules`); a mission that broke
  them counts as failed (exit 1), as the hardware loop would have stopped it.

The figure and video functions take a `MissionResult`, so the hardware loop can draw its own
runs (recorded with `MissionRecorder`) the same way.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from mrt_envs.mission import MissionResult, Phase, run_mission
from mrt_envs.validation import ArgumentError, check_seed

EDGE_LABELS = ("line1 (robot 0-1)", "line2 (robot 1-2)", "line3 (robot 2-0)")


def _cells_mm(path: Sequence[tuple[int, int]]) -> np.ndarray:
    from mrt_envs.geometry import CELL_MM

    return np.array([((c + 0.5) * CELL_MM, (r + 0.5) * CELL_MM) for r, c in path], dtype=np.float64).reshape(-1, 2)


def _phase_span(result: MissionResult, phase: Phase) -> tuple[int, int] | None:
    """(first, last) pose index of a phase's motion: poses[first] .. poses[last] inclusive."""
    k = result.phase_steps(phase)
    if k.numel() == 0:
        return None
    return int(k[0]), int(k[-1]) + 1


class _Painter:
    """Frames of a mission: `draw_scene` over a background drawn once per grid."""

    def __init__(self, result: MissionResult, px_per_mm: float = 0.4) -> None:
        from mrt_envs.render import draw_scene

        self.r, self.s, self.draw = result, px_per_mm, draw_scene
        a = result.arena
        self.bg = {
            "robot": draw_scene(a.obstacles, free=a.free_robot, px_per_mm=px_per_mm),
            "group": draw_scene(a.obstacles, free=a.free_group, px_per_mm=px_per_mm),
        }
        self.robot_paths = [_cells_mm(p) for p in result.paths]
        self.group_path = _cells_mm(result.group_path)

    def frame(self, grid: str, **kw) -> np.ndarray:
        fg = self.draw(None, px_per_mm=self.s, robot_radius_mm=self.r.robot_radius_mm, **kw)
        out = self.bg[grid].copy()
        mask = (fg != 255).any(axis=-1)
        out[mask] = fg[mask]
        return out

    def step(self, k: int) -> np.ndarray:
        """The scene after command k (poses[k + 1])."""
        r = self.r
        ph = Phase(int(r.phase[k])) if k < r.steps else Phase(int(r.phase[-1]))
        t = (k + 1) * r.dt_s
        text = f"t = {t:5.1f} s  {ph.name}"
        pose = r.poses[k + 1].numpy()
        if r.leader.shape[0] and not math.isnan(float(r.leader[k, 0])):
            span = _phase_span(r, Phase.FORMATION)
            first = span[0] if span else 0
            trails = [r.poses[first : k + 2, i, :2].numpy() for i in range(pose.shape[0])]
            return self.frame(
                "group", paths=[self.group_path], robots=pose, leader=r.leader[k].numpy(), references=r.references[k].numpy(),
                goals=[r.delivery_xy], trails=trails, text=text,
            )
        trails = [r.poses[: k + 2, i, :2].numpy() for i in range(pose.shape[0])]
        return self.frame("robot", paths=self.robot_paths, robots=pose, goals=list(r.goals[:, :2].numpy()), trails=trails, text=text)


def save_phase_figure(result: MissionResult, path: Path) -> Path:
    """The four phases in 2 x 2 panels (thesis fig. 4.41)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    r = result
    p = _Painter(r)
    n = r.poses.shape[1]
    follow = _phase_span(r, Phase.FOLLOW_TO_LOADING)
    form = _phase_span(r, Phase.FORMATION)
    at_loading = r.poses[follow[1]] if follow else r.poses[0]
    slots = list(r.goals[:, :2].numpy())
    panels = [
        ("1. Path planning for individual robots", p.frame("robot", paths=p.robot_paths, robots=r.poses[0].numpy(), goals=slots)),
        (
            "2. Path following for individual robots",
            p.frame(
                "robot", paths=p.robot_paths, robots=at_loading.numpy(), goals=slots,
                trails=[r.poses[follow[0] : follow[1] + 1, i, :2].numpy() for i in range(n)] if follow else None,
            ),
        ),
        (
            "3. Path planning for the group",
            p.frame("group", paths=[p.group_path], robots=at_loading.numpy(), goals=[r.loading_xy, r.delivery_xy]),
        ),
        (
            "4. Formation control for the group",
            p.frame(
                "group", paths=[p.group_path], robots=r.poses[form[1] if form else -1].numpy(), goals=[r.delivery_xy],
                leader=r.leader[form[1] - 1].numpy() if form else None,
                trails=[r.poses[form[0] : form[1] + 1, i, :2].numpy() for i in range(n)] if form else None,
            ),
        ),
    ]
    fig, axes = plt.subplots(2, 2, figsize=(12, 7.6))
    w, h = 2000.0, 1200.0
    for ax, (title, img) in zip(axes.flat, panels):
        ax.imshow(img, extent=(0, w, h, 0))
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("x [mm]")
        ax.set_ylabel("y [mm]")
    status = "success" if r.success else f"FAILED: {r.failure}"
    fig.suptitle(f"Object transport, seed {r.seed}{' with disturbance' if r.disturbance else ''}: {status}", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def save_error_figure(result: MissionResult, path: Path) -> Path:
    """Formation line errors over the formation phase (thesis fig. 4.42)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    err = result.formation_line_errors().numpy()
    t = np.arange(1, err.shape[0] + 1) * result.dt_s
    fig, ax = plt.subplots(figsize=(8, 4))
    for j in range(err.shape[1]):
        label = EDGE_LABELS[j] if err.shape[1] == 3 else f"line{j + 1}"
        ax.plot(t, err[:, j], label=label, linewidth=1.2)
    if err.size == 0:
        ax.text(0.5, 0.5, "the formation phase was not reached", ha="center", va="center", transform=ax.transAxes)
    ax.axhline(0.0, color="k", linewidth=0.6)
    ax.set_xlabel("time since the formation started [s]")
    ax.set_ylabel("distance - ideal distance [mm]")
    ax.set_title(f"Formation errors, seed {result.seed}{' with disturbance' if result.disturbance else ''}")
    ax.grid(alpha=0.3)
    if err.size:
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _video_readable(path: Path) -> bool:
    import cv2

    if not path.is_file() or path.stat().st_size == 0:
        return False
    cap = cv2.VideoCapture(str(path))
    ok, frame = cap.read()
    cap.release()
    return bool(ok) and frame is not None and frame.size > 0


def write_video(result: MissionResult, out_dir: Path, fps: float, progress: bool = True) -> Path:
    """One frame per control step: MP4 (OpenCV, mp4v) when that encodes and reads back, else a GIF."""
    import cv2
    from tqdm import tqdm

    painter = _Painter(result)

    def frames(stride: int = 1):
        for k in range(-1, result.steps, stride):
            if k < 0:
                slots = list(result.goals[:, :2].numpy())
                text = "t =   0.0 s  PLAN_TO_LOADING"
                yield painter.frame("robot", paths=painter.robot_paths, robots=result.poses[0].numpy(), goals=slots, text=text)
            else:
                yield painter.step(k)

    total = result.steps + 1
    mp4 = out_dir / "mission.mp4"
    writer = None
    for img in tqdm(frames(), total=total, desc="video", unit="frame", disable=not progress, leave=False):
        if writer is None:
            h, w = img.shape[:2]
            writer = cv2.VideoWriter(str(mp4), cv2.VideoWriter_fourcc(*"mp4v"), float(fps), (w, h))
            if not writer.isOpened():
                break
        writer.write(cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    if writer is not None:
        writer.release()
    if _video_readable(mp4):
        return mp4
    mp4.unlink(missing_ok=True)
    import imageio.v3 as iio

    gif = out_dir / "mission.gif"
    stride = max(1, int(round(fps / 10.0)))  # GIFs are large: at most ~10 frames per second, half size
    iio.imwrite(gif, np.stack([f[::2, ::2] for f in frames(stride)]), duration=1000.0 * stride / fps, loop=0)
    if not _video_readable(gif):
        raise RuntimeError(f"neither {mp4.name} nor {gif.name} could be written and read back in {out_dir}")
    return gif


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
        description="Run one seeded transport mission (thesis 4.4) with A*, pure pursuit, the PID leader and Kanayama.",
    )
    demo.add_argument("--seed", type=_seed, default=0, help="mission seed (map, points, starts, disturbance); default 0")
    demo.add_argument("--out", type=Path, required=True, help="output folder (created if missing)")
    demo.add_argument("--disturbance", action="store_true", help="simulate the real rig's disturbance (DisturbanceConfig.default_on)")
    demo.add_argument("--no-video", action="store_true", help="skip the video (the figures and metrics are still written)")
    demo.add_argument("--fps", type=_positive_float, default=20.0, help="video frame rate; one frame per 0.1 s step, so 10 is real time (default 20)")
    demo.add_argument("--quiet", action="store_true", help="no progress bars")
    return parser


def cmd_demo(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from tqdm import tqdm

    out: Path = args.out
    if out.exists() and not out.is_dir():
        parser.error(f"--out {out} exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        parser.error(f"--out {out}: cannot create the folder ({e.strerror or e})")

    bar = tqdm(desc=f"mission seed {args.seed}", unit="step", disable=args.quiet)

    def on_step(seq) -> None:
        bar.update(1)
        bar.set_postfix_str(seq.phase.name, refresh=False)

    try:
        result = run_mission(args.seed, disturbance=args.disturbance, on_step=on_step)
    finally:
        bar.close()
    files = {
        "phases": save_phase_figure(result, out / "phases.png"),
        "formation_errors": save_error_figure(result, out / "formation_errors.png"),
    }
    if not args.no_video:
        files["video"] = write_video(result, out, args.fps, progress=not args.quiet)
    metrics = result.metrics()
    metrics["files"] = {k: str(v) for k, v in files.items()}
    files["metrics"] = out / "metrics.json"
    metrics["files"]["metrics"] = str(files["metrics"])
    files["metrics"].write_text(json.dumps(metrics, indent=2) + "\n")

    fe = metrics["formation_line_error_mm"]
    print(f"mission seed {args.seed}: {'success' if result.success else 'FAILED'} in {metrics['duration_s']:.1f} s simulated")
    if fe["max_abs"] is not None:
        print(f"  formation line errors: max |e| {fe['max_abs']:.1f} mm, mean |e| {fe['mean_abs']:.1f} mm")
    print(f"  robot-robot collision steps: {metrics['collisions']['steps']}")
    sf = metrics["safety"]
    print(f"  min robot distance {sf['min_robot_distance_mm']:.0f} mm, min wall distance {sf['min_wall_distance_mm']:.0f} mm (robot centres)")
    for name, path in files.items():
        print(f"  {name:17s} {path}")
    if not result.success:
        print(f"mrt demo: mission failed: {result.failure}", file=sys.stderr)
        return 1
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the `mrt` console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command == "demo":
        return cmd_demo(args, parser)
    parser.error(f"unknown command {args.command!r}")
    return 2


if __name__ == "__main__":
    sys.exit(main())
