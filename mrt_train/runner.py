"""The bookkeeping every training loop shares, so a loop reads as collect -> update -> ``tracker.step``:

* the collector (``collector.backend``: local, or ``ray`` remote collectors),
* counters and training episode returns, the moving average of the last ``checkpoint.best_window``
  episodes and the best model by it (thesis rule),
* deterministic evaluation every ``logger.eval_interval_frames`` on the held-out eval env, and the
  final ``eval.final_episodes``-episode evaluation with the thesis figures,
* checkpoints every ``checkpoint.interval_frames`` and an exact resume (``checkpoint.resume``),
* logging (``train/``, ``eval/``, ``loss/``, ``time/``) and a tqdm progress bar.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig
from tensordict.nn import TensorDictModuleBase

from torchrl.collectors import Collector
from torchrl.envs import EnvBase

from mrt_train.checkpointing import RunCheckpointer, TrainState
from mrt_train.common import RunLogger, TrainResult, evaluate_episodes, make_env, summarize_episodes

FINAL_EVAL_SEED_OFFSET = 20_000  # the final evaluation's envs: seed + 20000 (periodic eval: + 10000)


EvalFn = Callable[[TensorDictModuleBase, EnvBase, int], dict[str, Any]]  # (policy, env, episodes) -> figures
EnvFactory = Callable[..., EnvBase]  # (env_cfg, seed, num_envs=None) -> env, as common.make_env


def evaluate_figures(policy: TensorDictModuleBase, env: EnvBase, episodes: int) -> dict[str, Any]:
    """The single-agent evaluation: ``summarize_episodes(evaluate_episodes(...))``."""
    return summarize_episodes(evaluate_episodes(policy, env, episodes))


def make_collector(cfg: DictConfig, env: EnvBase, policy: TensorDictModuleBase, total_frames: int,
                   env_factory: EnvFactory = make_env) -> Any:
    """``collector.backend=local``: one in-process ``Collector`` over ``env``. ``multiprocess``:
    ``collector.num_collectors`` worker processes on this machine (TorchRL's ``MultiSyncCollector``),
    each building its env as the Ray collectors do (below). ``ray``: TorchRL's
    Ray backend (``Collector(..., backend="ray")`` -> ``RayCollector``) with
    ``collector.num_collectors`` remote collectors, each building its own env with
    ``env_factory(cfg.env, experiment.seed + 1000 * (i + 1))``, on the cluster at ``ray.address``
    (or a local instance)."""
    c = cfg.collector
    if c.backend == "local":
        return Collector(env, policy, frames_per_batch=c.frames_per_batch, total_frames=total_frames,
                         auto_register_policy_transforms=False)
    env_fns = [functools.partial(env_factory, cfg.env, cfg.experiment.seed + 1000 * (i + 1))
               for i in range(c.num_collectors)]
    if c.backend == "multiprocess":
        # TorchRL's MultiSyncCollector: one worker process per collector, each with its own env
        # batch; one batch of frames_per_batch frames gathered from all of them per iteration
        collector = Collector(env_fns, policy, frames_per_batch=c.frames_per_batch, total_frames=total_frames,
                              num_collectors=c.num_collectors, sync=True, auto_register_policy_transforms=False)
        collector.update_policy_weights_(policy)
        return collector
    import ray

    if not ray.is_initialized():
        init: dict[str, Any] = {"include_dashboard": False}
        if cfg.ray.address:
            init["address"] = cfg.ray.address
        elif cfg.ray.num_cpus is not None:
            init["num_cpus"] = cfg.ray.num_cpus
        ray.init(**init)
    remote = {"num_cpus": cfg.ray.collector_cpus, "memory": cfg.ray.collector_memory_mb * 1024**2}
    # frames_per_batch is per remote batch; sync=True gathers one batch from every collector
    per_collector = max(1, c.frames_per_batch // c.num_collectors)
    collector = Collector(env_fns, policy, frames_per_batch=per_collector, total_frames=total_frames,
                          backend="ray", num_collectors=c.num_collectors, sync=True,
                          backend_options={"remote_configs": remote,
                                           "collector_kwargs": {"auto_register_policy_transforms": False}})
    collector.update_policy_weights_(policy)
    return collector


class RunTracker:
    """Counters, schedules, evaluation, checkpoints, the best model, logging and progress of one run.

    ``evaluate_fn(policy, env, episodes)`` gives the figures of a deterministic evaluation (default:
    :func:`evaluate_figures`; the formation's: ``mrt_train.marl.formation_figures``), and
    ``env_factory`` builds the final evaluation's envs (default: ``common.make_env``)."""

    def __init__(self, cfg: DictConfig, env: EnvBase, eval_env: EnvBase | None, policy: TensorDictModuleBase,
                 components: dict[str, Any], replay_buffer: Any | None = None,
                 evaluate_fn: EvalFn = evaluate_figures, env_factory: EnvFactory = make_env) -> None:
        self.cfg, self.env, self.eval_env, self.policy = cfg, env, eval_env, policy
        self.evaluate_fn, self.env_factory = evaluate_fn, env_factory
        self.eval_figures: list[dict[str, Any]] = []  # every evaluation's figures of this process, with "frames"
        self.logger = RunLogger(cfg)
        self.state = TrainState(next_eval=cfg.logger.eval_interval_frames, next_ckpt=cfg.checkpoint.interval_frames)
        self.ckpt = RunCheckpointer(cfg, env, {**components, "state": self.state}, policy, replay_buffer)
        self.last_eval: dict[str, Any] = {}
        self.final_eval: dict[str, Any] = {}
        self.resumed_from: str | None = None
        self.bar = None
        self.start_time = time.perf_counter()
        self.start_cpu = time.process_time()
        self.start_frames = 0

    # -- start / resume -------------------------------------------------------------------------
    def start(self) -> int:
        """Resumes from ``checkpoint.resume`` if set; returns the frames already done (0 for a fresh run)."""
        path = self.ckpt.resume_path()
        if path is not None:
            meta = self.ckpt.load(path)
            self.resumed_from = str(path)
            self.last_eval = dict(meta.get("eval") or {})
            # the envs restart: episodes in flight at the checkpoint are dropped, reseeded from the frames
            self.env.set_seed(int(self.cfg.experiment.seed) + int(self.state.frames))
        self.start_frames = self.state.frames
        return self.state.frames

    def begin(self) -> None:
        """Call once the collector exists: evaluates the untrained policy of a fresh run (the
        baseline of the learning curve) and opens the progress bar."""
        if self.resumed_from is None and self.eval_env is not None:
            self._evaluate(self.cfg.logger.eval_episodes)
        if self.cfg.logger.progress_bar:
            from tqdm.auto import tqdm

            total = self.cfg.collector.total_frames if self.cfg.collector.total_frames > 0 else None
            self.bar = tqdm(total=total, initial=self.state.frames, unit="frame", dynamic_ncols=True,
                            desc=self.logger.run_name, mininterval=1.0)
        self.start_time = time.perf_counter()
        self.start_cpu = time.process_time()

    def remaining_frames(self) -> int:
        """Frames left in ``collector.total_frames`` (-1: no frame budget)."""
        total = self.cfg.collector.total_frames
        return -1 if total <= 0 else max(total - self.state.frames, 0)

    def done(self) -> bool:
        """The frame or episode budget is spent (e.g. a resume of a finished run)."""
        episodes = self.cfg.collector.total_episodes
        return self.remaining_frames() == 0 or 0 < episodes <= len(self.state.episode_returns)

    # -- per batch ------------------------------------------------------------------------------
    def moving_average(self) -> float:
        r = self.state.episode_returns[-self.cfg.checkpoint.best_window:]
        return float(np.mean(r)) if r else float("nan")

    def step(self, frames: int, returns: torch.Tensor, metrics: dict[str, float], updates: int) -> bool:
        """Books one collector batch; returns True when training should stop (episode budget)."""
        s, cfg = self.state, self.cfg
        s.frames += frames
        s.updates += updates
        new = [float(r) for r in returns.reshape(-1).tolist()]
        s.episode_returns += new
        metrics = dict(metrics)
        for r in new:  # one row per finished episode: the raw curve of the reward plot
            self.logger.log({"train/episode_reward": r}, s.frames)
        if new:
            metrics["train/episode_return"] = float(np.mean(new))
            metrics["train/reward_ma"] = self.moving_average()
            if len(s.episode_returns) >= cfg.checkpoint.best_window and (s.best_ma is None
                                                                          or self.moving_average() > s.best_ma):
                s.best_ma, s.best_frames = self.moving_average(), s.frames
                self.ckpt.save_best(s.frames, {**self.last_eval, "train_reward_ma": s.best_ma})
        elapsed = max(time.perf_counter() - self.start_time, 1e-9)
        metrics["time/fps"] = (s.frames - self.start_frames) / elapsed
        metrics["time/elapsed_s"] = elapsed
        metrics["train/episodes"] = len(s.episode_returns)
        metrics["train/updates"] = s.updates
        self.logger.log(metrics, s.frames)
        if cfg.logger.eval_interval_frames and self.eval_env is not None and s.frames >= s.next_eval:
            self._evaluate(cfg.logger.eval_episodes)
            while s.next_eval <= s.frames:
                s.next_eval += cfg.logger.eval_interval_frames
        if cfg.checkpoint.interval_frames and s.frames >= s.next_ckpt:
            while s.next_ckpt <= s.frames:
                s.next_ckpt += cfg.checkpoint.interval_frames
            self.ckpt.save(s.frames, self.last_eval)
        if self.bar is not None:
            self.bar.update(frames)
            self.bar.set_postfix(fps=f"{metrics['time/fps']:.0f}", ma_return=f"{self.moving_average():.2f}",
                                 refresh=False)
        return 0 < cfg.collector.total_episodes <= len(s.episode_returns)

    # -- evaluation and the end -----------------------------------------------------------------
    def _evaluate(self, episodes: int, prefix: str = "eval") -> dict[str, Any]:
        figures = self.evaluate_fn(self.policy, self.eval_env, episodes)
        figures["frames"] = self.state.frames
        self.eval_figures.append(dict(figures))
        self.state.eval_history.append([self.state.frames, figures.get("reward_mean", float("nan"))])
        self.logger.log({f"{prefix}/{k}": v for k, v in figures.items() if k != "frames"}, self.state.frames)
        self.logger.log({f"{prefix}/episode_return": figures.get("reward_mean", float("nan"))}, self.state.frames)
        self.last_eval = figures
        return figures

    def finish(self, seconds: float | None = None) -> TrainResult:
        """The end of training: a last periodic evaluation (``logger.eval_episodes``, unless one ran at
        these frames), the final evaluation (``eval.final_episodes`` episodes on ``eval.final_num_envs``
        fresh envs with held-out seeds; ``result.final_eval``, ``eval_final/*``), the last checkpoint."""
        if self.bar is not None:
            self.bar.close()
        s, cfg = self.state, self.cfg
        seconds = time.perf_counter() - self.start_time if seconds is None else seconds
        cpu_seconds = time.process_time() - self.start_cpu if seconds > 0 else 0.0
        if self.eval_env is not None and (not s.eval_history or s.eval_history[-1][0] != s.frames):
            self._evaluate(cfg.logger.eval_episodes)
        if cfg.eval.final_episodes > 0:
            final_env = self.env_factory(cfg.env, cfg.experiment.seed + FINAL_EVAL_SEED_OFFSET,
                                         num_envs=cfg.eval.final_num_envs)
            self.final_eval = self.evaluate_fn(self.policy, final_env, cfg.eval.final_episodes)
            self.final_eval["frames"] = s.frames
            final_env.close()
            self.logger.log({f"eval_final/{k}": v for k, v in self.final_eval.items() if k != "frames"}, s.frames)
        if cfg.checkpoint.dir:
            figures = {**self.last_eval, "final": self.final_eval} if self.final_eval else self.last_eval
            self.ckpt.save(s.frames, figures)
            if s.best_ma is None:  # fewer episodes than the window: the last policy is the best we know
                self.ckpt.save_best(s.frames, figures)
        self.logger.close()
        return TrainResult(episode_returns=list(s.episode_returns),
                           eval_returns=[(int(f), float(r)) for f, r in s.eval_history], frames=s.frames,
                           updates=s.updates, seconds=seconds, cpu_seconds=cpu_seconds, counts=dict(s.counts), run_dir=self.logger.run_dir,
                           final_eval=dict(self.final_eval), resumed_from=self.resumed_from,
                           start_frames=self.start_frames)
