"""Formation training (thesis sec. 3.5; issue 3 part 1): n robots keep a formation around a
virtual leader on ``mrt_envs/Formation-v0``.

Two approaches, evaluated on the same formation metrics (:func:`evaluate_formation`: team return,
mean |line error| [mm], success rate):

* **The thesis's approach** - one point-following policy for every robot. :class:`PerRobotPolicy`
  runs any single-agent ``mrt_train`` continuous policy (trained on PointFollow, whose
  observation is the formation's "basic" observation: distance [mm], heading error [rad]) on each
  robot's observation and writes the robots' actions. :func:`formation_env_for` builds the
  formation env with the same observation scale and action scaling as the policy's training env.
* **Multi-agent PPO with shared parameters** - IPPO (``experiment.algorithm: ippo``: each robot's
  critic sees its own observation) and MAPPO (``mappo``: a centralised critic, on all robots'
  observations through ``MultiAgentMLP(centralized=True)`` or on the env's global ``state``
  broadcast to the agents). The actor is ``MultiAgentMLP(share_params=True, centralized=False)``
  with a Beta head (``ScaledBeta``, fig. 3.16) or a TanhNormal head; ``ClipPPOLoss`` + ``GAE``
  with per-agent reward and the root done / terminated expanded to the agent dim (TorchRL's
  multi-agent PPO tutorial).

    cfg -> make_formation_env -> make_marl_ppo(cfg, env) -> train_marl_loop -> MARLResult

Presets: ``formation_ippo``, ``formation_mappo`` and their ``_fast`` variants (2-core CPU); their
loss schema is ``config.MARLLossConfig``. They train like every other experiment:
``mrt-train experiment=formation_mappo_fast seed=1`` (or ``python -m mrt_train.train PRESET``), with
the shared run machinery of ``mrt_train.runner`` (checkpoints, resume, the best model by the moving
average of the team return, periodic and final evaluation with the formation figures, logging);
``mrt-eval`` evaluates their checkpoints. ``python -m mrt_train.marl PRESET [key=value ...]`` is
the same training.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictModuleBase

from torchrl.envs import ActionScaling, Compose, EnvBase, ObservationNorm, RewardSum, TransformedEnv
from torchrl.envs.utils import ExplorationType
from torchrl.modules import MultiAgentMLP, ProbabilisticActor, TanhNormal
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from mrt_train.algorithms.ppo import ppo_epochs, sync_policy
from mrt_train.common import (TrainResult, clip_and_step, evaluate_episodes, finished_episode_returns, make_base_env,
                              make_replay_buffer, total_loss, train_algorithm)
from mrt_train.config import MARL_ALGORITHMS, MARLLossConfig, ConfigError, load_config, validate
from mrt_train.distributions import ScaledBeta
from mrt_train.networks import BetaHead, mlp
from mrt_train.runner import RunTracker, make_collector

__all__ = ["MARL_ALGORITHMS", "MARLLossConfig"]  # re-exported from mrt_train.config
AGENTS = "agents"
OBS_KEY = (AGENTS, "observation")
ACTION_KEY = (AGENTS, "action")
REWARD_KEY = (AGENTS, "reward")
VALUE_KEY = (AGENTS, "state_value")
EPISODE_REWARD_KEY = (AGENTS, "episode_reward")


def validate_marl(cfg: DictConfig) -> None:
    """``config.validate`` (which holds the ippo / mappo checks) plus: the algorithm is multi-agent."""
    if cfg.experiment.algorithm not in MARL_ALGORITHMS:
        raise ConfigError(f"experiment.algorithm: must be one of {MARL_ALGORITHMS}, got {cfg.experiment.algorithm!r}")
    validate(cfg)


def load_marl_config(name_or_path: str, overrides: list[str] | None = None) -> DictConfig:
    """``config.load_config`` for the formation presets, plus :func:`validate_marl`."""
    cfg = load_config(name_or_path, overrides)
    validate_marl(cfg)
    return cfg


# ----------------------------------------------------------------------------------------------
# env
# ----------------------------------------------------------------------------------------------
def make_formation_env(env_cfg: DictConfig | dict, seed: int, num_envs: int | None = None,
                       device: str = "cpu") -> TransformedEnv:
    """The batched formation env with the multi-agent forms of ``common.make_env``'s transforms:
    RewardSum of the per-robot reward (``("agents", "episode_reward")``), the fixed observation
    scale ``env.obs_scale`` on ``("agents", "observation")`` and ActionScaling of
    ``("agents", "action")`` to [-1, 1], so a policy trained through ``common.make_env`` on
    PointFollow sees the same units here [+ ``ResidualAction`` with ``env.residual``]."""
    env_cfg = OmegaConf.create(env_cfg) if isinstance(env_cfg, dict) else env_cfg
    n = env_cfg.num_envs if num_envs is None else num_envs
    kwargs = OmegaConf.to_container(env_cfg.kwargs, resolve=True) if env_cfg.get("kwargs") else {}
    base = make_base_env(env_cfg.id, n, kwargs, device)
    transforms: list[Any] = [RewardSum(in_keys=[REWARD_KEY], out_keys=[EPISODE_REWARD_KEY])]
    if env_cfg.get("obs_scale"):
        scale = torch.tensor(list(env_cfg.obs_scale), dtype=torch.float32, device=device)
        transforms.append(ObservationNorm(loc=torch.zeros_like(scale), scale=scale, in_keys=[OBS_KEY],
                                          standard_normal=False))
    transforms.append(ActionScaling(in_keys_inv=[ACTION_KEY]))
    if env_cfg.get("residual"):  # each robot's action corrects the classical controller's (mrt_train.residual)
        from mrt_train.residual import ResidualAction

        scale = list(env_cfg.obs_scale) if env_cfg.get("obs_scale") else None
        transforms.append(ResidualAction(str(env_cfg.residual), float(env_cfg.get("residual_scale", 0.5)), scale,
                                         observation_key=OBS_KEY, action_key=ACTION_KEY))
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


# ----------------------------------------------------------------------------------------------
# IPPO / MAPPO
# ----------------------------------------------------------------------------------------------
class BroadcastValue(torch.nn.Module):
    """A centralised V(state): an MLP on the global state [*B, S], its value copied to each of
    the ``n_agents`` robots -> [*B, n, 1]. ``state_scale`` brings mm-sized entries near 1."""

    def __init__(self, net: torch.nn.Module, n_agents: int, state_scale: float = 1e-3) -> None:
        super().__init__()
        self.net, self.n_agents, self.state_scale = net, n_agents, state_scale

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        v = self.net(state * self.state_scale)
        return v.unsqueeze(-2).expand(*v.shape[:-1], self.n_agents, 1)


@dataclass
class MARLParts:
    """What :func:`make_marl_ppo` returns."""

    policy: ProbabilisticActor  # shared-parameter stochastic actor (deterministic under ExplorationType.DETERMINISTIC)
    critic: TensorDictModule
    loss: ClipPPOLoss
    advantage: GAE
    optimizer: torch.optim.Optimizer
    update: Any  # update(minibatch) -> metrics
    n_agents: int = 0
    extras: dict[str, Any] = field(default_factory=dict)


def _depth_and_width(cells: list[int]) -> tuple[int, int]:
    if len(set(cells)) > 1:
        raise ConfigError(f"network cells: MultiAgentMLP takes one width for all layers, got {cells}")
    return len(cells), (cells[0] if cells else 0)


def make_marl_ppo(cfg: DictConfig, env: EnvBase) -> MARLParts:
    """Shared actor (MultiAgentMLP, share_params=True, centralized=False) with a Beta or TanhNormal
    head; critic per ``experiment.algorithm`` / ``loss.critic_input``; GAE; ClipPPOLoss; Adam."""
    lc = cfg.loss
    spec = env.full_action_spec_unbatched[ACTION_KEY]  # [n, A], already scaled to [-1, 1]
    n_agents, act_dim = spec.shape[-2], spec.shape[-1]
    obs_dim = env.observation_spec[OBS_KEY].shape[-1]
    depth, width = _depth_and_width(list(cfg.network.actor_cells))
    actor_mlp = MultiAgentMLP(n_agent_inputs=obs_dim, n_agent_outputs=2 * act_dim, n_agents=n_agents,
                              centralized=False, share_params=True, depth=depth, num_cells=width,
                              activation_class=torch.nn.ReLU)
    if cfg.env.get("residual"):  # a residual actor starts as the classical controller alone: the
        # Beta's two concentrations (or the Gaussian's loc) equal, its mean in the middle of the box
        from mrt_train.residual import zero_last_layer

        zero_last_layer(actor_mlp)
    low, high = spec.space.low[0].clone(), spec.space.high[0].clone()
    if lc.policy == "beta":
        params = [(AGENTS, "concentration1"), (AGENTS, "concentration0")]
        head, dist_class, dist_kwargs = BetaHead(), ScaledBeta, {"low": low, "high": high}
    else:
        params = [(AGENTS, "loc"), (AGENTS, "scale")]
        head, dist_class, dist_kwargs = NormalParamExtractor(), TanhNormal, {"low": low, "high": high}
    actor_net = TensorDictModule(torch.nn.Sequential(actor_mlp, head), in_keys=[OBS_KEY], out_keys=params)
    policy = ProbabilisticActor(actor_net, in_keys=params, out_keys=[ACTION_KEY], spec=spec,
                                distribution_class=dist_class, distribution_kwargs=dist_kwargs,
                                return_log_prob=True, log_prob_key=(AGENTS, "action_log_prob"))

    c_depth, c_width = _depth_and_width(list(cfg.network.critic_cells))
    centralized = cfg.experiment.algorithm == "mappo"
    if centralized and lc.critic_input == "state":
        state_dim = env.observation_spec["state"].shape[-1]
        critic = TensorDictModule(BroadcastValue(mlp(state_dim, 1, list(cfg.network.critic_cells)), n_agents),
                                  in_keys=["state"], out_keys=[VALUE_KEY])
    else:
        critic_mlp = MultiAgentMLP(n_agent_inputs=obs_dim, n_agent_outputs=1, n_agents=n_agents,
                                   centralized=centralized, share_params=True, depth=c_depth, num_cells=c_width,
                                   activation_class=torch.nn.ReLU)
        critic = TensorDictModule(critic_mlp, in_keys=[OBS_KEY], out_keys=[VALUE_KEY])
    with torch.no_grad():  # check the wiring on one reset
        td = env.fake_tensordict()
        policy(td)
        critic(td)

    loss = ClipPPOLoss(policy, critic, clip_epsilon=lc.clip_epsilon, entropy_bonus=lc.entropy_coeff > 0,
                       entropy_coeff=lc.entropy_coeff if lc.entropy_coeff > 0 else None, critic_coeff=lc.critic_coeff,
                       loss_critic_type=lc.loss_critic_type, normalize_advantage=lc.normalize_advantage)
    # per-agent reward and value; done / terminated expanded to the agent dim in `add_agent_done`
    loss.set_keys(reward=REWARD_KEY, action=ACTION_KEY, value=VALUE_KEY, sample_log_prob=(AGENTS, "action_log_prob"),
                  done=(AGENTS, "done"), terminated=(AGENTS, "terminated"))
    advantage = GAE(gamma=lc.gamma, lmbda=lc.lmbda, value_network=critic, average_gae=False)
    advantage.set_keys(reward=REWARD_KEY, value=VALUE_KEY, done=(AGENTS, "done"), terminated=(AGENTS, "terminated"))
    optimizer = torch.optim.Adam(loss.parameters(), lr=cfg.optim.lr)

    def update(batch: TensorDictBase) -> dict[str, float]:
        loss_td = loss(batch)
        grad_norm = clip_and_step(optimizer, total_loss(loss_td), cfg.optim.max_grad_norm)
        out = {f"loss/{k[5:]}": float(v.detach()) for k, v in loss_td.items() if isinstance(k, str) and k.startswith("loss_")}
        out["loss/grad_norm"] = grad_norm
        return out

    return MARLParts(policy=policy, critic=critic, loss=loss, advantage=advantage, optimizer=optimizer, update=update,
                     n_agents=n_agents)


def add_agent_done(data: TensorDictBase) -> TensorDictBase:
    """Copies the root ``("next", "done" | "terminated")`` [..., 1] to ``("next", "agents", ...)``
    [..., n, 1] (the formation ends for all robots at once), as the value estimator needs per-agent
    done flags beside per-agent rewards."""
    shape = data.get(("next",) + REWARD_KEY).shape
    for name in ("done", "terminated"):
        data.set(("next", AGENTS, name), data.get(("next", name)).unsqueeze(-1).expand(shape))
    return data


@dataclass
class MARLResult(TrainResult):
    """``TrainResult`` plus the formation metrics of every evaluation of this process."""

    eval_line_errors: list[tuple[int, float]] = field(default_factory=list)  # (frames, mean |line error| mm)
    eval_success: list[tuple[int, float]] = field(default_factory=list)  # (frames, success rate)


def _marl_result(result: TrainResult, tracker: RunTracker) -> MARLResult:
    figs = [f for f in tracker.eval_figures if f.get("episodes")]
    return MARLResult(**vars(result),
                      eval_line_errors=[(int(f["frames"]), float(f["line_error_mean_mm"])) for f in figs],
                      eval_success=[(int(f["frames"]), float(f["success_rate"])) for f in figs])


def train_marl_loop(cfg: DictConfig, env: EnvBase, parts: MARLParts, eval_env: EnvBase | None = None,
                    progress: bool = False) -> MARLResult:
    """Collector -> per-agent done -> GAE -> ``loss.epochs`` x minibatches, until
    ``collector.total_frames`` / ``total_episodes``. A frame is one formation step of one world.
    Evaluation (:func:`formation_figures`), checkpoints, resume, the best model and logging:
    :class:`mrt_train.runner.RunTracker`, as for the single-agent trainers."""
    c = cfg.collector
    memory = make_replay_buffer(c.frames_per_batch, cfg.buffer.batch_size, without_replacement=True)
    minibatches = c.frames_per_batch // cfg.buffer.batch_size
    tracker = RunTracker(cfg, env, eval_env, parts.policy,
                         {"policy": parts.policy, "loss": parts.loss, "optimizer": parts.optimizer},
                         evaluate_fn=formation_figures, env_factory=make_formation_env)
    tracker.start()
    if tracker.done():  # resumed from a checkpoint of a finished run
        return _marl_result(tracker.finish(0.0), tracker)
    collector = make_collector(cfg, env, parts.policy, tracker.remaining_frames(), env_factory=make_formation_env)
    tracker.begin(collector)
    start = time.perf_counter()
    try:
        for data in collector:
            returns = finished_episode_returns(data, reward_key=("next",) + EPISODE_REWARD_KEY)  # team returns
            metrics: dict[str, float] = {"train/line_error_mm": float(data.get(("next", "line_errors")).abs().mean())}
            add_agent_done(data)
            with torch.no_grad():
                parts.advantage(data)  # once per batch, as algorithm 3
            updates = ppo_epochs(parts, memory, data, cfg.loss.epochs, minibatches, metrics)
            sync_policy(collector, c.backend, parts.policy)
            if progress:
                ret = f"{float(returns.mean()):9.2f}" if len(returns) else "      n/a"
                print(f"frames {tracker.state.frames + data.numel():8d} return {ret} line_error_mm "
                      f"{metrics['train/line_error_mm']:7.1f}", flush=True)
            if tracker.step(data.numel(), returns, metrics, updates):
                break
    finally:
        tracker.release(collector)
    return _marl_result(tracker.finish(time.perf_counter() - start), tracker)


def train_marl(cfg: DictConfig, progress: bool = False, env: EnvBase | None = None) -> tuple[MARLResult, MARLParts]:
    """IPPO / MAPPO on the formation: seeds, builds the train (unless given) and held-out-seed
    eval envs, trains (``mrt_train.train.train`` dispatches here for ippo / mappo)."""
    validate_marl(cfg)
    return train_algorithm(cfg, make_marl_ppo, train_marl_loop, progress, env, env_factory=make_formation_env)


def main(argv: list[str] | None = None) -> int:
    """``python -m mrt_train.marl PRESET [key=value ...]``: the same as ``python -m mrt_train.train``."""
    from mrt_train.train import main as train_main

    return train_main(argv)


if __name__ == "__main__":
    raise SystemExit(main())
