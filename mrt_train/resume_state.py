"""The checkpoint components that make a resume bit-exact, beside the learner's own (networks,
optimiser, counters: :mod:`mrt_train.checkpointing`): the training and eval envs' simulation
(:class:`EnvState`) and the TensorDict a local collector carries from one batch to the next
(:class:`CollectorState`). :class:`mrt_train.runner.RunTracker` adds them to a run's
checkpoint; which resumes are bit-exact, and what the others lose: :mod:`mrt_train.runner`.
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase, is_tensor_collection

from torchrl.collectors import Collector
from torchrl.envs import EnvBase, TransformedEnv

RESUME_STATE_COMPONENTS = ("env", "eval_env", "collector")  # what checkpoints written before them lack


def has_sim_state(env: EnvBase) -> bool:
    """True if ``env``'s base env puts its simulation into ``state_dict()`` (torch.nn.Module's
    extra-state protocol, the test ``Module.state_dict`` itself applies)."""
    base = env.base_env if isinstance(env, TransformedEnv) else env
    return type(base).get_extra_state is not torch.nn.Module.get_extra_state


class EnvState:
    """Checkpoint component: the simulation state of ``env``'s base env (``base_env.state_dict()``,
    plain tensors and JSON values), which TorchRL's ``TransformedEnv.state_dict()`` leaves out (it
    holds the transforms' buffers only). The transforms are not saved: this project's
    (InitTracker, RewardSum, ObservationNorm, ActionScaling) keep their running values in the
    collector's carried TensorDict (:class:`CollectorState`) and their constants come from the
    config. The base env must pass :func:`has_sim_state`."""

    def __init__(self, env: EnvBase) -> None:
        if not has_sim_state(env):
            raise TypeError(f"{type(env).__name__}: its base env keeps no simulation state in state_dict()")
        self.base_env = env.base_env if isinstance(env, TransformedEnv) else env

    def state_dict(self) -> dict[str, Any]:
        return dict(self.base_env.state_dict())

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.base_env.load_state_dict(state)


def tensordict_state(td: TensorDictBase) -> dict[str, Any]:
    """A TensorDict of tensors as plain values: batch sizes, device and ``[key path, tensor copy]``
    pairs (:func:`tensordict_from_state` inverts it). Non-tensor entries are refused."""
    entries, nested = [], []
    for key in td.keys(include_nested=True):
        path = [key] if isinstance(key, str) else list(key)
        value = td.get(key)
        if is_tensor_collection(value):
            if not isinstance(value, TensorDict):
                raise TypeError(f"tensordict_state: entry {key!r} is a {type(value).__name__}, not a tensor")
            nested.append([path, list(value.batch_size)])
        elif isinstance(value, torch.Tensor):
            entries.append([path, value.clone()])
        else:
            raise TypeError(f"tensordict_state: entry {key!r} is a {type(value).__name__}, not a tensor")
    return {"batch_size": list(td.batch_size), "device": None if td.device is None else str(td.device),
            "nested": nested, "entries": entries}


def tensordict_from_state(state: dict[str, Any]) -> TensorDict:
    device = state["device"]
    td = TensorDict({}, batch_size=state["batch_size"], device=device)
    for path, batch_size in sorted(state["nested"], key=lambda item: len(item[0])):
        td.set(tuple(path), TensorDict({}, batch_size=batch_size, device=device))
    for path, value in state["entries"]:
        td.set(tuple(path), value.clone() if device is None else value.to(device))
    return td


class CollectorState:
    """Checkpoint component: the TensorDict that a local TorchRL ``Collector`` carries from one
    batch to the next (the current observation, ``is_init``, the ``RewardSum`` accumulators, the
    OU noise state of DDPG): what its next batch starts from.

    TorchRL 0.14's public ``Collector.state_dict()`` holds the transforms' buffers, the policy's
    weights and the frame / iteration counters, not this TensorDict (its ``load_state_dict`` notes
    that "runtime environment state is not generally serializable" and starts fresh
    trajectories), and no public method sets it. It lives in ``Collector._carrier``; this class is
    the one place that reads and replaces it, and the bit-exact resume tests of
    ``tests/test_train_runs.py`` fail if a TorchRL release changes that. ``attach(collector)``
    first: the collector is built after the checkpoint's other components are restored."""

    def __init__(self) -> None:
        self.collector: Collector | None = None
        self.pending: dict[str, Any] | None = None  # loaded before attach: applied by attach

    def attach(self, collector: Collector) -> None:
        if not isinstance(collector, Collector) or not hasattr(collector, "_carrier"):
            raise TypeError(f"CollectorState needs a local torchrl Collector with a carried TensorDict, got "
                            f"{type(collector).__name__}")
        self.collector = collector
        if self.pending is not None:
            self.load_state_dict(self.pending)
            self.pending = None

    def detach(self) -> None:
        """Keeps the carried TensorDict (for the final checkpoint) and lets go of the collector,
        before it is shut down (which deletes it)."""
        if self.collector is not None:
            self.pending = self.state_dict()
            self.collector = None

    def state_dict(self) -> dict[str, Any]:
        if self.collector is None:  # detached, or a resumed run that had nothing left to collect
            if self.pending is None:
                raise RuntimeError("CollectorState.state_dict: no collector attached and nothing loaded")
            return self.pending
        return {"carrier": tensordict_state(self.collector._carrier)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if self.collector is None:
            self.pending = state
            return
        carrier = tensordict_from_state(state["carrier"])
        if carrier.batch_size != self.collector._carrier.batch_size:
            raise ValueError(f"the checkpoint's collector carries a batch of {tuple(carrier.batch_size)}, this "
                             f"collector {tuple(self.collector._carrier.batch_size)} (another env.num_envs)")
        self.collector._carrier = carrier
