"""Peers side by side: Stable-Baselines3 and VMAS beside mrt, in one process, interleaved.

Needs the optional extra:  .venv/bin/pip install -e ".[peers]" -c benchmarks/peers-constraints.txt
Run:  OMP_NUM_THREADS=1 .venv/bin/python benchmarks/peers.py                       # every part
      OMP_NUM_THREADS=1 .venv/bin/python benchmarks/peers.py --parts gridpath --runs 2 --gridpath-seconds 360
      options: --parts gridpath,dqn_skip,pathfollow,vmas  --pathfollow-seconds 120  --vmas-worlds 1024,16384
               --vmas-repeats 5  --skip-seconds 60  --gridpath-snapshot 30  --pathfollow-snapshot 10  --no-record
      OMP_NUM_THREADS=1 .venv/bin/python benchmarks/peers.py --report   # the section and curves from the JSON

Every part alternates ours and the peer run by run (ABBA: ours first in even runs, the peer first in
odd ones) in this one process on one torch thread, so both see the same machine load; each run's
1-minute load average is recorded beside it. Timings are the training loop's CPU seconds
(``time.process_time``) and frames: on a shared machine, frames per CPU-second is the figure to
compare; the wall-clock budget is what both runs were given.

(gridpath)   SB3's DQN against the ``gridpath_fast`` preset (DDQN, 25 % A* episodes), at the same
             wall-clock budget (``collector.max_seconds``; a callback for SB3). SB3 gets mrt's compact
             encoder (``networks.compact_qnet`` minus its output layer) as its features extractor and
             ``net_arch=[]``, so both learn the same network; 128 envs (``DummyVecEnv`` of ``gym.make``);
             the preset's replay ratio (12 gradient steps of 32 per 1,024 frames), learning rate,
             buffer, Huber loss, gradient clip, target period (in frames) and epsilon schedule
             (1 -> 0.05 over the preset's annealing frames); SB3's DQN is plain DQN. Both final
             policies play the same held-out episodes deterministically: one episode per world of a
             batched env seeded ``GRID_TEST_SEED``, so every method sees the same start, goal and map
             in the same slot (checked: A*'s optimal return matches episode by episode). Figures:
             success rate with its 95 % Wilson interval, mean return beside A*'s, frames per CPU-second.
(dqn_skip)   mrt's DQN exploration before / after ``EpsilonGreedyQ`` (Q computed only on the rows that
             exploit; ``make_dqn(skip_explored_q=False)`` is the old QValueActor -> EGreedyModule pair):
             ``gridpath_fast`` frames per CPU-second from the preset's start (epsilon 1 -> ...) and at a
             fixed epsilon 0.05 (the schedule's end), interleaved.
(pathfollow) SB3's PPO and SAC (their defaults; 8 envs with ``n_steps=256`` for PPO, the rollout of
             ``pathfollow_fast``) against our PPO and SAC presets (``--ours-ppo``, ``--ours-sac``) at the
             same budget, on the same held-out episodes (one per world, seed ``PATH_TEST_SEED``): mean
             return, success rate, mean tracking error [mm]. SB3 learns on our preset's env: the same
             observation (its ``obs_mode``, scaled by its ``env.obs_scale``) and its training-only reward
             shaping, and is tested on the task's reward as ours is; actions in [-1, 1]
             (``RescaleAction``, as SB3 recommends), the same as our ActionScaling.
(vmas)       VMAS ``navigation`` with ``n_agents=3`` (holonomic point robots, a 12-ray lidar each) beside
             our formation core (3 differential-drive robots on a line: the work per step differs) at
             each of ``--vmas-worlds``: env-steps per second, median of ``--vmas-repeats`` timed runs of
             random in-bounds actions with auto-reset of finished worlds (``env_throughput.py``'s method;
             VMAS resets its finished worlds with ``reset_at``), interleaved repeat by repeat.
Time to quality (gridpath, pathfollow): every run copies its policy's weights each
``--gridpath-snapshot`` / ``--pathfollow-snapshot`` CPU seconds of training (``Snapshots``: after a
collector batch for ours, after a vec-env step for SB3); after the run each copy plays the same
held-out episodes as the final policy, so the curves cost no training time. The tables give the CPU
seconds (and frames) each run took to first reach the targets ``GRID_TARGETS`` / ``PATH_TARGETS``;
the PNGs (results/peers_*_curve.png) draw held-out success against CPU seconds and frames.
Results: benchmarks/results/peers.json (a part run alone replaces its own entry) and the ``peers``
section of benchmarks/RESULTS.md.
"""

from __future__ import annotations

import argparse
import copy
import functools
import json
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import HERE, git_commit, load_average, machine, write_section  # noqa: E402

GRID_PRESET = "gridpath_fast"
GRID_TEST_SEED = 750_000  # held-out GridPath episodes (planner.py uses 700_000-740_000)
PATH_TEST_SEED = 760_000  # held-out PathFollow episodes
PATH_ENV_KWARGS = {"max_steps": 400}  # the task every PathFollow method trains and is tested on
# what a PathFollow preset may set beside the task: kept at evaluation (what the policy sees) or
# dropped there (a training-only reward term: every method's held-out return is in the task's reward)
PATH_OBS_CHOICES = ("obs_mode",)
PATH_REWARD_SHAPING = ("cross_track_weight",)
SCALE_PRESET = "pathfollow_fast"  # SB3 sees the PathFollow observation scaled as this preset scales it
OURS_PATH = {"ppo": "pathfollow_best_fast", "sac": "pathfollow_sac_fast"}  # our fastest PathFollow preset per algorithm
RESULTS_JSON = HERE / "results" / "peers.json"
GRID_FIGURE = HERE / "results" / "peers_gridpath_curve.png"
GRID_DESCRIPTIONS = {  # what each of our GridPath presets adds (mrt_train/configs/<preset>.yaml)
    "gridpath_fast": "DDQN with 25 % A*-driven episodes",
    "gridpath_fast_margin": "gridpath_fast plus gridpath_best's large-margin loss against A*'s moves in every sampled "
                            "state, its dueling head and the newest frame only, with lr 1e-3 and 6 updates of 64 per "
                            "batch (chosen by fast_ablation.py on validation episodes; SB3 given the same)",
}
# time to quality: each target a list of (held-out figure, bound, higher is better) that must all
# hold at once (a cross-track error alone is small for a robot that never leaves its start);
# fixed before the curves were first run
GRID_TARGETS = ((("success_rate", 0.90, True),), (("success_rate", 0.95, True),))
PATH_TARGETS = ((("success_rate", 0.95, True),), (("success_rate", 0.95, True), ("tracking_error_mean_mm", 3.0, False)))
FRAME_CAP = 2**30  # total_frames of a run ended by its wall-clock budget (the config needs a frame or episode budget)
QUIET = ["logger.backend=''", "logger.progress_bar=false", "checkpoint.dir=''", "eval.final_episodes=0",
         "logger.eval_interval_frames=0"]


