"""The bookkeeping every training loop shares, so a loop reads as collect -> update -> ``tracker.step``:

* the collector (``collector.backend``: ``local``, ``multiprocess`` worker processes, or ``ray``
  remote collectors),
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
* checkpoints every ``checkpoint.interval_frames`` and the resume (``checkpoint.resume``, below),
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

import datetime
import functools
import logging
import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig
from tensordict import TensorDict, TensorDictBase, is_tensor_collection
from tensordict.nn import TensorDictModuleBase

from torchrl.collectors import Collector
from torchrl.envs import EnvBase, TransformedEnv

from mrt_train.checkpointing import RunCheckpointer, TrainState, read_metadata
from mrt_train.common import RunLogger, TrainResult, evaluate_episodes, make_env, summarize_episodes

FINAL_EVAL_SEED_OFFSET = 20_000  # the final evaluation's envs: seed + 20000 (periodic eval: + 10000)
LOG = logging.getLogger(__name__)
RESUME_STATE_COMPONENTS = ("env", "eval_env", "collector")  # what checkpoints written before them lack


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
        # no trajectory ids: nothing here reads them, and TorchRL's Collector.load_state_dict
        # draws fresh ones, which a bit-exact resume (CollectorState) would have to undo
        return Collector(env, policy, frames_per_batch=c.frames_per_batch, total_frames=total_frames,
                         track_traj_ids=False, auto_register_policy_transforms=False)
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
    # TorchRL 0.14 reads the weight-sync timeout from a module constant and takes no argument for it
    # (RayWeightSyncScheme has none): the sender's wait for the actors to join is set here
    import torchrl.weight_update._ray as ray_weight_sync

    ray_weight_sync._DIST_TIMEOUT = datetime.timedelta(seconds=cfg.ray.connect_timeout_s)
    # frames_per_batch is per remote batch; sync=True gathers one batch from every collector
    per_collector = max(1, c.frames_per_batch // c.num_collectors)
    collector = Collector(env_fns, policy, frames_per_batch=per_collector, total_frames=total_frames,
                          backend="ray", num_collectors=c.num_collectors, sync=True,
                          backend_options={"remote_configs": remote,
                                           "collector_kwargs": {"auto_register_policy_transforms": False}})
    collector.update_policy_weights_(policy)
    return collector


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


class RunTracker:
    """Counters, schedules, evaluation, checkpoints, the best model, logging and progress of one run.

    ``evaluate_fn(policy, env, episodes)`` gives the figures of a deterministic evaluation (default:
    :func:`evaluate_figures`; the formation's: ``mrt_train.marl.formation_figures``), and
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
                                         num_envs=cfg.eval.final_num_envs)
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
