"""SAC (thesis algorithm 5, table 3.9, fig. 3.18).

``loss.version=1`` is the thesis's variant: policy, two Q-functions, a value function V and a
target V (``SACLoss(..., value_network=V)``); ``version=2`` is SAC v2 (twin target Qs, no V).
Actor: FC+ReLU layers with parallel mean / std heads -> ``TanhNormal`` over the action box.
Policy and critics get the learning rates alpha, beta of table 3.9; the temperature uses optim.lr.
"""

from __future__ import annotations

import torch
from omegaconf import DictConfig
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule

from torchrl.envs import EnvBase
from torchrl.modules import ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import SACLoss, SoftUpdate

from mrt_train.algorithms.off_policy import OffPolicyParts, train_off_policy
from mrt_train.common import EVAL_SEED_OFFSET, TrainResult, clip_and_step, make_env, obs_shape, setup, total_loss
from mrt_train.networks import QNet, sac_actor_net, value_net


def make_sac(cfg: DictConfig, env: EnvBase) -> OffPolicyParts:
    spec = env.action_spec_unbatched  # per-sample spec: the eval env may have another batch size
    obs_dim, act_dim = obs_shape(env)[-1], spec.shape[-1]
    low, high = spec.space.low.clone(), spec.space.high.clone()
    actor = ProbabilisticActor(
        TensorDictModule(sac_actor_net(obs_dim, act_dim, list(cfg.network.actor_cells)), in_keys=["observation"],
                         out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"], spec=spec, distribution_class=TanhNormal,
        distribution_kwargs={"low": low, "high": high}, return_log_prob=False,
    )
    qnet = ValueOperator(QNet(obs_dim, act_dim, list(cfg.network.critic_cells)), in_keys=["observation", "action"],
                         out_keys=["state_action_value"])
    vnet = (ValueOperator(value_net(obs_dim, list(cfg.network.critic_cells)), in_keys=["observation"])
            if cfg.loss.version == 1 else None)
    with torch.no_grad():
        td = actor(env.fake_tensordict())
        qnet(td)
        if vnet is not None:
            vnet(td)
    lc = cfg.loss
    loss = SACLoss(actor, qnet, value_network=vnet, num_qvalue_nets=2, loss_function=lc.loss_function,
                   alpha_init=lc.alpha_init, fixed_alpha=lc.fixed_alpha, target_entropy=lc.target_entropy,
                   action_spec=spec, delay_qvalue=True, delay_value=True)
    loss.make_value_estimator(gamma=lc.gamma)
    target_updater = SoftUpdate(loss, tau=lc.tau)
    o = cfg.optim
    critic_params = list(loss.qvalue_network_params.flatten_keys().values())
    if vnet is not None:
        critic_params += list(loss.value_network_params.flatten_keys().values())
    groups = [
        {"params": list(loss.actor_network_params.flatten_keys().values()), "lr": o.actor_lr or o.lr},
        {"params": critic_params, "lr": o.critic_lr or o.lr},
    ]
    if not lc.fixed_alpha:
        groups.append({"params": [loss.log_alpha], "lr": o.lr})
    optimizer = torch.optim.Adam(groups)

    def update(batch: TensorDictBase) -> dict[str, float]:
        loss_td = loss(batch)
        grad_norm = clip_and_step(optimizer, total_loss(loss_td), o.max_grad_norm)
        out = {f"loss/{k[5:]}": float(v.detach()) for k, v in loss_td.items() if k.startswith("loss_")}
        out["loss/alpha"] = float(loss_td["alpha"].detach())
        out["loss/grad_norm"] = grad_norm
        return out

    return OffPolicyParts(policy=actor, exploration_policy=actor, loss=loss, optimizer=optimizer,
                          target_updater=target_updater, update=update)


def train_sac(cfg: DictConfig, progress: bool = False, env: EnvBase | None = None) -> tuple[TrainResult, OffPolicyParts]:
    setup(cfg)
    env = make_env(cfg.env, cfg.experiment.seed) if env is None else env  # the Hydra app passes its own
    eval_env = make_env(cfg.env, cfg.experiment.seed + EVAL_SEED_OFFSET, num_envs=cfg.logger.eval_num_envs)
    parts = make_sac(cfg, env)
    return train_off_policy(cfg, env, parts, eval_env, progress=progress), parts
