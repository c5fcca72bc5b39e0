"""Encoder speed on CPU: forward + backward seconds of each GridPath encoder on a batch of random
label maps (the reason ``compact`` is the default encoder; moved here from ``mrt_train.networks``).

Run:  .venv/bin/python benchmarks/encoders.py            # every encoder, printed
      .venv/bin/python benchmarks/encoders.py --update   # gridpath_best's update: 4 frames vs the newest 1
      .venv/bin/python benchmarks/encoders.py --step     # the trainer's whole update: margin pass, mirror

Measured on 2 shared cores: ~50 ms for a 64-batch of the compact 4x43x75 encoder, ~0.6 s for
fig. 3.8's conv net and > 10 s for the ResNets at 4x172x300. ``--update`` times what one DDQN
gradient step of the ``gridpath_best`` net costs (the dueling compact net on the 4 x 47 x 79
observation: a forward pass with gradients, two without for the double-DQN target, backward and
Adam) with all 4 frames and with ``network.frames=1``, interleaved, and writes the medians and
their ratio to RESULTS.md ("Encoders"). ``--step`` times the trainer's own update (``make_dqn``'s
closure on 64 transitions sampled from gridpath_best's env: DQNLoss, the margin loss, clip, Adam)
with the margin loss on a second pass over the states (``margin_own_pass=True``, before) and on
DQNLoss's pass (``dqn.OnlineQ``, after), and with ``buffer.mirror`` on, interleaved, into
RESULTS.md ("Update step").
"""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence
from pathlib import Path

import torch
from torch import nn

from mrt_train.networks import DuelingQNet, make_grid_net

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import git_commit, load_average, machine, write_section  # noqa: E402


def time_forward_backward(net: nn.Module, obs: torch.Tensor, repeats: int = 5) -> float:
    """Mean seconds of one forward + backward pass of ``net`` on ``obs`` (after one warm-up)."""
    net.train()
    for i in range(repeats + 1):
        if i == 1:
            start = time.perf_counter()
        out = net(obs)
        out = out[0] if isinstance(out, tuple) else out
        out.float().mean().backward()
        net.zero_grad(set_to_none=True)
    return (time.perf_counter() - start) / repeats


def encoder_timings(batch: int = 64, repeats: int = 3, names: Sequence[str] = ("compact", "conv", "resnet18", "resnet50"),
                    shapes: dict[str, Sequence[int]] | None = None) -> dict[str, float]:
    """Forward+backward seconds per batch for each encoder on random label maps."""
    shapes = shapes or {"compact": (4, 43, 75), "conv": (4, 172, 300), "resnet18": (4, 172, 300),
                        "resnet50": (4, 172, 300)}
    out = {}
    gen = torch.Generator().manual_seed(0)
    for name in names:
        shape = tuple(shapes[name])
        net = make_grid_net(name, shape, 8)
        obs = torch.randint(-1, 3, (batch, *shape), generator=gen).to(torch.int8)
        out[f"{name}{list(shape)}"] = time_forward_backward(net, obs, repeats)
    return out


def update_timings(variants: Sequence[tuple[int, int]] = ((4, 32), (1, 32), (1, 64)), rounds: int = 40,
                   shape: Sequence[int] = (4, 47, 79)) -> dict[tuple[int, int], list[float]]:
    """Seconds of one DDQN update of gridpath_best's dueling compact net per (``network.frames``,
    batch) variant, ``rounds`` each, interleaved (one update of each variant per round, after a
    warm-up)."""
    gen = torch.Generator().manual_seed(0)
    times: dict[tuple[int, int], list[float]] = {v: [] for v in variants}
    obs = {v: torch.randint(-1, 3, (v[1], *shape), generator=gen).to(torch.int8) for v in variants}
    nets = {v: DuelingQNet(make_grid_net("compact", shape, None, frames=v[0], head_cells=[256]), 8) for v in variants}
    optims = {v: torch.optim.Adam(net.parameters(), lr=5e-4) for v, net in nets.items()}
    for r in range(rounds + 1):
        for v, net in nets.items():
            start = time.perf_counter()
            q = net(obs[v])
            with torch.no_grad():  # double DQN: the online net's and the target net's Q of the next states
                net(obs[v]), net(obs[v])
            q.mean().backward()
            optims[v].step()
            optims[v].zero_grad(set_to_none=True)
            if r:
                times[v].append(time.perf_counter() - start)
    return times


