"""DQN (thesis algorithm 1, table 3.4) and Double DQN (algorithm 2, table 3.5), with optional
A* demonstration episodes (table 4.3) and a DQfD large-margin loss on them (``demo.margin_states=demo``)
or on every sampled transition against its stored A* moves (``all``: GridPath's ``optimal_actions``,
every move that starts a shortest path, so ties are not broken for the net).

    cfg -> make_dqn(cfg, env) -> train_off_policy(cfg, env, parts)

* DQN: ``DQNLoss(delay_value=False)``, the target uses Q itself (algorithm 1 has no target net).
* DDQN: ``DQNLoss(double_dqn=True, delay_value=True)`` and ``HardUpdate`` every
  ``loss.target_update_period`` gradient steps.
* epsilon-greedy: ``EGreedyModule`` anneals linearly from eps_start to eps_min over the number
  of steps the thesis's multiplicative decay needs (``config.eps_annealing_steps``);
  :class:`EpsilonGreedyQ` draws its coins first and runs the Q-network only on the rows that
  exploit (the same actions as ``QValueActor`` followed by ``EGreedyModule``, draw for draw).
"""

from __future__ import annotations

import torch
from omegaconf import DictConfig
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential

from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, exploration_type
from torchrl.modules import EGreedyModule, QValueActor
from torchrl.objectives import DQNLoss, HardUpdate

from mrt_train.algorithms.demos import ExpertMixer, large_margin_loss
from mrt_train.algorithms.off_policy import OffPolicyParts, train_off_policy
from mrt_train.common import TrainResult, clip_and_step, is_image_obs, obs_shape, train_algorithm
from mrt_train.config import eps_annealing_steps
from mrt_train.networks import DuelingQNet, grid_net_options, make_grid_net, mlp
from mrt_train.symmetry import random_mirror


class EpsilonGreedyQ(TensorDictModuleBase):
    """Epsilon-greedy over a ``QValueActor`` that computes Q only where the coin says exploit.

    ``TensorDictSequential(actor, egreedy)`` runs the Q-network on the whole batch and then
    replaces a fraction eps of the actions by random ones; this module draws the same coins
    (``torch.rand(batch) < egreedy.eps``) and the same random actions (``spec.rand()``) in the
    same order, then runs ``actor`` on the exploiting rows only: the actions are those of the
    pair, draw for draw, and at eps = 1 the network is not run at all (Stable-Baselines3's DQN
    skips it for the whole batch on its single coin). ``egreedy`` keeps eps, its annealing and its
    checkpoint state. Writes ``action`` only (the pair also left ``action_value`` and
    ``chosen_action_value`` in the collected data, which no loss reads). Outside
    ``ExplorationType.RANDOM`` (an evaluation) every row exploits.

    ``greedy_rows=k`` (``exploration.greedy_envs``): the batch's first k rows (the collector's
    first k worlds) always exploit, eps = 0, as the lowest-epsilon actors of Ape-X (Horgan et al.,
    "Distributed Prioritized Experience Replay", ICLR 2018) do: their episodes are the greedy
    policy's own, loops included, so the states where greedy decoding loops reach the buffer with
    their A* labels (DAgger on the deployed policy's states: Ross, Gordon and Bagnell, AISTATS
    2011). Their coins are still drawn, so the other rows' draws are those of ``greedy_rows=0``."""

    def __init__(self, actor: QValueActor, egreedy: EGreedyModule, greedy_rows: int = 0) -> None:
        super().__init__()
        if greedy_rows < 0:
            raise ValueError(f"greedy_rows must be >= 0, got {greedy_rows}")
        self.actor, self.egreedy, self.greedy_rows = actor, egreedy, int(greedy_rows)
        self.action_key = egreedy.action_key
        self.in_keys = list(actor.in_keys)
        self.out_keys = [self.action_key]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        shape = tensordict.batch_size
        spec = self.egreedy.spec[self.action_key]
        spec = spec.expand(*shape, *spec.shape)
        if exploration_type() in (ExplorationType.RANDOM, None):  # EGreedyModule's draws, in its order
            explore = torch.rand(shape, device=self.egreedy.eps.device) < self.egreedy.eps
            action = spec.rand()
            if self.greedy_rows and explore.dim():
                explore[..., : self.greedy_rows] = False
        else:
            explore = torch.zeros(shape, dtype=torch.bool)
            action = spec.zero()
        exploit = ~explore
        if bool(exploit.any()):
            greedy = self.actor(tensordict.select(*self.in_keys)[exploit])
            action[exploit] = greedy.get(self.action_key).to(action.dtype)
        tensordict.set(self.action_key, action)
        return tensordict


