"""The shared layer of every trainer: seeding, env construction, replay buffer, logging,
evaluation, checkpoints, and the result record. The per-algorithm modules only assemble models
and losses and own their short training loop."""

from __future__ import annotations

import math
import random
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from torchrl.data import Bounded, LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers.samplers import RandomSampler, SamplerWithoutReplacement
from torchrl.envs import (ActionScaling, Compose, EnvBase, GymEnv, InitTracker, ObservationNorm, RewardScaling, RewardSum,
                          SerialEnv, TransformedEnv)
from torchrl.envs.utils import ExplorationType, set_exploration_type

from mrt_train.cycles import CycleStopper

EVAL_SEED_OFFSET = 10_000  # eval envs use held-out seeds: seed + EVAL_SEED_OFFSET


def setup(cfg: DictConfig) -> None:
    """Process-wide settings every entry point applies first: torch threads and the seeds."""
    if cfg.experiment.torch_threads > 0:
        torch.set_num_threads(cfg.experiment.torch_threads)
    seed_everything(cfg.experiment.seed)


def train_algorithm(cfg: DictConfig, make_parts: Callable[[DictConfig, EnvBase], Any], loop: Callable[..., Any],
                    progress: bool = False, env: EnvBase | None = None,
                    env_factory: Callable[..., EnvBase] | None = None) -> tuple[Any, Any]:
    """Every trainer's start: seeds (``setup``), builds the train env (unless given: the Hydra app
    passes its own) and the held-out-seed eval env with ``env_factory`` (default ``make_env``),
    the algorithm's parts with ``make_parts(cfg, env)``, then runs ``loop(cfg, env, parts,
    eval_env, progress=...)``. Returns (its result, the parts)."""
    setup(cfg)
    factory = env_factory or make_env
    env = factory(cfg.env, cfg.experiment.seed) if env is None else env
    eval_env = factory(cfg.env, cfg.experiment.seed + EVAL_SEED_OFFSET, num_envs=cfg.logger.eval_num_envs,
                       evaluation=True)
    parts = make_parts(cfg, env)
    return loop(cfg, env, parts, eval_env, progress=progress), parts


def seed_everything(seed: int) -> None:
    """python, numpy and torch RNGs; envs are seeded by ``make_env``."""
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def make_base_env(env_id: str, num_envs: int, kwargs: dict[str, Any] | None = None, device: str = "cpu") -> EnvBase:
    """``mrt_envs/...`` -> ``mrt_envs.make_batched``; ``fake/ToyGridPath`` -> the stand-in of
    ``mrt_train.fakes``; anything else -> a gymnasium id through TorchRL's ``GymEnv``."""
    kwargs = dict(kwargs or {})
    if env_id.startswith("mrt_envs/"):
        import mrt_envs

        return mrt_envs.make_batched(env_id, num_envs, device=device, **kwargs)
    if env_id == "fake/ToyGridPath":
        from mrt_train.fakes import ToyGridPath

        return ToyGridPath(num_envs=num_envs, device=device, **kwargs)
    def make_one() -> GymEnv:
        return GymEnv(env_id, categorical_action_encoding=True, device=device, **kwargs)

    # SerialEnv, not gymnasium's AsyncVectorEnv: same process, deterministic, no fork
    return make_one() if num_envs == 1 else SerialEnv(num_envs, make_one)


TRACKING_ENV_IDS = ("mrt_envs/PathFollow-v0", "mrt_envs/PointFollow-v0")  # report `tracking_error` on request


