"""What every benchmark script shares: the machine line, load average, commit, and the
marked sections of benchmarks/RESULTS.md that each script rewrites (and only its own)."""

from __future__ import annotations

import os
import platform
import subprocess
from pathlib import Path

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
