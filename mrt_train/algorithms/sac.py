"""SAC (thesis algorithm 5, table 3.9, fig. 3.18).

``loss.version=1`` is the thesis's algorithm 5: policy pi, two Q-functions, a value function V
and a target V, and no other target network:

    V*  = min(Q1, Q2)(s, a~) - alpha log pi(a~|s),  a~ ~ pi(.|s)   (the current Q1, Q2)
    Q*  = r + gamma V'(s') (1 - terminal)                          (the target V')
    L_V = mean (V(s) - V*)^2;  L_Q = (L_Q1 + L_Q2) / 2 (each Q on one half of the minibatch, below)
    L_pi = mean (alpha log pi(a~|s) - min(Q1, Q2)(s, a~))
    V' <- tau V + (1 - tau) V'

with alpha = 1 in the thesis presets (``loss.fixed_alpha=true``, ``alpha_init=1``: algorithm 5 has
no temperature). This is TorchRL's ``SACLoss`` with a value network, ``delay_value=True`` and
``delay_qvalue=False``: without a Q target, ``target_qvalue_network_params`` is the detached
current Q parameters, so V* reads the current Q1, Q2 (``delay_qvalue=True``, this module's setting
before, built V* from soft-updated target Qs, a sixth and seventh network algorithm 5 does not
have). One optimiser step on the sum of the losses is algorithm 5's three sequential updates:
each loss reads only networks the earlier steps leave unchanged (V* reads pi, Q1, Q2, detached;
L_pi reads Q1, Q2, detached; L_Q reads V') and each gradient reaches one network (with
``optim.max_grad_norm`` null, as in the presets; a clip would couple them).

One deviation is kept: TorchRL's v1 fits Q1 on one half of the minibatch and Q2 on the other
(``SACLoss.qvalue_v1_loss``), where algorithm 5 fits both on all N samples. Fitting both on the
whole batch was tried (a subclass overriding that method): on the PathFollow learning test's
budget it learned less (eval return -103 -> 15 and -112 -> -12 for seeds 0, 1, against -103 -> 188
for the split at seed 0), so the library's split stays. ``version=2`` is SAC v2 (twin
soft-updated target Qs, no V).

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
from mrt_train.common import TrainResult, clip_and_step, obs_shape, total_loss, train_algorithm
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
    # v1 (algorithm 5): only V has a target net; without a Q target TorchRL's V target reads the
    # current (detached) Q1, Q2. v2: twin soft-updated target Qs.
    loss = SACLoss(actor, qnet, value_network=vnet, num_qvalue_nets=2, loss_function=lc.loss_function,
                   alpha_init=lc.alpha_init, fixed_alpha=lc.fixed_alpha, target_entropy=lc.target_entropy,
                   action_spec=spec, delay_qvalue=vnet is None, delay_value=True)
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
    """Seeds everything, builds the train and eval envs and the parts, runs the loop (`common.train_algorithm`)."""
    return train_algorithm(cfg, make_sac, train_off_policy, progress, env)
