"""PPO with the clipped surrogate objective (thesis algorithm 3; tables 3.6 and 3.7).

* GridPath (categorical action): fig. 3.13, one shared trunk with a softmax actor head and a value
  head, assembled as TorchRL's ``ActorValueOperator``.
* Motion control (box action): fig. 3.16, a Beta policy (``ScaledBeta`` over the action box,
  alpha/beta heads ``softplus(x) + 1``) and a separate value branch (or a shared trunk,
  ``network.shared_critic``).

Loop (on-policy): Collector (``frames_per_batch`` = memory capacity K) -> GAE once per batch
(``lmbda=0`` is algorithm 3's one-step advantage) -> ``loss.epochs`` passes of minibatches N
through ``update``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch
from omegaconf import DictConfig
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from torch import distributions as D

from torchrl.data import Categorical as CategoricalSpec
from torchrl.envs import EnvBase
from torchrl.modules import ActorValueOperator, ProbabilisticActor, ValueOperator
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from mrt_train.collectors import make_collector
from mrt_train.common import (TrainResult, clip_and_step, finished_episode_returns, is_image_obs, make_replay_buffer,
                              obs_shape, total_loss, train_algorithm)
from mrt_train.distributions import ScaledBeta
from mrt_train.networks import BetaHead, grid_net_options, make_grid_net, mlp, ppo_beta_actor_net, value_net
from mrt_train.runner import BatchOutcome, ProgressFn, RunTracker, progress_line
from mrt_train.smoothness import smoothness_terms


@dataclass
class OnPolicyParts:
    """What ``make_ppo(cfg, env)`` returns."""

    policy: ProbabilisticActor  # stochastic actor (deterministic under ExplorationType.DETERMINISTIC)
    critic: TensorDictModule
    loss: ClipPPOLoss
    advantage: GAE
    optimizer: torch.optim.Optimizer
    update: Any  # update(minibatch) -> metrics
    extras: dict[str, Any] = field(default_factory=dict)


def _discrete_actor_critic(cfg: DictConfig, env: EnvBase) -> tuple[ProbabilisticActor, TensorDictModule]:
    n_actions = env.action_spec.space.n
    if is_image_obs(env):
        trunk = make_grid_net(cfg.network.encoder, obs_shape(env), None, head_cells=list(cfg.network.head_cells),
                              **grid_net_options(cfg.network))
        width = trunk.out_features
    else:
        cells = list(cfg.network.actor_cells)
        trunk = torch.nn.Sequential(mlp(obs_shape(env)[-1], cells[-1], cells[:-1]), torch.nn.ReLU())
        width = cells[-1]
    common = TensorDictModule(trunk, in_keys=["observation"], out_keys=["hidden"])
    actor_head = TensorDictModule(torch.nn.Linear(width, n_actions), in_keys=["hidden"], out_keys=["logits"])
    # softmax over the logits lives in the Categorical distribution (fig. 3.13's softmax layer)
    policy_head = ProbabilisticActor(actor_head, in_keys=["logits"], spec=env.action_spec_unbatched,
                                     distribution_class=D.Categorical, return_log_prob=True)
    value_head = ValueOperator(torch.nn.Linear(width, 1), in_keys=["hidden"])
    avo = ActorValueOperator(common, policy_head, value_head)
    return avo.get_policy_operator(), avo.get_value_operator()


def _beta_actor_critic(cfg: DictConfig, env: EnvBase) -> tuple[ProbabilisticActor, TensorDictModule]:
    spec = env.action_spec_unbatched  # per-sample spec: the eval env may have another batch size
    act_dim = spec.shape[-1]
    obs_dim = obs_shape(env)[-1]
    dist_kwargs = {"low": spec.space.low.clone(), "high": spec.space.high.clone()}
    actor_cells, critic_cells = list(cfg.network.actor_cells), list(cfg.network.critic_cells)
    if cfg.network.shared_critic:
        trunk = torch.nn.Sequential(mlp(obs_dim, actor_cells[-1], actor_cells[:-1]), torch.nn.ReLU())
        common = TensorDictModule(trunk, in_keys=["observation"], out_keys=["hidden"])
        head = TensorDictModule(torch.nn.Sequential(torch.nn.Linear(actor_cells[-1], 2 * act_dim), BetaHead()),
                                in_keys=["hidden"], out_keys=["concentration1", "concentration0"])
        policy_head = ProbabilisticActor(head, in_keys=["concentration1", "concentration0"], spec=spec,
                                         distribution_class=ScaledBeta, distribution_kwargs=dist_kwargs,
                                         return_log_prob=True)
        avo = ActorValueOperator(common, policy_head, ValueOperator(torch.nn.Linear(actor_cells[-1], 1),
                                                                    in_keys=["hidden"]))
        return avo.get_policy_operator(), avo.get_value_operator()
    actor_net = TensorDictModule(ppo_beta_actor_net(obs_dim, act_dim, actor_cells), in_keys=["observation"],
                                 out_keys=["concentration1", "concentration0"])
    policy = ProbabilisticActor(actor_net, in_keys=["concentration1", "concentration0"], spec=spec,
                                distribution_class=ScaledBeta, distribution_kwargs=dist_kwargs, return_log_prob=True)
    critic = ValueOperator(value_net(obs_dim, critic_cells), in_keys=["observation"])
    return policy, critic


def make_ppo(cfg: DictConfig, env: EnvBase) -> OnPolicyParts:
    """Actor + critic (fig. 3.13 or 3.16), GAE, ClipPPOLoss, Adam and the minibatch ``update``."""
    discrete = isinstance(env.action_spec, CategoricalSpec)
    if discrete and (cfg.loss.smooth_temporal > 0 or cfg.loss.smooth_spatial > 0):
        from mrt_train.config import ConfigError

        raise ConfigError("loss.smooth_temporal / loss.smooth_spatial: smoothness terms need a continuous action; "
                          f"{cfg.env.id} has a discrete one (set them to 0)")
    policy, critic = (_discrete_actor_critic if discrete else _beta_actor_critic)(cfg, env)
    with torch.no_grad():  # materialise lazy layers and check the wiring on one reset
        td = env.fake_tensordict()
        policy(td)
        critic(td)
    lc = cfg.loss
    # GAE calls the critic under torch.func.vmap, which BatchNorm's in-place running statistics
    # refuse (the ResNet bodies of figs 3.10-3.12): those critics are called without vmap
    batch_norm = any(isinstance(m, torch.nn.modules.batchnorm._BatchNorm) for m in critic.modules())
    advantage = GAE(gamma=lc.gamma, lmbda=lc.lmbda, value_network=critic, average_gae=False,
                    deactivate_vmap=batch_norm)
    loss = ClipPPOLoss(policy, critic, clip_epsilon=lc.clip_epsilon, entropy_bonus=lc.entropy_coeff > 0,
                       entropy_coeff=lc.entropy_coeff if lc.entropy_coeff > 0 else None, critic_coeff=lc.critic_coeff,
                       loss_critic_type=lc.loss_critic_type, normalize_advantage=lc.normalize_advantage)
    optimizer = torch.optim.Adam(loss.parameters(), lr=cfg.optim.lr)

    def update(batch: TensorDictBase) -> dict[str, float]:
        loss_td = loss(batch)
        loss_td.update(smoothness_terms(loss, batch, "observation", lc.smooth_temporal, lc.smooth_spatial, lc.smooth_sigma))
        grad_norm = clip_and_step(optimizer, total_loss(loss_td), cfg.optim.max_grad_norm)
        out = {f"loss/{k[5:]}": float(v.detach()) for k, v in loss_td.items() if k.startswith("loss_")}
        out["loss/grad_norm"] = grad_norm
        return out

    return OnPolicyParts(policy=policy, critic=critic, loss=loss, advantage=advantage, optimizer=optimizer,
                         update=update)


def train_on_policy(cfg: DictConfig, env: EnvBase, parts: OnPolicyParts, eval_env: EnvBase | None = None,
                    progress: bool = False, progress_fn: ProgressFn = progress_line) -> TrainResult:
    """Collector -> GAE -> ``loss.epochs`` x minibatches, until total_frames / total_episodes.
    The loop itself, evaluation, checkpoints, resume, the best model and logging:
    :meth:`mrt_train.runner.RunTracker.run`; this function gives it the batch's part
    (``progress_fn``: as :func:`mrt_train.algorithms.off_policy.train_off_policy`'s)."""
    c = cfg.collector
    memory = make_replay_buffer(c.frames_per_batch, cfg.buffer.batch_size, without_replacement=True)
    tracker = RunTracker(cfg, env, eval_env, parts.policy,
                         {"policy": parts.policy, "loss": parts.loss, "optimizer": parts.optimizer})

    def train_batch(collector: Any, data: TensorDictBase) -> BatchOutcome:
        returns = finished_episode_returns(data)
        metrics: dict[str, float] = {}
        with torch.no_grad():
            data = parts.advantage(data)  # advantages once per batch, as algorithm 3
        updates = ppo_epochs(parts, memory, data, cfg.loss.epochs, max(1, data.numel() // cfg.buffer.batch_size),
                             metrics)
        sync_policy(collector, c.backend, parts.policy)
        return BatchOutcome(data.numel(), returns, metrics, updates)

    return tracker.run(lambda frames: make_collector(cfg, env, parts.policy, frames), train_batch, progress,
                       progress_fn)


def train_ppo(cfg: DictConfig, progress: bool = False, env: EnvBase | None = None) -> tuple[TrainResult, OnPolicyParts]:
    """Seeds everything, builds the train and eval envs and the parts, runs the loop (`common.train_algorithm`)."""
    return train_algorithm(cfg, make_ppo, train_on_policy, progress, env)


def ppo_epochs(parts, memory, data, epochs: int, minibatches: int, metrics: dict[str, float]) -> int:
    """Algorithm 3's inner loop: store the batch (advantages already set), then ``epochs`` passes of
    ``minibatches`` minibatch updates; the updates' metrics go into ``metrics``. Returns the update count."""
    memory.empty()
    flat = data.reshape(-1)
    flat.names = None
    memory.extend(flat)
    for _ in range(epochs * minibatches):
        metrics.update(parts.update(memory.sample()))
    return epochs * minibatches


def sync_policy(collector, backend: str, policy) -> None:
    """Hand the updated weights to the collector (remote collectors run a copy of the policy)."""
    if backend == "local":
        collector.update_policy_weights_()
    else:
        collector.update_policy_weights_(policy)
