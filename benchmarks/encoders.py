"""Encoder speed on CPU: forward + backward seconds of each GridPath encoder on a batch of random
label maps (the reason ``compact`` is the default encoder; moved here from ``mrt_train.networks``).

Run:  .venv/bin/python benchmarks/encoders.py

Measured on 2 shared cores: ~50 ms for a 64-batch of the compact 4x43x75 encoder, ~0.6 s for
fig. 3.8's conv net and > 10 s for the ResNets at 4x172x300.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import torch
from torch import nn

from mrt_train.networks import make_grid_net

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


if __name__ == "__main__":
    torch.set_num_threads(max(1, torch.get_num_threads()))
    for key, seconds in encoder_timings().items():
        print(f"{key:28s} forward+backward, batch 64: {seconds * 1e3:8.1f} ms")
