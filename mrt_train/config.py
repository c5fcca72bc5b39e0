"""Experiment configs: YAML presets under ``mrt_train/configs/`` checked against dataclass schemas.

A config is nested by component (experiment, env, collector, buffer, optim, loss, exploration,
network, demo, logger, checkpoint). The ``loss`` schema depends on ``experiment.algorithm``.
Each dataclass field's comment is its help text. :func:`load_config` merges the YAML over the
schema (unknown keys and wrong types fail with the full key name), applies dot-list overrides
(``["optim.lr=3e-4"]``), then :func:`validate` checks value ranges and raises
:class:`ConfigError` naming the offending key.
"""

from __future__ import annotations

import importlib.util
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

CONFIG_DIR = Path(__file__).parent / "configs"
ALGORITHMS = ("dqn", "ppo", "ddpg", "sac", "ippo", "mappo")
# how a GridPath Q-policy's moves are chosen at test time (mrt_train.decoding); here, torch-free, for the CLIs
DECODINGS = ("greedy", "loop_free", "mirrored", "mirrored_loop_free")
# the decodings on the reflection-averaged Q (MirroredQ); the rest on the net's own Q
MIRRORED = ("mirrored", "mirrored_loop_free")
DECODING_HELP = ("a GridPath Q-policy's moves: greedy = argmax Q in every state (the thesis's test), loop_free = "
                 "argmax Q over the moves to the cells visited least (it does not loop), mirrored / "
                 "mirrored_loop_free = the same on Q averaged over the arena's 4 reflections (4 forward passes "
                 "a step; mrt_train.decoding)")

MARL_ALGORITHMS = ("ippo", "mappo")  # multi-agent PPO on mrt_envs/Formation-v0 (mrt_train.marl)


class ConfigError(ValueError):
    """A config value is missing, unknown or out of range; the message starts with its key."""


@dataclass
class ExperimentConfig:
    name: str = "unnamed"  # run name prefix; the run name is env + name + seed + time
    algorithm: str = "dqn"  # one of dqn, ppo, ddpg, sac (single agent), ippo, mappo (formation, mrt_train.marl)
    source: str = ""  # where the values come from, e.g. "thesis table 3.4" or "fast preset"
    seed: int = 0  # seeds python, numpy, torch and the envs (eval envs use seed + 10_000)
    torch_threads: int = 1  # torch intra-op threads (0: torch's default); 1 is fastest for these small nets on a loaded CPU


# The documented stand-in tasks (configs/standin/): two gymnasium classics and mrt_train.fakes.
STANDIN_ENV_IDS = ("CartPole-v1", "Pendulum-v1", "fake/ToyGridPath")


def known_env_ids() -> tuple[str, ...]:
    """Every ``env.id`` a config may name: the project's registered envs and the stand-ins. A
    gymnasium id of the form ``module:Name`` imports ``module``, so an id read from a file (a
    checkpoint's config) must be one of these before anything is built."""
    from mrt_envs.torchrl_envs import BATCHED

    return (*BATCHED, *STANDIN_ENV_IDS)


@dataclass
class EnvConfig:
    id: str = "CartPole-v1"  # one of known_env_ids(): mrt_envs/<Name>-v0 or a stand-in (STANDIN_ENV_IDS)
    num_envs: int = 1  # batched environments stepped together
    kwargs: dict[str, Any] = field(default_factory=dict)  # passed to the env constructor (max_steps, obs_mode, ...)
    obs_scale: list[float] | None = None  # multiply the observation by this, per entry (e.g. mm -> m); None: raw
    # a classical controller whose action the policy corrects (mrt_train.residual): kanayama (PointFollow),
    # pure_pursuit (PathFollow); None: the policy drives alone
    residual: str | None = None
    residual_scale: float = 0.5  # the largest correction, in units of the normalised action box (0, 2]
    # the correction's low-pass coefficient alpha in (0, 1] (mrt_train.residual): the env applies
    # c_t = c_{t-1} + alpha (a_t - c_{t-1}) and the observation gains c_{t-1}; 1: no filter
    residual_smoothing: float = 1.0
    # added to every step's reward, in training and evaluation (TorchRL's RewardScaling(loc, scale=1)):
    # -1 makes PointFollow's 1 - e / error_scale_mm a cost, so that ending the episode (success) is
    # never a loss of reward to come
    reward_shift: float = 0.0


