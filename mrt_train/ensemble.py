"""Q-ensembles of GridPath planners: K nets trained apart, acting on the mean of their Q-values.

``network.ensemble: K`` (K > 1, ``experiment.algorithm: dqn``) makes one ``mrt-train`` run train
K members of the same preset, each its own run with seed ``K * experiment.seed + k``
(k = 0 .. K-1: ensembles of different seeds share no member), in ``min(K, cpu_count)`` parallel
processes, each member with its own periodic held-out evaluation and model selection (its
``best.torchrl``, in ``<checkpoint.dir>/member<k>``). The run's ``best.torchrl`` is then the
ensemble: one checkpoint holding every member's chosen net, whose policy
(:class:`EnsembleQ`) plays the argmax of the members' mean Q. It is evaluated like any run
(``logger.eval_episodes`` on the held-out seed ``experiment.seed + 10000``, then
``eval.final_episodes`` on ``+ 20000``) and loads through the same safe loader, its signature
naming the ensemble (``.../ensemble<K>``), so a one-net checkpoint never loads into it.

Why: the greedy planner's failures on held-out maps are rare loops (a state whose argmax leads
back into the states that lead to it, ``mrt_train.decoding``), where the net's Q-values miss
A*'s move by a small margin. Nets trained from different seeds miss on different maps, and
their mean keeps A*'s move where one member is wrong by less than the other is right (averaging
the predictors of independently trained members: Dietterich, "Ensemble Methods in Machine
Learning", MCS 2000; for deep nets, Lakshminarayanan et al., "Simple and Scalable Predictive
Uncertainty Estimation using Deep Ensembles", NeurIPS 2017). The mean Q is stateless and
memoryless: a greedy policy of the state alone, as the thesis tests it. Measured in
``benchmarks/planner.py`` (RESULTS.md, "Planner"): ``gridpath_best_ensemble``'s two members loop on
mostly different test maps, yet their mean loops on as many (greedy 8 of 1,000 against 5 and 6;
mirrored 3 against 3 and 3): where the members prefer different routes round an obstacle, the
mean's argmax can be a move second-best for both, which starts no shortest path.

The parallel member runs and the merge are written here: TorchRL trains one loss module per
run and has no ensemble of separately trained runs; ``QValueModule`` takes one net's values.
"""

from __future__ import annotations

import dataclasses
import multiprocessing
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase
from torchrl.modules import QValueModule

from mrt_train.archive import file_sha256
from mrt_train.common import EVAL_SEED_OFFSET, TrainResult, make_env

MEMBER_DIR = "member{k}"  # a member's checkpoint and log folders, below the ensemble run's


class EnsembleQ(TensorDictModuleBase):
    """The argmax of the mean of ``members``' ``action_value`` (each a Q-policy on the same
    observation: a ``QValueActor``, or a ``decoding.MirroredQ`` around one). Writes the mean as
    ``action_value``, then TorchRL's ``QValueModule`` writes ``action`` (one-hot or index, as
    the members' spec says) and ``chosen_action_value``. Stateless."""

    stateful = False

    def __init__(self, members: list[Any]) -> None:
        super().__init__()
        if len(members) < 2:
            raise ValueError(f"an ensemble needs >= 2 members, got {len(members)}")
        from mrt_train.decoding import q_value_module

        self.members = torch.nn.ModuleList(members)
        q = q_value_module(members[0])
        self.value_key = q.action_value_key
        self.select = QValueModule(action_space=q.action_space, action_value_key=q.action_value_key,
                                   out_keys=list(q.out_keys), spec=q.spec)
        self.in_keys = sorted({key for m in members for key in m.in_keys}, key=str)
        self.out_keys = list(q.out_keys)

    def member_values(self, tensordict: TensorDictBase) -> torch.Tensor:
        """[K, *batch, n_actions]: every member's Q-values of the states in ``tensordict``."""
        return torch.stack([m(tensordict.select(*m.in_keys).clone(False)).get(self.value_key)
                            for m in self.members])

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict.set(self.value_key, self.member_values(tensordict).mean(0))
        return self.select(tensordict)

    def mirrored(self) -> EnsembleQ:
        """The same members, each on its Q averaged over the arena's 4 reflections (``MirroredQ``)."""
        from mrt_train.decoding import MirroredQ

        return EnsembleQ([MirroredQ(m) for m in self.members])


def member_config(cfg: DictConfig, k: int) -> DictConfig:
    """Member ``k``'s run config: the ensemble's with one net, seed ``K * seed + k``, its own name,
    checkpoint and log folders below the ensemble's, and no final evaluation (the ensemble has one)."""
    members = int(cfg.network.ensemble)
    if not 0 <= k < members:
        raise ValueError(f"member {k}: the ensemble has members 0 .. {members - 1}")
    out = OmegaConf.create(OmegaConf.to_container(cfg, resolve=True))
    out.network.ensemble = 1
    out.experiment.seed = members * int(cfg.experiment.seed) + k
    out.experiment.name = f"{cfg.experiment.name}_m{k}"
    sub = MEMBER_DIR.format(k=k)
    if cfg.checkpoint.dir:
        out.checkpoint.dir = str(Path(cfg.checkpoint.dir) / sub)
    if cfg.logger.get("log_dir"):
        out.logger.log_dir = str(Path(cfg.logger.log_dir) / sub)
    out.eval.final_episodes = 0
    out.logger.progress_bar = False  # K bars on one terminal garble each other; the ensemble prints per member
    return out


