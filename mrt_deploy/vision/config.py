"""Vision configuration: HSV ranges, robot marks, obstacle colour, ArUco ids (JSON file).

The documented default is ``default_config.json`` beside this module; a user file is merged
over it key by key, so it only needs the keys it changes. Unknown keys are errors (a typo
would otherwise silently keep the default).
"""

from __future__ import annotations

import copy
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

DEFAULT_CONFIG_PATH = Path(__file__).with_name("default_config.json")
ROBOT_DETECTORS = ("hsv", "aruco")


class ConfigError(ValueError):
    """A vision config file is missing, unreadable or has a bad field; the message names it."""


@dataclass(frozen=True)
class HsvRange:
    """Inclusive HSV bounds (OpenCV units); ``lower[0] > upper[0]`` wraps the hue through 0."""

    lower: tuple[int, int, int]
    upper: tuple[int, int, int]

    @property
    def wraps(self) -> bool:
        return self.lower[0] > self.upper[0]


MAX_MARK_HEIGHT_MM = 500.0  # a mark higher than this above the floor is a config typo


@dataclass(frozen=True)
class RobotSpec:
    """One car: its id, mark colours (HSV detector) or ArUco id, and ``mark_height_mm``, the
    height of the marks' surface (the car's top plate) above the floor [mm]. The camera sees a
    mark at height h where the ray through it meets the floor, shifted away from the point under
    the camera by h / (camera height - h) of its distance from it; the detector undoes that."""

    robot_id: int
    front: str
    back: str
    aruco_id: int | None
    mark_height_mm: float = 0.0


@dataclass(frozen=True)
class VisionConfig:
    arena_w_mm: float
    arena_h_mm: float
    cell_mm: float
    px_per_mm: float
    margin_mm: float
    hsv: dict[str, HsvRange]
    robots: tuple[RobotSpec, ...]
    robot_detector: str
    mark_separation_mm: float
    mark_min_area_mm2: float
    mark_max_area_mm2: float
    mark_pair_tolerance_mm: float
    obstacle_colour: str
    obstacle_min_area_mm2: float
    min_cell_overlap: float
    inflate_mm: float
    aruco_dictionary: str
    corner_ids: tuple[int, int, int, int]
    corner_centers_mm: tuple[tuple[float, float], ...]
    corner_size_mm: float
    robot_marker_size_mm: float
    source: str = "default"

    @property
    def grid_shape(self) -> tuple[int, int]:
        """(rows, cols) of the occupancy grid, 24 x 40 for the thesis arena."""
        return (int(round(self.arena_h_mm / self.cell_mm)), int(round(self.arena_w_mm / self.cell_mm)))

    def robot(self, robot_id: int) -> RobotSpec:
        for spec in self.robots:
            if spec.robot_id == robot_id:
                return spec
        raise KeyError(f"robot {robot_id} is not in the vision config ({self.source})")


def _strip_comments(node: Any) -> Any:
    if isinstance(node, dict):
        return {k: _strip_comments(v) for k, v in node.items() if not k.startswith("_")}
    if isinstance(node, list):
        return [_strip_comments(v) for v in node]
    return node


def _merge(base: dict, override: dict, where: str, source: str) -> dict:
    out = copy.deepcopy(base)
    for key, value in override.items():
        if key not in base and where != "hsv_ranges":
            raise ConfigError(f"{source}: unknown key {where + '.' if where else ''}{key!r}; "
                              f"allowed: {', '.join(sorted(base))}")
        if isinstance(value, dict) and isinstance(base.get(key), dict) and where != "hsv_ranges":
            out[key] = _merge(base[key], value, key if not where else f"{where}.{key}", source)
        else:
            out[key] = copy.deepcopy(value)
    return out


def _read_json(path: Path) -> dict:
    if not path.is_file():
        raise ConfigError(f"vision config {path} does not exist; pass an existing JSON file or "
                          f"start from {DEFAULT_CONFIG_PATH}")
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ConfigError(f"vision config {path} is not valid JSON: {err}") from err
    if not isinstance(data, dict):
        raise ConfigError(f"vision config {path} must hold a JSON object at the top level")
    return data


def _hsv_range(name: str, raw: Any, source: str) -> HsvRange:
    limits = (179, 255, 255)
    try:
        lower = tuple(int(v) for v in raw["lower"])
        upper = tuple(int(v) for v in raw["upper"])
    except (KeyError, TypeError, ValueError) as err:
        raise ConfigError(f"{source}: hsv_ranges.{name} needs 'lower' and 'upper' lists of three "
                          f"integers, got {raw!r}") from err
    if len(lower) != 3 or len(upper) != 3 or set(raw) - {"lower", "upper"}:
        raise ConfigError(f"{source}: hsv_ranges.{name} must be {{'lower': [h, s, v], 'upper': "
                          f"[h, s, v]}}, got {raw!r}")
    for bound in (lower, upper):
        for value, limit, channel in zip(bound, limits, "HSV"):
            if not 0 <= value <= limit:
                raise ConfigError(f"{source}: hsv_ranges.{name} {channel} = {value} is outside "
                                  f"0..{limit} (OpenCV HSV units)")
    for i in (1, 2):
        if lower[i] > upper[i]:
            raise ConfigError(f"{source}: hsv_ranges.{name} lower {'HSV'[i]} {lower[i]} is above "
                              f"upper {upper[i]} (only the hue may wrap)")
    return HsvRange(lower, upper)  # type: ignore[arg-type]


