"""Env throughput: steps per second of every env family, batched and single, on this machine.

Run:  .venv/bin/python benchmarks/env_throughput.py [--quick] [--threads 2] [--repeats 5]
          [--pogema-python benchmarks/.venv-pogema/bin/python]

Every figure is the median over `--repeats` timed runs of random in-bounds actions (drawn
before timing), with auto-reset of finished worlds inside the timed loop, after a warm-up
that also fills the map banks. "core" times the batched core alone; "torchrl" times
`make_batched(...)` through TorchRL's `step_and_maybe_reset` (what a collector calls);
"gymnasium" times `gym.make(...)` with its default wrappers. Results go to
benchmarks/results/env_throughput.json, a PNG of the scaling curve, and the section of
benchmarks/RESULTS.md between the env-throughput markers.

Peer (issue 12): POGEMA 1.4.0 pins gymnasium 0.28, so it runs in its own venv, made once with
    python3 -m venv benchmarks/.venv-pogema && benchmarks/.venv-pogema/bin/pip install pogema==1.4.0
(``--make-pogema-venv`` runs these two commands). With it, the GridPath single Gymnasium env and
the core at 64 envs are timed beside POGEMA's single-agent env and its 64 agents in one map
(24 x 40, density 0.1, obs_radius 5, 1000 steps), run by run in turn (ABBA), the peer in a
worker process that times its own loop; the figures are medians and the ratios those of medians.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import torch

import mrt_envs
from mrt_envs.envs.factories import grid_core, path_follow_core, point_follow_core
from mrt_envs.formation_v0 import build_formation_core

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import HERE, git_commit, load_average, machine, write_section  # noqa: E402
GOALS = {  # issue 2, part 5; GridPath's from issue 12, part 3
    "GridPath compact, 4096 envs (core)": 600_000,
    "GridPath single Gymnasium env": 10_000,
    "PathFollow batched (robot-steps/s)": 5_000_000,
    "PointFollow batched (robot-steps/s)": 5_000_000,
    "Formation batched (env-steps/s)": 1_000_000,
    "GridPath single env / POGEMA single-agent (ratio)": 1.3,
}


def make_core(family: str, n: int):
    if family == "grid":
        return grid_core(n, max_steps=1000)
    if family == "path":
        return path_follow_core(n, max_steps=400)
    if family == "point":
        return point_follow_core(n, max_steps=600)
    return build_formation_core(n, None, None, None, 600, "cpu", {})[0]


def random_actions(core, family: str, k: int = 8) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    if family == "grid":
        return [torch.randint(0, 8, (core.num_envs,), generator=g) for _ in range(k)]
    shape = (core.num_envs, 2) if family == "path" else (core.num_envs, core.n, 2)
    u = [torch.rand(shape, generator=g) * 2 - 1 for _ in range(k)]
    return [a * core.high for a in u]


def median_rate(run, steps: int, n: int, repeats: int) -> float:
    """Median of `repeats` timings of `run(steps)`, as env-steps per second (n envs per step)."""
    rates = []
    for _ in range(repeats):
        t = time.perf_counter()
        run(steps)
        rates.append(n * steps / (time.perf_counter() - t))
    return statistics.median(rates)


def core_stepper(family: str, n: int):
    """``run(k)``: k steps of a seeded core of ``n`` worlds with random in-bounds actions, finished
    worlds reset in the loop (the timed work of ``time_core`` and of benchmarks/peers.py)."""
    core = make_core(family, n)
    core.seed(0)
    core.reset()
    acts = random_actions(core, family)

    def run(k: int) -> None:
        for i in range(k):
            out = core.step(acts[i % len(acts)])
            done = out[1] | out[2]
            if bool(done.any()):
                core.reset(done)
            core.observation()

    return run


def time_core(family: str, n: int, steps: int, repeats: int) -> float:
    """Median env-steps/s of the core with auto-reset."""
    run = core_stepper(family, n)
    run(max(steps // 2, 5))  # warm-up (fills the map bank)
    return median_rate(run, steps, n, repeats)


def time_torchrl(env_id: str, n: int, steps: int, repeats: int) -> float:
    env = mrt_envs.make_batched(env_id, n)
    env.set_seed(0)
    td = env.reset()
    key = ("agents", "action") if env_id.endswith("Formation-v0") else "action"
    acts = [env.full_action_spec[key].rand() for _ in range(8)]

    def run(k: int):
        nonlocal td
        for i in range(k):
            td.set(key, acts[i % len(acts)])
            _, td = env.step_and_maybe_reset(td)

    run(max(steps // 2, 5))
    return median_rate(run, steps, n, repeats)


def time_gym(env_id: str, steps: int, repeats: int) -> float:
    run = gym_stepper(env_id)
    run(steps // 4)
    return median_rate(run, steps, 1, repeats)


POGEMA_VENV = HERE / ".venv-pogema"
POGEMA_WORKER = r"""
import sys, time
import numpy as np
from pogema import GridConfig, pogema_v0