# ----------------------------------------------------------------------------------------------
# shared: budget runs, held-out evaluation
# ----------------------------------------------------------------------------------------------
class Snapshots:
    """Copies of a policy's weights taken while it trains, one each time another ``every_cpu_s``
    CPU seconds of this process have passed since :meth:`begin`, with the frames and the CPU and
    wall seconds at each: the points of a quality-against-time curve. They are evaluated after
    training (:func:`curve`), so the evaluation stays off the training clock and every point plays
    the same held-out episodes as the final policy. ``every_cpu_s=0``: none taken."""

    def __init__(self, every_cpu_s: float) -> None:
        if every_cpu_s < 0:
            raise ValueError(f"snapshot interval {every_cpu_s} CPU-s: give 0 (no curve) or a positive interval")
        self.every = float(every_cpu_s)
        self.module: torch.nn.Module | None = None
        self.points: list[dict[str, Any]] = []
        self.end: dict[str, Any] | None = None
        self.begin()

    def attach(self, module: torch.nn.Module) -> None:
        """The module whose ``state_dict`` is copied (and loaded back by :func:`curve`)."""
        self.module = module

    def begin(self) -> None:
        """Starts the clocks (called where the training loop starts) and drops earlier points."""
        self.cpu0, self.wall0 = time.process_time(), time.perf_counter()
        self.next = self.every
        self.points, self.end = [], None

    def _clock(self, frames: int) -> dict[str, Any]:
        return {"cpu_s": time.process_time() - self.cpu0, "wall_s": time.perf_counter() - self.wall0,
                "frames": int(frames)}

    def stop(self, frames: int) -> None:
        """The end of training on the same clock: the final policy's point of the curve."""
        self.end = self._clock(frames)

    def __call__(self, frames: int) -> None:
        cpu = time.process_time() - self.cpu0
        if self.every <= 0 or self.module is None or cpu < self.next:
            return
        self.points.append({**self._clock(frames), "state": copy.deepcopy(self.module.state_dict())})
        while self.next <= cpu:  # one point per crossing, even if a batch spans several intervals
            self.next += self.every


CURVE_KEYS = ("success_rate", "success_ci", "reward_mean", "tracking_error_mean_mm")


def curve(snaps: Snapshots, evaluate: Callable[[], dict[str, Any]], final: dict[str, Any]) -> list[dict[str, Any]]:
    """Each snapshot's weights loaded into ``snaps.module`` and scored by ``evaluate()`` (the
    run's held-out episodes), then the final weights put back; the final policy's held-out
    scores (``final``) close the curve, at the end of training on the snapshots' clock
    (:meth:`Snapshots.stop`; a snapshot taken at the last frame is that policy, and is dropped)."""
    if snaps.module is None:
        return []
    end = snaps.end or {k: final[k] for k in ("cpu_s", "wall_s", "frames")}
    last = copy.deepcopy(snaps.module.state_dict())
    out = []
    try:
        for p in (p for p in snaps.points if p["frames"] < end["frames"]):
            snaps.module.load_state_dict(p["state"])
            f = evaluate()
            out.append({**{k: p[k] for k in ("cpu_s", "wall_s", "frames")}, **{k: f[k] for k in CURVE_KEYS if k in f}})
    finally:
        snaps.module.load_state_dict(last)
    out.append({**end, "final": True, **{k: final[k] for k in CURVE_KEYS if k in final}})
    return out


def time_to(points: list[dict[str, Any]], target: Any) -> dict[str, Any] | None:
    """The first point of a curve that meets every (key, bound, higher) condition of ``target``
    (>= the bound when ``higher``, else <=): its CPU seconds and frames, or None if never."""
    for p in points:
        if all(p.get(k) is not None and (p[k] >= b if hi else p[k] <= b) for k, b, hi in target):
            return {"cpu_s": p["cpu_s"], "frames": p["frames"]}
    return None


def target_text(target: Any) -> str:
    names = {"success_rate": "success", "tracking_error_mean_mm": "cross-track error"}
    return " and ".join(f"{names.get(k, k)} {'>=' if hi else '<='} {b:g}{' mm' if k.endswith('_mm') else ''}"
                        for k, b, hi in target)


def budget_overrides(seconds: float, seed: int) -> list[str]:
    """Our trainer ended by ``collector.max_seconds`` alone, without checkpoints or logs (and
    ``train_ours`` gives it no eval env: the held-out evaluation comes after, the same for every method)."""
    return [*QUIET, f"collector.max_seconds={seconds}", f"collector.total_frames={FRAME_CAP}",
            "collector.total_episodes=-1", f"experiment.seed={seed}"]


def train_ours(preset: str, seconds: float, seed: int, overrides: list[str] | None = None,
               skip_explored_q: bool = True,
               snapshots: Snapshots | None = None) -> tuple[DictConfig, TensorDictModuleBase, dict[str, Any]]:
    """Trains ``preset`` (+ overrides) for ``seconds`` of wall-clock in this process; returns its
    config, final deterministic policy and the run's frames, CPU seconds of the training loop,
    wall seconds and updates. ``snapshots``: attached to the policy, its clock started just
    before the loop, and called after every collector batch."""
    from mrt_train.common import make_env, setup
    from mrt_train.config import load_config

    cfg = load_config(preset, [*budget_overrides(seconds, seed), *(overrides or [])])
    setup(cfg)
    env = make_env(cfg.env, cfg.experiment.seed)
    alg = cfg.experiment.algorithm
    if alg == "dqn":
        from mrt_train.algorithms.dqn import make_dqn
        from mrt_train.algorithms.off_policy import train_off_policy

        parts = make_dqn(cfg, env, skip_explored_q=skip_explored_q)
        result = train_off_policy(cfg, env, parts, **_hook(snapshots, parts.policy))
    elif alg == "ppo":
        from mrt_train.algorithms.ppo import make_ppo, train_on_policy

        parts = make_ppo(cfg, env)
        result = train_on_policy(cfg, env, parts, **_hook(snapshots, parts.policy))
    elif alg == "sac":
        from mrt_train.algorithms.off_policy import train_off_policy
        from mrt_train.algorithms.sac import make_sac

        parts = make_sac(cfg, env)
        result = train_off_policy(cfg, env, parts, **_hook(snapshots, parts.policy))
    else:
        raise ValueError(f"{preset}: experiment.algorithm={alg!r}; peers.py compares dqn, ppo and sac presets")
    if snapshots is not None:
        snapshots.stop(result.frames)
    env.close()
    return cfg, parts.policy, {"frames": result.frames, "cpu_s": result.cpu_seconds, "wall_s": result.seconds,
                               "updates": result.updates, "stop_reason": result.stop_reason}


def held_out_env(cfg: DictConfig) -> dict[str, Any]:
    """``cfg.env`` as the held-out episodes play it: the task's reward, without a training-only
    reward-shaping term (``PATH_REWARD_SHAPING``) or ``env.reward_shift`` (a transform of our
    trainer's env, which a peer's test env has neither of)."""
    env = OmegaConf.to_container(cfg.env, resolve=True)
    env["kwargs"] = {k: v for k, v in (env.get("kwargs") or {}).items() if k not in PATH_REWARD_SHAPING}
    return {**env, "reward_shift": 0.0}


