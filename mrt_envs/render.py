"""OpenCV drawing of the arena: obstacles, paths, robots, the leader and references.

One function, `draw_scene`, used by every env's `render()`, the mission video and the
hardware loop's annotated video. Images are RGB uint8, x to the right and y down, as the arena.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from types import ModuleType

import numpy as np

from mrt_envs.geometry import ARENA_HEIGHT_MM, ARENA_WIDTH_MM, CELL_MM

ROBOT_COLOURS = ((230, 60, 60), (40, 150, 230), (60, 180, 75), (245, 130, 48), (145, 30, 180), (70, 240, 240))
LEADER_COLOUR = (120, 120, 120)
OBSTACLE_COLOUR = (60, 60, 60)
INFLATED_COLOUR = (200, 200, 200)
GOAL_COLOUR = (255, 200, 0)


def _cv2() -> ModuleType:
    """OpenCV, imported when something is drawn: `import mrt_envs` and stepping an env need none
    (it comes with the `render` and `deploy` extras of the `mrt` package)."""
    try:
        import cv2
    except ImportError as err:  # pragma: no cover - the test install has it
        raise ImportError("mrt_envs: drawing (render_mode='rgb_array', videos) needs OpenCV: "
                          "pip install 'mrt[render]' (or opencv-python-headless)") from err
    return cv2


def robot_colour(i: int) -> tuple[int, int, int]:
    return ROBOT_COLOURS[i % len(ROBOT_COLOURS)]


def _np(x) -> np.ndarray:
    if x is None:
        return None
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=np.float64)


def draw_scene(
    obstacles=None,
    *,
    free=None,
    paths: Sequence | None = None,
    robots=None,
    leader=None,
    references=None,
    goals: Sequence | None = None,
    trails: Sequence | None = None,
    text: str | None = None,
    px_per_mm: float = 0.4,
    robot_radius_mm: float = 50.0,
    cell_mm: float = CELL_MM,
    width_mm: float = ARENA_WIDTH_MM,
    height_mm: float = ARENA_HEIGHT_MM,
) -> np.ndarray:
    """Draw one frame.

    Args:
        obstacles: [K, 4] rectangles (row, col, height, width) in cells, before inflation.
        free: [R, C] bool planning mask; blocked cells are shaded (inflation made visible).
        paths: list of [P, 2] (x, y) mm polylines, one colour per robot (or grey if one).
        robots: [n, 3] poses (x, y mm, theta rad).
        leader: (x, y, theta) of the virtual leader, drawn as a hollow grey robot.
        references: [n, 2] reference points (x, y) mm.
        goals: list of (x, y) mm goal points.
        trails: list of [T, 2] travelled polylines, one per robot.
        text: a caption drawn top-left.
        px_per_mm: image scale (0.4 gives 800 x 480 for the 2000 x 1200 mm arena).
    Returns:
        [H, W, 3] uint8 RGB image.
    """
    cv2 = _cv2()
    s = px_per_mm
    w, h = int(round(width_mm * s)), int(round(height_mm * s))
    img = np.full((h, w, 3), 255, dtype=np.uint8)

    def pt(p) -> tuple[int, int]:
        return int(round(p[0] * s)), int(round(p[1] * s))

    if free is not None:
        blocked = ~np.asarray(_np(free), dtype=bool)
        for r, c in zip(*np.nonzero(blocked)):
            cv2.rectangle(img, pt((c * cell_mm, r * cell_mm)), pt(((c + 1) * cell_mm, (r + 1) * cell_mm)), INFLATED_COLOUR, -1)
    if obstacles is not None:
        for r, c, hh, ww in np.asarray(_np(obstacles), dtype=int):
            if hh > 0 and ww > 0:
                cv2.rectangle(img, pt((c * cell_mm, r * cell_mm)), pt(((c + ww) * cell_mm, (r + hh) * cell_mm)), OBSTACLE_COLOUR, -1)
    cv2.rectangle(img, (0, 0), (w - 1, h - 1), (0, 0, 0), 2)
    for i, path in enumerate(paths or []):
        p = _np(path)
        if p is None or len(p) == 0:
            continue
        colour = robot_colour(i) if paths and len(paths) > 1 else (110, 110, 110)
        cv2.polylines(img, [np.round(p[:, :2] * s).astype(np.int32)], False, colour, 1, cv2.LINE_AA)
    for i, trail in enumerate(trails or []):
        p = _np(trail)
        if p is not None and len(p) > 1:
            cv2.polylines(img, [np.round(p[:, :2] * s).astype(np.int32)], False, robot_colour(i), 2, cv2.LINE_AA)
    for g in goals or []:
        g = _np(g)
        cv2.drawMarker(img, pt(g), GOAL_COLOUR, cv2.MARKER_STAR, max(8, int(60 * s)), 2)
    rad = max(2, int(round(robot_radius_mm * s)))
    if leader is not None:
        lp = _np(leader)
        cv2.circle(img, pt(lp), rad, LEADER_COLOUR, 1, cv2.LINE_AA)
        tip = (lp[0] + robot_radius_mm * math.cos(lp[2]), lp[1] + robot_radius_mm * math.sin(lp[2]))
        cv2.line(img, pt(lp), pt(tip), LEADER_COLOUR, 1, cv2.LINE_AA)
    if references is not None:
        for i, ref in enumerate(_np(references)):
            cv2.drawMarker(img, pt(ref), robot_colour(i), cv2.MARKER_CROSS, max(6, int(30 * s)), 1)
    if robots is not None:
        for i, pose in enumerate(_np(robots).reshape(-1, 3)):
            colour = robot_colour(i)
            cv2.circle(img, pt(pose), rad, colour, -1, cv2.LINE_AA)
            tip = (pose[0] + 1.3 * robot_radius_mm * math.cos(pose[2]), pose[1] + 1.3 * robot_radius_mm * math.sin(pose[2]))
            cv2.line(img, pt(pose), pt(tip), (0, 0, 0), 2, cv2.LINE_AA)
            cv2.putText(img, str(i), (pt(pose)[0] - 4, pt(pose)[1] + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (255, 255, 255), 1)
    if text:
        cv2.putText(img, text, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    return img


def draw_grid_labels(labels, robot=None, scale_px: int = 12, paths: Sequence | None = None) -> np.ndarray:
    """GridPath view: the [R, C] label map of table 3.1 as coloured cells (RGB uint8).

    `paths` are cell sequences [(row, col), ...] drawn through the cell centres: the first
    (e.g. the A* path) in grey, the next ones (e.g. the robot's trail) in robot colours.
    """
    cv2 = _cv2()
    lab = np.asarray(_np(labels), dtype=int)
    colours = {0: (255, 255, 255), -1: OBSTACLE_COLOUR, 1: GOAL_COLOUR, 2: (230, 60, 60)}
    img = np.zeros((*lab.shape, 3), dtype=np.uint8)
    for value, colour in colours.items():
        img[lab == value] = colour
    if robot is not None:
        img[int(robot[0]), int(robot[1])] = colours[2]
    img = np.repeat(np.repeat(img, scale_px, axis=0), scale_px, axis=1)
    for k in range(1, lab.shape[0]):
        img[k * scale_px, :, :] = (img[k * scale_px, :, :] * 0.85).astype(np.uint8)
    for k in range(1, lab.shape[1]):
        img[:, k * scale_px, :] = (img[:, k * scale_px, :] * 0.85).astype(np.uint8)
    for i, path in enumerate(paths or []):
        cells = np.asarray(_np(path), dtype=np.float64).reshape(-1, 2)
        if len(cells) < 2:
            continue
        pts = np.stack(((cells[:, 1] + 0.5) * scale_px, (cells[:, 0] + 0.5) * scale_px), axis=1)
        colour = (130, 130, 130) if i == 0 else robot_colour(i - 1)
        cv2.polylines(img, [np.round(pts).astype(np.int32)], False, colour, 2 if i else 1, cv2.LINE_AA)
    return img
