"""Figures and video of a transport mission (`mrt_envs.mission.MissionResult`).

- `save_phase_figure`: the four phases in 2 x 2 panels, as thesis fig. 4.41;
- `save_error_figure`: line1-3 errors over the formation phase, as thesis fig. 4.42;
- `save_comparison_figure`: two runs of one scenario side by side (e.g. the bundled policies
  against the classical controllers): formation errors over time and the phase durations;
- `write_video`: one frame per control step, MP4 where OpenCV encodes and reads one back, else GIF.

They take a `MissionResult`, so `mrt demo` (`mrt_deploy.demo`), `mrt-deploy sim` and the
hardware loop's replay (`mrt_deploy.replay`, runs recorded with `MissionRecorder`) draw the
same way. matplotlib, OpenCV and imageio are imported inside the functions.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from mrt_envs.geometry import cells_to_mm
from mrt_envs.mission import MissionResult, Phase

EDGE_LABELS = ("line1 (robot 0-1)", "line2 (robot 1-2)", "line3 (robot 2-0)")


def _cells_mm(path: Sequence[tuple[int, int]]) -> np.ndarray:
    """A cell path -> its cell centres (x, y) [mm] [P, 2]."""
    cells = torch.tensor(list(path), dtype=torch.long).reshape(-1, 2)
    return cells_to_mm(cells).double().numpy()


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


def _title(result: MissionResult, label: str | None) -> str:
    return (f"seed {result.seed}{' with disturbance' if result.disturbance else ''}"
            + (f", {label}" if label else ""))


def save_phase_figure(result: MissionResult, path: Path, label: str | None = None) -> Path:
    """The four phases in 2 x 2 panels (thesis fig. 4.41); `label` (e.g. the policies) goes in the title."""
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
    fig.suptitle(f"Object transport, {_title(r, label)}: {status}", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def save_error_figure(result: MissionResult, path: Path, label: str | None = None) -> Path:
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
    ax.set_title(f"Formation errors, {_title(result, label)}", fontsize=10)
    ax.grid(alpha=0.3)
    if err.size:
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def save_comparison_figure(runs: dict[str, MissionResult], path: Path) -> Path:
    """Runs of one scenario side by side ({label: result}, e.g. bundled and classical): the largest
    formation line error |e| [mm] over the formation phase, and each phase's duration [s]."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    first = next(iter(runs.values()))
    fig, (ax_e, ax_t) = plt.subplots(1, 2, figsize=(13, 4.2), gridspec_kw={"width_ratios": [3, 2]})
    for label, r in runs.items():
        err = r.formation_line_errors().abs()
        if err.numel():
            t = np.arange(1, err.shape[0] + 1) * r.dt_s
            ax_e.plot(t, err.max(dim=1).values.numpy(), linewidth=1.2,
                      label=f"{label}: max {float(err.max()):.1f} mm, mean {float(err.mean()):.1f} mm")
        else:
            ax_e.plot([], [], label=f"{label}: formation not reached")
    ax_e.set_xlabel("time since the formation started [s]")
    ax_e.set_ylabel("largest |line error| [mm]")
    ax_e.set_title("Formation line errors (fig. 4.42's lines, worst of the three)", fontsize=10)
    ax_e.grid(alpha=0.3)
    ax_e.legend(fontsize=8)
    phases = (Phase.FOLLOW_TO_LOADING, Phase.FORMATION)
    width = 0.8 / len(runs)
    for k, (label, r) in enumerate(runs.items()):
        durations = [r.phases[p.name].duration_s if p.name in r.phases else 0.0 for p in phases] + [r.duration_s]
        x = np.arange(len(durations)) + (k - (len(runs) - 1) / 2) * width
        bars = ax_t.bar(x, durations, width, label=f"{label}: {'success' if r.success else 'FAILED'}")
        ax_t.bar_label(bars, fmt="%.1f", fontsize=7)
    ax_t.set_xticks(np.arange(len(phases) + 1), [p.name.lower() for p in phases] + ["mission"], fontsize=8)
    ax_t.set_ylabel("simulated time [s]")
    ax_t.set_title("Phase durations", fontsize=10)
    ax_t.legend(fontsize=8)
    fig.suptitle(f"Same scenario, {_title(first, None)}: {' vs '.join(runs)}", fontsize=11)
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