def make(agents):
    kw = dict(width=40, height=24, num_agents=agents, density=0.1, obs_radius=5, max_episode_steps=1000, seed=0)
    return pogema_v0(GridConfig(**kw, integration="gymnasium")) if agents == 1 else pogema_v0(GridConfig(**kw))

envs, acts = {}, np.random.default_rng(0).integers(0, 5, (64, 64))
for line in sys.stdin:
    agents, steps = map(int, line.split())
    if agents not in envs:
        envs[agents] = make(agents)
        envs[agents].reset(seed=0)
    env = envs[agents]
    t = time.perf_counter()
    for i in range(steps):
        a = int(acts[i % 64, 0]) if agents == 1 else acts[i % 64, :agents].tolist()
        _, _, term, trunc, _ = env.step(a)
        if (term or trunc) if agents == 1 else (all(term) or all(trunc)):
            env.reset()
    print(agents * steps / (time.perf_counter() - t), flush=True)
"""


class PogemaPeer:
    """POGEMA timed in its own venv's Python: ``rate(agents, steps)`` runs ``steps`` steps of random
    actions (auto-reset) in the worker and returns its agent-steps/s."""

    def __init__(self, python: Path) -> None:
        self.proc = subprocess.Popen([str(python), "-c", POGEMA_WORKER], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, text=True)
        version = subprocess.run([str(python), "-c", "import pogema; print(pogema.__version__)"],
                                 capture_output=True, text=True, check=True)
        self.version = version.stdout.strip()

    def rate(self, agents: int, steps: int) -> float:
        self.proc.stdin.write(f"{agents} {steps}\n")
        self.proc.stdin.flush()
        return float(self.proc.stdout.readline())

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait()


def make_pogema_venv(path: Path = POGEMA_VENV) -> Path:
    """The peer's venv (the two commands of the module docstring); returns its Python."""
    subprocess.run(["python3", "-m", "venv", str(path)], check=True)
    subprocess.run([str(path / "bin" / "pip"), "install", "pogema==1.4.0"], check=True)
    return path / "bin" / "python"


def side_by_side(ours, peer, repeats: int) -> tuple[list[float], list[float]]:
    """ABBA: ours first in even runs, the peer first in odd ones; each a callable returning a rate."""
    a, b = [], []
    for k in range(repeats):
        for who in ((ours, peer) if k % 2 == 0 else (peer, ours)):
            (a if who is ours else b).append(who())
    return a, b


def timed(run, steps: int, n: int):
    def rate() -> float:
        t = time.perf_counter()
        run(steps)
        return n * steps / (time.perf_counter() - t)
    return rate


def gym_stepper(env_id: str):
    env = gym.make(env_id)
    env.reset(seed=0)
    env.action_space.seed(0)
    acts = [env.action_space.sample() for _ in range(64)]

    def run(k: int):
        for i in range(k):
            _, _, term, trunc, _ = env.step(acts[i % 64])
            if term or trunc:
                env.reset()

    return run