@dataclass
class CollectorConfig:
    frames_per_batch: int = 1  # env steps (summed over envs) per collector batch; PPO: memory capacity K
    total_frames: int = -1  # stop after this many frames (-1: no frame limit)
    total_episodes: int = -1  # stop after this many finished training episodes (-1: no limit); the thesis's "Episode number"
    learning_starts: int = 0  # frames stored before the first gradient step (off-policy)
    backend: str = "local"  # local (one in-process Collector), multiprocess (worker processes on this machine)
    # or ray (remote collectors on a Ray cluster, see ray.*)
    num_collectors: int = 2  # worker / remote collectors (multiprocess, ray); each steps its own env.num_envs envs
    max_seconds: float = 0.0  # wall-clock budget [s] of the training loop, checked after each batch (0: none);
    # periodic evaluations and checkpoints count; a resumed run gets the budget afresh
    max_cpu_seconds: float = 0.0  # the same as a CPU-time budget of this process (time.process_time, all its
    # threads): runs compared on a shared machine get equal compute whatever the load (0: none)


@dataclass
class BufferConfig:
    capacity: int = 5000  # replay memory capacity K (off-policy)
    batch_size: int = 64  # minibatch N
    mirror: bool = False  # GridPath DQN: reflect each sampled transition by one of the arena's 4
    # symmetries at random, moves relabelled (mrt_train.symmetry); the thesis does not


@dataclass
class OptimConfig:
    lr: float = 1e-3  # learning rate (alpha), every network unless actor_lr / critic_lr are set
    actor_lr: float | None = None  # policy learning rate (tables 3.8, 3.9 "alpha")
    critic_lr: float | None = None  # Q/V learning rate (tables 3.8, 3.9 "beta")
    updates_per_batch: int = 1  # gradient steps per collector batch (off-policy)
    max_grad_norm: float | None = None  # gradient-norm clip (None: off)
    # DDPG: the first this many gradient steps train the critic only (a residual actor keeps the
    # classical controller until Q(s, a) means something: critic burn-in, as in residual RL)
    actor_burn_in_updates: int = 0
    # learning-rate schedule over the run's budget (RunTracker.schedule_lr, before every collector
    # batch): constant (the thesis), linear or cosine from each network's lr down to lr * lr_end_factor
    lr_schedule: str = "constant"
    lr_end_factor: float = 0.0  # the last batch's lr as a fraction of the first's (linear, cosine)


@dataclass
class DQNLossConfig:
    gamma: float = 0.99  # discount factor
    loss_function: str = "l2"  # the thesis minimises the MSE (algorithms 1, 2)
    double_dqn: bool = False  # DDQN target (algorithm 2); needs delay_value
    delay_value: bool = False  # keep a target network (False: algorithm 1 uses Q itself)
    target_update_period: int = 0  # gradient steps between hard target copies (HardUpdate)


@dataclass
class PPOLossConfig:
    gamma: float = 0.99  # discount factor
    lmbda: float = 0.0  # GAE lambda; 0 is algorithm 3's one-step advantage r + gamma V(s') - V(s)
    clip_epsilon: float = 0.1  # epsilon-clipped
    epochs: int = 10  # passes over each collected batch (P)
    critic_coeff: float = 2.0  # algorithm 3: L_tot = L_clip + 2 L(phi)
    entropy_coeff: float = 0.0  # entropy bonus weight (0: off, as in algorithm 3)
    loss_critic_type: str = "l2"  # MSE value loss
    normalize_advantage: bool = False  # standardise advantages per minibatch
    # CAPS smoothness terms on the actor (mrt_train.smoothness; 0: off): weight of || pi(s_t) - pi(s_t+1) ||,
    # weight of || pi(s) - pi(s + N(0, smooth_sigma^2)) ||, and sigma in the scaled observation's units
    smooth_temporal: float = 0.0
    smooth_spatial: float = 0.0
    smooth_sigma: float = 0.01