def make_env(env_cfg: DictConfig, seed: int, num_envs: int | None = None, device: str = "cpu",
             evaluation: bool = False) -> TransformedEnv:
    """The training/eval env: base env + InitTracker (episode starts, used by demo injection
    and OU noise) [+ ``env.reward_shift`` added to each reward] + RewardSum (``episode_reward``) [+ a fixed observation scale,
    ``env.obs_scale``] + ActionScaling to [-1, 1] when the action is a continuous box (DDPG/SAC
    noise and tanh heads then live in one unit-free range; a deployed policy needs the same
    transforms, which ``env.transform`` holds) [+ ``ResidualAction`` when ``env.residual`` names
    a classical controller that the policy's action corrects]. With ``evaluation`` the motion
    envs also report ``tracking_error`` (the distance to the reference itself: cross-track to the
    path, distance to the moving point; opt-in because the cross-track distance costs about a
    step), which :func:`evaluate_episodes` summarises."""
    n = env_cfg.num_envs if num_envs is None else num_envs
    kwargs = OmegaConf.to_container(env_cfg.kwargs, resolve=True)
    if evaluation and env_cfg.id in TRACKING_ENV_IDS:
        kwargs["tracking_error"] = True
    base = make_base_env(env_cfg.id, n, kwargs, device)
    transforms = [InitTracker()]
    if env_cfg.get("reward_shift"):  # before RewardSum: the episode return is the shifted rewards' sum
        transforms.append(RewardScaling(loc=float(env_cfg.reward_shift), scale=1.0, in_keys=base.reward_keys))
    transforms.append(RewardSum(in_keys=base.reward_keys))
    if env_cfg.get("obs_scale"):
        scale = torch.tensor(list(env_cfg.obs_scale), dtype=torch.float32, device=device)
        transforms.append(ObservationNorm(loc=torch.zeros_like(scale), scale=scale, in_keys=["observation"],
                                          standard_normal=False))
    if isinstance(base.action_spec, Bounded) and base.action_spec.dtype.is_floating_point:
        transforms.append(ActionScaling())
        if env_cfg.get("residual"):  # after ActionScaling: its inverse runs first (mrt_train.residual)
            from mrt_train.residual import residual_transform

            transforms.append(residual_transform(env_cfg))
    env = TransformedEnv(base, Compose(*transforms))
    env.set_seed(seed)
    return env


def is_image_obs(env: EnvBase, key: Any = "observation") -> bool:
    return len(env.observation_spec[key].shape) - len(env.batch_size) >= 3


def obs_shape(env: EnvBase, key: Any = "observation") -> tuple[int, ...]:
    return tuple(env.observation_spec[key].shape[len(env.batch_size):])


def make_replay_buffer(capacity: int, batch_size: int, without_replacement: bool = False) -> TensorDictReplayBuffer:
    sampler = SamplerWithoutReplacement() if without_replacement else RandomSampler()
    return TensorDictReplayBuffer(storage=LazyTensorStorage(capacity), sampler=sampler, batch_size=batch_size)


def finished_episode_returns(data: TensorDictBase, reward_key: Any = ("next", "episode_reward"),
                             done_key: Any = ("next", "done")) -> torch.Tensor:
    """Returns of the episodes that end inside a collector batch (1-D float tensor)."""
    done = data.get(done_key)
    ret = data.get(reward_key)
    if ret.dim() > done.dim():  # multi-agent: [.., n, 1] -> team sum
        ret = ret.sum(-2)
    return ret[done].reshape(-1).float()


def evaluate(policy: TensorDictModuleBase, env: EnvBase, episodes: int, max_steps: int = 100_000) -> list[float]:
    """Deterministic returns of ``episodes`` complete episodes (see :func:`evaluate_episodes`)."""
    return [e["return"] for e in evaluate_episodes(policy, env, episodes, max_steps)]