def time_peers(peer: PogemaPeer, quick: bool, repeats: int) -> dict[str, float]:
    """Ours and POGEMA side by side: single env, and 64 of our envs against 64 agents in one map."""
    steps = 2000 if quick else 20000
    single = gym_stepper("mrt_envs/GridPath-v0")
    single(steps // 4)
    peer.rate(1, steps // 4)
    ours1, peer1 = side_by_side(timed(single, steps, 1), lambda: peer.rate(1, steps), repeats)
    core = core_stepper("grid", 64)
    multi_steps = 200 if quick else 2000
    core(multi_steps // 4)
    peer.rate(64, multi_steps // 4)
    ours64, peer64 = side_by_side(timed(core, multi_steps, 64), lambda: peer.rate(64, multi_steps), repeats)
    m = statistics.median
    return {
        "GridPath single Gymnasium env (beside POGEMA)": m(ours1),
        f"POGEMA {peer.version} single-agent env, 24 x 40 (peer)": m(peer1),
        "GridPath single env / POGEMA single-agent (ratio)": m(ours1) / m(peer1),
        "GridPath core, 64 envs (beside POGEMA)": m(ours64),
        f"POGEMA {peer.version}, 64 agents in one 24 x 40 map (agent-steps/s, peer)": m(peer64),
        "GridPath core 64 envs / POGEMA 64 agents (ratio)": m(ours64) / m(peer64),
    }


def steps_for(n: int, quick: bool) -> int:
    budget = 2e5 if quick else 1e6  # env-steps per timed run
    return int(max(10, min(2000, budget // n)))


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads (the issue's goals use 2)")
    p.add_argument("--repeats", type=int, default=5,
                   help="timed runs per figure; the median is reported (this shared VM varies up to 2x run to run)")
    p.add_argument("--quick", action="store_true", help="short runs and a short scaling curve (smoke test)")
    p.add_argument("--out", type=Path, default=HERE / "results", help="folder for the JSON and PNG")
    p.add_argument("--no-record", action="store_true", help="do not rewrite benchmarks/RESULTS.md")
    p.add_argument("--pogema-python", type=Path, default=POGEMA_VENV / "bin" / "python",
                   help="Python of a venv with pogema 1.4.0 (the peer); skipped when it does not exist")
    p.add_argument("--make-pogema-venv", action="store_true", help="create benchmarks/.venv-pogema first")
    args = p.parse_args(argv)
    if args.make_pogema_venv:
        args.pogema_python = make_pogema_venv()
    torch.set_num_threads(args.threads)
    rep = 2 if args.quick else args.repeats
    # the issue asks for the curve from 1 to 16384; 65536 shows where the motion cores saturate
    sizes = [1, 16, 256, 4096] if args.quick else [1, 4, 16, 64, 256, 1024, 4096, 16384, 65536]
    families = {"grid": "GridPath", "path": "PathFollow", "point": "PointFollow", "formation": "Formation"}
    print(f"machine: {machine()}")
    load_before = load_average()

    scaling: dict[str, dict[int, float]] = {f: {} for f in families}
    for fam, name in families.items():
        for n in sizes:
            if fam == "grid" and n > 16384:
                continue  # 65536 GridPath observation stacks alone would take ~4 GB
            rate = time_core(fam, n, steps_for(n, args.quick), rep)
            scaling[fam][n] = rate
            print(f"  {name:12s} core  num_envs={n:6d}  {rate:14,.0f} env-steps/s")

    big = 16384 if not args.quick else 4096
    headline = {
        "GridPath compact, 4096 envs (core)": scaling["grid"][4096],  # the curve's point, not a second run
        "GridPath compact, 4096 envs (torchrl)": time_torchrl("mrt_envs/GridPath-v0", 4096, steps_for(4096, args.quick), rep),
        "GridPath single Gymnasium env": time_gym("mrt_envs/GridPath-v0", 2000 if args.quick else 20000, rep),
        "PathFollow single Gymnasium env": time_gym("mrt_envs/PathFollow-v0", 1000 if args.quick else 10000, rep),
        "PointFollow single Gymnasium env": time_gym("mrt_envs/PointFollow-v0", 1000 if args.quick else 10000, rep),
        "PathFollow batched (robot-steps/s)": max(scaling["path"].values()),
        "PointFollow batched (robot-steps/s)": max(scaling["point"].values()),
        "Formation batched (env-steps/s)": max(scaling["formation"].values()),
        f"PathFollow {big} envs (torchrl)": time_torchrl("mrt_envs/PathFollow-v0", big, steps_for(big, args.quick), rep),
        f"Formation {big} envs (torchrl)": time_torchrl("mrt_envs/Formation-v0", big, steps_for(big, args.quick), rep),
    }
    if args.pogema_python.exists():
        peer = PogemaPeer(args.pogema_python)
        headline.update(time_peers(peer, args.quick, rep))
        peer.close()
    else:
        print(f"POGEMA peer skipped: no {args.pogema_python} (see --make-pogema-venv)")
    best_at = {f: max(scaling[f], key=scaling[f].get) for f in families}
    for k, v in headline.items():
        goal = GOALS.get(k)
        mark = "" if goal is None else ("  (goal {:,}: {})".format(goal, "met" if v >= goal else "NOT met"))
        print(f"{k:42s} {v:14,.2f}{mark}" if "ratio" in k else f"{k:42s} {v:14,.0f}{mark}")

    args.out.mkdir(parents=True, exist_ok=True)
    record = {"machine": machine(), "load_before": load_before, "load_after": load_average(), "threads": args.threads, "repeats": rep, "quick": args.quick,
              "scaling": {families[f]: scaling[f] for f in families}, "headline": headline, "best_at": best_at}
    (args.out / "env_throughput.json").write_text(json.dumps(record, indent=2))
    png = args.out / "env_scaling.png"
    plot(scaling, families, png)
    print(f"wrote {args.out / 'env_throughput.json'} and {png}")
    if not args.no_record and not args.quick:
        write_results_md(record, families, sizes, best_at)
        print(f"updated {HERE / 'RESULTS.md'}")


def plot(scaling, families, png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for fam, name in families.items():
        xs = sorted(scaling[fam])
        ax.loglog(xs, [scaling[fam][x] for x in xs], marker="o", label=name)
    ax.set_xlabel("num_envs (batch size)")
    ax.set_ylabel("env-steps / s (median)")
    ax.set_title("Batched core throughput, random actions, auto-reset")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(png, dpi=120)
    plt.close(fig)


def write_results_md(record, families, sizes, best_at) -> None:
    lines = ["## Env throughput (`benchmarks/env_throughput.py`)", ""]
    lines.append(f"Machine: {record['machine']}; commit {git_commit()}; median of {record['repeats']} runs; "
                 f"1-minute load average {record['load_before']:.1f} before, {record['load_after']:.1f} after.")
    lines.append("")
    lines.append("| figure | steps/s | goal |")
    lines.append("|---|---:|---|")
    for k, v in record["headline"].items():
        goal = GOALS.get(k)
        g = "" if goal is None else f">= {goal:,} ({'met' if v >= goal else 'NOT met'})"
        lines.append(f"| {k} | {v:,.2f} | {g} |" if "ratio" in k else f"| {k} | {v:,.0f} | {g} |")
    lines.append("")
    lines.append("Batched figures take the best batch size of the scaling curve: " + ", ".join(
        f"{families[f]} at {best_at[f]}" for f in families) + ".")
    lines.append("")
    lines.append("Scaling (core, env-steps/s; a formation env-step moves 3 robots):")
    lines.append("")
    lines.append("| num_envs | " + " | ".join(families.values()) + " |")
    lines.append("|---:|" + "---:|" * len(families))
    for n in sizes:
        cells = [record["scaling"][families[f]].get(n) for f in families]
        lines.append(f"| {n} | " + " | ".join("-" if c is None else f"{c:,.0f}" for c in cells) + " |")
    lines.append("")
    lines.append("![scaling](results/env_scaling.png)")
    write_section("env-throughput", lines)


if __name__ == "__main__":
    main()
