"""The off-policy training loop shared by DQN/DDQN, DDPG and SAC:

    Collector -> TensorDictReplayBuffer.extend -> (n x) update(sample) -> target updater,
    with deterministic evaluation every ``logger.eval_interval_frames`` and at the end.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import torch
from omegaconf import DictConfig
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from torchrl.collectors import Collector
from torchrl.envs import EnvBase

from mrt_train.common import (RunLogger, TrainResult, evaluate, finished_episode_returns, make_replay_buffer,
                              save_checkpoint)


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
                     progress: bool = False) -> TrainResult:
    """Runs the off-policy loop until ``collector.total_frames`` or ``collector.total_episodes``.

    ``result.counts`` holds the transitions and episodes written to the buffer, split into
    ``agent_*`` and ``demo_*`` by the ``demo`` key (absent key: all agent).
    """
    c = cfg.collector
    logger = RunLogger(cfg)
    buffer = make_replay_buffer(cfg.buffer.capacity, cfg.buffer.batch_size)
    collector = Collector(env, parts.exploration_policy, frames_per_batch=c.frames_per_batch,
                          total_frames=c.total_frames, auto_register_policy_transforms=False)
    result = TrainResult(run_dir=logger.run_dir)
    counts = dict(agent_transitions=0, demo_transitions=0, agent_episodes=0, demo_episodes=0)
    next_eval = cfg.logger.eval_interval_frames or None
    next_ckpt = cfg.checkpoint.interval_frames or None
    if eval_env is not None:  # the untrained policy's return: the baseline of the learning curve
        _eval(cfg, parts.policy, eval_env, result, logger)
    start = time.perf_counter()
    try:
        for data in collector:
            data = data.reshape(-1)
            data.names = None  # collector batches carry names=["time"]; buffers mix sources
            result.frames += data.numel()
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

            returns = finished_episode_returns(data)
            result.episode_returns += returns.tolist()
            metrics: dict[str, float] = {}
            if len(returns):
                metrics["train/episode_return"] = float(returns.mean())

            if len(buffer) >= max(c.learning_starts, cfg.buffer.batch_size):
                for _ in range(cfg.optim.updates_per_batch):
                    metrics.update(parts.update(buffer.sample()))
                    result.updates += 1
                    if parts.target_updater is not None:
                        parts.target_updater.step()
            metrics["time/fps"] = result.frames / max(time.perf_counter() - start, 1e-9)
            logger.log(metrics, result.frames)

            if next_eval is not None and eval_env is not None and result.frames >= next_eval:
                _eval(cfg, parts.policy, eval_env, result, logger)
                next_eval += cfg.logger.eval_interval_frames
            if next_ckpt is not None and cfg.checkpoint.dir and result.frames >= next_ckpt:
                save_checkpoint(cfg.checkpoint.dir, result.frames, policy=parts.policy, loss=parts.loss,
                                optimizer=parts.optimizer)
                next_ckpt += cfg.checkpoint.interval_frames
            if progress and len(returns):
                print(f"frames {result.frames:8d} return {float(returns.mean()):9.2f}", flush=True)
            if 0 < c.total_episodes <= len(result.episode_returns):
                break
    finally:
        collector.shutdown()
    result.seconds = time.perf_counter() - start
    result.counts = counts
    if eval_env is not None and result.eval_returns[-1][0] != result.frames:  # once more at the end
        _eval(cfg, parts.policy, eval_env, result, logger)
    if cfg.checkpoint.dir:
        save_checkpoint(cfg.checkpoint.dir, result.frames, policy=parts.policy, loss=parts.loss,
                        optimizer=parts.optimizer)
    return result


def _eval(cfg: DictConfig, policy: TensorDictModuleBase, eval_env: EnvBase, result: TrainResult,
          logger: RunLogger) -> None:
    returns = evaluate(policy, eval_env, cfg.logger.eval_episodes)
    mean = float(torch.tensor(returns).mean()) if returns else float("nan")
    result.eval_returns.append((result.frames, mean))
    logger.log({"eval/episode_return": mean}, result.frames)