def train_and_score(preset: str, seconds: float, seed: int, overrides: list[str] | None, snapshot_every: float,
                    test_seed: int, episodes: int) -> dict[str, Any]:
    """``train_ours`` with snapshots every ``snapshot_every`` CPU-s, then the final policy and
    every snapshot scored on ``episodes`` held-out episodes of ``test_seed`` (the preset's env as
    :func:`held_out_env` gives it): the run's figures, frames per CPU-second, the env's kwargs in
    training and in the test (``train_kwargs``, ``eval_kwargs``) and ``curve``."""
    snaps = Snapshots(snapshot_every)
    cfg, policy, rec = train_ours(preset, seconds, seed, overrides, snapshots=snaps)
    env = held_out_env(cfg)
    score = functools.partial(held_out, policy, env, test_seed, episodes)
    rec = fps({**rec, "train_kwargs": OmegaConf.to_container(cfg.env.kwargs, resolve=True),
               "eval_kwargs": env["kwargs"], **score()})
    return {**rec, "curve": curve(snaps, score, rec)}


def _hook(snapshots: Snapshots | None, policy: torch.nn.Module) -> dict[str, Any]:
    """The trainer's keyword arguments that call ``snapshots`` after every batch (printing nothing)."""
    if snapshots is None:
        return {}
    snapshots.attach(policy)
    snapshots.begin()
    return {"progress": True, "progress_fn": lambda frames, batch: snapshots(frames)}


class SB3Policy(TensorDictModuleBase):
    """A trained Stable-Baselines3 model as a TensorDict policy: ``observation`` -> ``action`` by
    ``model.predict(deterministic=True)``, so that it plays our evaluation's envs and episodes."""

    def __init__(self, model: Any) -> None:
        super().__init__()
        self.model = model
        self.in_keys, self.out_keys = ["observation"], ["action"]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        action, _ = self.model.predict(tensordict.get("observation").cpu().numpy(), deterministic=True)
        action = torch.as_tensor(action)
        tensordict.set("action", action.float() if action.is_floating_point() else action.long())
        return tensordict


def wall_clock_budget(seconds: float, snapshots: Snapshots | None = None) -> Any:
    """An SB3 callback that stops ``learn()`` once ``seconds`` of wall-clock have passed since
    training started (checked every vec-env step, as ``collector.max_seconds`` is per batch);
    ``snapshots`` (attached to the model's policy, started with training) is called every step."""
    from stable_baselines3.common.callbacks import BaseCallback

    class WallClockBudget(BaseCallback):
        def _on_training_start(self) -> None:
            self.start = time.perf_counter()
            if snapshots is not None:
                snapshots.attach(self.model.policy)
                snapshots.begin()

        def _on_step(self) -> bool:
            if snapshots is not None:
                snapshots(self.model.num_timesteps)
            return time.perf_counter() - self.start < seconds

        def _on_training_end(self) -> None:
            if snapshots is not None:
                snapshots.stop(self.model.num_timesteps)

    return WallClockBudget()


def learn_sb3(model: Any, seconds: float, snapshots: Snapshots | None = None) -> dict[str, Any]:
    """``model.learn`` until the wall-clock budget; frames and CPU seconds of the call."""
    cpu, wall = time.process_time(), time.perf_counter()
    model.learn(total_timesteps=FRAME_CAP, callback=wall_clock_budget(seconds, snapshots), progress_bar=False)
    return {"frames": int(model.num_timesteps), "cpu_s": time.process_time() - cpu, "wall_s": time.perf_counter() - wall}


def held_out(policy: TensorDictModuleBase, env_cfg: DictConfig | dict, seed: int, episodes: int) -> dict[str, Any]:
    """``episodes`` deterministic episodes, one per world of a batched env seeded ``seed``: every
    world's first episode is drawn at the first reset, so any policy plays the same episodes in
    the same slots. ``summarize_episodes`` figures, the Wilson interval of the success rate and,
    on GridPath, A*'s optimal return of each episode (``optimal_returns``, the check that two
    methods saw the same episodes)."""
    from mrt_train.common import evaluate_episodes, make_env, summarize_episodes, wilson_interval

    env = make_env(OmegaConf.create(env_cfg) if isinstance(env_cfg, dict) else env_cfg, seed, num_envs=episodes,
                   evaluation=True)  # tracking_error: the cross-track distance to the path
    cpu = time.process_time()
    eps = evaluate_episodes(policy, env, episodes)
    env.close()
    out: dict[str, Any] = summarize_episodes(eps)
    out["eval_cpu_s"] = time.process_time() - cpu
    if "success" in eps[0]:
        out["success_ci"] = list(wilson_interval(float(sum(e["success"] for e in eps)), len(eps)))
    if "optimal_return" in eps[0]:
        out["optimal_returns"] = [round(e["optimal_return"], 4) for e in eps]
    return out


def alternate(runs: int, ours: Callable[[int], dict], peer: Callable[[int], dict]) -> list[dict[str, Any]]:
    """Runs ``ours(r)`` and ``peer(r)`` for r in 0..runs-1, ours first in even runs and the peer first
    in odd ones (ABBA); each record gets the 1-minute load average before and after it."""
    records = []
    for r in range(runs):
        order = [("ours", ours), ("peer", peer)] if r % 2 == 0 else [("peer", peer), ("ours", ours)]
        for side, fn in order:
            load = load_average()
            rec = fn(r)
            rec.update(side=side, run=r, load_before=load, load_after=load_average())
            records.append(rec)
            print(f"  run {r} {side:4s} {rec['method']}: " + ", ".join(
                f"{k} {rec[k]:.4g}" for k in ("frames", "cpu_s", "fps_cpu", "success_rate", "reward_mean")
                if isinstance(rec.get(k), (int, float))), flush=True)
    return records


def fps(rec: dict[str, Any]) -> dict[str, Any]:
    rec["fps_cpu"] = rec["frames"] / max(rec["cpu_s"], 1e-9)
    return rec


def mean_of(records: list[dict[str, Any]], method: str, key: str) -> float:
    vals = [r[key] for r in records if r["method"] == method and isinstance(r.get(key), (int, float))]
    return float(np.mean(vals)) if vals else float("nan")


def run_pairs(records: list[dict[str, Any]], ours: str, peer: str) -> list[tuple[dict[str, Any], dict[str, Any]]]:
    """(ours, peer) records run by run: the two runs that shared a slot of machine load."""
    pairs = []
    for r in sorted({rec["run"] for rec in records}):
        a = next((x for x in records if x["run"] == r and x["method"] == ours), None)
        b = next((x for x in records if x["run"] == r and x["method"] == peer), None)
        if a is not None and b is not None:
            pairs.append((a, b))
    return pairs


def paired_ratios(records: list[dict[str, Any]], ours: str, peer: str, key: str) -> list[float]:
    """ours / peer of ``key``, run by run (the two runs that shared a slot of machine load)."""
    return [a[key] / b[key] for a, b in run_pairs(records, ours, peer) if b[key]]


# ----------------------------------------------------------------------------------------------
# (a) GridPath: SB3 DQN vs gridpath_fast
# ----------------------------------------------------------------------------------------------
def compact_extractor_class() -> type:
    """mrt's compact encoder (``networks.compact_qnet`` without its output layer: one-hot labels,
    three stride-2 convs 16-32-32, a 256-unit ReLU layer) as an SB3 features extractor."""
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

    from mrt_train.networks import make_grid_net

    class CompactExtractor(BaseFeaturesExtractor):
        def __init__(self, observation_space, head_cells: tuple[int, ...] = (256,), preprocess: str = "onehot"):
            super().__init__(observation_space, features_dim=head_cells[-1])
            self.net = make_grid_net("compact", observation_space.shape, None, head_cells=list(head_cells),
                                     preprocess=preprocess)

        def forward(self, obs: torch.Tensor) -> torch.Tensor:
            return self.net(obs)

    return CompactExtractor


