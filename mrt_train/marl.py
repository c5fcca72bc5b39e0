"""Multi-agent PPO with shared parameters on the formation (thesis sec. 3.5; issue 3 part 1):
IPPO (``experiment.algorithm: ippo``: each robot's critic sees its own observation) and MAPPO
(``mappo``: a centralised critic, on all robots' observations through
``MultiAgentMLP(centralized=True)`` or on the env's global ``state`` broadcast to the agents).
The actor is ``MultiAgentMLP(share_params=True, centralized=False)`` with a Beta head
(``ScaledBeta``, fig. 3.16) or a TanhNormal head; ``ClipPPOLoss`` + ``GAE`` with per-agent reward
and the root done / terminated expanded to the agent dim (TorchRL's multi-agent PPO tutorial).

    cfg -> make_formation_env -> make_marl_ppo(cfg, env) -> train_marl_loop -> MARLResult

The formation env, the thesis's approach (one point follower per robot, :class:`PerRobotPolicy`)
and the formation metrics both approaches are judged by (:func:`evaluate_formation`: team
return, mean |line error| [mm], success rate) are in :mod:`mrt_train.formation` (re-exported
here).

Presets: ``formation_ippo``, ``formation_mappo`` and their ``_fast`` variants (2-core CPU); their
loss schema is ``config.MARLLossConfig``. They train like every other experiment:
``mrt-train experiment=formation_mappo_fast seed=1`` (or ``python -m mrt_train.train PRESET``), with
the shared run machinery of ``mrt_train.runner`` (checkpoints, resume, the best model by the moving
average of the team return, periodic and final evaluation with the formation figures, logging);
``mrt-eval`` evaluates their checkpoints. ``python -m mrt_train.marl PRESET [key=value ...]`` is
the same training.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch
from omegaconf import DictConfig
from tensordict import TensorDictBase
from tensordict.nn import NormalParamExtractor, TensorDictModule

from torchrl.envs import EnvBase
from torchrl.modules import MultiAgentMLP, ProbabilisticActor, TanhNormal
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from mrt_train.algorithms.ppo import ppo_epochs, sync_policy
from mrt_train.collectors import make_collector
from mrt_train.common import (TrainResult, clip_and_step, finished_episode_returns, make_replay_buffer, total_loss,
                              train_algorithm)
from mrt_train.config import MARL_ALGORITHMS, MARLLossConfig, ConfigError, load_config, validate
from mrt_train.distributions import ScaledBeta
from mrt_train.formation import (ACTION_KEY, AGENTS, EPISODE_REWARD_KEY, OBS_KEY, REWARD_KEY, ConstantPolicy,
                                 FormationEval, PerRobotPolicy, RandomPolicy, evaluate_formation, formation_env_for,
                                 formation_figures, make_formation_env)
from mrt_train.networks import BetaHead, mlp
from mrt_train.runner import BatchOutcome, RunTracker
from mrt_train.smoothness import smoothness_terms

# re-exported: from mrt_train.config, and the formation side that lived here before mrt_train.formation
__all__ = ["ACTION_KEY", "AGENTS", "EPISODE_REWARD_KEY", "MARL_ALGORITHMS", "OBS_KEY", "REWARD_KEY", "VALUE_KEY",
           "ConstantPolicy", "FormationEval", "MARLLossConfig", "MARLParts", "MARLResult", "PerRobotPolicy",
           "RandomPolicy", "evaluate_formation", "formation_env_for", "formation_figures", "load_marl_config",
           "make_formation_env", "make_marl_ppo", "train_marl", "validate_marl"]
VALUE_KEY = (AGENTS, "state_value")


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
        loss_td.update(smoothness_terms(loss, batch, OBS_KEY, lc.smooth_temporal, lc.smooth_spatial, lc.smooth_sigma))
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
    The loop itself, evaluation (:func:`formation_figures`), checkpoints, resume, the best model
    and logging: :meth:`mrt_train.runner.RunTracker.run`, as for the single-agent trainers."""
    c = cfg.collector
    memory = make_replay_buffer(c.frames_per_batch, cfg.buffer.batch_size, without_replacement=True)
    minibatches = c.frames_per_batch // cfg.buffer.batch_size
    tracker = RunTracker(cfg, env, eval_env, parts.policy,
                         {"policy": parts.policy, "loss": parts.loss, "optimizer": parts.optimizer},
                         evaluate_fn=formation_figures, env_factory=make_formation_env)

    def train_batch(collector: Any, data: TensorDictBase) -> BatchOutcome:
        returns = finished_episode_returns(data, reward_key=("next",) + EPISODE_REWARD_KEY)  # team returns
        metrics: dict[str, float] = {"train/line_error_mm": float(data.get(("next", "line_errors")).abs().mean())}
        add_agent_done(data)
        with torch.no_grad():
            parts.advantage(data)  # once per batch, as algorithm 3
        updates = ppo_epochs(parts, memory, data, cfg.loss.epochs, minibatches, metrics)
        sync_policy(collector, c.backend, parts.policy)
        return BatchOutcome(data.numel(), returns, metrics, updates)

    result = tracker.run(lambda frames: make_collector(cfg, env, parts.policy, frames, env_factory=make_formation_env),
                         train_batch, progress, progress_fn=_progress_line)
    return _marl_result(result, tracker)


def _progress_line(frames: int, batch: BatchOutcome) -> str:
    """The formation's progress line: every batch, with the mean |line error| of the batch."""
    ret = f"{float(batch.returns.mean()):9.2f}" if len(batch.returns) else "      n/a"
    return f"frames {frames:8d} return {ret} line_error_mm {batch.metrics['train/line_error_mm']:7.1f}"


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
