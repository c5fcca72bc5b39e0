"""The loop and bookkeeping every trainer shares (:class:`RunTracker`): a trainer gives
:meth:`RunTracker.run` its collector and a ``train_batch(collector, data)`` (its buffer and
updates); the tracker does the rest:

* the collector's life (built by :func:`mrt_train.collectors.make_collector` for
  ``collector.backend``: ``local``, ``multiprocess`` worker processes, or ``ray`` remote
  collectors),
* counters and training episode returns, the moving average of the last ``checkpoint.best_window``
  episodes,
* deterministic evaluation every ``logger.eval_interval_frames`` on the held-out eval env (its
  figures with a 95 % interval: ``eval/reward_ci_low`` / ``_high``, a bootstrap over the episodes,
  and the Wilson interval ``eval/success_ci_low`` / ``_high``), and the final
  ``eval.final_episodes``-episode evaluation with the thesis figures,
* the best model ``best.torchrl``, chosen by ``checkpoint.best_by``: ``eval`` (default) keeps the
  policy of the periodic held-out evaluation with the highest mean return (the untrained
  baseline and the end-of-run evaluation included), ``train_ma`` the thesis's rule (the highest
  moving average of the training episodes' return, which rewards exploration luck and lags),
* the wall-clock budget ``collector.max_seconds``: checked after every collector batch; a run
  that reaches it ends like one that spent its frames (final evaluation, last checkpoint);
  ``collector.max_cpu_seconds`` is the same budget in CPU seconds of this process (local
  collection), for equal compute on a shared machine,
* checkpoints every ``checkpoint.interval_frames`` and the resume (``checkpoint.resume``, below; its
  env and collector components are in :mod:`mrt_train.resume_state`),
* logging (``train/``, ``eval/``, ``loss/``, ``time/``) and a tqdm progress bar.

Resume. A checkpoint holds, besides the networks, optimiser, target updater, exploration
modules, counters and the global RNGs (python, numpy, torch): the training env's simulation
state (``env``: :class:`EnvState`, the worlds with their episodes in flight and the env's torch
Generator), the eval env's (``eval_env``), the TensorDict the collector carries from one batch to
the next (``collector``: :class:`CollectorState`, the current observation, ``is_init`` and the
``RewardSum`` accumulators), the state of stateful modules of the collector's policy (the A*
``ExpertMixer``'s episode counter and running-episode mask) and, with
``checkpoint.save_buffer=true``, the replay buffer with its writer cursor. With
``collector.backend=local`` (the default), an env whose ``state_dict()`` holds its simulation
(the ``mrt_envs`` batched envs and the ``fake/ToyGridPath`` stand-in) and, for the off-policy
algorithms, ``checkpoint.save_buffer=true``, a run killed (or stopped) after a checkpoint and
resumed with ``checkpoint.resume=auto`` is bit-identical to the uninterrupted run: the same
batches, updates, evaluations and final weights (``tests/test_train_runs.py`` checks DQN/DDQN
with A* demos, PPO, SAC, DDPG and MAPPO). A run that ends by its budget evaluates once more
before its last checkpoint unless an evaluation falls on those frames; resumed from that
checkpoint, training still continues bit for bit, but the evaluation history holds that extra
evaluation and later evaluations see other eval episodes (it advanced the eval env). Where one
of the conditions fails, the resume says so in the log and restores what it has; what is then
lost:

* ``collector.backend=multiprocess`` / ``ray``: the envs live in worker processes (or remote
  actors) that the checkpoint does not reach: resumed workers build fresh envs with a fresh
  start's seeds (``experiment.seed + 1000 * (i + 1)``, so they replay the run's opening
  episodes), episodes in flight are dropped, and the workers' RNG streams (exploration noise,
  action sampling) restart. The learner's state is restored as above.
* an env without simulation state (a gymnasium ``GymEnv`` / ``SerialEnv`` stand-in such as
  CartPole): the envs are reseeded with ``experiment.seed + frames`` and start new episodes.
* ``checkpoint.save_buffer=false`` (off-policy): the replay buffer starts empty.
* checkpoints written before the env and collector components existed: envs reseeded as above.

The resumed run's wall-clock figures (``time/*``) and logs of course differ.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from torchrl.envs import EnvBase

from mrt_train.checkpointing import RunCheckpointer, TrainState, read_metadata
from mrt_train.collectors import EnvFactory, make_collector
from mrt_train.common import RunLogger, TrainResult, evaluate_episodes, make_env, summarize_episodes
from mrt_train.config import lr_factor
from mrt_train.resume_state import (RESUME_STATE_COMPONENTS, CollectorState, EnvState, has_sim_state,
                                    tensordict_from_state, tensordict_state)

# re-exported: the collector and the resume components lived here before mrt_train.collectors / resume_state
__all__ = ["FINAL_EVAL_SEED_OFFSET", "BatchOutcome", "CollectorState", "EnvState", "RunTracker", "evaluate_figures",
           "has_sim_state", "make_collector", "tensordict_from_state", "tensordict_state"]
FINAL_EVAL_SEED_OFFSET = 20_000  # the final evaluation's envs: seed + 20000 (periodic eval: + 10000)
LOG = logging.getLogger(__name__)


EvalFn = Callable[[TensorDictModuleBase, EnvBase, int], dict[str, Any]]  # (policy, env, episodes) -> figures


@dataclass
class BatchOutcome:
    """What a trainer's ``train_batch(collector, data)`` did with one collector batch, for
    :meth:`RunTracker.step`."""

    frames: int  # frames in the batch
    returns: torch.Tensor  # returns of the episodes that ended in it (1-D)
    metrics: dict[str, float]  # the updates' ``loss/*`` figures and the trainer's own ``train/*``
    updates: int  # gradient steps taken on it


BatchFn = Callable[[Any, TensorDictBase], BatchOutcome]  # (collector, batch) -> what was done with it
ProgressFn = Callable[[int, BatchOutcome], str | None]  # (frames after the batch, outcome) -> a line or None


def progress_line(frames: int, batch: BatchOutcome) -> str | None:
    """The progress line of ``progress=True``: the frames and the mean return of the episodes
    that ended in the batch (none: no line)."""
    if not len(batch.returns):
        return None
    return f"frames {frames:8d} return {float(batch.returns.mean()):9.2f}"


def evaluate_figures(policy: TensorDictModuleBase, env: EnvBase, episodes: int) -> dict[str, Any]:
    """The single-agent evaluation: ``summarize_episodes(evaluate_episodes(...))``."""
    return summarize_episodes(evaluate_episodes(policy, env, episodes))


class RunTracker:
    """Counters, schedules, evaluation, checkpoints, the best model, logging and progress of one run.

    ``evaluate_fn(policy, env, episodes)`` gives the figures of a deterministic evaluation (default:
    :func:`evaluate_figures`; the formation's: ``mrt_train.formation.formation_figures``), and
    ``env_factory`` builds the final evaluation's envs (default: ``common.make_env``).

    ``components`` are the checkpointed parts of the learner; ``collector_components`` names
    those of them that the collector's construction changes (stateful modules of its policy,
    which TorchRL runs once to probe its outputs): they are restored after it, in :meth:`begin`,
    with the global RNGs, the training env and the collector's carried TensorDict (see the
    module docstring for what a resume restores)."""

    def __init__(self, cfg: DictConfig, env: EnvBase, eval_env: EnvBase | None, policy: TensorDictModuleBase,
                 components: dict[str, Any], replay_buffer: Any | None = None,
                 evaluate_fn: EvalFn = evaluate_figures, env_factory: EnvFactory = make_env,
                 collector_components: tuple[str, ...] = ()) -> None:
        self.cfg, self.env, self.eval_env, self.policy = cfg, env, eval_env, policy
        self.evaluate_fn, self.env_factory = evaluate_fn, env_factory
        self.eval_figures: list[dict[str, Any]] = []  # every evaluation's figures of this process, with "frames"
        self.logger = RunLogger(cfg)
        self.state = TrainState(next_eval=cfg.logger.eval_interval_frames, next_ckpt=cfg.checkpoint.interval_frames)
        components = {**components, "state": self.state}
        self.collector_state: CollectorState | None = None
        if cfg.collector.backend == "local" and has_sim_state(env):
            self.collector_state = CollectorState()
            components.update(env=EnvState(env), collector=self.collector_state)
        if eval_env is not None and has_sim_state(eval_env):
            components["eval_env"] = EnvState(eval_env)
        self.late_components = ("rng", "env", "collector", *collector_components)
        self.lr_factor = 1.0  # the last schedule_lr's factor
        self.optimizers = [v for v in components.values() if isinstance(v, torch.optim.Optimizer)]
        self.replay_buffer = replay_buffer
        self.ckpt = RunCheckpointer(cfg, env, components, policy, replay_buffer)
        self._late_resume: tuple[Any, list[str]] | None = None  # (checkpoint, components) left for begin()
        self.last_eval: dict[str, Any] = {}
        self.final_eval: dict[str, Any] = {}
        self.resumed_from: str | None = None
        self.bar = None
        self.start_time = time.perf_counter()
        self.start_cpu = time.process_time()
        self.start_frames = 0
        self.training = False  # begin() ran: evaluations then carry the training loop's elapsed time
        self.stop_reason = ""  # why the loop ended early: "episodes" or "max_seconds" ("" = the frame budget)

    # -- the loop -------------------------------------------------------------------------------
    def run(self, collector_for: Callable[[int], Any], train_batch: BatchFn, progress: bool = False,
            progress_fn: ProgressFn = progress_line) -> TrainResult:
        """Every trainer's loop: :meth:`start` (the resume), ``collector_for(frames left)`` builds
        the collector, :meth:`begin`; then per collector batch ``train_batch(collector, data)``
        (the algorithm's part: buffer, updates, weight sync) and :meth:`step`, until a budget is
        spent; :meth:`release` and :meth:`finish`. With ``progress``, ``progress_fn`` gives a line
        per batch (default :func:`progress_line`)."""
        took_over = self.ckpt.acquire()  # refuses a checkpoint.dir that another live run writes
        if took_over:
            LOG.warning("checkpoint.dir: %s", took_over)
        try:
            self.start()
            if self.done():  # resumed from a checkpoint of a finished run
                return self.finish(0.0)
            collector = collector_for(self.remaining_frames())
            self.begin(collector)
            start = time.perf_counter()
            try:
                for data in collector:
                    self.schedule_lr()
                    batch = train_batch(collector, data)
                    line = progress_fn(self.state.frames + batch.frames, batch) if progress else None
                    if line is not None:
                        print(line, flush=True)
                    if self.step(batch.frames, batch.returns, batch.metrics, batch.updates):
                        break
            finally:
                self.release(collector)
            return self.finish(time.perf_counter() - start)
        finally:
            self.ckpt.release()

    # -- start / resume -------------------------------------------------------------------------
    def start(self) -> int:
        """Removes what interrupted saves left in ``checkpoint.dir``, then resumes from
        ``checkpoint.resume`` if set: restores every component but those of
        ``late_components`` (restored by :meth:`begin`, once the collector exists). Returns the
        frames already done (0 for a fresh run)."""
        for line in self.ckpt.remove_leftovers():
            LOG.warning("checkpoint.dir: %s", line)
        path = self.ckpt.resume_path()
        if path is not None:
            saved = read_metadata(path).get("components")
            if saved is None:  # written before the env / collector components: everything else
                saved = [n for n in self.ckpt.components if n not in RESUME_STATE_COMPONENTS]
            # a component the checkpoint may lack; any other one missing is an error of the load
            optional = (*RESUME_STATE_COMPONENTS, "replay_buffer")
            names = [n for n in self.ckpt.components if n in saved or n not in optional]
            meta = self.ckpt.load(path, [n for n in names if n not in self.late_components])
            self._late_resume = (path, [n for n in names if n in self.late_components])
            self.resumed_from = str(path)
            self.last_eval = dict(meta.get("eval") or {})
            lost = self._not_restored(names)
            if "env" not in names:  # the envs restart: episodes in flight are dropped, reseeded from the frames
                self.env.set_seed(int(self.cfg.experiment.seed) + int(self.state.frames))
            if lost:
                LOG.warning("resuming from %s at %d frames, not bit-exact: %s", path, self.state.frames,
                            "; ".join(lost))
        self.start_frames = self.state.frames
        return self.state.frames

    def _not_restored(self, names: list[str]) -> list[str]:
        """What a resume from a checkpoint holding ``names`` cannot restore (empty: bit-exact)."""
        backend = self.cfg.collector.backend
        lost = []
        if backend != "local":
            lost.append(f"collector.backend={backend}: the workers' envs and RNG streams start afresh")
        elif "env" not in names:
            why = ("its base env keeps no simulation state" if self.collector_state is None
                   else "the checkpoint holds no env state")
            lost.append(f"the envs are reseeded ({why}); episodes in flight are dropped")
        if self.replay_buffer is not None and "replay_buffer" not in names:
            lost.append("the replay buffer starts empty (checkpoint.save_buffer=false, now or when it was saved)")
        return lost

    def _restore_late(self) -> None:
        if self._late_resume is not None:
            path, names = self._late_resume
            self._late_resume = None
            self.ckpt.load(path, names)

    def begin(self, collector: Any) -> None:
        """Call once the collector exists: restores the resumed checkpoint's ``late_components``
        (what the collector's construction changed), evaluates the untrained policy of a fresh
        run (the baseline of the learning curve) and opens the progress bar."""
        if self.collector_state is not None:
            self.collector_state.attach(collector)
        if self.resumed_from is None and self.eval_env is not None:
            self._evaluate(self.cfg.logger.eval_episodes)
        if self.cfg.logger.progress_bar:
            from tqdm.auto import tqdm

            total = self.cfg.collector.total_frames if self.cfg.collector.total_frames > 0 else None
            self.bar = tqdm(total=total, initial=self.state.frames, unit="frame", dynamic_ncols=True,
                            desc=self.logger.run_name, mininterval=1.0)
        self._restore_late()  # last: nothing between here and the first batch draws a random number
        self.start_time = time.perf_counter()
        self.start_cpu = time.process_time()
        self.training = True

    def release(self, collector: Any) -> None:
        """Call once collection ends, instead of ``collector.shutdown()``: keeps what the final
        checkpoint needs of the collector, then shuts it down."""
        if self.collector_state is not None:
            self.collector_state.detach()
        collector.shutdown()

    def remaining_frames(self) -> int:
        """Frames left in ``collector.total_frames`` (-1: no frame budget)."""
        total = self.cfg.collector.total_frames
        return -1 if total <= 0 else max(total - self.state.frames, 0)

    def done(self) -> bool:
        """The frame or episode budget is spent (e.g. a resume of a finished run)."""
        episodes = self.cfg.collector.total_episodes
        return self.remaining_frames() == 0 or 0 < episodes <= len(self.state.episode_returns)

    # -- per batch ------------------------------------------------------------------------------
    def progress(self) -> float:
        """The fraction of the run's budget spent, in [0, 1]: the largest of frames / total_frames,
        episodes / total_episodes and the (CPU) seconds of ``collector.max_seconds`` /
        ``max_cpu_seconds`` (time counted from :meth:`begin`: a resumed run gets its time afresh)."""
        s, c = self.state, self.cfg.collector
        spent = [0.0]
        if c.total_frames > 0:
            spent.append(s.frames / c.total_frames)
        if c.total_episodes > 0:
            spent.append(len(s.episode_returns) / c.total_episodes)
        if self.training and c.max_seconds > 0:
            spent.append((time.perf_counter() - self.start_time) / c.max_seconds)
        if self.training and c.max_cpu_seconds > 0:
            spent.append((time.process_time() - self.start_cpu) / c.max_cpu_seconds)
        return min(max(spent), 1.0)

    def schedule_lr(self) -> None:
        """Sets every optimiser's learning rates for the next batch from ``optim.lr_schedule``
        (:func:`mrt_train.config.lr_factor` of :meth:`progress`): each param group's configured lr,
        kept in the group as ``base_lr`` (so a checkpoint's optimiser state carries it), times the
        factor. ``constant`` leaves the optimisers alone."""
        o = self.cfg.optim
        if o.lr_schedule == "constant":
            return
        factor = self.lr_factor = lr_factor(o.lr_schedule, self.progress(), o.lr_end_factor)
        for optimizer in self.optimizers:
            for group in optimizer.param_groups:
                group.setdefault("base_lr", float(group["lr"]))
                group["lr"] = group["base_lr"] * factor

    def moving_average(self) -> float:
        r = self.state.episode_returns[-self.cfg.checkpoint.best_window:]
        return float(np.mean(r)) if r else float("nan")

    def step(self, frames: int, returns: torch.Tensor, metrics: dict[str, float], updates: int) -> bool:
        """Books one collector batch; returns True when training should stop (the episode budget
        or the wall-clock budget ``collector.max_seconds`` is spent)."""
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
                s.best_ma = self.moving_average()
                if cfg.checkpoint.best_by == "train_ma":
                    s.best_frames = s.frames
                    self.ckpt.save_best(s.frames, {**self.last_eval, "train_reward_ma": s.best_ma,
                                                   "best_by": "train_ma"})
        elapsed = max(time.perf_counter() - self.start_time, 1e-9)
        metrics["time/fps"] = (s.frames - self.start_frames) / elapsed
        metrics["time/elapsed_s"] = elapsed
        metrics["train/episodes"] = len(s.episode_returns)
        metrics["train/updates"] = s.updates
        if cfg.optim.lr_schedule != "constant":
            metrics["train/lr_factor"] = self.lr_factor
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
        if 0 < cfg.collector.total_episodes <= len(s.episode_returns):
            self.stop_reason = "episodes"
        elif cfg.collector.max_seconds > 0 and time.perf_counter() - self.start_time >= cfg.collector.max_seconds:
            self.stop_reason = "max_seconds"
        elif cfg.collector.max_cpu_seconds > 0 and time.process_time() - self.start_cpu >= cfg.collector.max_cpu_seconds:
            self.stop_reason = "max_cpu_seconds"
        return bool(self.stop_reason)

    # -- evaluation and the end -----------------------------------------------------------------
    def best_eval(self) -> float | None:
        """The highest mean return of this run's periodic evaluations so far (a resumed run's
        included: ``state.eval_history``), None before the first."""
        returns = [r for _, r in self.state.eval_history if not math.isnan(r)]
        return max(returns) if returns else None

    def _evaluate(self, episodes: int, prefix: str = "eval") -> dict[str, Any]:
        elapsed_s = time.perf_counter() - self.start_time if self.training else 0.0  # when it began
        best = self.best_eval()
        figures = self.evaluate_fn(self.policy, self.eval_env, episodes)
        figures["frames"] = self.state.frames
        self.eval_figures.append({**figures, "elapsed_s": elapsed_s})
        reward = float(figures.get("reward_mean", float("nan")))
        self.state.eval_history.append([self.state.frames, reward])
        self.logger.log({f"{prefix}/{k}": v for k, v in figures.items() if k != "frames"}, self.state.frames)
        self.logger.log({f"{prefix}/episode_return": reward}, self.state.frames)
        self.last_eval = figures
        if self.cfg.checkpoint.best_by == "eval" and not math.isnan(reward) and (best is None or reward > best):
            self.state.best_frames = self.state.frames
            self.ckpt.save_best(self.state.frames, {**figures, "best_by": "eval"})
        return figures

    def finish(self, seconds: float | None = None) -> TrainResult:
        """The end of training: a last periodic evaluation (``logger.eval_episodes``, unless one ran at
        these frames), the final evaluation (``eval.final_episodes`` episodes on ``eval.final_num_envs``
        fresh envs with held-out seeds; ``result.final_eval``, ``eval_final/*``), the last checkpoint."""
        if self.bar is not None:
            self.bar.close()
        self._restore_late()  # a resume with nothing left to collect re-saves what it loaded
        s, cfg = self.state, self.cfg
        seconds = time.perf_counter() - self.start_time if seconds is None else seconds
        cpu_seconds = time.process_time() - self.start_cpu if seconds > 0 else 0.0
        if self.eval_env is not None and (not s.eval_history or s.eval_history[-1][0] != s.frames):
            self._evaluate(cfg.logger.eval_episodes)
        if cfg.eval.final_episodes > 0:
            final_env = self.env_factory(cfg.env, cfg.experiment.seed + FINAL_EVAL_SEED_OFFSET,
                                         num_envs=cfg.eval.final_num_envs, evaluation=True)
            self.final_eval = self.evaluate_fn(self.policy, final_env, cfg.eval.final_episodes)
            self.final_eval["frames"] = s.frames
            final_env.close()
            self.logger.log({f"eval_final/{k}": v for k, v in self.final_eval.items() if k != "frames"}, s.frames)
        if cfg.checkpoint.dir:
            figures = {**self.last_eval, "final": self.final_eval} if self.final_eval else self.last_eval
            self.ckpt.save(s.frames, figures)
            # no best yet (fewer episodes than the window, or no evaluation): the last policy is the best we know
            by_ma = cfg.checkpoint.best_by == "train_ma"
            if (s.best_ma if by_ma else self.best_eval()) is None:
                self.ckpt.save_best(s.frames, figures)
        self.logger.close()
        return TrainResult(episode_returns=list(s.episode_returns),
                           eval_returns=[(int(f), float(r)) for f, r in s.eval_history], frames=s.frames,
                           updates=s.updates, seconds=seconds, cpu_seconds=cpu_seconds, counts=dict(s.counts), run_dir=self.logger.run_dir,
                           final_eval=dict(self.final_eval), resumed_from=self.resumed_from,
                           start_frames=self.start_frames, evaluations=[dict(e) for e in self.eval_figures],
                           stop_reason=self.stop_reason or "frames")