def make_ensemble(cfg: DictConfig, env: EnvBase) -> EnsembleQ:
    """An untrained :class:`EnsembleQ` of ``network.ensemble`` greedy Q-policies for ``env``."""
    from mrt_train.algorithms.dqn import make_q_actor

    members = int(cfg.network.ensemble)
    if members < 2:
        raise ValueError(f"network.ensemble={members}: an ensemble needs >= 2 members")
    return EnsembleQ([make_q_actor(cfg, env) for _ in range(members)])


def _train_member(container: dict[str, Any]) -> dict[str, Any]:
    """One member's run (in a worker process): its TrainResult as a plain dict."""
    from mrt_train.common import setup
    from mrt_train.train import train

    cfg = OmegaConf.create(container)
    setup(cfg)
    return dataclasses.asdict(train(cfg))


def train_ensemble(cfg: DictConfig, progress: bool = False, env: EnvBase | None = None) -> TrainResult:
    """Trains the members (:func:`member_config`) in parallel processes, then loads each one's
    best.torchrl into one :class:`EnsembleQ`, evaluates it and saves it as the run's best.torchrl
    (module docstring). ``env``: the run's training env, used for the signature only. Without
    ``checkpoint.dir`` the members train in a temporary folder, removed at the end, and the
    ensemble is evaluated but not saved."""
    scratch = None
    if not cfg.checkpoint.dir:  # the members' best models are merged from their folders: a temporary one
        scratch = tempfile.mkdtemp(prefix="mrt-ensemble-")
        cfg = OmegaConf.merge(cfg, {"checkpoint": {"dir": scratch}})
    try:
        return _train_and_merge(cfg, env, save=scratch is None)
    finally:
        if scratch is not None:
            shutil.rmtree(scratch, ignore_errors=True)


def _train_and_merge(cfg: DictConfig, env: EnvBase | None, save: bool) -> TrainResult:
    from mrt_train.checkpointing import BEST_NAME, load_components, run_signature, state_dict_checkpoint
    from mrt_train.common import setup
    from mrt_train.runner import FINAL_EVAL_SEED_OFFSET, evaluate_figures

    setup(cfg)
    members = int(cfg.network.ensemble)
    configs = [member_config(cfg, k) for k in range(members)]
    processes = min(members, os.cpu_count() or 1)
    start, start_cpu = time.perf_counter(), time.process_time()
    print(f"ensemble: {members} members (seeds {[int(c.experiment.seed) for c in configs]}) in {processes} "
          f"process{'es' if processes > 1 else ''}", flush=True)
    containers = [OmegaConf.to_container(c, resolve=True) for c in configs]
    if processes > 1:
        # spawn: a fresh interpreter per member (a fork would copy this process's torch threads and RNGs)
        with multiprocessing.get_context("spawn").Pool(processes) as pool:
            results = pool.map(_train_member, containers, chunksize=1)
    else:
        results = [_train_member(c) for c in containers]
    for k, r in enumerate(results):
        print(f"ensemble: member {k} done, {r['frames']} frames, {r['cpu_seconds']:.0f} CPU-s", flush=True)

    own_env = env is None
    env = make_env(cfg.env, int(cfg.experiment.seed), num_envs=1) if own_env else env
    signature = run_signature(cfg, env)
    policy = make_ensemble(cfg, env)
    member_records = []
    for k, (member, mcfg) in enumerate(zip(policy.members, configs)):
        path = Path(mcfg.checkpoint.dir) / BEST_NAME
        meta = load_components(path, {"policy": member}, run_signature(mcfg, env))
        member_records.append({"member": k, "seed": int(mcfg.experiment.seed), "checkpoint": str(path),
                               "sha256": file_sha256(path), "frames": int(meta.get("frames", 0)),
                               "eval": meta.get("eval", {})})
    if own_env:
        env.close()

    eval_env = make_env(cfg.env, int(cfg.experiment.seed) + EVAL_SEED_OFFSET, num_envs=cfg.logger.eval_num_envs,
                        evaluation=True)
    figures = evaluate_figures(policy, eval_env, cfg.logger.eval_episodes)
    eval_env.close()
    frames = sum(r["frames"] for r in results)
    figures["frames"] = frames
    final: dict[str, Any] = {}
    if cfg.eval.final_episodes > 0:
        final_env = make_env(cfg.env, int(cfg.experiment.seed) + FINAL_EVAL_SEED_OFFSET,
                             num_envs=cfg.eval.final_num_envs, evaluation=True)
        final = evaluate_figures(policy, final_env, cfg.eval.final_episodes)
        final["frames"] = frames
        final_env.close()
    out = Path(cfg.checkpoint.dir)
    if save:
        metadata = {"signature": signature, "frames": frames, "components": ["policy"],
                    "config": OmegaConf.to_container(cfg, resolve=True),
                    "eval": {**figures, **({"final": final} if final else {})}, "ensemble": member_records}
        state_dict_checkpoint(policy=policy).save(out / BEST_NAME, metadata=metadata)
    print(f"ensemble{f' {out / BEST_NAME}' if save else ''}: held-out success "
          f"{figures.get('success_rate', float('nan')):.3f}, mean return {figures.get('reward_mean', float('nan')):.2f}",
          flush=True)
    seconds = time.perf_counter() - start
    return TrainResult(
        episode_returns=[x for r in results for x in r["episode_returns"]],
        eval_returns=[(frames, float(figures.get("reward_mean", float("nan"))))], frames=frames,
        updates=sum(r["updates"] for r in results), seconds=seconds,
        # the members' CPU (their processes) and this process's merge and evaluations
        cpu_seconds=sum(r["cpu_seconds"] for r in results) + time.process_time() - start_cpu,
        counts={key: sum(r["counts"].get(key, 0) for r in results) for key in results[0]["counts"]},
        run_dir=str(out) if save else None, final_eval=final, evaluations=[figures], stop_reason="frames")