def sb3_dqn_settings(cfg: DictConfig) -> dict[str, Any]:
    """SB3 DQN keyword arguments carrying the preset's settings (its replay ratio, learning rate,
    buffer, loss, clip, target period and epsilon schedule); everything else is SB3's default."""
    from mrt_train.config import eps_annealing_steps

    n = cfg.env.num_envs
    vec_steps = max(1, cfg.collector.frames_per_batch // n)  # SB3's train_freq counts vec-env steps
    e = cfg.exploration
    anneal_frames = eps_annealing_steps(e.eps_start, e.eps_min, e.eps_decay)
    batches_per_target = cfg.loss.target_update_period / cfg.optim.updates_per_batch  # collector batches
    return dict(learning_rate=cfg.optim.lr, buffer_size=cfg.buffer.capacity,
                learning_starts=cfg.collector.learning_starts, batch_size=cfg.buffer.batch_size, tau=1.0,
                gamma=cfg.loss.gamma, train_freq=(vec_steps, "step"), gradient_steps=cfg.optim.updates_per_batch,
                target_update_interval=int(round(batches_per_target * vec_steps * n)),
                exploration_fraction=anneal_frames / FRAME_CAP, exploration_initial_eps=e.eps_start,
                exploration_final_eps=e.eps_min, max_grad_norm=cfg.optim.max_grad_norm,
                policy_kwargs=dict(features_extractor_class=compact_extractor_class(),
                                   features_extractor_kwargs=dict(head_cells=tuple(cfg.network.head_cells),
                                                                  preprocess=cfg.network.preprocess),
                                   net_arch=[]))


def sb3_vec_env(env_id: str, n: int, seed: int, kwargs: dict[str, Any], wrap: Callable | None = None):
    """``DummyVecEnv`` of ``n`` ``gym.make(env_id, **kwargs)`` (+ ``wrap``), seeded seed, seed + 1, ..."""
    import gymnasium as gym
    from stable_baselines3.common.vec_env import DummyVecEnv

    import mrt_envs  # noqa: F401  (registers the ids)

    def one():
        env = gym.make(env_id, **kwargs)
        return wrap(env) if wrap is not None else env

    venv = DummyVecEnv([one] * n)
    venv.seed(seed)
    return venv


def gridpath_runs(seconds: float, runs: int, episodes: int, preset: str = GRID_PRESET,
                  ours_overrides: list[str] | None = None, snapshot_every: float = 0.0) -> dict[str, Any]:
    from stable_baselines3 import DQN

    from mrt_train.config import load_config

    base = load_config(preset, ours_overrides or [])
    env_kwargs = OmegaConf.to_container(base.env.kwargs, resolve=True)
    test_env = {"id": base.env.id, "num_envs": episodes, "kwargs": env_kwargs}
    settings = sb3_dqn_settings(base)

    def ours(r: int) -> dict[str, Any]:
        return {"method": preset, **train_and_score(preset, seconds, r, ours_overrides, snapshot_every,
                                                     GRID_TEST_SEED, episodes)}

    def peer(r: int) -> dict[str, Any]:
        torch.manual_seed(r)
        venv = sb3_vec_env(base.env.id, base.env.num_envs, r, env_kwargs)
        model = DQN("MlpPolicy", venv, seed=r, verbose=0, device="cpu", **settings)
        snaps = Snapshots(snapshot_every)
        rec = learn_sb3(model, seconds, snaps)
        venv.close()
        score = functools.partial(held_out, SB3Policy(model), test_env, GRID_TEST_SEED, episodes)
        rec = fps({"method": "sb3_dqn", **rec, **score()})
        return {**rec, "curve": curve(snaps, score, rec)}

    records = alternate(runs, ours, peer)
    same = len({tuple(r["optimal_returns"]) for r in records}) == 1
    for r in records:
        r["optimal_returns_head"] = r.pop("optimal_returns")[:5]
    printable = {k: v for k, v in settings.items() if k != "policy_kwargs"}
    printable["policy"] = "MlpPolicy + CompactExtractor (mrt compact encoder), net_arch=[]"
    return {"preset": preset, "ours_overrides": ours_overrides or [], "seconds": seconds, "episodes": episodes,
            "snapshot_every_cpu_s": snapshot_every, "targets": [[list(c) for c in t] for t in GRID_TARGETS],
            "test_seed": GRID_TEST_SEED, "env_kwargs": env_kwargs, "num_envs": base.env.num_envs,
            "sb3_settings": printable, "same_episodes": same, "runs": records,
            "fps_ratio_by_run": paired_ratios(records, preset, "sb3_dqn", "fps_cpu")}


# ----------------------------------------------------------------------------------------------
# mrt's DQN exploration: Q on every row (before) vs on the exploiting rows only (after)
# ----------------------------------------------------------------------------------------------
def dqn_skip_runs(seconds: float, runs: int, preset: str = GRID_PRESET) -> dict[str, Any]:
    out: dict[str, Any] = {"preset": preset, "seconds": seconds, "settings": {}}
    for name, overrides in (("preset schedule from the start", []),
                            ("epsilon fixed at 0.05", ["exploration.eps_start=0.05", "exploration.eps_min=0.05"])):
        def run(skip: bool) -> Callable[[int], dict[str, Any]]:
            def fn(r: int) -> dict[str, Any]:
                _, _, rec = train_ours(preset, seconds, r, ["demo.ratio=0", *overrides], skip_explored_q=skip)
                return fps({"method": "after (EpsilonGreedyQ)" if skip else "before (Q on every row)", **rec})
            return fn

        print(f"dqn_skip: {name}", flush=True)
        records = alternate(runs, run(True), run(False))
        out["settings"][name] = {"overrides": ["demo.ratio=0", *overrides], "runs": records,
                                 "ratio_by_run": paired_ratios(records, "after (EpsilonGreedyQ)",
                                                               "before (Q on every row)", "fps_cpu")}
    return out


# ----------------------------------------------------------------------------------------------
# (b) PathFollow: SB3 PPO / SAC vs our presets
# ----------------------------------------------------------------------------------------------
def path_obs_scale() -> list[float]:
    """``SCALE_PRESET``'s ``env.obs_scale`` ([distance mm -> dm, heading rad])."""
    from mrt_train.config import load_config

    return list(load_config(SCALE_PRESET).env.obs_scale)


def path_wrap(env, obs_scale: list[float]):
    """The observation multiplied by ``obs_scale`` (as our ObservationNorm does), the action
    rescaled to [-1, 1] (as our ActionScaling does)."""
    import gymnasium as gym

    scale = np.asarray(obs_scale, dtype=np.float32)
    box = env.observation_space
    env = gym.wrappers.TransformObservation(env, lambda o: (o * scale).astype(np.float32),
                                            gym.spaces.Box(box.low * scale, box.high * scale, dtype=np.float32))
    return gym.wrappers.RescaleAction(env, -1.0, 1.0)


def pathfollow_runs(seconds: float, runs: int, episodes: int, algorithms: tuple[str, ...] = ("ppo", "sac"),
                    presets: dict[str, str] | None = None, snapshot_every: float = 0.0) -> dict[str, Any]:
    from stable_baselines3 import PPO, SAC

    from mrt_train.config import load_config

    presets = {**OURS_PATH, **(presets or {})}
    env_id = "mrt_envs/PathFollow-v0"
    obs_scale = path_obs_scale()
    sb3_test_env = {"id": env_id, "num_envs": episodes, "kwargs": PATH_ENV_KWARGS, "obs_scale": obs_scale}
    out: dict[str, Any] = {"seconds": seconds, "episodes": episodes, "test_seed": PATH_TEST_SEED,
                           "env_kwargs": PATH_ENV_KWARGS, "sb3_obs_scale": obs_scale, "algorithms": {}}
    for alg in algorithms:
        preset = presets[alg]
        cfg0 = load_config(preset)
        kwargs = OmegaConf.to_container(cfg0.env.kwargs, resolve=True)
        # the same task: what the policy sees and a reward-shaping term may differ, the episodes may not
        task = {k: v for k, v in kwargs.items() if k not in PATH_OBS_CHOICES + PATH_REWARD_SHAPING}
        if task != PATH_ENV_KWARGS or cfg0.env.id != env_id:
            raise ValueError(f"{preset}: env {cfg0.env.id} {kwargs}; the comparison's task is {env_id} {PATH_ENV_KWARGS}")
        eval_kwargs = held_out_env(cfg0)["kwargs"]  # the task and the observation: what ours is scored on too
        n_sb3 = 8 if alg == "ppo" else 1
        sb3_kwargs = {"n_steps": 256} if alg == "ppo" else {}
        # SB3 learns on our preset's env: its observation (obs_mode, scaled by its env.obs_scale)
        # and its training-only reward shaping; only the algorithm's implementation differs
        sb3_scale = list(cfg0.env.obs_scale) if cfg0.env.get("obs_scale") else obs_scale
        sb3_test = {**sb3_test_env, "kwargs": eval_kwargs, "obs_scale": sb3_scale}

        def ours(r: int, preset: str = preset) -> dict[str, Any]:
            return {"method": preset, **train_and_score(preset, seconds, r, None, snapshot_every, PATH_TEST_SEED,
                                                        episodes)}

        def peer(r: int, alg: str = alg, n: int = n_sb3, extra: dict = sb3_kwargs, train_kwargs: dict = kwargs,
                 scale: list = sb3_scale, test_env: dict = sb3_test) -> dict[str, Any]:
            torch.manual_seed(r)
            venv = sb3_vec_env(env_id, n, r, train_kwargs, functools.partial(path_wrap, obs_scale=scale))
            model = (PPO if alg == "ppo" else SAC)("MlpPolicy", venv, seed=r, verbose=0, device="cpu", **extra)
            snaps = Snapshots(snapshot_every)
            rec = learn_sb3(model, seconds, snaps)
            venv.close()
            score = functools.partial(held_out, SB3Policy(model), test_env, PATH_TEST_SEED, episodes)
            rec = fps({"method": f"sb3_{alg}", **rec, "sb3_num_envs": n, "sb3_kwargs": extra,
                       "train_kwargs": train_kwargs, "eval_kwargs": eval_kwargs, "sb3_obs_scale": scale, **score()})
            return {**rec, "curve": curve(snaps, score, rec)}

        print(f"pathfollow: {alg} ({preset} vs sb3_{alg})", flush=True)
        records = alternate(runs, ours, peer)
        out["algorithms"][alg] = {"preset": preset, "runs": records, "sb3_obs_scale": sb3_scale, "commit": git_commit(),
                                  "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
                                  "sb3_train_kwargs": kwargs, "snapshot_every_cpu_s": snapshot_every,
                                  "targets": [[list(c) for c in t] for t in PATH_TARGETS],
                                  # what SB3 did not get (recorded: the preset may change later)
                                  "preset_reward_shift": float(cfg0.env.get("reward_shift") or 0.0),
                                  "fps_ratio_by_run": paired_ratios(records, preset, f"sb3_{alg}", "fps_cpu")}
    return out


# ----------------------------------------------------------------------------------------------
# (c) VMAS navigation (3 agents) vs our formation core
# ----------------------------------------------------------------------------------------------
def vmas_stepper(n: int, seed: int = 0) -> Callable[[int], None]:
    """``k`` steps of VMAS ``navigation`` (n_agents=3) over ``n`` worlds with pre-drawn random
    actions in the agents' range, finished worlds reset (``reset_at``; all at once by ``reset``)."""
    import vmas

    env = vmas.make_env("navigation", num_envs=n, device="cpu", continuous_actions=True, seed=seed,
                        max_steps=600, n_agents=3)
    env.reset()
    g = torch.Generator().manual_seed(seed)
    acts = [[(torch.rand(n, 2, generator=g) * 2 - 1) * a.u_range for a in env.agents] for _ in range(8)]

    def run(k: int) -> None:
        for i in range(k):
            _, _, dones, _ = env.step(acts[i % len(acts)])
            if bool(dones.any()):
                if bool(dones.all()):
                    env.reset()
                else:
                    for j in dones.nonzero().squeeze(-1).tolist():
                        env.reset_at(j)

    return run


def formation_stepper(n: int) -> Callable[[int], None]:
    """``k`` steps of our batched formation core (3 robots), as ``env_throughput.time_core`` times it."""
    from env_throughput import core_stepper

    return core_stepper("formation", n)


def vmas_rates(worlds: list[int], repeats: int, budget: float = 5e5) -> dict[str, Any]:
    out: dict[str, Any] = {"budget_env_steps_per_run": budget, "repeats": repeats, "worlds": {}}
    for n in worlds:
        steps = int(max(10, min(2000, budget // n)))
        runners = {"mrt formation core": formation_stepper(n), "vmas navigation (3 agents)": vmas_stepper(n)}
        for run in runners.values():
            run(max(steps // 2, 5))  # warm-up
        rates: dict[str, list[float]] = {k: [] for k in runners}
        for r in range(repeats):  # interleaved, the order alternating
            for name in (list(runners) if r % 2 == 0 else list(runners)[::-1]):
                t = time.perf_counter()
                runners[name](steps)
                rates[name].append(n * steps / (time.perf_counter() - t))
        med = {k: statistics.median(v) for k, v in rates.items()}
        out["worlds"][str(n)] = {"steps_per_run": steps, "rates": rates, "median": med,
                                 "ratio_mrt_over_vmas": med["mrt formation core"] / med["vmas navigation (3 agents)"]}
        print(f"  {n:6d} worlds: " + ", ".join(f"{k} {v:,.0f}" for k, v in med.items()) + " env-steps/s", flush=True)
    return out


# ----------------------------------------------------------------------------------------------
# report
# ----------------------------------------------------------------------------------------------
def _sb3_env_text(p: dict[str, Any]) -> str:
    """What SB3 learned on: our preset's env per algorithm (newer records), or the task with one
    observation scale for both (records before that)."""
    parts = []
    for alg, a in p["algorithms"].items():
        if "sb3_train_kwargs" in a:
            shift = a.get("preset_reward_shift")
            if shift is None:  # recorded before the shift was: say so rather than read today's preset
                parts.append(f"{alg.upper()}: our preset's env {a['sb3_train_kwargs']}, observation scaled by "
                             f"{a['sb3_obs_scale']} (the preset's reward shift was not recorded)")
                continue
            parts.append(f"{alg.upper()}: our preset's env (the same observation, scale and training-only reward "
                         f"shaping) {a['sb3_train_kwargs']}, observation scaled by {a['sb3_obs_scale']}"
                         + (f", but not the preset's `env.reward_shift: {shift:g}` per step (a transform of our "
                            "trainer's env)" if shift else ""))
        else:  # a record from before SB3 learned on our preset's env
            parts.append(f"{alg.upper()}: the task's own env and reward, observation scaled by {p['sb3_obs_scale']} "
                         f"(as `{SCALE_PRESET}`)")
    return "SB3 learned on " + "; ".join(parts) + "."


def _ci(f: dict[str, Any]) -> str:
    if "success_rate" not in f:
        return "-"
    lo, hi = f.get("success_ci", [float("nan")] * 2)
    return f"{f['success_rate']:.3f} [{lo:.3f}, {hi:.3f}]"


def _head(part: dict[str, Any]) -> str:
    return (f"Run: `{part['command']}` ({part['date']}); commit {part['commit']}; 1-minute load average "
            f"{part['load_before']:.1f} before, {part['load_after']:.1f} after (a shared 2-core machine: other "
            f"jobs ran beside it, which is why every pair was run interleaved).")


def has_curves(runs: list[dict[str, Any]]) -> bool:
    return any(len(r.get("curve", [])) > 1 for r in runs)


def curve_lines(runs: list[dict[str, Any]], targets: list, ours: str, peer: str, every: float, episodes: int,
                figure: str) -> list[str]:
    """The time-to-quality table of a part's runs (rows: runs; columns: targets) and, pair by pair,
    which method reached each target first in CPU seconds."""
    if not has_curves(runs):
        return []
    lines = ["", f"Time to quality: the held-out figures of weight snapshots taken every {every:g} CPU-s of each "
                 f"run's training, scored after it on the same {episodes} episodes as the final policies (the "
                 f"evaluation off the training clock), then the final policy; CPU-s of the training process, one "
                 f"torch thread. Curves: `{figure}`.", "",
             "| method | run (seed) | " + " | ".join(f"CPU-s to {target_text(t)} (frames)" for t in targets)
             + " | points |", "|---|---:|" + "---:|" * len(targets) + "---:|"]
    for r in runs:
        cells = []
        for t in targets:
            x = time_to(r["curve"], t)
            cells.append("not reached" if x is None else f"{x['cpu_s']:.0f} ({x['frames']:,})")
        lines.append(f"| {r['method']} | {r['run']} | " + " | ".join(cells) + f" | {len(r['curve'])} |")
    verdicts = []
    pairs = run_pairs(runs, ours, peer)
    for t in targets:
        first, ratios = 0, []
        for a, b in pairs:
            ta, tb = time_to(a["curve"], t), time_to(b["curve"], t)
            first += ta is not None and (tb is None or ta["cpu_s"] < tb["cpu_s"])
            if ta is not None and tb is not None:
                ratios.append(tb["cpu_s"] / max(ta["cpu_s"], 1e-9))
        ratio = f"; where both did, the peer took {', '.join(f'{x:.2f}x' for x in ratios)} ours" if ratios else ""
        verdicts.append(f"{target_text(t)}: ours first in {first} of {len(pairs)} pairs{ratio}")
    lines += ["", "Reached first (CPU seconds, pair by pair): " + "; ".join(verdicts) + "."]
    return lines


def plot_curves(runs: list[dict[str, Any]], ours: str, path: Path, title: str) -> Path | None:
    """Held-out success against training CPU seconds and against frames (and the cross-track
    error against CPU seconds, where the runs have one), every run of both methods."""
    if not has_curves(runs):
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    panels = [("cpu_s", "success_rate"), ("frames", "success_rate")]
    if any("tracking_error_mean_mm" in p for r in runs for p in r["curve"]):
        panels.append(("cpu_s", "tracking_error_mean_mm"))
    labels = {"cpu_s": "training CPU seconds", "frames": "frames", "success_rate": "held-out success",
              "tracking_error_mean_mm": "mean cross-track error [mm]"}
    fig, axes = plt.subplots(1, len(panels), figsize=(4.4 * len(panels), 3.4), squeeze=False)
    for ax, (x, y) in zip(axes[0], panels):
        for r in runs:
            pts = [p for p in r["curve"] if p.get(y) is not None]
            ax.plot([p[x] for p in pts], [p[y] for p in pts], marker="o", ms=3,
                    color="C0" if r["method"] == ours else "C1", ls="-" if r["run"] % 2 == 0 else "--",
                    label=f"{r['method']} run {r['run']}")
        ax.set_xlabel(labels[x])
        ax.set_ylabel(labels[y])
        if x == "frames":  # 100k, not 100000 (six-digit tick labels run into each other)
            ax.xaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda v, _: f"{v / 1000:g}k"))
        if y == "tracking_error_mean_mm":
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def curve_figures(record: dict[str, Any]) -> list[Path]:
    """The curve PNGs of every part that has curves (results/peers_*_curve.png)."""
    out = []
    for g in gridpath_parts(record):
        path = grid_figure(g["preset"])
        if plot_curves(g["runs"], g["preset"], path, f"GridPath: {g['preset']} vs SB3 DQN"):
            out.append(path)
    for alg, a in (record.get("pathfollow") or {}).get("algorithms", {}).items():
        path = path_figure(alg)
        if plot_curves(a["runs"], a["preset"], path, f"PathFollow: {a['preset']} vs SB3 {alg.upper()}"):
            out.append(path)
    return out


def gridpath_parts(record: dict[str, Any]) -> list[dict[str, Any]]:
    """The GridPath parts of a record: ``gridpath`` (the default preset), then ``gridpath/<preset>``."""
    return [record[k] for k in sorted(record, key=lambda k: (k != "gridpath", k))
            if k == "gridpath" or k.startswith("gridpath/")]


def grid_key(preset: str) -> str:
    return "gridpath" if preset == GRID_PRESET else f"gridpath/{preset}"


def grid_figure(preset: str) -> Path:
    return GRID_FIGURE if preset == GRID_PRESET else HERE / "results" / f"peers_gridpath_{preset}_curve.png"


def path_figure(alg: str) -> Path:
    return HERE / "results" / f"peers_pathfollow_{alg}_curve.png"


def section_lines(record: dict[str, Any]) -> list[str]:
    lines = ["## Peers side by side (`benchmarks/peers.py`)", "",
             f"Machine: {record.get('machine', '?')}. Peers from `pip install -e \".[peers]\" -c "
             "benchmarks/peers-constraints.txt`; ours and the peer ran in one process, interleaved run by run "
             "(ABBA), one torch thread. Frames per CPU-second: frames over the CPU seconds of the training loop."]
    for g in gridpath_parts(record):
        s = g["sb3_settings"]
        lines += ["", f"### GridPath: SB3 DQN vs `{g['preset']}` at {g['seconds']:.0f} s wall-clock each", "", _head(g),
                  "", f"Task {g['env_kwargs']}, {g['num_envs']} envs each; held-out: {g['episodes']} episodes, one per "
                      f"world, seed {g['test_seed']}, deterministic policy; the same episodes for every run: "
                      f"{'yes (A* optimal return equal episode by episode)' if g['same_episodes'] else 'NO'}. SB3: "
                      f"plain DQN, {s['policy']}, lr {s['learning_rate']}, buffer {s['buffer_size']:,}, batch "
                      f"{s['batch_size']}, {s['gradient_steps']} gradient steps per {s['train_freq'][0]} vec-steps, "
                      f"target copy every {s['target_update_interval']:,} frames, epsilon {s['exploration_initial_eps']}"
                      f" -> {s['exploration_final_eps']} over {s['exploration_fraction'] * FRAME_CAP:,.0f} frames.",
                  "", "| method | run (seed) | frames | CPU-s | frames per CPU-s | success [95 % CI] | mean return | "
                      "A* mean return | load |", "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for r in g["runs"]:
            lines.append(f"| {r['method']} | {r['run']} | {r['frames']:,} | {r['cpu_s']:.0f} | {r['fps_cpu']:,.0f} | "
                         f"{_ci(r)} | {r['reward_mean']:.2f} | {r['optimal_return_mean']:.2f} | "
                         f"{r['load_before']:.1f} |")
        ratios = g["fps_ratio_by_run"]
        ds = [mean_of(g["runs"], g["preset"], "success_rate") - mean_of(g["runs"], "sb3_dqn", "success_rate")]
        lines += ["", f"Ours / SB3, frames per CPU-second, run by run: {', '.join(f'{x:.2f}x' for x in ratios)}; "
                      f"success, mean over runs: ours {mean_of(g['runs'], g['preset'], 'success_rate'):.3f}, SB3 "
                      f"{mean_of(g['runs'], 'sb3_dqn', 'success_rate'):.3f} ({ds[0]:+.3f}); mean return ours "
                      f"{mean_of(g['runs'], g['preset'], 'reward_mean'):.2f}, SB3 "
                      f"{mean_of(g['runs'], 'sb3_dqn', 'reward_mean'):.2f}."]
        traced = has_curves(g["runs"])
        lines += ["", verdict(g["runs"], g["preset"], "sb3_dqn") + f" Ours is `{g['preset']}` as it stands: "
                      f"{GRID_DESCRIPTIONS.get(g['preset'], 'see its config')}; SB3's DQN is plain DQN without "
                      "demonstrations, on gridpath_fast's network (all 4 frames, no dueling head). Within a pair the CPU "
                      "seconds differ (the same wall-clock on a shared machine buys unequal CPU time), so frames per "
                      "CPU-second is the load-independent speed figure"
                      + ("; time to quality below." if traced else "; time to a given quality was not traced as a "
                         "curve, only the quality reached at the equal budget.")]
        if traced:
            lines += curve_lines(g["runs"], g["targets"], g["preset"], "sb3_dqn", g["snapshot_every_cpu_s"],
                                 g["episodes"], f"benchmarks/results/{grid_figure(g['preset']).name}")
    k = record.get("dqn_skip")
    if k:
        lines += ["", f"### mrt DQN exploration: Q on every row (before) vs `EpsilonGreedyQ` (after), "
                      f"`{k['preset']}` (no A* episodes), {k['seconds']:.0f} s each", "", _head(k), "",
                  "| setting | method | run | frames | CPU-s | frames per CPU-s |", "|---|---|---:|---:|---:|---:|"]
        for name, srec in k["settings"].items():
            for r in srec["runs"]:
                lines.append(f"| {name} | {r['method']} | {r['run']} | {r['frames']:,} | {r['cpu_s']:.0f} | "
                             f"{r['fps_cpu']:,.0f} |")
        lines += ["", "After / before, run by run: " + "; ".join(
            f"{name}: {', '.join(f'{x:.2f}x' for x in s['ratio_by_run'])}" for name, s in k["settings"].items()) + "."]
    p = record.get("pathfollow")
    if p:
        lines += ["", f"### PathFollow: SB3 PPO / SAC vs our presets at {p['seconds']:.0f} s wall-clock each", "",
                  _head(p), "", f"Task {p['env_kwargs']}; held-out: {p['episodes']} episodes, one per world, seed "
                                f"{p['test_seed']}, deterministic policy. SB3: its defaults (PPO: 8 envs, n_steps 256; "
                                f"SAC: 1 env), actions in [-1, 1]; " + _sb3_env_text(p),
                  "", "| method | run (seed) | frames | CPU-s | frames per CPU-s | mean return | success [95 % CI] | "
                      "mean cross-track error [mm] | mean distance to the current waypoint [mm] | load |",
                  "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for alg, a in p["algorithms"].items():
            for r in a["runs"]:
                err = r.get("tracking_error_mean_mm")  # absent in records before the cross-track figure
                wp = r.get("distance_error_mean_mm")  # what the robot aims at: not a tracking error
                lines.append(f"| {r['method']} | {r['run']} | {r['frames']:,} | {r['cpu_s']:.0f} | {r['fps_cpu']:,.0f} | "
                             f"{r['reward_mean']:.1f} | {_ci(r)} | {'-' if err is None else f'{err:.2f}'} | "
                             f"{'-' if wp is None else f'{wp:.1f}'} | {r['load_before']:.1f} |")
        for alg, a in p["algorithms"].items():
            ours_m, peer_m = a["preset"], f"sb3_{alg}"
            when = f" (run {a['date']}, commit {a['commit']})" if a.get("commit") else ""
            lines.append(f"\n{alg.upper()}{when}: ours / SB3 frames per CPU-second {', '.join(f'{x:.2f}x' for x in a['fps_ratio_by_run'])}"
                         f"; mean return ours {mean_of(a['runs'], ours_m, 'reward_mean'):.1f}, SB3 "
                         f"{mean_of(a['runs'], peer_m, 'reward_mean'):.1f}; success ours "
                         f"{mean_of(a['runs'], ours_m, 'success_rate'):.3f}, SB3 {mean_of(a['runs'], peer_m, 'success_rate'):.3f}"
                         f"; mean tracking error (cross-track) ours {mean_of(a['runs'], ours_m, 'tracking_error_mean_mm'):.1f}"
                         f" mm, SB3 {mean_of(a['runs'], peer_m, 'tracking_error_mean_mm'):.1f} mm.")
            lines.append(verdict(a["runs"], ours_m, peer_m))
            if has_curves(a["runs"]):
                lines += curve_lines(a["runs"], a["targets"], ours_m, peer_m, a["snapshot_every_cpu_s"], p["episodes"],
                                     f"benchmarks/results/{path_figure(alg).name}")
            first = next(r for r in a["runs"] if r["method"] == ours_m)
            if first.get("train_kwargs") != first.get("eval_kwargs"):
                lines.append(f"`{ours_m}` trains on {first['train_kwargs']} and is tested on {first['eval_kwargs']} "
                             "(a reward-shaping term is training-only: every return above is in the task's reward).")
    v = record.get("vmas")
    if v:
        lines += ["", "### VMAS navigation (3 agents) vs our formation core: env-steps/s", "", _head(v), "",
                  f"Median of {v['repeats']} interleaved timed runs of ~{v['budget_env_steps_per_run']:,.0f} env-steps "
                  "each, random in-bounds actions, finished worlds reset inside the timing. **The work per step "
                  "differs**: VMAS moves 3 holonomic discs with collisions and casts a 12-ray lidar per agent; ours "
                  "moves 3 differential-drive robots on a formation line (no lidar).", "",
                  "| worlds | mrt formation core | VMAS navigation, n_agents=3 | mrt / VMAS |", "|---:|---:|---:|---:|"]
        for n, w in v["worlds"].items():
            m = w["median"]
            lines.append(f"| {int(n):,} | {m['mrt formation core']:,.0f} | {m['vmas navigation (3 agents)']:,.0f} | "
                         f"{w['ratio_mrt_over_vmas']:.1f}x |")
    return lines


def verdict(records: list[dict[str, Any]], ours: str, peer: str) -> str:
    """Pair by pair (the runs that shared a slot of machine load): in how many ours had the higher
    held-out success and mean return, whether the success intervals overlapped, and the speed ratio."""
    pairs = run_pairs(records, ours, peer)
    if not pairs:
        return ""
    n = len(pairs)
    succ = sum(a.get("success_rate", 0) > b.get("success_rate", 0) for a, b in pairs)
    ties = sum(a.get("success_rate", 0) == b.get("success_rate", 0) for a, b in pairs)
    ret = sum(a["reward_mean"] > b["reward_mean"] for a, b in pairs)
    apart = sum(a["success_ci"][0] > b["success_ci"][1] or b["success_ci"][0] > a["success_ci"][1]
                for a, b in pairs if "success_ci" in a and "success_ci" in b)
    ratios = [a["fps_cpu"] / b["fps_cpu"] for a, b in pairs]
    return (f"Side by side, {n} pair{'s' * (n != 1)}: ours had the higher held-out success in {succ} (equal in {ties}), "
            f"the higher mean return in {ret}; the 95 % success intervals were apart in {apart} of {n}; ours ran at "
            f"{min(ratios):.2f}-{max(ratios):.2f}x the peer's frames per CPU-second.")


PARTS = ("gridpath", "dqn_skip", "pathfollow", "vmas")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--parts", default=",".join(PARTS), help=f"comma-separated, of {', '.join(PARTS)}")
    p.add_argument("--runs", type=int, default=2, help="interleaved runs of each method")
    p.add_argument("--gridpath-seconds", type=float, default=360.0, help="wall-clock budget of each GridPath run")
    p.add_argument("--gridpath-episodes", type=int, default=500, help="held-out GridPath episodes")
    p.add_argument("--gridpath-preset", default=GRID_PRESET, help="our GridPath preset (a dqn preset)")
    p.add_argument("--gridpath-snapshot", type=float, default=30.0,
                   help="CPU seconds between the weight snapshots of a GridPath run's time-to-quality curve (0: none)")
    p.add_argument("--skip-seconds", type=float, default=60.0, help="budget of each before / after DQN exploration run")
    p.add_argument("--pathfollow-seconds", type=float, default=120.0, help="wall-clock budget of each PathFollow run")
    p.add_argument("--pathfollow-snapshot", type=float, default=10.0,
                   help="CPU seconds between the weight snapshots of a PathFollow run's curve (0: none)")
    p.add_argument("--pathfollow-episodes", type=int, default=100, help="held-out PathFollow episodes")
    p.add_argument("--pathfollow-algorithms", default="ppo,sac", help="comma-separated, of ppo, sac")
    p.add_argument("--ours-ppo", default=OURS_PATH["ppo"], help="our PathFollow PPO preset")
    p.add_argument("--ours-sac", default=OURS_PATH["sac"], help="our PathFollow SAC preset")
    p.add_argument("--vmas-worlds", default="1024,16384", help="batch sizes of the VMAS comparison")
    p.add_argument("--vmas-repeats", type=int, default=5, help="timed runs per figure (median)")
    p.add_argument("--vmas-budget", type=float, default=5e5, help="env-steps per timed run")
    p.add_argument("--out", type=Path, default=RESULTS_JSON, help="the JSON record (a part replaces its entry)")
    p.add_argument("--no-record", action="store_true", help="do not write the JSON or RESULTS.md")
    p.add_argument("--report", action="store_true", help="rewrite the RESULTS.md section from --out; run nothing")
    args = p.parse_args(argv)
    if args.report:
        if not args.out.exists():
            p.error(f"--report: {args.out} does not exist; run the benchmark first")
        record = json.loads(args.out.read_text())
        write_section("peers", section_lines(record))
        figures = curve_figures(record)
        print(f"wrote the peers section of {HERE / 'RESULTS.md'} from {args.out}"
              + "".join(f", {f}" for f in figures))
        return 0
    parts = [s for s in args.parts.split(",") if s]
    unknown = set(parts) - set(PARTS)
    if unknown:
        p.error(f"--parts: unknown {sorted(unknown)}; choose from {', '.join(PARTS)}")
    torch.set_num_threads(1)
    record: dict[str, Any] = json.loads(args.out.read_text()) if args.out.exists() else {}
    record["machine"] = machine()
    command = "OMP_NUM_THREADS=1 .venv/bin/python benchmarks/peers.py " + " ".join(argv if argv is not None else sys.argv[1:])
    for part in parts:
        print(f"{part} ...", flush=True)
        head = {"commit": git_commit(), "load_before": load_average(), "command": command.strip(),
                "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}
        if part == "gridpath":
            body = gridpath_runs(args.gridpath_seconds, args.runs, args.gridpath_episodes, args.gridpath_preset,
                                 snapshot_every=args.gridpath_snapshot)
        elif part == "dqn_skip":
            body = dqn_skip_runs(args.skip_seconds, args.runs, args.gridpath_preset)
        elif part == "pathfollow":
            algorithms = tuple(a for a in args.pathfollow_algorithms.split(",") if a)
            if not algorithms or set(algorithms) - {"ppo", "sac"}:
                p.error(f"--pathfollow-algorithms {args.pathfollow_algorithms!r}: give ppo, sac or ppo,sac")
            body = pathfollow_runs(args.pathfollow_seconds, args.runs, args.pathfollow_episodes, algorithms,
                                   presets={"ppo": args.ours_ppo, "sac": args.ours_sac},
                                   snapshot_every=args.pathfollow_snapshot)
            old = record.get("pathfollow") or {}
            if old.get("seconds") == body["seconds"] and old.get("episodes") == body["episodes"]:
                # one algorithm rerun: the other's saved pairs stay (each keeps its own commit and load)
                both = {**old.get("algorithms", {}), **body["algorithms"]}
                body["algorithms"] = {a: both[a] for a in ("ppo", "sac") if a in both}
        else:
            body = vmas_rates([int(n) for n in args.vmas_worlds.split(",")], args.vmas_repeats, args.vmas_budget)
        key = grid_key(args.gridpath_preset) if part == "gridpath" else part
        record[key] = {**head, **body, "load_after": load_average()}
        if not args.no_record:  # after every part: a later part's failure keeps the earlier ones
            args.out.parent.mkdir(parents=True, exist_ok=True)
            args.out.write_text(json.dumps(record, indent=2))
            write_section("peers", section_lines(record))
            curve_figures(record)
    if not args.no_record:
        print(f"wrote {args.out} and the peers section of {HERE / 'RESULTS.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