@dataclass
class DDPGLossConfig:
    gamma: float = 0.99  # discount factor
    tau: float = 0.001  # soft target update rate
    loss_function: str = "l2"  # MSE Q loss (algorithm 4)
    # CAPS smoothness terms on the actor, as PPOLossConfig's (mrt_train.smoothness; 0: off)
    smooth_temporal: float = 0.0
    smooth_spatial: float = 0.0
    smooth_sigma: float = 0.01


@dataclass
class SACLossConfig:
    gamma: float = 0.99  # discount factor
    tau: float = 0.001  # soft target update rate
    version: int = 2  # 1: thesis algorithm 5 (with V and target V); 2: SAC v2 (twin target Q, no V)
    loss_function: str = "l2"  # MSE Q/V losses
    alpha_init: float = 1.0  # initial entropy temperature
    fixed_alpha: bool = False  # keep alpha constant (the thesis's algorithm 5 has no alpha update)
    target_entropy: str | float = "auto"  # "auto" = -action_dim


@dataclass
class MARLLossConfig(PPOLossConfig):
    """The PPO loss fields plus the multi-agent choices (ippo, mappo)."""

    policy: str = "beta"  # action distribution: beta (ScaledBeta, fig. 3.16) or tanh_normal
    critic_input: str = "observations"  # mappo: observations (all robots', MultiAgentMLP centralized) or state


LOSS_SCHEMAS = {"dqn": DQNLossConfig, "ppo": PPOLossConfig, "ddpg": DDPGLossConfig, "sac": SACLossConfig,
                "ippo": MARLLossConfig, "mappo": MARLLossConfig}


@dataclass
class ExplorationConfig:
    eps_start: float = 1.0  # epsilon-start (DQN)
    eps_min: float = 0.01  # epsilon-min (DQN)
    eps_decay: float = 0.99999  # per-step multiplicative epsilon decay (tables 3.4, 3.5)
    greedy_envs: int = 0  # DQN: the collector's first this many worlds always act greedily (eps = 0)
    noise: str = "gaussian"  # DDPG exploration: "gaussian" or "ou"
    sigma_init: float = 0.3  # DDPG noise std, in units of half the action range
    sigma_end: float = 0.05  # DDPG noise std at the end of annealing
    annealing_frames: int = 100_000  # frames over which the DDPG noise anneals


@dataclass
class NetworkConfig:
    encoder: str = "compact"  # GridPath: compact, conv (fig 3.8), resnet18 (fig 3.9), resnet50 (fig 3.12)
    preprocess: str = "onehot"  # GridPath label map -> float: onehot or scale
    head_cells: list[int] = field(default_factory=lambda: [256])  # GridPath FC widths after the conv body
    frames: int = 0  # GridPath: only the observation's newest this many frames go into the net (0: all 4, the thesis)
    actor_cells: list[int] = field(default_factory=lambda: [64, 64])  # control policy MLP widths
    critic_cells: list[int] = field(default_factory=lambda: [64, 64])  # control Q / V MLP widths
    shared_critic: bool = False  # PPO control: critic shares the actor's trunk
    dueling: bool = False  # DQN on GridPath: dueling head Q = V + A - mean(A) (Wang et al., 2016) after head_cells
    ensemble: int = 1  # DQN: K > 1 trains K nets apart (seeds K * seed + k, in parallel processes) and acts on their
    # mean Q (mrt_train.ensemble); 1: one net


@dataclass
class DemoConfig:
    ratio: float = 0.0  # fraction p of training episodes driven by the expert (A*), 0..1
    margin_loss: bool = False  # add the DQfD large-margin loss on demo transitions
    margin: float = 0.8  # DQfD margin l(a_E, a) for a != a_E
    margin_weight: float = 1.0  # weight of the margin loss
    margin_states: str = "demo"  # where the margin loss applies: demo (A*-driven transitions only, DQfD) or
    # all (every sampled transition, against its stored expert_action: A*'s move is known in every state)
    margin_ties: bool = True  # margin_states=all: every shortest-path move counts as A*'s (GridPath's
    # optimal_actions; ties are common), false: only the one tie-broken expert_action


