"""The formation task on the training side (thesis sec. 3.5; issue 3 part 1): n robots keep a
formation around a virtual leader on ``mrt_envs/Formation-v0``. What every formation
controller is trained and judged with, whichever trained it:

* :func:`make_formation_env` - the batched formation env with the multi-agent forms of
  ``common.make_env``'s transforms; :func:`formation_env_for` the one matching a single-robot
  PointFollow training env.
* **The thesis's approach** - one point-following policy for every robot. :class:`PerRobotPolicy`
  runs any single-agent ``mrt_train`` continuous policy (trained on PointFollow, whose
  observation is the formation's "basic" observation: distance [mm], heading error [rad]) on each
  robot's observation and writes the robots' actions; :class:`ConstantPolicy` and
  :class:`RandomPolicy` are the baselines.
* The formation metrics (:func:`evaluate_formation`: team return, mean |line error| [mm],
  success rate; :func:`formation_figures`, the run tracker's evaluation of a formation run).

The multi-agent trainers (IPPO / MAPPO) are in :mod:`mrt_train.marl`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase

from torchrl.envs import ActionScaling, Compose, EnvBase, ObservationNorm, RewardScaling, RewardSum, TransformedEnv
from torchrl.envs.utils import ExplorationType

from mrt_train.common import evaluate_episodes, make_base_env

AGENTS = "agents"
OBS_KEY = (AGENTS, "observation")
ACTION_KEY = (AGENTS, "action")
REWARD_KEY = (AGENTS, "reward")
EPISODE_REWARD_KEY = (AGENTS, "episode_reward")


# ----------------------------------------------------------------------------------------------
# env
# ----------------------------------------------------------------------------------------------
def make_formation_env(env_cfg: DictConfig | dict, seed: int, num_envs: int | None = None,
                       device: str = "cpu", evaluation: bool = False) -> TransformedEnv:
    """The batched formation env with the multi-agent forms of ``common.make_env``'s transforms:
    RewardSum of the per-robot reward (``("agents", "episode_reward")``), the fixed observation
    scale ``env.obs_scale`` on ``("agents", "observation")`` [after ``env.reward_shift``] and ActionScaling of
    ``("agents", "action")`` to [-1, 1], so a policy trained through ``common.make_env`` on
    PointFollow sees the same units here [+ ``ResidualAction`` with ``env.residual``]. ``evaluation`` is
    accepted as by ``common.make_env`` and changes nothing: the formation's evaluation figures
    (line errors) are in every formation env."""
    env_cfg = OmegaConf.create(env_cfg) if isinstance(env_cfg, dict) else env_cfg
    n = env_cfg.num_envs if num_envs is None else num_envs
    kwargs = OmegaConf.to_container(env_cfg.kwargs, resolve=True) if env_cfg.get("kwargs") else {}
    base = make_base_env(env_cfg.id, n, kwargs, device)
    transforms: list[Any] = []
    if env_cfg.get("reward_shift"):  # before RewardSum, as common.make_env
        transforms.append(RewardScaling(loc=float(env_cfg.reward_shift), scale=1.0, in_keys=[REWARD_KEY]))
    transforms.append(RewardSum(in_keys=[REWARD_KEY], out_keys=[EPISODE_REWARD_KEY]))
    if env_cfg.get("obs_scale"):
        scale = torch.tensor(list(env_cfg.obs_scale), dtype=torch.float32, device=device)
        transforms.append(ObservationNorm(loc=torch.zeros_like(scale), scale=scale, in_keys=[OBS_KEY],
                                          standard_normal=False))
    transforms.append(ActionScaling(in_keys_inv=[ACTION_KEY]))
    if env_cfg.get("residual"):  # each robot's action corrects the classical controller's (mrt_train.residual)
        from mrt_train.residual import residual_transform

        transforms.append(residual_transform(env_cfg, observation_key=OBS_KEY, action_key=ACTION_KEY))
    env = TransformedEnv(base, Compose(*transforms))
    env.set_seed(seed)
    return env


def formation_env_for(single_env_cfg: DictConfig, seed: int, num_envs: int = 8,
                      formation_kwargs: dict[str, Any] | None = None) -> TransformedEnv:
    """The formation env matching a single-robot training env config (its ``obs_scale``; the
    action scaling is always on), with the "basic" observation the point follower was trained on."""
    kwargs = {"num_robots": 3, "obs_mode": "basic", **(formation_kwargs or {})}
    cfg = OmegaConf.create({"id": "mrt_envs/Formation-v0", "num_envs": num_envs, "kwargs": kwargs,
                            "obs_scale": list(single_env_cfg.obs_scale) if single_env_cfg.get("obs_scale") else None})
    return make_formation_env(cfg, seed)


class PerRobotPolicy(TensorDictModuleBase):
    """The thesis's formation controller: one single-agent policy applied to every robot.

    Reads ``("agents", "observation")`` [*B, n, D], runs ``policy`` on it as ``"observation"``
    (TorchRL modules accept the extra agent dim as a batch dim) and writes its ``"action"`` to
    ``("agents", "action")`` [*B, n, A]. Exploration type (deterministic mean, or sampling) is
    whatever the caller sets, as for the wrapped policy.
    """

    def __init__(self, policy: TensorDictModuleBase, obs_key: Any = OBS_KEY, action_key: Any = ACTION_KEY) -> None:
        super().__init__()
        self.policy = policy
        self.obs_key, self.action_key = obs_key, action_key
        self.in_keys, self.out_keys = [obs_key], [action_key]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get(self.obs_key)
        td = TensorDict({"observation": obs}, batch_size=obs.shape[:-1], device=obs.device)
        tensordict.set(self.action_key, self.policy(td).get("action"))
        return tensordict


class ConstantPolicy(TensorDictModuleBase):
    """Plays one fixed (scaled) action on every robot: the "no control" baseline (zeros: stand still)."""

    def __init__(self, action: torch.Tensor | None = None, action_dim: int = 2) -> None:
        super().__init__()
        self.in_keys, self.out_keys = [OBS_KEY], [ACTION_KEY]
        self.register_buffer("action", torch.zeros(action_dim) if action is None else torch.as_tensor(action))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get(OBS_KEY)
        tensordict.set(ACTION_KEY, self.action.expand(*obs.shape[:-1], self.action.numel()).clone())
        return tensordict


class RandomPolicy(TensorDictModuleBase):
    """Uniform random scaled actions in [-1, 1] on every robot, from its own generator.

    Not ``torchrl.envs.utils.RandomPolicy``: that one samples ``action_spec.rand()`` from torch's
    global RNG, so a baseline row would change with whatever drew from it before; this one is
    seeded and writes the policy's scaled action (the env's ``ActionScaling`` maps it to mm/s, rad/s).
    """

    def __init__(self, seed: int = 0, action_dim: int = 2) -> None:
        super().__init__()
        self.in_keys, self.out_keys = [OBS_KEY], [ACTION_KEY]
        self.gen = torch.Generator().manual_seed(seed)
        self.action_dim = action_dim

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get(OBS_KEY)
        a = torch.rand(*obs.shape[:-1], self.action_dim, generator=self.gen) * 2 - 1
        tensordict.set(ACTION_KEY, a.to(obs.device))
        return tensordict


# ----------------------------------------------------------------------------------------------
# evaluation on formation metrics
# ----------------------------------------------------------------------------------------------
@dataclass
class FormationEval:
    """Deterministic evaluation of a formation controller over complete episodes."""

    returns: list[float]  # team return (sum over robots) per episode
    line_error_mm: float  # mean over episodes of the per-episode mean |line error| over lines and steps [mm]
    success_rate: float  # fraction of episodes ending with is_success
    mean_length: float  # mean episode length [steps]
    line_errors: list[float] = field(default_factory=list)  # per-episode mean |line error| [mm]
    lengths: list[float] = field(default_factory=list)  # per-episode length [steps]

    @property
    def mean_return(self) -> float:
        return float(torch.tensor(self.returns).mean()) if self.returns else float("nan")

    def as_dict(self) -> dict[str, float]:
        return {"return": self.mean_return, "line_error_mm": self.line_error_mm, "success_rate": self.success_rate,
                "length": self.mean_length}


def evaluate_formation(policy: TensorDictModuleBase, env: EnvBase, episodes: int, max_steps: int = 100_000,
                       exploration: ExplorationType = ExplorationType.DETERMINISTIC) -> FormationEval:
    """Runs ``policy`` on the batched formation env until every world has finished
    ``ceil(episodes / B)`` episodes (its first ones count, so short episodes are not
    over-represented); line errors are ``("next", "line_errors")`` [B, E] in mm.

    The episodes are ``common.evaluate_episodes``'s (not TorchRL's ``env.rollout`` + ``RewardSum``:
    see there why), with the team return of the agent group."""
    eps = evaluate_episodes(policy, env, episodes, max_steps, stop_loops=False, exploration=exploration,
                            return_key=EPISODE_REWARD_KEY)

    def mean(xs: list[float]) -> float:
        return float(sum(xs) / len(xs)) if xs else float("nan")

    errs, succ, lens = ([e[k] for e in eps] for k in ("line_error_mm", "success", "length"))
    return FormationEval(returns=[e["return"] for e in eps], line_error_mm=mean(errs), success_rate=mean(succ),
                         mean_length=mean(lens), line_errors=errs, lengths=lens)


def formation_figures(policy: TensorDictModuleBase, env: EnvBase, episodes: int) -> dict[str, Any]:
    """The run tracker's evaluation (``runner.RunTracker(evaluate_fn=...)``) on the formation: the
    keys of ``common.summarize_episodes`` (team return mean / max / min / std, mean length,
    success rate) plus the formation line errors, mean / max / min over episodes of each
    episode's mean |line error| [mm]."""
    ev = evaluate_formation(policy, env, episodes)
    if not ev.returns:
        return {"episodes": 0}
    r, e = torch.tensor(ev.returns), torch.tensor(ev.line_errors)
    return {"episodes": len(ev.returns), "reward_mean": float(r.mean()), "reward_max": float(r.max()),
            "reward_min": float(r.min()), "reward_std": float(r.std(unbiased=False)), "length_mean": ev.mean_length,
            "success_rate": ev.success_rate, "line_error_mean_mm": float(e.mean()),
            "line_error_max_mm": float(e.max()), "line_error_min_mm": float(e.min())}
