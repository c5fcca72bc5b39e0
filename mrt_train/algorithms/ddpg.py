"""DDPG (thesis algorithm 4, table 3.8, fig. 3.17).

Actor: FC+ReLU layers, tanh to the action box (TorchRL ``TanhModule``); critic Q(s, a).
``DDPGLoss(delay_actor=True, delay_value=True)`` + ``SoftUpdate(tau)``; exploration is additive
Gaussian (annealed) or Ornstein-Uhlenbeck noise. Policy and Q-function get their own learning
rates (alpha, beta of table 3.8) as two parameter groups of one Adam. With ``env.residual`` the
actor's last layer starts at zero, so the first policy is the classical controller alone
(``mrt_train.residual``).
"""

from __future__ import annotations

import torch
from omegaconf import DictConfig
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictSequential

from torchrl.envs import EnvBase
from torchrl.modules import AdditiveGaussianModule, OrnsteinUhlenbeckProcessModule, TanhModule, ValueOperator
from torchrl.objectives import DDPGLoss, SoftUpdate

from mrt_train.algorithms.off_policy import OffPolicyParts, train_off_policy
from mrt_train.common import TrainResult, clip_and_step, obs_shape, total_loss, train_algorithm
from mrt_train.networks import QNet, ddpg_actor_net
from mrt_train.residual import zero_last_layer
from mrt_train.smoothness import smoothness_terms


def make_ddpg(cfg: DictConfig, env: EnvBase) -> OffPolicyParts:
    spec = env.action_spec_unbatched  # per-sample spec: the eval env may have another batch size
    obs_dim, act_dim = obs_shape(env)[-1], spec.shape[-1]
    net = ddpg_actor_net(obs_dim, act_dim, list(cfg.network.actor_cells))
    if cfg.env.get("residual"):  # a residual actor starts as the classical controller alone
        zero_last_layer(net)
    actor = TensorDictSequential(
        TensorDictModule(net, in_keys=["observation"], out_keys=["param"]),
        TanhModule(in_keys=["param"], out_keys=["action"], spec=spec),
    )
    qnet = ValueOperator(QNet(obs_dim, act_dim, list(cfg.network.critic_cells)), in_keys=["observation", "action"],
                         out_keys=["state_action_value"])
    with torch.no_grad():
        qnet(actor(env.fake_tensordict()))
    e = cfg.exploration
    if e.noise == "ou":
        noise = OrnsteinUhlenbeckProcessModule(spec, eps_init=1.0, eps_end=e.sigma_end / e.sigma_init,
                                               annealing_num_steps=e.annealing_frames, sigma=e.sigma_init)
    else:
        noise = AdditiveGaussianModule(spec, sigma_init=e.sigma_init, sigma_end=e.sigma_end,
                                       annealing_num_steps=e.annealing_frames, safe=True)
    exploration_policy = TensorDictSequential(actor, noise)

    loss = DDPGLoss(actor, qnet, loss_function=cfg.loss.loss_function, delay_actor=True, delay_value=True)
    loss.make_value_estimator(gamma=cfg.loss.gamma)
    target_updater = SoftUpdate(loss, tau=cfg.loss.tau)
    o = cfg.optim
    optimizer = torch.optim.Adam([
        {"params": list(loss.actor_network_params.flatten_keys().values()), "lr": o.actor_lr or o.lr},
        {"params": list(loss.value_network_params.flatten_keys().values()), "lr": o.critic_lr or o.lr},
    ])

    critic_param = optimizer.param_groups[1]["params"][0]

    def critic_steps() -> int:
        # Adam's own step count of the critic: saved and restored with the optimiser (a resume
        # continues the burn-in where it was)
        step = optimizer.state.get(critic_param, {}).get("step", 0)
        return int(step)

    lc = cfg.loss

    def update(batch: TensorDictBase) -> dict[str, float]:
        loss_td = loss(batch)
        burn_in = critic_steps() < o.actor_burn_in_updates
        if not burn_in:  # CAPS terms on the actor (mrt_train.smoothness; none when both weights are 0)
            loss_td.update(smoothness_terms(loss, batch, "observation", lc.smooth_temporal, lc.smooth_spatial,
                                            lc.smooth_sigma))
        # in the burn-in only the critic's loss is stepped: the actor's parameters get no gradient
        objective = loss_td["loss_value"] if burn_in else total_loss(loss_td)
        grad_norm = clip_and_step(optimizer, objective, o.max_grad_norm)
        out = {"loss/actor": float(loss_td["loss_actor"].detach()), "loss/q": float(loss_td["loss_value"].detach()),
               "loss/grad_norm": grad_norm}
        out.update({f"loss/{k[5:]}": float(loss_td[k].detach()) for k in ("loss_smooth_temporal", "loss_smooth_spatial")
                    if k in loss_td.keys()})
        return out

    return OffPolicyParts(policy=actor, exploration_policy=exploration_policy, loss=loss, optimizer=optimizer,
                          target_updater=target_updater, update=update, exploration_modules=[noise])


def train_ddpg(cfg: DictConfig, progress: bool = False, env: EnvBase | None = None) -> tuple[TrainResult, OffPolicyParts]:
    """Seeds everything, builds the train and eval envs and the parts, runs the loop (`common.train_algorithm`)."""
    return train_algorithm(cfg, make_ddpg, train_off_policy, progress, env)