def _mark_height(value: Any, where: str, source: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{source}: {where} must be a number of mm (the marks' height above "
                          f"the floor), got {value!r}")
    h = float(value)
    if not (math.isfinite(h) and 0.0 <= h <= MAX_MARK_HEIGHT_MM):
        raise ConfigError(f"{source}: {where} = {value!r} must be within 0..{MAX_MARK_HEIGHT_MM:g} "
                          "mm (measure the marks' surface above the floor)")
    return h


def _build(raw: dict, source: str) -> VisionConfig:
    hsv = {name: _hsv_range(name, r, source) for name, r in raw["hsv_ranges"].items()}
    robots = []
    for i, r in enumerate(raw["robots"]):
        unknown = set(r) - {"id", "front", "back", "aruco_id", "mark_height_mm"}
        if unknown or "id" not in r:
            raise ConfigError(f"{source}: robots[{i}] needs 'id' and may have 'front', 'back', "
                              f"'aruco_id', 'mark_height_mm'; got keys {sorted(r)}")
        height = _mark_height(r.get("mark_height_mm", raw["marks"]["height_mm"]),
                              f"robots[{i}].mark_height_mm" if "mark_height_mm" in r
                              else "marks.height_mm", source)
        spec = RobotSpec(int(r["id"]), str(r.get("front", "")), str(r.get("back", "")),
                         None if r.get("aruco_id") is None else int(r["aruco_id"]), height)
        if not 0 <= spec.robot_id < 255:
            raise ConfigError(f"{source}: robots[{i}].id {spec.robot_id} must be in 0..254")
        robots.append(spec)
    ids = [s.robot_id for s in robots]
    if len(set(ids)) != len(ids):
        raise ConfigError(f"{source}: robot ids must be unique, got {ids}")
    detector = raw["robot_detector"]
    if detector not in ROBOT_DETECTORS:
        raise ConfigError(f"{source}: robot_detector must be one of {ROBOT_DETECTORS}, got "
                          f"{detector!r}")
    for spec in robots:
        if detector == "hsv":
            for colour in (spec.front, spec.back):
                if colour not in hsv:
                    raise ConfigError(f"{source}: robot {spec.robot_id} uses colour {colour!r} "
                                      f"which is not in hsv_ranges ({', '.join(hsv)})")
        elif spec.aruco_id is None:
            raise ConfigError(f"{source}: robot_detector is 'aruco' but robot {spec.robot_id} "
                              "has no aruco_id")
    fronts = [s.front for s in robots] if detector == "hsv" else []
    if len(set(fronts)) != len(fronts):
        raise ConfigError(f"{source}: each robot needs its own front colour, got {fronts}")
    obstacle = raw["obstacles"]
    if obstacle["colour"] not in hsv:
        raise ConfigError(f"{source}: obstacles.colour {obstacle['colour']!r} is not in "
                          f"hsv_ranges ({', '.join(hsv)})")
    aruco = raw["aruco"]
    corner_ids = tuple(int(v) for v in aruco["corner_ids"])
    centers = tuple((float(x), float(y)) for x, y in aruco["corner_centers_mm"])
    if len(corner_ids) != 4 or len(centers) != 4:
        raise ConfigError(f"{source}: aruco.corner_ids and aruco.corner_centers_mm need 4 "
                          "entries each (top-left, top-right, bottom-right, bottom-left)")
    from mrt_deploy.vision.markers import aruco_dictionary  # late: avoids an import cycle

    try:
        aruco_dictionary(aruco["dictionary"])
    except ConfigError as err:
        raise ConfigError(f"{source}: aruco.dictionary: {err}") from None
    arena, marks = raw["arena"], raw["marks"]
    return VisionConfig(
        arena_w_mm=float(arena["width_mm"]), arena_h_mm=float(arena["height_mm"]),
        cell_mm=float(arena["cell_mm"]), px_per_mm=float(raw["top_view"]["px_per_mm"]),
        margin_mm=float(raw["top_view"]["margin_mm"]), hsv=hsv, robots=tuple(robots),
        robot_detector=detector, mark_separation_mm=float(marks["separation_mm"]),
        mark_min_area_mm2=float(marks["min_area_mm2"]),
        mark_max_area_mm2=float(marks["max_area_mm2"]),
        mark_pair_tolerance_mm=float(marks["pair_tolerance_mm"]),
        obstacle_colour=obstacle["colour"],
        obstacle_min_area_mm2=float(obstacle["min_area_mm2"]),
        min_cell_overlap=float(obstacle["min_cell_overlap"]),
        inflate_mm=float(obstacle["inflate_mm"]), aruco_dictionary=aruco["dictionary"],
        corner_ids=corner_ids, corner_centers_mm=centers,  # type: ignore[arg-type]
        corner_size_mm=float(aruco["corner_size_mm"]),
        robot_marker_size_mm=float(aruco["robot_marker_size_mm"]), source=source,
    )


def load_config(path: str | Path | None = None, overrides: dict | None = None) -> VisionConfig:
    """The default config, with the JSON file at ``path`` and then ``overrides`` merged over it.

    Raises ConfigError naming the file and the field for a missing file, bad JSON, an unknown
    key, an HSV value out of range or a colour name that no range defines.
    """
    base = _strip_comments(_read_json(DEFAULT_CONFIG_PATH))
    source = "default config"
    raw = base
    if path is not None:
        source = str(path)
        raw = _merge(base, _strip_comments(_read_json(Path(path))), "", source)
    if overrides:
        raw = _merge(raw, overrides, "", source)
    try:
        return _build(raw, source)
    except (KeyError, TypeError, ValueError, AttributeError) as err:
        if isinstance(err, ConfigError):
            raise
        raise ConfigError(f"{source}: bad field ({type(err).__name__}: {err})") from err
