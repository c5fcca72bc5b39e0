"""The radio link against garbage, and the loop against injected faults.

Run:  OMP_NUM_THREADS=1 .venv/bin/python benchmarks/link_faults.py [--bytes 1e9] [--no-record]

Pinned to one CPU core. Figures:

- garbage acceptance of ``protocol.Decoder``: computed (start byte 2^-8, a (length, type) pair
  that matches 2/2^16, version 2^-8, CRC-16 2^-16: 2^-47 per random byte), and measured: the
  accepted frames in ``--bytes`` random bytes (0 expected; the rule of three gives the 95 %
  upper bound 3/N), and the checksum stage alone on random candidates whose header is valid
  (the fraction that passes, against 2^-16 = 1.53e-5);
- truncated frames: a stream of valid frames, half of them behind a truncated copy: valid
  frames lost, spurious frames returned;
- decoder throughput [MB/s] on CPython, per input kind, median of 5 runs of 4 MiB fed in
  4096-byte chunks (as from a serial port);
- faults: one SIL run of the short scenario per fault (disturbance on, 960 x 540 webcam), the
  time from the fault to every car standing still (true poses), the stop kind, how the stop
  was confirmed, and the one-line command that reproduces it.

Results go to benchmarks/results/link_faults.json and the section of benchmarks/RESULTS.md
between the link-faults markers.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import statistics
import sys
import tempfile
import time
from pathlib import Path

import cv2
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
import _common  # noqa: E402
from _common import HERE  # noqa: E402

from mrt_deploy import protocol  # noqa: E402
from mrt_deploy.protocol import FRAME_LEN, Decoder, encode  # noqa: E402

FAULTS = ("policy-nan@1s", "robot-hidden:1@2s", "camera-freeze@3s", "usb-unplug@4s",
          "link-drop@5s")
SIM_ARGS = "--short --disturbance --camera-width 960 --top-view-px-per-mm 0.5 --no-video"
GOAL_GARBAGE_PER_BYTE = 1e-9
GOAL_MB_S = 1.0


def computed_rate() -> float:
    pairs = len(protocol.PAYLOAD_LEN)  # (length, type) pairs that pass, of 2^16
    return 2.0 ** -8 * (pairs / 2.0 ** 16) * 2.0 ** -8 * 2.0 ** -16


def measured_garbage(n_bytes: int, seed: int = 0, chunk: int = 1 << 24) -> dict:
    rng = random.Random(seed)
    d = Decoder(accept=(protocol.MSG_WHEELS, protocol.MSG_STATUS))
    accepted, done, t0 = 0, 0, time.perf_counter()
    while done < n_bytes:
        block = rng.randbytes(min(chunk, n_bytes - done))
        for k in range(0, len(block), 1 << 16):
            accepted += len(d.feed(block[k:k + (1 << 16)]))
        done += len(block)
    return {"bytes": done, "accepted": accepted, "foreign_versions": d.foreign_versions,
            "candidates": d.bad_headers + d.bad_checksums, "bad_checksums": d.bad_checksums,
            "upper_95_per_byte": 3.0 / done if accepted == 0 else None,
            "seconds": time.perf_counter() - t0}


def measured_crc_stage(n: int, seed: int = 1) -> dict:
    """Random candidates with a valid header: the fraction whose checksum passes."""
    rng = random.Random(seed)
    passed = 0
    extra = protocol._EXTRA[protocol.MSG_WHEELS]
    for _ in range(n):
        body = bytes((protocol.WHEELS_LEN, protocol.VERSION, rng.randrange(256),
                      protocol.MSG_WHEELS)) + rng.randbytes(protocol.WHEELS_LEN)
        crc = rng.randrange(65536)
        if protocol.crc16(extra, protocol.crc16(body)) == crc:
            passed += 1
    half = 1.96 * passed ** 0.5 / n  # normal approximation of the Poisson count
    return {"candidates": n, "passed": passed, "rate": passed / n, "expected": 2.0 ** -16,
            "ci95": [max(0.0, passed / n - half), passed / n + half]}


def truncation(n_frames: int, seed: int = 5) -> dict:
    """`n_frames` valid frames, each behind a truncated copy (1 .. FRAME_LEN - 1 bytes) with
    probability 1/2, fed to a `Decoder` in 4096-byte chunks: the valid frames lost, the spurious
    ones returned, whether exactly the valid ones came out in order, the bytes left pending."""
    rng = random.Random(seed)
    stream, wanted = bytearray(), []
    truncated = 0
    for i in range(n_frames):
        f = encode(rng.randrange(3), rng.randrange(-400, 401), rng.randrange(-400, 401), i % 256)
        if rng.random() < 0.5:
            stream += f[:rng.randrange(1, len(f))]
            truncated += 1
        stream += f
        wanted.append(f)
    d = Decoder()
    got = []
    for k in range(0, len(stream), 4096):
        got += d.feed(bytes(stream[k:k + 4096]))
    got_bytes = [g.encode() for g in got]
    matched = spurious = 0
    for g in got_bytes:  # in order: a returned frame is the next wanted one, or spurious
        if matched < len(wanted) and g == wanted[matched]:
            matched += 1
        else:
            spurious += 1
    return {"frames": n_frames, "truncated": truncated, "returned": len(got),
            "lost": len(wanted) - matched, "spurious": spurious, "in_order": got_bytes == wanted,
            "pending": d.pending()}


def inputs(size: int) -> dict[str, bytes]:
    return {
        "all start bytes (0xFD)": b"\xfd" * size,
        "all old start bytes (0xA5)": b"\xa5" * size,
        "random": random.Random(3).randbytes(size),
        "start + length pairs": b"\xfd\x05" * (size // 2),
        "valid headers, bad checksums": b"\xfd\x05\x02\x00\x01" * (size // 5),
        "valid frames": b"".join(encode(i % 3, i % 400, -(i % 400), i % 256)
                                 for i in range(size // FRAME_LEN)),
    }


def throughput(size: int = 4 << 20, runs: int = 5) -> dict[str, dict]:
    out = {}
    for name, data in inputs(size).items():
        rates = []
        for _ in range(runs):
            d = Decoder()
            t0 = time.perf_counter()
            for k in range(0, len(data), 4096):
                d.feed(data[k:k + 4096])
            rates.append(len(data) / (time.perf_counter() - t0) / 1e6)
        out[name] = {"median_mb_s": statistics.median(rates), "min_mb_s": min(rates),
                     "bytes": len(data)}
    return out


def fault_run(spec: str, out_dir: Path) -> dict:
    from mrt_deploy.faults import parse_fault
    from mrt_deploy.loop import LoopConfig
    from mrt_deploy.runlog import read_log
    from mrt_deploy.sil import run_sil, short_scenario

    fault = parse_fault(spec)
    t0 = time.perf_counter()
    run = run_sil(short_scenario(), out_dir=out_dir, disturbance=True, camera_width_px=960,
                  render_px_per_mm=0.5, top_view_px_per_mm=0.5, loop=LoopConfig(video=False),
                  faults=[fault])
    end = read_log(out_dir / "run.jsonl").end
    acted = run.faults[0]["t_s"]
    conf = end.get("stop_confirmation")
    return {"fault": spec, "command": f"mrt-deploy sim {SIM_ARGS} --fault {spec}",
            "stop": end["reason_kind"], "error": end.get("error"), "acted_s": acted,
            "stop_sent_s": end.get("stop_sent_s"),
            "confirmed": None if conf is None else f"{conf['by']} at {conf['t_s']:.2f} s",
            "stood_still_s": run.stood_still_s,
            "still_after_fault_s": None if run.stood_still_s is None else
            round(run.stood_still_s - fault.at_s, 6),
            "steps": end["steps"], "seconds": time.perf_counter() - t0}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--bytes", type=float, default=1e9, help="random bytes to decode (>= 1e7)")
    p.add_argument("--crc-candidates", type=int, default=4_000_000)
    p.add_argument("--truncation-frames", type=int, default=1_000_000)
    p.add_argument("--no-record", action="store_true", help="do not rewrite RESULTS.md")
    args = p.parse_args()
    cores = len(os.sched_getaffinity(0))
    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    name = _common.machine()  # before pinning: it names the cores the machine has
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    record = {"machine": f"{name}; pinned to 1 of the {cores} cores", "commit": _common.git_commit(),
              "load_before": _common.load_average(), "computed_per_byte": computed_rate()}
    print(f"computed garbage acceptance: {record['computed_per_byte']:.3g} per random byte")
    g = record["garbage"] = measured_garbage(int(args.bytes))
    print(f"measured: {g['accepted']} accepted frames in {g['bytes']:.3g} random bytes "
          f"({g['candidates']} candidates, {g['seconds']:.0f} s)", flush=True)
    c = record["crc_stage"] = measured_crc_stage(args.crc_candidates)
    print(f"CRC stage: {c['passed']} of {c['candidates']} valid-header candidates passed "
          f"({c['rate']:.3g}, expected {c['expected']:.3g})", flush=True)
    t = record["truncation"] = truncation(args.truncation_frames)
    print(f"truncation: {t['truncated']} truncated of {t['frames']}: lost {t['lost']}, "
          f"spurious {t['spurious']}", flush=True)
    record["throughput"] = throughput()
    for name, r in record["throughput"].items():
        print(f"throughput {name}: median {r['median_mb_s']:.1f} MB/s", flush=True)
    record["faults"] = []
    with tempfile.TemporaryDirectory() as tmp:
        for spec in FAULTS:
            r = fault_run(spec, Path(tmp) / spec.replace(":", "_").replace("@", "_"))
            record["faults"].append(r)
            print(f"fault {spec}: {r['stop']}, every car still {r['still_after_fault_s']:.2f} s "
                  f"after the fault", flush=True)
    record["load_after"] = _common.load_average()
    out = HERE / "results" / "link_faults.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(record, indent=1))
    if not args.no_record:
        _common.write_section("link-faults", section_lines(record))
        print(f"-> {out}, {_common.RESULTS_MD}")


def section_lines(r: dict) -> list[str]:
    g, c, t = r["garbage"], r["crc_stage"], r["truncation"]
    worst = min(v["median_mb_s"] for v in r["throughput"].values())
    bound = g["upper_95_per_byte"]
    lines = [
        "## Radio link and injected faults (`benchmarks/link_faults.py`)",
        "",
        f"Machine: {r['machine']}; commit {r['commit']}; 1-minute load average "
        f"{r['load_before']:.1f} before, {r['load_after']:.1f} after (a shared machine).",
        "",
        "Protocol v2 (`mrt_deploy/protocol.py`: start byte 0xFD, length, version, sequence, "
        "message type, CRC-16/CCITT-FALSE seeded per type).",
        "",
        "| figure | value | goal |",
        "|---|---|---|",
        f"| garbage acceptance, computed | {r['computed_per_byte']:.2g} frames per random byte "
        f"(one per {1 / r['computed_per_byte']:.2g} bytes) | < 1e-9 "
        f"({'met' if r['computed_per_byte'] < GOAL_GARBAGE_PER_BYTE else 'NOT met'}) |",
        f"| garbage acceptance, measured | {g['accepted']} accepted frames in {g['bytes']:.3g} "
        f"random bytes ({g['candidates']} candidates looked at)"
        + (f"; 95 % upper bound {bound:.2g} per byte" if bound is not None else "")
        + f" | < 1e-9 per byte, measured on >= 1e7 bytes "
        f"({'met: 0 accepted' if g['accepted'] == 0 and g['bytes'] >= 1e7 else 'NOT met'}"
        f"{'' if bound is None or bound < 1e-9 else '; the sample bounds the rate at ' + format(bound, '.1g') + ' only'}) |",
        f"| checksum stage alone | {c['passed']} of {c['candidates']:,} random candidates with "
        f"a valid header passed ({c['rate']:.3g}, 95 % interval {c['ci95'][0]:.2g}.."
        f"{c['ci95'][1]:.2g}; 2^-16 = {c['expected']:.3g}) | - |",
        f"| truncated frames | {t['truncated']:,} of {t['frames']:,} frames behind a truncated "
        f"copy: {t['lost']} valid frames lost, {t['spurious']} spurious, in order "
        f"{t['in_order']} | 0 lost "
        f"({'met' if t['lost'] == 0 and t['spurious'] == 0 else 'NOT met'}) |",
        f"| decoder throughput, worst input | {worst:.1f} MB/s | >= 1 MB/s "
        f"({'met' if worst >= GOAL_MB_S else 'NOT met'}) |",
        "",
        "Decoder throughput on CPython (4 MiB per input fed in 4096-byte chunks, median of 5 "
        "runs): " + "; ".join(f"{name} {v['median_mb_s']:.1f} MB/s"
                             for name, v in r["throughput"].items()) + ".",
        "",
        "Injected faults (SIL, short scenario, disturbance on: wheel gain/bias, 1 step of "
        "actuation delay, slip; the cars' firmware with its 300 ms watchdog; times simulated): "
        "the time from the fault to every car standing still (true poses).",
        "",
        "| fault | stop | stop frames sent | bridge confirmed | every car still at | after the fault | reproduce |",
        "|---|---|---|---|---:|---:|---|",
    ]
    for f in r["faults"]:
        stop = f["stop"] if not f["error"] else f"{f['stop']} ({f['error'].split(':')[0]})"
        sent = "-" if f["stop_sent_s"] is None else f"{f['stop_sent_s']:.2f} s"
        lines.append(f"| {f['fault']} | {stop} | {sent} | {f['confirmed'] or '-'} | "
                     f"{f['stood_still_s']:.2f} s | {f['still_after_fault_s']:.2f} s | "
                     f"`{f['command']}` |")
    return lines


if __name__ == "__main__":
    main()
