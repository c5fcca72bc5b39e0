"""The shared layer of every trainer: seeding, env construction, replay buffer, logging,
evaluation, checkpoints, and the result record. The per-algorithm modules only assemble models
and losses and own their short training loop."""

from __future__ import annotations

import random
import time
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
from torchrl.envs import ActionScaling, Compose, EnvBase, GymEnv, InitTracker, ObservationNorm, RewardSum, SerialEnv, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type

EVAL_SEED_OFFSET = 10_000  # eval envs use held-out seeds: seed + EVAL_SEED_OFFSET


def setup(cfg: DictConfig) -> None:
    """Process-wide settings every entry point applies first: torch threads and the seeds."""
    if cfg.experiment.torch_threads > 0:
        torch.set_num_threads(cfg.experiment.torch_threads)
    seed_everything(cfg.experiment.seed)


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


def make_env(env_cfg: DictConfig, seed: int, num_envs: int | None = None, device: str = "cpu") -> TransformedEnv:
    """The training/eval env: base env + InitTracker (episode starts, used by demo injection
    and OU noise) + RewardSum (``episode_reward``) [+ a fixed observation scale,
    ``env.obs_scale``] + ActionScaling to [-1, 1] when the action is a continuous box (DDPG/SAC
    noise and tanh heads then live in one unit-free range; a deployed policy needs the same
    transforms, which ``env.transform`` holds)."""
    n = env_cfg.num_envs if num_envs is None else num_envs
    base = make_base_env(env_cfg.id, n, OmegaConf.to_container(env_cfg.kwargs, resolve=True), device)
    transforms = [InitTracker(), RewardSum(in_keys=base.reward_keys)]
    if env_cfg.get("obs_scale"):
        scale = torch.tensor(list(env_cfg.obs_scale), dtype=torch.float32, device=device)
        transforms.append(ObservationNorm(loc=torch.zeros_like(scale), scale=scale, in_keys=["observation"],
                                          standard_normal=False))
    if isinstance(base.action_spec, Bounded) and base.action_spec.dtype.is_floating_point:
        transforms.append(ActionScaling())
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
    """Deterministic returns (the policy's mean / argmax action) of ``episodes`` complete episodes.

    Each of the env's ``B`` batched worlds contributes its first ``ceil(episodes / B)`` episodes, so
    short episodes are not over-represented; stops after ``max_steps`` env steps at the latest.
    """
    n_envs = max(1, env.batch_size.numel())
    per_env = -(-episodes // n_envs)
    done_returns: list[list[float]] = [[] for _ in range(n_envs)]
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        td = env.reset()
        for _ in range(max_steps):
            td = policy(td)
            td, td_next = env.step_and_maybe_reset(td)
            done = td.get(("next", "done")).reshape(n_envs, -1).any(-1)
            if done.any():
                ret = td.get(("next", "episode_reward"))
                ret = (ret.sum(-2) if ret.dim() > td.get(("next", "done")).dim() else ret).reshape(n_envs, -1)[:, 0]
                for i in done.nonzero().squeeze(-1).tolist():
                    done_returns[i].append(float(ret[i]))
            if all(len(r) >= per_env for r in done_returns):
                break
            td = td_next
    returns = [r for env_returns in done_returns for r in env_returns[:per_env]]
    return returns[:episodes]


@dataclass
class TrainResult:
    """What a training loop hands back (and tests assert on)."""

    episode_returns: list[float] = field(default_factory=list)  # training episodes, in order of completion
    eval_returns: list[tuple[int, float]] = field(default_factory=list)  # (frames, mean deterministic return)
    frames: int = 0
    updates: int = 0
    seconds: float = 0.0
    counts: dict[str, int] = field(default_factory=dict)  # e.g. agent/demo transitions and episodes
    run_dir: str | None = None

    def mean_return(self, first: int | None = None, last: int | None = None) -> float:
        r = self.episode_returns
        r = r[:first] if first is not None else r[-last:] if last is not None else r
        return float(np.mean(r)) if r else float("nan")


class RunLogger:
    """TorchRL logger wrapper with the project's namespaces (train/, eval/, loss/, time/);
    ``backend=""`` switches logging off. Logs the hyperparameters at start."""

    def __init__(self, cfg: DictConfig) -> None:
        self.logger = None
        self.run_name = f"{cfg.env.id.replace('/', '_')}_{cfg.experiment.name}_s{cfg.experiment.seed}_{time.strftime('%Y%m%d-%H%M%S')}"
        self.run_dir: str | None = None
        if cfg.logger.backend:
            from torchrl.record.loggers import get_logger

            self.logger = get_logger(cfg.logger.backend, logger_name=cfg.logger.log_dir, experiment_name=self.run_name)
            self.logger.log_hparams(OmegaConf.to_container(cfg, resolve=True))
            self.run_dir = str(Path(cfg.logger.log_dir) / self.run_name)

    def log(self, metrics: dict[str, float], step: int) -> None:
        if self.logger is None:
            return
        for key, value in metrics.items():
            self.logger.log_scalar(key, float(value), step=step)


def save_checkpoint(directory: str, frames: int, **objects: Any) -> Path:
    """``torch.save`` of the state dicts of ``objects`` (modules, optimisers, updaters)."""
    path = Path(directory)
    path.mkdir(parents=True, exist_ok=True)
    state = {name: obj.state_dict() for name, obj in objects.items() if obj is not None}
    state["frames"] = frames
    file = path / f"checkpoint_{frames:09d}.pt"
    torch.save(state, file)
    return file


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