class OnlineQ:
    """Context manager: the Q-values of the sampled states that ``DQNLoss`` computes inside,
    with their graph, for the margin loss to read instead of running the net a second time.

    ``DQNLoss.forward`` runs ``qnet`` on a private copy of the batch and hands back the loss
    only; a forward hook keeps the one output of its passes that carries a graph: the pass
    over the states with the online parameters (its passes over the next states run on
    detached, ``.data``, and target parameters). One forward and backward of the net fewer per
    update: 56 ms instead of 107 for gridpath_best's net at batch 64 (``benchmarks/encoders.py
    --update``). The states' pass is ``forward``'s first, so ``value(n)`` takes the first output
    kept, and raises unless there is one with the batch's ``n`` rows (tests/test_train_dqn.py
    compares the update's gradients with those of a second pass, with and without a target net)."""

    def __init__(self, qnet: torch.nn.Module) -> None:
        self.qnet, self.kept, self.handle = qnet, [], None

    def _keep(self, module: torch.nn.Module, args: tuple, output: torch.Tensor) -> None:
        if output.requires_grad:
            self.kept.append(output)

    def __enter__(self) -> OnlineQ:
        self.kept = []
        self.handle = self.qnet.register_forward_hook(self._keep)
        return self

    def __exit__(self, *exc) -> None:
        self.handle.remove()

    def value(self, rows: int) -> torch.Tensor:
        if not self.kept or self.kept[0].shape[0] != rows:
            raise RuntimeError(f"OnlineQ: DQNLoss's Q-net outputs with a graph had shapes "
                               f"{[tuple(q.shape) for q in self.kept]}; expected the first over the {rows} sampled states")
        return self.kept[0]


def make_q_network(cfg: DictConfig, env: EnvBase) -> torch.nn.Module:
    """Image observation -> ``network.encoder`` (figs 3.8-3.12 or compact), with a dueling head
    when ``network.dueling``; vector -> MLP."""
    n_actions = env.action_spec.space.n
    if is_image_obs(env) and cfg.network.get("dueling", False):
        trunk = make_grid_net(cfg.network.encoder, obs_shape(env), None, head_cells=list(cfg.network.head_cells),
                              **grid_net_options(cfg.network))
        return DuelingQNet(trunk, n_actions)
    if is_image_obs(env):
        return make_grid_net(cfg.network.encoder, obs_shape(env), n_actions,
                             head_cells=list(cfg.network.head_cells), **grid_net_options(cfg.network))
    return mlp(obs_shape(env)[-1], n_actions, list(cfg.network.head_cells))


def make_q_actor(cfg: DictConfig, env: EnvBase, qnet: torch.nn.Module | None = None) -> QValueActor:
    """The greedy Q-policy: ``qnet`` (default a new ``make_q_network``) on ``observation`` ->
    ``action_value``, argmax -> ``action``."""
    qnet = make_q_network(cfg, env) if qnet is None else qnet
    return QValueActor(TensorDictModule(qnet, in_keys=["observation"], out_keys=["action_value"]),
                       in_keys=["observation"], spec=env.action_spec_unbatched)