def evaluate_episodes(policy: TensorDictModuleBase, env: EnvBase, episodes: int,
                      max_steps: int = 100_000, on_episode: Callable[[int], None] | None = None,
                      stop_loops: bool = True, exploration: ExplorationType = ExplorationType.DETERMINISTIC,
                      return_key: str | tuple[str, ...] = "episode_reward") -> list[dict[str, float]]:
    """Deterministic episodes (the policy's mean / argmax action; ``exploration`` picks another
    mode), one dict per finished episode.

    Keys: ``return``, ``length``; ``success`` (1.0 / 0.0) where the env reports ``is_success``
    (PathFollow, PointFollow) or an A* ``optimal_return`` (GridPath: terminated = goal reached);
    ``optimal_return`` (GridPath, A*'s return from the episode's start); ``distance_error_mm``
    (mean over the episode's steps) and ``final_distance_error_mm`` where the env reports
    ``distance_error`` (PathFollow: to the current waypoint, not the tracking error);
    ``tracking_error_mm`` (mean over the episode's steps) and ``tracking_error_max_mm`` (its
    largest) where it reports ``tracking_error`` (the distance to the reference itself, an
    evaluation env's key: ``make_env(..., evaluation=True)``); ``line_error_mm`` (the episode's mean over steps of the mean |line error|
    over the formation's lines) where it reports ``line_errors``. The return is ``return_key``'s
    ``RewardSum``, summed over an agent group (the formation's team return:
    ``marl.EPISODE_REWARD_KEY``). Each of the env's ``B`` batched worlds contributes its first
    ``ceil(episodes / B)`` episodes, so short episodes are not over-represented; stops after
    ``max_steps`` env steps at the latest. ``on_episode(n)`` is called with the number of
    episodes that count and have just ended (a progress bar's ``update``).

    GridPath: with ``stop_loops`` an episode whose robot has entered a loop ends there, with
    the length, return and failure it would reach at the time limit (``mrt_train.cycles``); the
    policy must then be deterministic and feed-forward (every policy built here is). A policy
    with memory (``policy.stateful``, e.g. ``mrt_train.decoding.LoopFreeQ``) is stepped to the
    end of every episode whatever ``stop_loops`` says: its repeated window is no loop.

    Not TorchRL's ``env.rollout`` + ``RewardSum``: ``rollout`` runs a fixed number of steps or
    stops at the first done, it has no per-world episode count under partial resets and no loop
    cut (``marl.evaluate_formation`` reads the formation's figures from it).
    """
    n_envs = max(1, env.batch_size.numel())
    per_env = -(-episodes // n_envs)
    # the episodes that count: world i's first quota[i] (eps[:episodes] below), so a bar ends at ``episodes``
    quota = [min(per_env, max(0, episodes - i * per_env)) for i in range(n_envs)]
    done_eps: list[list[dict[str, float]]] = [[] for _ in range(n_envs)]
    steps = torch.zeros(n_envs)
    err_sum = torch.zeros(n_envs)
    track_sum = torch.zeros(n_envs)
    track_max = torch.zeros(n_envs)
    line_sum = torch.zeros(n_envs)
    optimal = torch.full((n_envs,), float("nan"))
    stopper = CycleStopper.of(env) if stop_loops and not getattr(policy, "stateful", False) else None
    with set_exploration_type(exploration), torch.no_grad():
        td = env.reset()
        if stopper is not None:
            stopper.start()
        for _ in range(max_steps):
            if "optimal_return" in td.keys():  # A*'s return from the start of the episode
                start = td.get("is_init").reshape(n_envs, -1).any(-1) if "is_init" in td.keys() else steps == 0
                optimal = torch.where(start, td.get("optimal_return").reshape(n_envs, -1)[:, 0].float(), optimal)
            td = policy(td)
            td, td_next = env.step_and_maybe_reset(td)
            nxt = td.get("next")
            steps += 1
            if "distance_error" in nxt.keys():
                err = nxt.get("distance_error").reshape(n_envs, -1)[:, 0].float()
                err_sum += err
            if "tracking_error" in nxt.keys():
                track = nxt.get("tracking_error").reshape(n_envs, -1)[:, 0].float()
                track_sum += track
                track_max = torch.maximum(track_max, track)
            if "line_errors" in nxt.keys():
                line_sum += nxt.get("line_errors").abs().reshape(n_envs, -1).mean(-1)
            done = nxt.get("done").reshape(n_envs, -1).any(-1)
            if done.any():
                ret = nxt.get(return_key)
                ret = (ret.sum(-2) if ret.dim() > nxt.get("done").dim() else ret).reshape(n_envs, -1)[:, 0]
                success = None
                if "is_success" in nxt.keys():
                    success = nxt.get("is_success").reshape(n_envs, -1).any(-1)
                elif "optimal_return" in td.keys():
                    success = nxt.get("terminated").reshape(n_envs, -1).any(-1)
                for i in done.nonzero().squeeze(-1).tolist():
                    ep = {"return": float(ret[i]), "length": float(steps[i])}
                    if success is not None:
                        ep["success"] = float(success[i])
                    if "optimal_return" in td.keys():
                        ep["optimal_return"] = float(optimal[i])
                    if "distance_error" in nxt.keys():
                        ep["distance_error_mm"] = float(err_sum[i] / steps[i])
                        ep["final_distance_error_mm"] = float(err[i])
                    if "tracking_error" in nxt.keys():
                        ep["tracking_error_mm"] = float(track_sum[i] / steps[i])
                        ep["tracking_error_max_mm"] = float(track_max[i])
                    if "line_errors" in nxt.keys():
                        ep["line_error_mm"] = float(line_sum[i] / steps[i])
                    if len(done_eps[i]) < quota[i] and on_episode is not None:
                        on_episode(1)
                    done_eps[i].append(ep)
                steps[done] = 0
                err_sum[done] = 0
                track_sum[done] = 0
                track_max[done] = 0
                line_sum[done] = 0
            if stopper is not None:
                if done.any():
                    stopper.start(done)
                looped = stopper.step(nxt.get("reward").reshape(n_envs, -1)[:, 0], ~done)
                for i in looped:
                    ret_i, length = stopper.finish(i)
                    ep = {"return": ret_i, "length": float(length), "success": 0.0, "optimal_return": float(optimal[i])}
                    if len(done_eps[i]) < quota[i] and on_episode is not None:
                        on_episode(1)
                    done_eps[i].append(ep)
                if looped:  # start new episodes there, as the time limit would have
                    mask = torch.zeros(n_envs, dtype=torch.bool)
                    mask[looped] = True
                    shaped = mask.reshape(env.done_spec["done"].shape).to(env.device)
                    init = td_next.get("is_init").clone() if "is_init" in td_next.keys() else None
                    td_next.set("_reset", shaped)
                    td_next = env.reset(td_next)
                    if init is not None:  # InitTracker marks only the worlds reset here: keep the others' starts
                        td_next.set("is_init", init | shaped)
                    stopper.start(mask)
                    steps[mask] = 0
            if all(len(r) >= per_env for r in done_eps):
                break
            td = td_next
    eps = [e for env_eps in done_eps for e in env_eps[:per_env]]
    return eps[:episodes]


def bootstrap_ci(values: Any, level: float = 0.95, resamples: int = 2000, seed: int = 0) -> tuple[float, float]:
    """Percentile-bootstrap interval of the mean of ``values`` (``level`` two-sided). Its own
    ``numpy`` Generator (``seed``): the global RNGs, which a bit-exact resume restores, are not
    touched. One value gives (v, v); none gives (nan, nan)."""
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    if v.size == 0:
        return float("nan"), float("nan")
    if v.size == 1:
        return float(v[0]), float(v[0])
    rng = np.random.default_rng(seed)
    means = v[rng.integers(0, v.size, size=(resamples, v.size))].mean(axis=1)
    tail = (1.0 - level) / 2 * 100
    low, high = np.percentile(means, [tail, 100 - tail])
    return float(low), float(high)


def wilson_interval(successes: float, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score interval of a success rate (z = 1.96: 95 %); (nan, nan) for n = 0. Unlike the
    normal approximation it stays inside [0, 1] and is not empty at 0 / n or n / n."""
    if n <= 0:
        return float("nan"), float("nan")
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    low = 0.0 if successes <= 0 else max(0.0, centre - half)  # exact at the ends (no rounding residue)
    high = 1.0 if successes >= n else min(1.0, centre + half)
    return low, high


def summarize_episodes(episodes: list[dict[str, float]]) -> dict[str, float]:
    """The thesis's evaluation figures over ``episodes`` (from :func:`evaluate_episodes`):
    mean/max/min episode reward, mean length, success rate, mean/max/min distance error (motion
    control; PathFollow's is to the current waypoint), the tracking error where episodes have it
    (``tracking_error_mean_mm`` with its bootstrap ``tracking_error_ci_low`` / ``_high``, the mean
    per-episode maximum ``tracking_error_episode_max_mm`` and ``tracking_error_worst_mm``) and the optimality gap to A* (GridPath): ``optimality_gap`` = mean(R* - R) and
    ``optimal_rate``, the fraction of episodes whose return matched A*'s (gap <= 1e-3). With them
    the 95 % intervals: ``reward_ci_low`` / ``reward_ci_high`` (bootstrap of the mean return over
    the episodes, :func:`bootstrap_ci`) and ``success_ci_low`` / ``success_ci_high`` (Wilson)."""
    if not episodes:
        return {"episodes": 0}
    r = np.array([e["return"] for e in episodes])
    low, high = bootstrap_ci(r)
    out = {"episodes": len(episodes), "reward_mean": float(r.mean()), "reward_max": float(r.max()),
           "reward_min": float(r.min()), "reward_std": float(r.std()), "reward_ci_low": low, "reward_ci_high": high,
           "length_mean": float(np.mean([e["length"] for e in episodes]))}
    if "success" in episodes[0]:
        wins = float(np.sum([e["success"] for e in episodes]))
        out["success_rate"] = wins / len(episodes)
        out["success_ci_low"], out["success_ci_high"] = wilson_interval(wins, len(episodes))
    if "distance_error_mm" in episodes[0]:
        d = np.array([e["distance_error_mm"] for e in episodes])
        out.update(distance_error_mean_mm=float(d.mean()), distance_error_max_mm=float(d.max()),
                   distance_error_min_mm=float(d.min()),
                   final_distance_error_mean_mm=float(np.mean([e["final_distance_error_mm"] for e in episodes])))
    if "tracking_error_mm" in episodes[0]:
        t = np.array([e["tracking_error_mm"] for e in episodes])
        t_max = np.array([e["tracking_error_max_mm"] for e in episodes])
        t_low, t_high = bootstrap_ci(t)
        out.update(tracking_error_mean_mm=float(t.mean()), tracking_error_ci_low=t_low, tracking_error_ci_high=t_high,
                   tracking_error_episode_max_mm=float(t_max.mean()), tracking_error_worst_mm=float(t_max.max()))
    if "optimal_return" in episodes[0]:
        opt = np.array([e["optimal_return"] for e in episodes])
        gap = opt - r
        out["optimal_return_mean"] = float(np.nanmean(opt))
        out["optimality_gap"] = float(np.nanmean(gap))
        out["optimal_rate"] = float(np.nanmean(gap <= 1e-3))  # episodes that matched A*'s return
    return out


@dataclass
class TrainResult:
    """What a training loop hands back (and tests assert on)."""

    episode_returns: list[float] = field(default_factory=list)  # training episodes, in order of completion
    eval_returns: list[tuple[int, float]] = field(default_factory=list)  # (frames, mean deterministic return)
    frames: int = 0
    updates: int = 0
    seconds: float = 0.0  # wall-clock seconds of the training loop (collection + buffer writes + updates)
    cpu_seconds: float = 0.0  # CPU time of this process over the same loop (all its threads; local collection only)
    counts: dict[str, int] = field(default_factory=dict)  # e.g. agent/demo transitions and episodes
    run_dir: str | None = None
    final_eval: dict[str, Any] = field(default_factory=dict)  # thesis figures of the final evaluation (summarize_episodes)
    resumed_from: str | None = None  # the checkpoint this run continued from
    start_frames: int = 0  # frames already done when this process started (the resumed checkpoint's)
    # this process's periodic evaluations: summarize_episodes figures + "frames" and "elapsed_s" (training
    # loop seconds when the evaluation began; 0 for the untrained baseline)
    evaluations: list[dict[str, Any]] = field(default_factory=list)
    stop_reason: str = "frames"  # what ended the loop: frames (or nothing left to do), episodes, max_seconds or max_cpu_seconds

    def mean_return(self, first: int | None = None, last: int | None = None) -> float:
        r = self.episode_returns
        r = r[:first] if first is not None else r[-last:] if last is not None else r
        return float(np.mean(r)) if r else float("nan")


def flat_hparams(tree: dict[str, Any], prefix: str = "") -> dict[str, int | float | str | bool]:
    """``{"optim": {"lr": 1e-3}, "env": {"obs_scale": None}}`` -> ``{"optim.lr": 1e-3, "env.obs_scale": "None"}``:
    nested keys joined by dots, values that are not int/float/str/bool written as their str."""
    out: dict[str, int | float | str | bool] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict) and value:
            out.update(flat_hparams(value, f"{name}."))
        else:
            out[name] = value if isinstance(value, (int, float, str, bool)) else str(value)
    return out


class RunLogger:
    """TorchRL logger (``torchrl.record.loggers.get_logger``) with the project's namespaces
    (train/, eval/, loss/, time/); ``backend=""`` switches logging off. Logs the hyperparameters
    at start. The run name is env + experiment + seed + time; the run folder is
    ``logger.log_dir/<run name>`` (csv: ``scalars/<namespace>/<key>.csv``; tensorboard: the event
    file, tags ``<namespace>/<key>``), for wandb the run folder is wandb's
    (``logger.log_dir/wandb/<run>``; W&B project ``logger.wandb_project``, offline with
    ``logger.wandb_offline`` or the usual ``WANDB_MODE=offline``)."""

    def __init__(self, cfg: DictConfig) -> None:
        self.logger = None
        self.run_name = (f"{cfg.env.id.replace('/', '_')}_{cfg.experiment.name}_s{cfg.experiment.seed}_"
                         f"{time.strftime('%Y%m%d-%H%M%S')}")
        self.run_dir: str | None = None
        if cfg.logger.backend:
            from torchrl.record.loggers import get_logger

            kwargs: dict[str, Any] = {}
            if cfg.logger.backend == "wandb":  # get_logger passes only wandb_kwargs on to WandbLogger
                kwargs = {"wandb_kwargs": {"project": cfg.logger.wandb_project, "offline": cfg.logger.wandb_offline,
                                           "log_env_packages": False}}
            self.logger = get_logger(cfg.logger.backend, logger_name=cfg.logger.log_dir,
                                     experiment_name=self.run_name, **kwargs)
            hparams = OmegaConf.to_container(cfg, resolve=True)
            if cfg.logger.backend == "tensorboard":  # add_hparams takes one level of int/float/str/bool values
                hparams = flat_hparams(hparams)
            self.logger.log_hparams(hparams)
            self.run_dir = str(Path(cfg.logger.log_dir) / self.run_name)
            if cfg.logger.backend == "wandb":
                self.run_dir = str(Path(self.logger.experiment.dir).parent)  # <log_dir>/wandb/<offline-run-...>

    def log(self, metrics: dict[str, float], step: int) -> None:
        if self.logger is None:
            return
        for key, value in metrics.items():
            if isinstance(value, (int, float)):
                self.logger.log_scalar(key, float(value), step=step)

    def close(self) -> None:
        """Flushes and closes the backend (TensorBoard writer closed, W&B run finished)."""
        if self.logger is not None:
            self.logger.close()


def total_loss(loss_td: TensorDictBase) -> torch.Tensor:
    """Sum of the ``loss_*`` entries (loss outputs also hold diagnostics such as td_error)."""
    return sum(v for k, v in loss_td.items() if isinstance(k, str) and k.startswith("loss"))


def clip_and_step(optimizer: torch.optim.Optimizer, loss: torch.Tensor, max_grad_norm: float | None) -> float:
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    params = [p for g in optimizer.param_groups for p in g["params"]]
    norm = torch.nn.utils.clip_grad_norm_(params, max_grad_norm if max_grad_norm else float("inf"))
    optimizer.step()
    return float(norm)
