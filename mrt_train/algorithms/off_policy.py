"""The off-policy training loop shared by DQN/DDQN, DDPG and SAC:

    Collector -> TensorDictReplayBuffer.extend -> (n x) update(sample) -> target updater,
    with deterministic evaluation every ``logger.eval_interval_frames`` and at the end.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import torch
from omegaconf import DictConfig
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from torchrl.envs import EnvBase

from mrt_train.algorithms.demos import ExpertMixer
from mrt_train.collectors import make_collector
from mrt_train.common import TrainResult, finished_episode_returns, make_replay_buffer
from mrt_train.runner import BatchOutcome, ProgressFn, RunTracker, progress_line


@dataclass
class OffPolicyParts:
    """What a ``make_<algorithm>(cfg, env)`` factory returns."""

    policy: TensorDictModuleBase  # deterministic policy (evaluation, deployment)
    exploration_policy: TensorDictModuleBase  # what the collector runs
    loss: torch.nn.Module
    optimizer: torch.optim.Optimizer
    target_updater: Any | None  # SoftUpdate / HardUpdate, or None (thesis DQN has no target net)
    update: Callable[[TensorDictBase], dict[str, float]]  # one gradient step on a sampled batch
    exploration_modules: list[Any] = field(default_factory=list)  # annealed by .step(frames)
    extras: dict[str, Any] = field(default_factory=dict)


def train_off_policy(cfg: DictConfig, env: EnvBase, parts: OffPolicyParts, eval_env: EnvBase | None = None,
                     progress: bool = False, progress_fn: ProgressFn = progress_line) -> TrainResult:
    """Runs the off-policy loop until ``collector.total_frames`` or ``collector.total_episodes``.

    ``result.counts`` holds the transitions and episodes written to the buffer, split into
    ``agent_*`` and ``demo_*`` by the ``demo`` key (absent key: all agent). The loop itself,
    evaluation, checkpoints, resume, the best model and logging live in
    :meth:`mrt_train.runner.RunTracker.run`; this function gives it the batch's part.
    ``progress_fn`` (called after every batch when ``progress``): a line to print, or a caller's
    hook that returns None (benchmarks/peers.py takes its weight snapshots so).
    """
    c = cfg.collector
    buffer = make_replay_buffer(cfg.buffer.capacity, cfg.buffer.batch_size)
    components = {"policy": parts.policy, "loss": parts.loss, "optimizer": parts.optimizer,
                  "target_updater": parts.target_updater,
                  **{f"exploration{i}": m for i, m in enumerate(parts.exploration_modules)}}
    components.update({k: v for k, v in parts.extras.items() if isinstance(v, torch.nn.Module)
                       and not any(v is m for m in components.values())})
    mixer = next((m for m in parts.exploration_policy.modules() if isinstance(m, ExpertMixer)), None)
    if mixer is not None:
        components["expert_mixer"] = mixer
    tracker = RunTracker(cfg, env, eval_env, parts.policy, components, replay_buffer=buffer,
                         collector_components=("expert_mixer",) if mixer is not None else ())
    tracker.state.counts = dict(agent_transitions=0, demo_transitions=0, agent_episodes=0, demo_episodes=0)
    remote = c.backend != "local"

    def train_batch(collector: Any, data: TensorDictBase) -> BatchOutcome:
        """Books the batch's transitions and episodes, stores it, steps the exploration
        schedules, then ``optim.updates_per_batch`` updates (once the buffer holds
        ``collector.learning_starts``), each followed by the target updater."""
        counts = tracker.state.counts  # a resume replaces the dict
        data = data.reshape(-1)
        data.names = None  # collector batches carry names=["time"]; buffers mix sources
        demo = data.get("demo", None)
        demo = demo.reshape(-1) if demo is not None else torch.zeros(data.numel(), dtype=torch.bool)
        done = data["next", "done"].reshape(-1)
        counts["demo_transitions"] += int(demo.sum())
        counts["agent_transitions"] += int((~demo).sum())
        counts["demo_episodes"] += int((done & demo).sum())
        counts["agent_episodes"] += int((done & ~demo).sum())
        buffer.extend(data)
        for module in parts.exploration_modules:
            module.step(data.numel())

        metrics: dict[str, float] = {}
        updates = 0
        if len(buffer) >= max(c.learning_starts, cfg.buffer.batch_size):
            for _ in range(cfg.optim.updates_per_batch):
                metrics.update(parts.update(buffer.sample()))
                updates += 1
                if parts.target_updater is not None:
                    parts.target_updater.step()
        if remote:  # remote collectors run a copy of the policy: push the new weights (and epsilon)
            collector.update_policy_weights_(parts.exploration_policy)
        return BatchOutcome(data.numel(), finished_episode_returns(data), metrics, updates)

    return tracker.run(lambda frames: make_collector(cfg, env, parts.exploration_policy, frames), train_batch,
                       progress, progress_fn)
