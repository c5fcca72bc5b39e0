"""What every benchmark script shares: the machine line, load average, commit, and the
marked sections of benchmarks/RESULTS.md that each script rewrites (and only its own)."""

from __future__ import annotations

import os
import platform
import subprocess
from pathlib import Path
from typing import Any

import torch

HERE = Path(__file__).resolve().parent
RESULTS_MD = HERE / "RESULTS.md"


def machine() -> str:
    """CPU model, usable cores, torch threads and versions, e.g. for a RESULTS.md header."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    threads = torch.get_num_threads()
    return (f"{cpu}, {cores} cores, {threads} torch thread{'s' * (threads != 1)}, torch {torch.__version__}, "
            f"Python {platform.python_version()}")


def load_average() -> float:
    """The 1-minute load average (NaN where /proc is missing): a busy machine skews timings."""
    try:
        return float(Path("/proc/loadavg").read_text().split()[0])
    except OSError:
        return float("nan")


def git_commit() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=HERE)
    except OSError:
        return "?"
    return out.stdout.strip() or "?"


def write_section(name: str, lines: list[str], path: Path = RESULTS_MD) -> Path:
    """Replace the block between ``<!-- name:start -->`` and ``<!-- name:end -->`` of RESULTS.md
    with ``lines`` (appended at the end when the markers are missing)."""
    start, end = f"<!-- {name}:start -->", f"<!-- {name}:end -->"
    text = path.read_text() if path.exists() else "# Benchmark results\n"
    block = "\n".join([start, *lines, end])
    if start in text and end in text:
        text = text[: text.index(start)] + block + text[text.index(end) + len(end):]
    else:
        text = text.rstrip() + "\n\n" + block + "\n"
    path.write_text(text)
    return path


# what makes a run its preset (a run renamed with experiment.name, its budget, checkpoint folder or
# logging changed is still the preset's run)
PRESET_SECTIONS = ("env", "loss", "network", "optim", "buffer", "exploration")


def matching_preset(config: dict[str, Any], first: list[str],
                    sections: tuple[str, ...] = PRESET_SECTIONS) -> str | None:
    """The first preset (``first``, then the others by name) whose ``sections`` and algorithm equal
    the run ``config``'s (read through the schema both: keys added since the run get their
    defaults), else None: ``experiment=A +loss.K=V`` is preset B when B is A with K: V."""
    from omegaconf import OmegaConf

    from mrt_train.config import available_presets, from_dict, load_config

    names = available_presets()
    settings = OmegaConf.to_container(from_dict(config), resolve=True)
    first = [n for i, n in enumerate(first) if n in names and n not in first[:i]]
    for candidate in [*first, *sorted(n for n in names if n not in first)]:
        try:
            preset = OmegaConf.to_container(load_config(candidate), resolve=True)
        except Exception:  # noqa: BLE001  (a preset that does not load here is not this run's)
            continue
        if (all(settings.get(k) == preset.get(k) for k in sections)
                and settings["experiment"]["algorithm"] == preset["experiment"]["algorithm"]):
            return candidate
    return None


def variant_label(config: dict[str, Any], role_preset: str,
                  sections: tuple[str, ...] = PRESET_SECTIONS) -> tuple[str, list[str]]:
    """A run's preset and the ``key=value`` settings of its ``sections`` that differ from that
    preset's (read through the schema both: keys added since the run get their defaults). The
    preset is one whose settings the run has exactly (``matching_preset``; no overrides then),
    else its experiment.name where that is a preset, else ``role_preset``."""
    from omegaconf import OmegaConf

    from mrt_train.config import available_presets, from_dict, load_config

    name = config["experiment"]["name"]
    exact = matching_preset(config, [name, role_preset], sections)
    if exact is not None:
        return exact, []
    base = name if name in available_presets() else role_preset
    run = OmegaConf.to_container(from_dict(config), resolve=True)
    preset = OmegaConf.to_container(load_config(base), resolve=True)

    def flat(d: Any, prefix: str) -> dict[str, Any]:
        if not isinstance(d, dict):
            return {prefix: d}
        return {k2: v2 for k, v in d.items() for k2, v2 in flat(v, f"{prefix}.{k}").items()}

    a = {k: v for s in sections for k, v in flat(run.get(s), s).items()}
    b = {k: v for s in sections for k, v in flat(preset.get(s), s).items()}
    return base, [f"{k}={a.get(k)}" for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
