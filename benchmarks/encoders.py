"""Encoder speed on CPU: forward + backward seconds of each GridPath encoder on a batch of random
label maps (the reason ``compact`` is the default encoder; moved here from ``mrt_train.networks``).

Run:  .venv/bin/python benchmarks/encoders.py            # every encoder, printed
      .venv/bin/python benchmarks/encoders.py --update   # gridpath_best's update: 4 frames vs the newest 1

Measured on 2 shared cores: ~50 ms for a 64-batch of the compact 4x43x75 encoder, ~0.6 s for
fig. 3.8's conv net and > 10 s for the ResNets at 4x172x300. ``--update`` times what one DDQN
gradient step of the ``gridpath_best`` net costs (the dueling compact net on the 4 x 47 x 79
observation: a forward pass with gradients, two without for the double-DQN target, backward and
Adam) with all 4 frames and with ``network.frames=1``, interleaved, and writes the medians and
their ratio to RESULTS.md ("Encoders").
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


def main() -> None:
    import argparse
    import statistics

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--update", action="store_true", help="time gridpath_best's update (4 frames vs 1; batch 32, 64) into RESULTS.md")
    p.add_argument("--rounds", type=int, default=40)
    p.add_argument("--no-record", action="store_true", help="print only")
    args = p.parse_args()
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