def step_timings(rounds: int = 40) -> dict[str, list[float]]:
    """Seconds of one call of the trainer's update (``make_dqn(...).update``) on a batch of 64
    transitions of gridpath_best's env, per variant, ``rounds`` each, interleaved after a warm-up."""
    from mrt_train.algorithms.dqn import make_dqn
    from mrt_train.common import make_env, setup
    from mrt_train.config import load_config

    variants = {"margin on a second pass (before)": ([], True), "margin on DQNLoss's pass (OnlineQ)": ([], False),
                "OnlineQ + buffer.mirror": (["buffer.mirror=true"], False)}
    updates, batch = {}, None
    for name, (overrides, own_pass) in variants.items():
        cfg = load_config("gridpath_best", ["logger.backend=''", "checkpoint.dir=''", "env.num_envs=8", *overrides])
        setup(cfg)
        env = make_env(cfg.env, 0)
        parts = make_dqn(cfg, env, margin_own_pass=own_pass)
        if batch is None:  # 64 transitions of an epsilon-greedy rollout, the same for every variant
            batch = env.rollout(8, parts.exploration_policy).reshape(-1).contiguous()
        updates[name] = parts.update
    times: dict[str, list[float]] = {name: [] for name in variants}
    for r in range(rounds + 1):
        for name, update in updates.items():
            start = time.perf_counter()
            update(batch.clone())
            if r:
                times[name].append(time.perf_counter() - start)
    return times


def main() -> None:
    import argparse
    import statistics

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--update", action="store_true", help="time gridpath_best's update (4 frames vs 1; batch 32, 64) into RESULTS.md")
    p.add_argument("--step", action="store_true", help="time the trainer's update: margin pass before / after, mirror, into RESULTS.md")
    p.add_argument("--rounds", type=int, default=40)
    p.add_argument("--no-record", action="store_true", help="print only")
    args = p.parse_args()
    if args.step:
        torch.set_num_threads(1)
        before = load_average()
        times = step_timings(rounds=args.rounds)
        med = {k: statistics.median(v) * 1e3 for k, v in times.items()}
        names = list(times)
        lines = ["## Update step: the trainer's gridpath_best update, the margin's second pass vs OnlineQ (`benchmarks/encoders.py --step`)",
                 "", f"Machine: {machine()}; commit {git_commit()}; median of {args.rounds} interleaved calls of "
                 f"`make_dqn(cfg, env).update` per variant on the same 64 sampled transitions (DQNLoss, DQfD margin "
                 f"on every state, gradient clip, Adam); 1-minute load average {before:.1f} before, "
                 f"{load_average():.1f} after.", "", "| variant | ms per update (median) | min - max |", "|---|---:|---:|"]
        for name, v in times.items():
            lines.append(f"| {name} | {med[name]:.1f} | {min(v) * 1e3:.1f} - {max(v) * 1e3:.1f} |")
        lines += ["", f"Ratios: OnlineQ makes the update {med[names[0]] / med[names[1]]:.2f}x cheaper; the mirror "
                      f"augmentation costs {med[names[2]] / med[names[1]]:.2f}x the update without it."]
        print("\n".join(lines))
        if not args.no_record:
            print(f"wrote {write_section('update_step', lines)}")
        return
    if not args.update:
        torch.set_num_threads(max(1, torch.get_num_threads()))
        for key, seconds in encoder_timings().items():
            print(f"{key:28s} forward+backward, batch 64: {seconds * 1e3:8.1f} ms")
        return
    torch.set_num_threads(1)
    before = load_average()
    times = update_timings(rounds=args.rounds)
    med = {k: statistics.median(v) * 1e3 for k, v in times.items()}
    lines = ["## Encoders: one gridpath_best update, all 4 frames vs `network.frames=1` (`benchmarks/encoders.py --update`)",
             "", f"Machine: {machine()}; commit {git_commit()}; median of {args.rounds} interleaved updates per variant "
             f"(4 x 47 x 79 observation, dueling compact net: forward with gradients, two target "
             f"forwards, backward, Adam); 1-minute load average {before:.1f} before, {load_average():.1f} after.", "",
             "| network.frames | batch | ms per update (median) | min - max |", "|---|---:|---:|---:|"]
    for (k, b), v in times.items():
        lines.append(f"| {k} | {b} | {med[k, b]:.1f} | {min(v) * 1e3:.1f} - {max(v) * 1e3:.1f} |")
    lines += ["", f"Ratios: at batch 32 the newest frame alone makes an update {med[4, 32] / med[1, 32]:.2f}x cheaper; "
                  f"gridpath_best's update (1 frame, batch 64) costs {med[1, 64] / med[4, 32]:.2f}x the old "
                  "preset's (4 frames, batch 32)."]
    print("\n".join(lines))
    if not args.no_record:
        print(f"wrote {write_section('encoders', lines)}")


if __name__ == "__main__":
    main()
