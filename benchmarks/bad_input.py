"""Bad input, counted: every env's case table and every command line's bad arguments and files.

Run:  .venv/bin/python benchmarks/bad_input.py [--only envs|clis] [--timeout 90] [--no-record]

Envs: the tables of `mrt_envs.validation_cases` (the ones tests/test_bad_input.py asserts), one per
env view, each case run in this process under a SIGALRM timeout. A case is

- refused clearly: a ValueError / TypeError raised by mrt_envs that names the argument;
- accepted silently: no error;
- a hang: still running after the timeout;
- a traceback: any other error (raised inside torch, numpy or gymnasium, or not naming the argument).

CLIs (`mrt`, `mrt-train`, `mrt-eval`, `mrt-deploy`): bad arguments, bad seeds, missing, empty,
truncated and random-bytes files, each run as a subprocess in a scratch folder, with a timeout:

- refused clearly: a non-zero exit, no "Traceback" in the output, and a last output line that
  says what was wrong;
- accepted silently: exit status 0;
- a hang: the timeout passed;
- a traceback: "Traceback" in stdout or stderr (or a non-zero exit with no message).

Cases that could start real work when accepted carry a tiny budget (`--max-steps 5`, 128
training frames) so that an accept shows as an accept rather than as a hang. Results go to
benchmarks/results/bad_input.json and the "bad-input" section of benchmarks/RESULTS.md.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402
from _common import HERE  # noqa: E402

VERDICTS = ("refused", "accepted", "hang", "traceback")
BIN = Path(sys.executable).parent
TOY = "experiment=standin/toygrid_ddqn_astar"
TINY_TRAIN = ["collector.total_frames=128", "collector.learning_starts=64", "logger.eval_episodes=2",
              "logger.progress_bar=false", "checkpoint.interval_frames=64", "checkpoint.dir=ck"]
SIM_SHORT = ["--short", "--no-video", "--max-steps", "5"]
BIG_SEED = str(2**70)


# ----------------------------------------------------------------------------- envs


class _Timeout(Exception):
    pass


def _alarm(signum, frame):
    raise _Timeout


def run_env_tables(timeout_s: int) -> dict:
    from mrt_envs.validation_cases import TABLES, attempt, verdict

    signal.signal(signal.SIGALRM, _alarm)
    out = {}
    for name, cases in TABLES.items():
        counts = collections.Counter()
        odd = []
        for case in cases:
            exc = None
            signal.alarm(timeout_s)
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    attempt(case)
                result = "accepted"
            except _Timeout:
                result = "hang"
            except Exception as e:  # noqa: BLE001 - classifying every failure is the point
                exc = e
                result = {"refused": "refused", "incidental": "traceback"}[verdict(case, e)]
            finally:
                signal.alarm(0)
            counts[result] += 1
            if result != "refused":
                odd.append({"env": case.env, "case": case.id, "verdict": result,
                            "error": f"{type(exc).__name__}: {str(exc)[:300]}" if exc else None})
        out[name] = {"tried": len(cases), **{v: counts[v] for v in VERDICTS}, "not_refused": odd}
        print(f"{name}: {len(cases)} cases, " + ", ".join(f"{v} {counts[v]}" for v in VERDICTS), flush=True)
    return out


# ----------------------------------------------------------------------------- command lines


@dataclass(frozen=True)
class CliCase:
    cli: str  # the console script
    label: str
    args: tuple[str, ...]


def _files(scratch: Path) -> dict[str, Path]:
    """Bad files: missing, empty, random bytes, truncated (half of a real one), a folder."""
    rng = random.Random(0)
    f = {
        "missing": scratch / "no_such_file.torchrl",
        "empty": scratch / "empty.torchrl",
        "random": scratch / "random.torchrl",
        "folder": scratch / "a_folder.torchrl",
        "empty_png": scratch / "empty.png",
        "random_png": scratch / "random.png",
        "empty_log": scratch / "empty" / "run.jsonl",
        "random_log": scratch / "random" / "run.jsonl",
        "truncated_log": scratch / "truncated" / "run.jsonl",
        "empty_json": scratch / "empty.json",
        "random_json": scratch / "random.json",
        "no_photos": scratch / "no_photos",
        "blank_png": scratch / "blank.png",
    }
    f["empty"].write_bytes(b"")
    f["random"].write_bytes(rng.randbytes(4096))
    f["folder"].mkdir()
    f["empty_png"].write_bytes(b"")
    f["random_png"].write_bytes(rng.randbytes(4096))
    for k in ("empty_log", "random_log", "truncated_log"):
        f[k].parent.mkdir()
    f["empty_log"].write_bytes(b"")
    f["random_log"].write_bytes(rng.randbytes(4096))
    f["truncated_log"].write_text('{"type": "header", "version": 1, "robot": {"dt_s": 0.1, "wheel_b')
    f["empty_json"].write_text("")
    f["random_json"].write_bytes(rng.randbytes(512))
    f["no_photos"].mkdir()
    import cv2
    import numpy as np

    cv2.imwrite(str(f["blank_png"]), np.full((480, 640, 3), 255, dtype=np.uint8))  # readable, but no arena
    return f


def _checkpoint(scratch: Path, timeout_s: int) -> Path | None:
    """A real (tiny) checkpoint of the toy DQN run, for the truncated-checkpoint cases."""
    work = scratch / "train"
    work.mkdir()
    try:
        subprocess.run([str(BIN / "mrt-train"), TOY, *TINY_TRAIN], cwd=work, capture_output=True, text=True,
                       timeout=timeout_s * 3, env=_env())
    except subprocess.TimeoutExpired:
        return None
    found = sorted(work.rglob("checkpoint-*.torchrl")) + sorted(work.rglob("best.torchrl"))
    return found[-1] if found else None


def cli_cases(f: dict[str, Path], ckpt: Path | None, scratch: Path) -> list[CliCase]:
    out = str(scratch / "out")
    bad_ckpts = {k: str(f[k]) for k in ("missing", "empty", "random", "folder")}
    if ckpt is not None:
        data = ckpt.read_bytes()
        for name, cut in (("truncated", len(data) // 2), ("truncated_header", 16)):
            p = scratch / f"{name}.torchrl"
            p.write_bytes(data[:cut])
            bad_ckpts[name] = str(p)
        flipped = bytearray(data)
        flipped[len(data) * 3 // 4] ^= 0xFF
        (scratch / "flipped.torchrl").write_bytes(bytes(flipped))
        bad_ckpts["one flipped byte"] = str(scratch / "flipped.torchrl")
    cases = [
        CliCase("mrt", "no command", ()),
        CliCase("mrt", "unknown command", ("fly",)),
        CliCase("mrt", "demo without --out", ("demo",)),
        CliCase("mrt", "demo --seed -1", ("demo", "--seed", "-1", "--out", out, "--no-video", "--quiet")),
        CliCase("mrt", "demo --seed abc", ("demo", "--seed", "abc", "--out", out, "--no-video", "--quiet")),
        CliCase("mrt", "demo --seed 1.5", ("demo", "--seed", "1.5", "--out", out, "--no-video", "--quiet")),
        CliCase("mrt", "demo --seed 2**70", ("demo", "--seed", BIG_SEED, "--out", out, "--no-video", "--quiet")),
        CliCase("mrt", "demo --fps 0", ("demo", "--fps", "0", "--out", out, "--quiet")),
        CliCase("mrt", "demo --fps nan", ("demo", "--fps", "nan", "--out", out, "--quiet")),
        CliCase("mrt", "demo --out an existing file", ("demo", "--out", str(f["empty_png"]), "--no-video", "--quiet")),
        CliCase("mrt", "demo --out under a file", ("demo", "--out", str(f["empty_png"] / "x"), "--no-video", "--quiet")),
        CliCase("mrt-train", "unknown flag", ("--no-such-flag",)),
        CliCase("mrt-train", "unknown experiment", ("experiment=no_such_preset",)),
        CliCase("mrt-train", "seed=-1", (TOY, "seed=-1", *TINY_TRAIN)),
        CliCase("mrt-train", "seed=abc", (TOY, "seed=abc", *TINY_TRAIN)),
        CliCase("mrt-train", "seed=2**70", (TOY, f"seed={BIG_SEED}", *TINY_TRAIN)),
        CliCase("mrt-train", "unknown key", (TOY, "optim.no_such_key=1", *TINY_TRAIN)),
        CliCase("mrt-train", "collector.total_frames=abc", (TOY, *TINY_TRAIN, "collector.total_frames=abc")),
        CliCase("mrt-train", "optim.lr=nan", (TOY, *TINY_TRAIN, "optim.lr=nan")),
        CliCase("mrt-train", "env.num_envs=0", (TOY, *TINY_TRAIN, "env.num_envs=0")),
        CliCase("mrt-train", "env.kwargs.rows=10.5 (GridPath)",
                ("experiment=gridpath_fast", "+env.kwargs.rows=10.5", *TINY_TRAIN)),
        CliCase("mrt-train", "env.kwargs.max_steps=0 (GridPath)",
                ("experiment=gridpath_fast", "env.kwargs.max_steps=0", *TINY_TRAIN)),
        CliCase("mrt-eval", "no checkpoint", ()),
        *[CliCase("mrt-eval", f"{k} checkpoint", (p,)) for k, p in bad_ckpts.items()],
        CliCase("mrt-eval", "--plot missing run", ("--plot", str(scratch / "no_such_run"))),
        CliCase("mrt-deploy", "no command", ()),
        CliCase("mrt-deploy", "unknown command", ("fly",)),
        CliCase("mrt-deploy", "sim --seed -1", ("sim", "--seed", "-1", "--out", out, *SIM_SHORT)),
        CliCase("mrt-deploy", "sim --seed abc", ("sim", "--seed", "abc", "--out", out, *SIM_SHORT)),
        CliCase("mrt-deploy", "sim --seed 2**70", ("sim", "--seed", BIG_SEED, "--out", out, *SIM_SHORT)),
        CliCase("mrt-deploy", "sim --max-steps -5", ("sim", "--out", out, "--short", "--no-video", "--max-steps", "-5")),
        CliCase("mrt-deploy", "sim --camera-width 0", ("sim", "--camera-width", "0", "--out", out, *SIM_SHORT)),
        CliCase("mrt-deploy", "sim --top-view-px-per-mm nan",
                ("sim", "--top-view-px-per-mm", "nan", "--out", out, *SIM_SHORT)),
        CliCase("mrt-deploy", "sim --min-separation-mm -1",
                ("sim", "--min-separation-mm", "-1", "--out", out, *SIM_SHORT)),
        *[CliCase("mrt-deploy", f"sim --planner {k} checkpoint", ("sim", "--planner", f"checkpoint:{p}", "--out", out,
                                                                  *SIM_SHORT))
          for k, p in bad_ckpts.items()],
        CliCase("mrt-deploy", "sim --planner nonsense", ("sim", "--planner", "nonsense", "--out", out, *SIM_SHORT)),
        *[CliCase("mrt-deploy", f"replay {k} log", ("replay", str(f[k]), "--no-video", "--out", out))
          for k in ("empty_log", "random_log", "truncated_log")],
        CliCase("mrt-deploy", "replay missing log", ("replay", str(scratch / "no_such" / "run.jsonl"), "--no-video")),
        CliCase("mrt-deploy", "detect missing frame", ("detect", str(scratch / "no_such.png"))),
        CliCase("mrt-deploy", "detect empty frame", ("detect", str(f["empty_png"]))),
        CliCase("mrt-deploy", "detect random-bytes frame", ("detect", str(f["random_png"]))),
        CliCase("mrt-deploy", "detect --calibration random bytes",
                ("detect", str(f["blank_png"]), "--calibration", str(f["random_json"]))),
        CliCase("mrt-deploy", "detect a frame without an arena", ("detect", str(f["blank_png"]))),
        CliCase("mrt-deploy", "homography random-bytes frame", ("homography", str(f["random_png"]), "--out", out + ".json")),
        CliCase("mrt-deploy", "homography a frame without markers", ("homography", str(f["blank_png"]), "--out",
                                                                     out + ".json")),
        CliCase("mrt-deploy", "tune --config empty", ("tune", str(f["blank_png"]), "--config", str(f["empty_json"]),
                                                      "--out", out + ".png")),
        CliCase("mrt-deploy", "calibrate folder without photos", ("calibrate", str(f["no_photos"]), "--out", out + ".json")),
        CliCase("mrt-deploy", "calibrate missing folder", ("calibrate", str(scratch / "nope"), "--out", out + ".json")),
        CliCase("mrt-deploy", "drive --robot 999", ("drive", "--dry-run", "--robot", "999", "--left", "0", "--right", "0",
                                                    "--seconds", "0.1")),
        CliCase("mrt-deploy", "drive --left nan", ("drive", "--dry-run", "--robot", "0", "--left", "nan", "--right", "0",
                                                   "--seconds", "0.1")),
        CliCase("mrt-deploy", "drive --seconds -1", ("drive", "--dry-run", "--robot", "0", "--left", "0", "--right", "0",
                                                     "--seconds", "-1")),
        CliCase("mrt-deploy", "drive --rate-hz 0", ("drive", "--dry-run", "--robot", "0", "--left", "0", "--right", "0",
                                                    "--seconds", "0.1", "--rate-hz", "0")),
        CliCase("mrt-deploy", "stop --port missing device", ("stop", "--port", str(scratch / "no_such_tty"))),
        CliCase("mrt-deploy", "run --camera missing video", ("run", "--camera", str(scratch / "no_such.avi"), "--dry-run",
                                                             "--loading", "500,600", "--delivery", "1500,600",
                                                             "--max-steps", "5", "--no-video", "--out", out)),
        CliCase("mrt-deploy", "run --loading abc", ("run", "--camera", "0", "--dry-run", "--loading", "abc",
                                                    "--delivery", "1500,600", "--max-steps", "5", "--out", out)),
    ]
    return cases


def _env() -> dict[str, str]:
    return {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore",
            "HYDRA_FULL_ERROR": "0"}


def classify_cli(rc: int | None, output: str) -> str:
    if rc is None:
        return "hang"
    if "Traceback" in output:
        return "traceback"
    if rc == 0:
        return "accepted"
    lines = [line for line in output.splitlines() if line.strip()]
    return "refused" if lines else "traceback"


def run_cli(case: CliCase, cwd: Path, timeout_s: int) -> dict:
    t0 = time.perf_counter()
    try:
        p = subprocess.run([str(BIN / case.cli), *case.args], cwd=cwd, capture_output=True, text=True,
                           timeout=timeout_s, env=_env(), stdin=subprocess.DEVNULL)
        rc, output = p.returncode, p.stdout + p.stderr
    except subprocess.TimeoutExpired as e:
        rc, output = None, (e.stdout or b"").decode(errors="replace") + (e.stderr or b"").decode(errors="replace")
    return {"cli": case.cli, "case": case.label, "verdict": classify_cli(rc, output), "exit": rc,
            "last_line": _message(output)[:300], "seconds": round(time.perf_counter() - t0, 1)}


def _message(output: str) -> str:
    """The line that says what went wrong: the last "...Error: ..." / "error:" line, else the last line
    (Hydra ends with a hint about HYDRA_FULL_ERROR after the message)."""
    lines = [line.strip() for line in output.splitlines() if line.strip() and "HYDRA_FULL_ERROR" not in line]
    errors = [line for line in lines if "Error" in line.split(":", 1)[0] or "error:" in line]
    return (errors or lines or [""])[-1]


def run_cli_cases(timeout_s: int) -> tuple[dict, list[dict]]:
    scratch = Path(tempfile.mkdtemp(prefix="mrt_bad_input_"))
    try:
        files = _files(scratch)
        ckpt = _checkpoint(scratch, timeout_s)
        print(f"reference checkpoint for the truncated cases: {ckpt}", flush=True)
        results = []
        for case in cli_cases(files, ckpt, scratch):
            cwd = scratch / f"cwd{len(results)}"
            cwd.mkdir()
            r = run_cli(case, cwd, timeout_s)
            results.append(r)
            print(f"  {case.cli} {case.label}: {r['verdict']} (exit {r['exit']}, {r['seconds']} s): {r['last_line'][:160]}",
                  flush=True)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    summary = {}
    for cli in dict.fromkeys(r["cli"] for r in results):
        mine = [r for r in results if r["cli"] == cli]
        counts = collections.Counter(r["verdict"] for r in mine)
        summary[cli] = {"tried": len(mine), **{v: counts[v] for v in VERDICTS},
                        "not_refused": [r for r in mine if r["verdict"] != "refused"]}
    return summary, results


# ----------------------------------------------------------------------------- record


def write_results_md(record: dict) -> None:
    runs = record.get("runs") or {}
    if len({json.dumps(r, sort_keys=True) for r in runs.values()}) > 1:  # the halves run apart (--only)
        where = "; ".join(f"{part}: {r['machine']}, commit {r['commit']}, {r['date']}" for part, r in runs.items())
    else:
        where = f"Machine: {record['machine']}; commit {record['commit']}; {record['date']}"
    timeout = (runs.get("clis") or record)["timeout_s"]
    lines = ["## Bad input (`benchmarks/bad_input.py`)", "",
             f"{where}. Env cases: the tables of "
             "`mrt_envs.validation_cases` (argument x bad value per env view: wrong types, non-finite and "
             "out-of-range numbers for every config field and option, bad seeds, devices, actions), run in "
             "one process; refused clearly = a ValueError / TypeError from mrt_envs naming the argument. "
             "CLI cases: bad arguments, seeds and files (missing, empty, random bytes, truncated), each a "
             f"subprocess with a {timeout} s timeout; refused clearly = non-zero exit, a message, "
             "no traceback. Traceback = an error from inside torch / numpy / gymnasium or one that does not name "
             "the argument (envs), \"Traceback\" in the output (CLIs).", "",
             "| env / CLI | cases tried | refused clearly | accepted silently | hangs | tracebacks |",
             "|---|---:|---:|---:|---:|---:|"]
    for part in ("envs", "clis"):
        for name, r in record.get(part, {}).items():
            lines.append(f"| {name} | {r['tried']} | {r['refused']} | {r['accepted']} | {r['hang']} | {r['traceback']} |")
    rows = [(n, c) for part in ("envs", "clis") for n, r in record.get(part, {}).items() for c in r["not_refused"]]
    if rows:
        lines += ["", "Not refused clearly:", ""]
        for name, c in rows:
            what = c.get("case")
            detail = c.get("error") or c.get("last_line") or ""
            lines.append(f"- {name}, {what}: {c['verdict']}" + (f" ({detail[:200]})" if detail else ""))
    _common.write_section("bad-input", lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--only", choices=("envs", "clis"), help="run one half (the record keeps the other half's figures)")
    p.add_argument("--timeout", type=int, default=90, help="seconds per case before it counts as a hang (default 90)")
    p.add_argument("--no-record", action="store_true", help="do not rewrite RESULTS.md and the JSON")
    args = p.parse_args()
    out = HERE / "results" / "bad_input.json"
    record = json.loads(out.read_text()) if out.exists() and args.only else {}
    run = dict(machine=_common.machine(), commit=_common.git_commit(), timeout_s=args.timeout,
               date=time.strftime("%Y-%m-%d"))
    for part in ("envs", "clis"):  # the half --only keeps: its own run's machine, commit and date
        if part not in record.get("runs", {}) and part in record:
            record.setdefault("runs", {})[part] = {k: record[k] for k in run if k in record}
    record.update(run)
    if args.only in (None, "envs"):
        record["envs"] = run_env_tables(args.timeout)
        record.setdefault("runs", {})["envs"] = run
    if args.only in (None, "clis"):
        record["clis"], record["cli_cases"] = run_cli_cases(args.timeout)
        record.setdefault("runs", {})["clis"] = run
    if args.no_record:
        return
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(record, indent=2, default=str) + "\n")
    write_results_md(record)
    print(f"-> {out}, {HERE / 'RESULTS.md'}")


if __name__ == "__main__":
    main()