@dataclass
class LoggerConfig:
    backend: str = ""  # "" (off), csv, tensorboard or wandb (torchrl.record.loggers)
    progress_bar: bool = True  # tqdm bar with frames/s and the mean return of the last 100 episodes
    log_dir: str = "runs"  # root folder of the run folders
    eval_interval_frames: int = 0  # frames between deterministic evaluations (0: only at the end)
    eval_episodes: int = 10  # episodes per evaluation
    eval_num_envs: int = 1  # batched eval envs
    wandb_project: str = "mrt"  # W&B project (backend=wandb)
    wandb_offline: bool = False  # W&B offline run (synced later with `wandb sync`); WANDB_MODE=offline does the same


@dataclass
class CheckpointConfig:
    dir: str = ""  # "" (off) or a folder for checkpoints
    interval_frames: int = 0  # frames between checkpoints (0: only at the end)
    keep_last: int = 3  # newest checkpoints kept by torchrl.checkpoint.CheckpointRotation
    save_buffer: bool = False  # also store the replay buffer (large) so a resume keeps the transitions
    resume: str = ""  # "" (fresh run), "auto" (latest checkpoint in dir, if any) or a checkpoint path
    best_window: int = 100  # moving average window [episodes] of train/reward_ma (and of best_by=train_ma)
    best_by: str = "eval"  # best.torchrl: eval (highest mean return of the periodic held-out evaluations) or
    # train_ma (the thesis's rule: highest moving average of the last best_window training episodes' reward)


@dataclass
class RayConfig:
    address: str = ""  # "" starts a local Ray instance; "auto" or "ray://host:10001" joins an existing cluster
    num_cpus: int | None = None  # CPUs of a local instance (None: all)
    collector_cpus: float = 1.0  # CPUs reserved per remote collector
    collector_memory_mb: int = 1024  # memory reserved per remote collector [MiB]
    connect_timeout_s: float = 300.0  # how long the trainer waits for the remote collectors to join the
    # weight sync (TorchRL's default, 60 s, is shorter than a busy machine takes to start the actors)


@dataclass
class EvalConfig:
    final_episodes: int = 100  # episodes of the final deterministic evaluation with the thesis figures (0: none)
    final_num_envs: int = 25  # batched envs of the final evaluation (fresh instances, seeds experiment.seed + 20000)