def make_dqn(cfg: DictConfig, env: EnvBase, skip_explored_q: bool = True, margin_own_pass: bool = False) -> OffPolicyParts:
    """Q actor, epsilon-greedy (+ expert mixer when ``demo.ratio > 0``), DQNLoss, Adam, HardUpdate.
    ``skip_explored_q=False``: TorchRL's ``QValueActor`` -> ``EGreedyModule`` pair, Q on every row
    (the same actions; kept for ``benchmarks/peers.py``'s before / after timing).
    ``margin_own_pass=True``: the margin loss runs the Q-net over the states again instead of
    reading DQNLoss's pass (:class:`OnlineQ`): the same gradients, kept for
    ``benchmarks/encoders.py --update``'s before / after timing and the test that compares them."""
    qnet = make_q_network(cfg, env)
    spec = env.action_spec_unbatched  # per-sample spec: the modules see [B] or [T] batches
    policy = make_q_actor(cfg, env, qnet)
    e = cfg.exploration
    egreedy = EGreedyModule(spec, eps_init=e.eps_start, eps_end=e.eps_min,
                            annealing_num_steps=eps_annealing_steps(e.eps_start, e.eps_min, e.eps_decay))
    greedy_envs = int(e.get("greedy_envs", 0))
    if greedy_envs and not skip_explored_q:
        raise ValueError("exploration.greedy_envs needs the EpsilonGreedyQ exploration (skip_explored_q=True)")
    modules: list[TensorDictModuleBase] = ([EpsilonGreedyQ(policy, egreedy, greedy_envs)] if skip_explored_q
                                           else [policy, egreedy])
    if cfg.demo.ratio > 0:
        modules.append(ExpertMixer(cfg.demo.ratio))
    exploration_policy = TensorDictSequential(*modules)

    loss = DQNLoss(policy, loss_function=cfg.loss.loss_function, delay_value=cfg.loss.delay_value,
                   double_dqn=cfg.loss.double_dqn, action_space=spec)
    loss.make_value_estimator(gamma=cfg.loss.gamma)
    target_updater = (HardUpdate(loss, value_network_update_interval=cfg.loss.target_update_period)
                      if cfg.loss.delay_value else None)
    optimizer = torch.optim.Adam(loss.parameters(), lr=cfg.optim.lr)
    margin_all = cfg.demo.get("margin_states", "demo") == "all"
    use_margin = cfg.demo.margin_loss and (cfg.demo.ratio > 0 or margin_all)

    mirror = cfg.buffer.get("mirror", False)
    online_q = OnlineQ(qnet)

    def update(batch: TensorDictBase) -> dict[str, float]:
        if mirror:
            batch = random_mirror(batch)
        with online_q:
            loss_td = loss(batch)
        total = loss_td["loss"]
        metrics = {"loss/q": float(total.detach())}
        if use_margin:
            q = (policy(batch.select("observation").clone())["action_value"] if margin_own_pass
                 else online_q.value(batch.shape[0]))
            if margin_all:  # every sampled state, labelled with A*'s moves stored beside it: all of
                # them where the env reports its shortest-path ties (GridPath), else its one move
                ties = cfg.demo.get("margin_ties", True) and "optimal_actions" in batch.keys()
                key = "optimal_actions" if ties else "expert_action"
                expert, states = batch[key], torch.ones(batch.shape, dtype=torch.bool)
            else:  # DQfD: demo transitions, whose action is A*'s
                expert, states = batch["action"], batch["demo"]
            margin = large_margin_loss(q, expert, states, cfg.demo.margin)
            total = total + cfg.demo.margin_weight * margin
            metrics["loss/margin"] = float(margin.detach())
        metrics["loss/grad_norm"] = clip_and_step(optimizer, total, cfg.optim.max_grad_norm)
        return metrics

    return OffPolicyParts(policy=policy, exploration_policy=exploration_policy, loss=loss, optimizer=optimizer,
                          target_updater=target_updater, update=update, exploration_modules=[egreedy],
                          extras={"egreedy": egreedy})


def train_dqn(cfg: DictConfig, progress: bool = False, env: EnvBase | None = None) -> tuple[TrainResult, OffPolicyParts]:
    """Seeds everything, builds the train and eval envs and the parts, runs the loop (`common.train_algorithm`)."""
    return train_algorithm(cfg, make_dqn, train_off_policy, progress, env)
