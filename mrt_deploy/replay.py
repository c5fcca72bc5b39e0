"""A run log read back as the simulation's ``MissionResult``, so the figure and video helpers of
``mrt demo`` (``mrt_deploy.figures``) draw hardware and SIL runs the same way as simulated ones.

On hardware there is no true pose: ``poses[k + 1]`` is the camera's measurement after command
``k`` (the last one repeated at the end), and a robot the camera missed keeps its last pose.
A SIL log also holds the simulator's truth; ``use_truth=True`` draws that instead.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import torch

from mrt_deploy.runlog import RunLogError, RunRecord, read_log
from mrt_envs.dynamics import RobotConfig
from mrt_envs.maps import MapConfig
from mrt_envs.mission import (
    MissionEvent,
    MissionMap,
    MissionResult,
    Phase,
    PhaseRecord,
    collisions,
    line_errors,
)


def _filled(rows: list, n: int, width: int) -> np.ndarray:
    """[T, n, width] from per-step lists whose entries may be None (forward-filled, NaN first)."""
    out = np.full((len(rows), n, width), np.nan, np.float32)
    last = np.full((n, width), np.nan, np.float32)
    for k, row in enumerate(rows):
        if row is not None:
            for i, v in enumerate(row):
                if v is not None and all(x is not None for x in v):
                    last[i] = v
        out[k] = last
    return out


def result_from_log(run: RunRecord, use_truth: bool = False) -> MissionResult:
    """The run as a ``MissionResult``; RunLogError for a log without control steps (a run that
    stopped at start-up) or whose records lack or garble a field."""
    try:
        _check_header(run)
        return _result_from_log(run, use_truth)
    except (KeyError, TypeError, ValueError, IndexError, AttributeError, RuntimeError) as err:
        if isinstance(err, RunLogError):
            raise
        raise RunLogError(f"run log {run.path} has a record that lacks or garbles a field "
                          f"({type(err).__name__}: {err}); is it a complete mrt-deploy run log?"
                          ) from err


def _array(run: RunRecord, key: str, shape: tuple[int, ...]) -> np.ndarray:
    """Header field ``key`` as a finite float array of ``shape`` (-1: any length >= 0)."""
    try:
        a = np.array(run.header.get(key), dtype=np.float64)
    except (TypeError, ValueError):
        a = np.zeros(0)
    ok = a.ndim == len(shape) and all(s in (-1, n) for s, n in zip(shape, a.shape))
    if not ok or not np.isfinite(a).all():
        want = " x ".join("n" if s == -1 else str(s) for s in shape)
        raise RunLogError(f"run log {run.path}: header field {key!r} must be {want} finite "
                          f"numbers, got {str(run.header.get(key))[:80]}")
    return a


def _cells(run: RunRecord, path) -> list[tuple[int, int]]:
    """A path of the end record: [[row, col], ...] -> [(row, col), ...]."""
    if not isinstance(path, list) or not all(isinstance(c, list) and len(c) == 2 for c in path):
        raise RunLogError(f"run log {run.path}: a path of the end record must be a list of "
                          f"[row, col] cells, got {str(path)[:80]}")
    return [(int(r), int(c)) for r, c in path]


def _check_header(run: RunRecord) -> None:
    """The header fields the replay reads have their shapes (a log written by another tool or
    edited by hand fails here with the field named, not deep inside the figure code)."""
    if not run.steps or "occupancy" not in run.header:
        return  # _result_from_log says that the run stopped before its first step
    ids = run.header.get("robot_ids")
    if not isinstance(ids, list) or not ids:
        raise RunLogError(f"run log {run.path}: header field 'robot_ids' must be a non-empty list")
    n = len(ids)
    for key, shape in (("loading_xy_mm", (2,)), ("delivery_xy_mm", (2,)),
                       ("offsets_mm", (n, 2)), ("goals", (n, 3)), ("formation_heading", ())):
        _array(run, key, shape)
    grid = _array(run, "occupancy", (-1, -1))
    if grid.size == 0:
        raise RunLogError(f"run log {run.path}: header field 'occupancy' is an empty grid")
    if run.header.get("obstacle_cells"):
        _array(run, "obstacle_cells", (-1, 4))
    if not isinstance(run.header.get("robot"), dict):
        raise RunLogError(f"run log {run.path}: header field 'robot' must be the RobotConfig "
                          "fields (an object)")


def _result_from_log(run: RunRecord, use_truth: bool) -> MissionResult:
    h, end = run.header, run.end or {}
    if not run.steps or "occupancy" not in h:
        raise RunLogError(f"run log {run.path} has no control steps (the run stopped before the "
                          f"mission started: {end.get('reason')})")
    n = len(h["robot_ids"])
    robot = RobotConfig(**h["robot"])
    offsets = torch.tensor(h["offsets_mm"], dtype=torch.float32)
    # logs written before the header kept it planned with no group clearance (issue 12 changed the default)
    clearance = float(h.get("group_clearance_mm", 0.0))
    arena = MissionMap.from_occupancy(np.array(h["occupancy"], bool), offsets, robot,
                                      MapConfig().inflate_cells, clearance,
                                      obstacles=torch.tensor(h.get("obstacle_cells") or [],
                                                             dtype=torch.long).reshape(-1, 4))
    key = "truth" if use_truth else "poses"
    if use_truth and run.steps[0].get("truth") is None:
        raise RunLogError(f"run log {run.path} holds no true poses (only SIL runs do)")
    measured = _filled([s.get(key) for s in run.steps], n, 3)
    poses = np.concatenate([measured[:1], measured[1:], measured[-1:]], axis=0)
    commands = np.array([s["cmd"] for s in run.steps], np.float32).reshape(-1, n, 2)
    nan3, nan2 = [math.nan] * 3, [[math.nan] * 2] * n
    leader = np.array([s["leader"] or nan3 for s in run.steps], np.float32)
    refs = np.array([s["refs"] or nan2 for s in run.steps], np.float32)
    poses_t = torch.from_numpy(poses)
    phases = {name: PhaseRecord(r["start_step"], r["end_step"], robot.dt_s, r["compute_s"])
              for name, r in end.get("phases", {}).items()}
    return MissionResult(
        success=bool(end.get("success")), failure=end.get("failure") or end.get("reason"),
        dt_s=robot.dt_s, arena=arena, loading_xy=tuple(h["loading_xy_mm"]),
        delivery_xy=tuple(h["delivery_xy_mm"]), offsets_mm=offsets,
        goals=torch.tensor(h["goals"], dtype=torch.float32),
        formation_heading=float(h["formation_heading"]),
        paths=[_cells(run, p) for p in end.get("paths", [])],
        group_path=_cells(run, end.get("group_path", [])), phases=phases,
        events=[MissionEvent(e["step"], e["phase"], e["message"]) for e in run.events],
        poses=poses_t, measured=torch.from_numpy(measured), commands=torch.from_numpy(commands),
        phase=torch.tensor([int(Phase[s["phase"]]) for s in run.steps], dtype=torch.long),
        leader=torch.from_numpy(leader), references=torch.from_numpy(refs),
        line_errors=line_errors(poses_t, offsets), collisions=collisions(poses_t, robot.radius_mm),
        robot_radius_mm=robot.radius_mm)


def pose_errors(run: RunRecord) -> dict[str, float | int]:
    """Vision-measured poses against the simulator's truth (SIL logs): median / p90 / max of
    the position error [mm] and the absolute heading error [deg], over every seen robot pose."""
    pos, head = [], []
    try:
        for s in run.steps:
            truth = s.get("truth")
            if truth is None:
                continue
            for p, t in zip(s["poses"], truth):
                if p is None or t is None:
                    continue
                pos.append(math.hypot(p[0] - t[0], p[1] - t[1]))
                head.append(abs(math.degrees((p[2] - t[2] + math.pi) % (2 * math.pi) - math.pi)))
    except (KeyError, TypeError, IndexError) as err:
        raise RunLogError(f"run log {run.path} has a step record that lacks or garbles its poses "
                          f"or truth ({type(err).__name__}: {err})") from err
    if not pos:
        raise RunLogError(f"run log {run.path} holds no true poses (only SIL runs do)")
    p, h = np.array(pos), np.array(head)
    return {"samples": int(p.size),
            "position_mm": {"median": float(np.median(p)), "p90": float(np.quantile(p, 0.9)),
                            "max": float(p.max())},
            "heading_deg": {"median": float(np.median(h)), "p90": float(np.quantile(h, 0.9)),
                            "max": float(h.max())}}


def replay(log_path: str | Path, out_dir: str | Path | None = None, *, video: bool = True,
           fps: float | None = None, use_truth: bool = False) -> dict[str, Path]:
    """Re-render a run log: phases.png, formation_errors.png, mission.mp4/.gif, metrics.json."""
    from mrt_deploy.figures import save_error_figure, save_phase_figure, write_video

    run = read_log(log_path)
    result = result_from_log(run, use_truth)
    out = Path(out_dir) if out_dir is not None else Path(log_path).parent
    out.mkdir(parents=True, exist_ok=True)
    files = {"phases": save_phase_figure(result, out / "phases.png")}
    if result.phase_steps(Phase.FORMATION).numel():
        files["formation_errors"] = save_error_figure(result, out / "formation_errors.png")
    if video:
        files["video"] = write_video(result, out, fps or 1.0 / result.dt_s, progress=False)
    metrics = result.metrics()
    metrics["stop_reason"] = (run.end or {}).get("reason")
    metrics["latency_ms"] = (run.end or {}).get("latency_ms")
    if run.steps and run.steps[0].get("truth") is not None:
        metrics["vision_vs_truth"] = pose_errors(run)
    files["metrics"] = out / "metrics.json"
    files["metrics"].write_text(json.dumps(metrics, indent=2))
    return files