@dataclass
class Config:
    experiment: ExperimentConfig = field(default_factory=ExperimentConfig)
    env: EnvConfig = field(default_factory=EnvConfig)
    collector: CollectorConfig = field(default_factory=CollectorConfig)
    buffer: BufferConfig = field(default_factory=BufferConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    loss: Any = None  # one of LOSS_SCHEMAS, chosen by experiment.algorithm
    exploration: ExplorationConfig = field(default_factory=ExplorationConfig)
    network: NetworkConfig = field(default_factory=NetworkConfig)
    demo: DemoConfig = field(default_factory=DemoConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    checkpoint: CheckpointConfig = field(default_factory=CheckpointConfig)
    ray: RayConfig = field(default_factory=RayConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)


def available_presets() -> list[str]:
    """Preset names: ``gridpath_ddqn``, ..., and ``standin/<name>`` (gymnasium stand-in tasks)."""
    return sorted(str(p.relative_to(CONFIG_DIR).with_suffix("")) for p in CONFIG_DIR.rglob("*.yaml"))


def _resolve_path(name_or_path: str | Path) -> Path:
    path = Path(name_or_path)
    if path.suffix in (".yaml", ".yml") and path.exists():
        return path
    preset = CONFIG_DIR / f"{name_or_path}.yaml"
    if preset.exists():
        return preset
    raise ConfigError(f"no config {name_or_path!r}: not a file and not a preset in {CONFIG_DIR} "
                      f"(presets: {', '.join(available_presets())})")


def from_dict(raw: dict | DictConfig, overrides: list[str] | None = None) -> DictConfig:
    """Merges ``raw`` (and dot-list ``overrides``) over the schema and validates the result."""
    if not isinstance(raw, (dict, DictConfig)):
        raise ConfigError(f"a config must be a mapping of sections, got {type(raw).__name__}")
    try:
        raw = OmegaConf.create(raw) if not isinstance(raw, DictConfig) else raw
    except OmegaConfBaseException as err:
        raise ConfigError(f"not a valid config ({err})") from err
    if overrides:
        raw = OmegaConf.merge(raw, OmegaConf.from_dotlist(list(overrides)))
    algorithm = OmegaConf.select(raw, "experiment.algorithm", default="dqn")
    if algorithm not in LOSS_SCHEMAS:
        raise ConfigError(f"experiment.algorithm: must be one of {ALGORITHMS}, got {algorithm!r}")
    schema = OmegaConf.structured(Config)
    schema.loss = OmegaConf.structured(LOSS_SCHEMAS[algorithm])
    OmegaConf.set_struct(schema, True)  # unknown keys fail, naming the key ...
    OmegaConf.set_struct(schema.env.kwargs, False)  # ... except the env's own keyword arguments
    try:
        cfg = OmegaConf.merge(schema, raw)
    except OmegaConfBaseException as err:
        key = getattr(err, "full_key", None) or "?"
        raise ConfigError(f"{key}: {err.msg if hasattr(err, 'msg') else err}") from err
    validate(cfg)
    return cfg


def load_config(name_or_path: str | Path, overrides: list[str] | None = None) -> DictConfig:
    """Loads a preset name (``"gridpath_ddqn"``) or a YAML path, applies overrides, validates."""
    path = _resolve_path(name_or_path)
    try:
        raw = OmegaConf.load(path)
    except OmegaConfBaseException as err:
        raise ConfigError(f"{path}: {err}") from err
    return from_dict(raw, overrides)


def _check(ok: bool, key: str, value: Any, rule: str) -> None:
    if not ok:
        raise ConfigError(f"{key}: {rule}, got {value!r}")


def validate(cfg: DictConfig) -> None:
    """Range checks that a schema's types cannot express; raises ConfigError naming the key."""
    c = cfg
    _check(c.env.id in known_env_ids(), "env.id", c.env.id, f"must be one of {list(known_env_ids())}")
    if c.env.get("residual") is not None:
        from mrt_train.residual import BASES

        _check(c.env.residual in BASES, "env.residual", c.env.residual, f"must be one of {sorted(BASES)} or null")
        _check(c.env.id in BASES[c.env.residual][1], "env.id", c.env.id,
               f"has no {c.env.residual} residual: env.residual={c.env.residual} drives {list(BASES[c.env.residual][1])}")
        _check((c.env.kwargs or {}).get("obs_mode") == "extended", "env.kwargs.obs_mode",
               (c.env.kwargs or {}).get("obs_mode"), "must be extended with env.residual (the controller reads it)")
        _check(c.experiment.algorithm in ("ddpg", "sac", "ppo", "ippo", "mappo"), "experiment.algorithm",
               c.experiment.algorithm, "must be ddpg, sac, ppo, ippo or mappo with env.residual (a continuous action)")
        scale = c.env.residual_scale
        _check(isinstance(scale, (int, float)) and not isinstance(scale, bool) and 0 < scale <= 2,
               "env.residual_scale", scale, "must be a number in (0, 2]")
        smoothing = c.env.residual_smoothing
        _check(isinstance(smoothing, (int, float)) and not isinstance(smoothing, bool) and 0 < smoothing <= 1,
               "env.residual_smoothing", smoothing, "must be a number in (0, 1] (1: no filter)")
    else:
        _check(c.env.residual_smoothing == 1.0, "env.residual_smoothing", c.env.residual_smoothing,
               "filters a residual's correction: it needs env.residual (or leave it at 1.0)")
    # numpy's legacy seeding takes [0, 2**32); the eval / worker envs add up to 20_000 + 1000 * collectors
    _check(0 <= c.experiment.seed < 2**31, "experiment.seed", c.experiment.seed, "must be in [0, 2**31)")
    _check(c.experiment.torch_threads >= 0, "experiment.torch_threads", c.experiment.torch_threads, "must be >= 0")
    _check(c.env.num_envs >= 1, "env.num_envs", c.env.num_envs, "must be >= 1")
    _check(c.collector.frames_per_batch >= 1, "collector.frames_per_batch", c.collector.frames_per_batch, "must be >= 1")
    _check(c.collector.total_frames == -1 or c.collector.total_frames > 0, "collector.total_frames",
           c.collector.total_frames, "must be -1 or > 0")
    _check(c.collector.total_episodes == -1 or c.collector.total_episodes > 0, "collector.total_episodes",
           c.collector.total_episodes, "must be -1 or > 0")
    _check(c.collector.total_frames > 0 or c.collector.total_episodes > 0, "collector.total_frames",
           c.collector.total_frames, "set total_frames or total_episodes, or training never ends")
    _check(c.collector.learning_starts >= 0, "collector.learning_starts", c.collector.learning_starts, "must be >= 0")
    _check(c.buffer.capacity >= 1, "buffer.capacity", c.buffer.capacity, "must be >= 1")
    _check(c.buffer.batch_size >= 1, "buffer.batch_size", c.buffer.batch_size, "must be >= 1")
    _check(not c.buffer.mirror or (c.experiment.algorithm == "dqn" and "GridPath" in c.env.id), "buffer.mirror",
           c.buffer.mirror, f"reflects GridPath transitions for the dqn trainer; this run is {c.experiment.algorithm} "
           f"on {c.env.id}: set buffer.mirror=false")
    for key in ("lr", "actor_lr", "critic_lr"):
        v = c.optim[key]
        _check(v is None or v > 0, f"optim.{key}", v, "must be > 0")
    _check(c.optim.updates_per_batch >= 1, "optim.updates_per_batch", c.optim.updates_per_batch, "must be >= 1")
    _check(c.optim.lr_schedule in LR_SCHEDULES, "optim.lr_schedule", c.optim.lr_schedule,
           f"must be one of {list(LR_SCHEDULES)}")
    _check(0 <= c.optim.lr_end_factor <= 1, "optim.lr_end_factor", c.optim.lr_end_factor, "must be in [0, 1]")
    _check(c.optim.actor_burn_in_updates >= 0, "optim.actor_burn_in_updates", c.optim.actor_burn_in_updates, "must be >= 0")
    _check(c.optim.actor_burn_in_updates == 0 or c.experiment.algorithm == "ddpg", "optim.actor_burn_in_updates",
           c.optim.actor_burn_in_updates, "is a DDPG setting (0 for other algorithms)")
    _check(c.exploration.greedy_envs == 0 or c.experiment.algorithm == "dqn", "exploration.greedy_envs",
           c.exploration.greedy_envs, "is a DQN setting (0 for other algorithms)")
    _check(0 < c.loss.gamma <= 1, "loss.gamma", c.loss.gamma, "must be in (0, 1]")
    alg = c.experiment.algorithm
    if alg == "dqn":
        _check(c.loss.loss_function in ("l1", "l2", "smooth_l1"), "loss.loss_function", c.loss.loss_function,
               "must be l1, l2 or smooth_l1")
        _check(not c.loss.double_dqn or c.loss.delay_value, "loss.double_dqn", c.loss.double_dqn,
               "needs loss.delay_value=true (a target network)")
        _check(not c.loss.delay_value or c.loss.target_update_period >= 1, "loss.target_update_period",
               c.loss.target_update_period, "must be >= 1 when loss.delay_value is true")
        e = c.exploration
        _check(0 <= e.eps_min <= e.eps_start <= 1, "exploration.eps_min", e.eps_min, "need 0 <= eps_min <= eps_start <= 1")
        _check(0 < e.eps_decay < 1, "exploration.eps_decay", e.eps_decay, "must be in (0, 1)")
        _check(0 <= e.greedy_envs < c.env.num_envs, "exploration.greedy_envs", e.greedy_envs,
               f"must be in [0, env.num_envs={c.env.num_envs}): some worlds must still explore")
    if alg in ("ppo", "ddpg", *MARL_ALGORITHMS):  # the CAPS terms (mrt_train.smoothness)
        for key in ("smooth_temporal", "smooth_spatial"):
            _check(c.loss[key] >= 0, f"loss.{key}", c.loss[key], "must be >= 0 (0: off)")
        _check(c.loss.smooth_sigma > 0, "loss.smooth_sigma", c.loss.smooth_sigma, "must be > 0")
    if alg in ("ppo", *MARL_ALGORITHMS):
        _check(0 <= c.loss.lmbda <= 1, "loss.lmbda", c.loss.lmbda, "must be in [0, 1]")
        _check(c.loss.clip_epsilon > 0, "loss.clip_epsilon", c.loss.clip_epsilon, "must be > 0")
        _check(c.loss.epochs >= 1, "loss.epochs", c.loss.epochs, "must be >= 1")
        _check(c.collector.frames_per_batch % c.buffer.batch_size == 0, "buffer.batch_size", c.buffer.batch_size,
               f"must divide collector.frames_per_batch={c.collector.frames_per_batch}")
        _check(c.collector.frames_per_batch % c.env.num_envs == 0, "collector.frames_per_batch",
               c.collector.frames_per_batch, f"must be a multiple of env.num_envs={c.env.num_envs}")
    if alg in MARL_ALGORITHMS:
        _check(c.loss.policy in ("beta", "tanh_normal"), "loss.policy", c.loss.policy, "must be beta or tanh_normal")
        _check(c.loss.critic_input in ("observations", "state"), "loss.critic_input", c.loss.critic_input,
               "must be observations or state")
        _check(c.env.id.startswith("mrt_envs/Formation"), "env.id", c.env.id,
               "multi-agent training (ippo, mappo) needs mrt_envs/Formation-v0")
    else:
        _check(not c.env.id.startswith("mrt_envs/Formation"), "experiment.algorithm", alg,
               "the formation env is multi-agent: train it with ippo or mappo (or train a PointFollow policy and "
               "apply it per robot, mrt_train.formation.PerRobotPolicy)")
    if alg in ("ddpg", "sac"):
        _check(0 < c.loss.tau <= 1, "loss.tau", c.loss.tau, "must be in (0, 1]")
    if alg == "sac":
        _check(c.loss.version in (1, 2), "loss.version", c.loss.version, "must be 1 (thesis, with V) or 2")
    if alg == "ddpg":
        _check(c.exploration.noise in ("gaussian", "ou"), "exploration.noise", c.exploration.noise, "must be gaussian or ou")
    _check(0 <= c.demo.ratio <= 1, "demo.ratio", c.demo.ratio, "must be in [0, 1]")
    _check(c.demo.ratio == 0 or alg == "dqn", "demo.ratio", c.demo.ratio, "demonstrations need an off-policy discrete "
           "algorithm (dqn)")
    _check(c.demo.margin_states in ("demo", "all"), "demo.margin_states", c.demo.margin_states, "must be demo or all")
    _check(c.demo.margin >= 0, "demo.margin", c.demo.margin, "must be >= 0")
    _check(c.demo.margin_weight >= 0, "demo.margin_weight", c.demo.margin_weight, "must be >= 0")
    from mrt_train.networks import ENCODERS  # the encoders that exist are the valid names

    _check(c.network.encoder in ENCODERS, "network.encoder", c.network.encoder, f"must be one of {', '.join(ENCODERS)}")
    _check(0 <= c.network.frames <= 4, "network.frames", c.network.frames,
           "must be in [0, 4] (the GridPath observation's 4 frames; 0 uses all of them)")
    _check(c.network.ensemble >= 1, "network.ensemble", c.network.ensemble, "must be >= 1 (1: one net)")
    _check(c.network.ensemble == 1 or alg == "dqn", "network.ensemble", c.network.ensemble,
           "a Q-ensemble needs experiment.algorithm=dqn (its members' mean Q is the policy)")
    _check(c.network.ensemble == 1 or c.collector.backend != "ray", "network.ensemble", c.network.ensemble,
           "members run in local processes: use collector.backend=local or multiprocess")
    _check(c.network.ensemble == 1 or not c.checkpoint.resume, "network.ensemble", c.network.ensemble,
           "an ensemble run does not resume (checkpoint.resume): rerun it, or resume a member's folder alone")
    _check(c.network.preprocess in ("onehot", "scale"), "network.preprocess", c.network.preprocess, "must be onehot or scale")
    _check(c.logger.backend in ("", "csv", "tensorboard", "wandb"), "logger.backend", c.logger.backend,
           "must be '', csv, tensorboard or wandb")
    for backend, module in (("tensorboard", "tensorboard"), ("wandb", "wandb")):
        _check(c.logger.backend != backend or importlib.util.find_spec(module) is not None, "logger.backend",
               c.logger.backend, f"needs the {module} package (pip install -e '.[logging]')")
    _check(c.collector.backend != "ray" or importlib.util.find_spec("ray") is not None, "collector.backend",
           c.collector.backend, 'needs ray (pip install -e ".[cluster]")')
    _check(c.collector.backend in ("local", "multiprocess", "ray"), "collector.backend", c.collector.backend,
           "must be local, multiprocess or ray")
    _check(c.collector.num_collectors >= 1, "collector.num_collectors", c.collector.num_collectors, "must be >= 1")
    _check(c.checkpoint.keep_last >= 1, "checkpoint.keep_last", c.checkpoint.keep_last, "must be >= 1")
    _check(c.checkpoint.best_window >= 1, "checkpoint.best_window", c.checkpoint.best_window, "must be >= 1")
    _check(c.checkpoint.best_by in ("eval", "train_ma"), "checkpoint.best_by", c.checkpoint.best_by,
           "must be eval or train_ma")
    _check(math.isfinite(c.collector.max_seconds) and c.collector.max_seconds >= 0, "collector.max_seconds",
           c.collector.max_seconds, "must be >= 0 (0: no wall-clock budget)")
    _check(math.isfinite(c.collector.max_cpu_seconds) and c.collector.max_cpu_seconds >= 0, "collector.max_cpu_seconds",
           c.collector.max_cpu_seconds, "must be >= 0 (0: no CPU-time budget)")
    _check(math.isfinite(c.ray.connect_timeout_s) and c.ray.connect_timeout_s > 0, "ray.connect_timeout_s",
           c.ray.connect_timeout_s, "must be > 0 seconds")
    _check(c.checkpoint.interval_frames >= 0, "checkpoint.interval_frames", c.checkpoint.interval_frames, "must be >= 0")
    _check(not c.checkpoint.resume or bool(c.checkpoint.dir) or c.checkpoint.resume != "auto", "checkpoint.resume",
           c.checkpoint.resume, "'auto' needs checkpoint.dir")
    _check(c.eval.final_num_envs >= 1, "eval.final_num_envs", c.eval.final_num_envs, "must be >= 1")
    _check(c.eval.final_episodes >= 0, "eval.final_episodes", c.eval.final_episodes, "must be >= 0")
    _check(c.logger.eval_episodes >= 1, "logger.eval_episodes", c.logger.eval_episodes, "must be >= 1")


LR_SCHEDULES = ("constant", "linear", "cosine")


def lr_factor(schedule: str, progress: float, end_factor: float = 0.0) -> float:
    """The learning rate as a fraction of its configured value once ``progress`` (in [0, 1]) of the
    run's budget is spent: 1 throughout for ``constant``; ``linear`` and ``cosine`` (Loshchilov &
    Hutter, 2017, without restarts) fall from 1 at progress 0 to ``end_factor`` at progress 1.
    Written here because TorchRL has no schedule and torch's ``LRScheduler`` counts optimizer steps,
    while a budget may be frames, episodes or (CPU) seconds."""
    if schedule not in LR_SCHEDULES:
        raise ValueError(f"optim.lr_schedule must be one of {list(LR_SCHEDULES)}, got {schedule!r}")
    p = min(max(float(progress), 0.0), 1.0)
    if schedule == "constant":
        return 1.0
    shape = 1.0 - p if schedule == "linear" else 0.5 * (1.0 + math.cos(math.pi * p))
    return end_factor + (1.0 - end_factor) * shape


def eps_annealing_steps(eps_start: float, eps_min: float, eps_decay: float) -> int:
    """Steps for the thesis's multiplicative schedule eps_t = eps_start * decay**t to reach eps_min.

    TorchRL's ``EGreedyModule`` anneals linearly; it gets this many steps, so both schedules
    start and end at the same values and reach eps_min at the same step (table 3.4: 460,515).
    """
    if eps_min >= eps_start:
        return 1
    return max(1, math.ceil(math.log(eps_min / eps_start) / math.log(eps_decay)))
