"""The run log of the hardware loop (and of its software-in-the-loop twin): JSON lines.

One JSON object per line, written as the run goes (a crash loses at most the line being
written), no pickle. Record types, in file order::

    | type   | when                         | fields                                              |
    |--------|------------------------------|-----------------------------------------------------|
    | header | once, before the first step  | format, version, robot_ids, dt_s, loading_xy_mm,    |
    |        |                              | delivery_xy_mm, occupancy (24 x 40 0/1), obstacles  |
    |        |                              | _mm, offsets_mm, goals, formation_heading, robot,   |
    |        |                              | policies, source, started_utc                       |
    | step   | every control period         | k, frame, t_s, phase, poses (per robot [x mm, y mm, |
    |        |                              | theta rad] or null), held (pose is the last good    |
    |        |                              | one), cmd ([v mm/s, w rad/s]), wheels ([left, right]|
    |        |                              | mm/s as sent), lat_ms {stage: ms}, vision_fallback  |
    |        |                              | (a robot was not in its window: the coarse search   |
    |        |                              | ran; null at step 0), leader, refs,                 |
    |        |                              | truth (SIL only: the simulator's poses)             |
    | event  | a sequencer event            | step, phase, message                                |
    | fault  | SIL: an injected fault acted | fault (spec), kind, robot_id, at_s (as given), t_s  |
    |        | (``mrt_deploy.faults``)      | (when it first acted), step (steps done by then)    |
    | end    | once, after the cars stopped | reason (stop kind: message, or null), reason_kind,  |
    |        |                              | error (the exception that ended the run, e.g. a     |
    |        |                              | LinkError naming the port, or null), stop_sent_s,   |
    |        |                              | stop_confirmation ({by: acknowledged | watchdog,    |
    |        |                              | t_s} from the bridge's reports, or null), success,  |
    |        |                              | failure, steps, paths, group_path, phases, frames   |
    |        |                              | _sent, latency_ms {stage: {median, p90, max}},      |
    |        |                              | vision_full_frames, vision_fallback_frames; SIL:    |
    |        |                              | stood_still_s (every car still from then, true      |
    |        |                              | poses), stood_still_per_robot_s, faults             |

Non-finite floats are written as null (JSON has no NaN). ``read_log`` returns the records
grouped by type and tolerates a truncated last line (a run killed mid-write).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

FORMAT = "mrt-deploy-run"
VERSION = 1


class RunLogError(ValueError):
    """A log file that is missing or not an mrt-deploy run log."""


def clean(value: Any, digits: int = 4) -> Any:
    """JSON-ready copy: floats rounded, NaN/inf -> None, tuples -> lists, numpy/torch -> lists."""
    if hasattr(value, "tolist"):
        value = value.tolist()
    if isinstance(value, float):
        return round(value, digits) if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): clean(v, digits) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [clean(v, digits) for v in value]
    return value


class RunLog:
    """Appends records to ``path`` (JSON lines), flushed after every record."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: TextIO | None = self.path.open("w", encoding="utf-8")
        self.records = 0

    @property
    def closed(self) -> bool:
        return self._file is None

    def write(self, record_type: str, **fields: Any) -> None:
        if self._file is None:
            raise RunLogError(f"run log {self.path} is closed")
        self._file.write(json.dumps({"type": record_type, **clean(fields)}) + "\n")
        self._file.flush()
        self.records += 1

    def header(self, **fields: Any) -> None:
        self.write("header", format=FORMAT, version=VERSION, **fields)

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def __enter__(self) -> RunLog:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass
class RunRecord:
    """A log read back: ``header``, ``steps``, ``events``, ``end`` (None: the run died)."""

    path: Path
    header: dict
    steps: list[dict] = field(default_factory=list)
    events: list[dict] = field(default_factory=list)
    end: dict | None = None


def read_log(path: str | Path) -> RunRecord:
    """Parse a run log; raises RunLogError naming the file (and line) when it cannot."""
    path = Path(path)
    if not path.is_file():
        raise RunLogError(f"run log {path} does not exist (a run writes DIR/run.jsonl)")
    try:
        lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError as err:
        raise RunLogError(f"run log {path} cannot be read ({err})") from err
    records = []
    for i, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except json.JSONDecodeError as err:
            if i == len(lines):  # the run was killed while writing its last line
                break
            raise RunLogError(f"run log {path} line {i} is not JSON ({err})") from err
        if not isinstance(record, dict):
            raise RunLogError(f"run log {path} line {i} is not a record (a JSON object with "
                              "\"type\")")
        records.append(record)
    if not records or records[0].get("type") != "header" or records[0].get("format") != FORMAT:
        raise RunLogError(f"{path} is not an mrt-deploy run log (its first line must be the "
                          f"header record with \"format\": \"{FORMAT}\")")
    run = RunRecord(path, records[0])
    for r in records[1:]:
        kind = r.get("type")
        if kind == "step":
            run.steps.append(r)
        elif kind == "event":
            run.events.append(r)
        elif kind == "end":
            run.end = r
    return run
