"""Pluggable policies per mission role: ``--planner``, ``--path-follower``, ``--point-follower``.

The one place that turns a policy spec into the object the ``MissionSequencer`` calls, for
every role: ``mrt demo`` (the simulated mission, ``mrt_deploy.demo``), ``mrt-deploy sim`` and
``mrt-deploy run`` (the hardware loop) all go through :func:`make_policy` / :meth:`Policies.from_specs`.
A spec is a classical controller from ``mrt_envs``, ``checkpoint:PATH``, or ``bundled`` /
``bundled:NAME``, a policy shipped in ``mrt_deploy/bundled/`` (loaded exactly like a
checkpoint, after its SHA-256 is compared with its provenance's; ``bundled`` picks the role's
bundle with the disturbance on or off, ``mrt_deploy.bundled.bundle_for``)::

    | role           | classical              | what the MissionSequencer calls                    |
    |----------------|------------------------|----------------------------------------------------|
    | planner        | astar (AStarPlanner)   | .plan(free [R, C] bool, start, goal) -> cells      |
    | path_follower  | purepursuit            | obs [n, 7] "extended" -> (v mm/s, w rad/s) [n, 2]  |
    | point_follower | kanayama               | obs [1, n, 7] "extended" -> [1, n, 2]              |

Two checkpoint formats are read, told apart by the file itself:

1. **mrt_train checkpoints** (``*.torchrl``: a torchrl.checkpoint ZIP archive with a
   ``manifest.json``; ``best.torchrl`` or any ``checkpoint-<frames>.torchrl``). The manifest holds
   the resolved run config and the run signature; :func:`load_trainer_checkpoint` rebuilds the
   deterministic policy from that config (``mrt_train.evaluate.build_policy`` on the run's own
   ``make_env`` env, so the observation scale ``env.obs_scale`` and the action scaling are the
   training env's transforms), compares the signature, and reads the ``policy`` tensors only
   (``mrt_train.archive``: plain tensors + JSON, anything else refused; no unpickling, no code
   from the file; NaN / inf weights refused). Which env a checkpoint may serve::

    | role           | trained on                 | mission obs -> policy obs                      |
    |----------------|----------------------------|------------------------------------------------|
    | planner        | mrt_envs/GridPath-v0       | (a rollout on the mission grid, see below)     |
    | path_follower  | mrt_envs/PathFollow-v0     | "extended" [n, 7] as is; "basic": columns 0, 1 |
    | point_follower | mrt_envs/PointFollow-v0    | per robot, [1, n, 7] -> [n, D] -> [1, n, 2]    |
    |                | mrt_envs/Formation-v0      | the formation, [1, n, 7] -> [1, n, D]; the     |
    |                | (ippo / mappo)             | trained n robots; no ``neighbours``            |

   ("basic" = distance [mm] and heading error [rad], the first two columns of "extended" in both
   cores.) Anything else fails with :class:`PolicyLoadError` naming the mismatch: a checkpoint of
   another env (a GridPath policy given as a follower, a PathFollow policy as the planner, a
   stand-in env), an observation the mission cannot build (a shape or obs_mode other than these,
   a formation policy with neighbour positions, one trained for another number of robots than
   the vision config's: ``Policies.check_robots``), a signature mismatch, a corrupted archive.

   **Learned planner.** A GridPath (DQN / DDQN / PPO) checkpoint as ``--planner`` becomes a
   :class:`LearnedGridPlanner`: for each ``plan(free, start, goal)`` it loads the mission grid into
   a one-world ``mrt_envs.core.grid.GridPathCore`` (the env's own crop-and-stack observation and
   move rules) and rolls the policy from start to goal, greedily (argmax Q, a PPO policy's mode),
   or, with ``LearnedGridPlanner(decoding="loop_free")`` and a Q-policy, loop-free
   (``mrt_train.decoding.LoopFreeQ``: the best move among those to the least-visited cells of the
   rollout). Greedy is the default: a loop-free rollout of a weak policy reaches the goal by long
   walks that greedy would have failed on (and A* would have planned), and the mission would drive
   them. The visited cells,
   with the detours the robot later crossed again cut out, are the path. It fails when the
   policy has not reached the goal after ``R x C`` moves or, played greedily, repeats a state
   (the last 4 cells, which fix the observation, so a deterministic feed-forward policy would
   loop for ever; the loop-free decoder's visit counts never repeat); then it raises
   :class:`PlanningError` (before anything moves: the sequencer plans before it drives), or,
   with ``--planner-fallback astar``, plans that query with A* and records an event
   (``planner.events``; the ``MissionSequencer`` moves each into its own events, which the run log and
   ``mrt demo``'s metrics.json hold).

2. **A plain MLP state dict** (``policy.pt``, read with ``torch.load(weights_only=True)``) with a
   JSON metadata file beside it (``policy.pt`` -> ``policy.json``), for followers trained
   elsewhere::

    {"format": "mrt-policy", "version": 1, "role": "path_follower",
     "loader": "mlp_state_dict", "obs_mode": "extended", "obs_dim": 7, "act_dim": 2,
     "hidden": [256, 256], "activation": "relu", "squash": "tanh",
     "action_scale": [200.0, 2.0], "state_dict_key": "policy", "key_prefix": ""}

   ``loader`` picks a function from ``CHECKPOINT_LOADERS`` (add one with
   ``@register_loader("name")``).

Deploying a trained checkpoint::

    mrt-deploy sim --planner checkpoint:runs/checkpoints/gridpath_fast/best.torchrl \
        --planner-fallback astar \
        --path-follower checkpoint:runs/checkpoints/pathfollow_fast/best.torchrl \
        --point-follower checkpoint:runs/checkpoints/pointfollow_fast/best.torchrl
    mrt-deploy sim --planner bundled --planner-fallback astar --path-follower bundled   # the shipped ones
    mrt demo --seed 0 --out out/demo --planner checkpoint:runs/checkpoints/gridpath_best/best.torchrl

The follower's actions are in the training env's units (v mm/s, w rad/s); the sequencer clips
them to the deployed robot's bounds (``RobotConfig``).

One module, on purpose: it owns one rule, spec -> policy object, and the loaders, observation checks
and the learned planner are the cases of that one dispatch, sharing its role tables and errors.
"""

from __future__ import annotations

import json
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict
from torch import nn

from mrt_deploy import bundled as bundles
from mrt_envs.mission.sequencer import mission_kanayama, mission_pure_pursuit
from mrt_envs.dynamics import RobotConfig
from mrt_envs.mission import AStarPlanner, Planner

ROLES = ("planner", "path_follower", "point_follower")
METADATA_FORMAT = "mrt-policy"
# The observation the MissionSequencer builds for each follower role ("extended" mode), and
# the action it expects back: (v mm/s, w rad/s).
ROLE_OBS_MODE = {"path_follower": "extended", "point_follower": "extended"}
ROLE_OBS_DIM = {"path_follower": 7, "point_follower": 7}
ROLE_ACT_DIM = {"path_follower": 2, "point_follower": 2}
# mrt_train checkpoints: the env each role's policy must have been trained on, and which columns
# of the mission's "extended" observation make each trained obs_mode (both cores put distance
# and heading error first).
FORMATION_ENV = "mrt_envs/Formation-v0"
ROLE_ENVS = {"planner": ("mrt_envs/GridPath-v0",), "path_follower": ("mrt_envs/PathFollow-v0",),
             "point_follower": ("mrt_envs/PointFollow-v0", FORMATION_ENV)}
ENV_DEFAULT_OBS_MODE = {"mrt_envs/PathFollow-v0": "basic", "mrt_envs/PointFollow-v0": "basic", FORMATION_ENV: "basic"}
OBS_COLUMNS = {"basic": (0, 1), "extended": (0, 1, 2, 3, 4, 5, 6)}
PLANNER_FALLBACKS = ("none", "astar")

CLASSICAL: dict[str, dict[str, Callable[[RobotConfig], Any]]] = {
    "planner": {"astar": lambda robot: AStarPlanner()},
    "path_follower": {"purepursuit": lambda robot: mission_pure_pursuit(robot)},
    "point_follower": {"kanayama": lambda robot: mission_kanayama(robot)},
}


CLASSICAL_SPECS = {role: next(iter(names)) for role, names in CLASSICAL.items()}  # the default of each role


class PolicyLoadError(ValueError):
    """A policy spec or checkpoint that cannot be used for its role (the message names the file)."""


class PlanningError(RuntimeError):
    """The learned planner did not reach the goal (and no fallback was asked for)."""


Loader = Callable[[Path, dict, str, RobotConfig], Any]
CHECKPOINT_LOADERS: dict[str, Loader] = {}


def register_loader(name: str) -> Callable[[Loader], Loader]:
    """Decorator: ``loader(path, metadata, role, robot) -> policy`` under ``metadata["loader"]``."""

    def add(fn: Loader) -> Loader:
        CHECKPOINT_LOADERS[name] = fn
        return fn

    return add


def metadata_path(path: Path) -> Path:
    return path.with_suffix(".json")


def is_torchrl_archive(path: Path) -> bool:
    """A ``.torchrl`` file, or any ZIP archive with a torchrl.checkpoint ``manifest.json``."""
    if path.suffix == ".torchrl":
        return True
    try:
        with zipfile.ZipFile(path) as archive:
            return "manifest.json" in archive.namelist()
    except (OSError, zipfile.BadZipFile):
        return False


def load_checkpoint(role: str, path: str | Path, robot: RobotConfig,
                    planner_fallback: str = "none") -> Any:
    """The policy for ``role`` stored at ``path``: an mrt_train ``.torchrl`` checkpoint, or a state
    dict with its metadata JSON; PolicyLoadError if it cannot serve the role."""
    path = Path(path)
    if not path.is_file():
        what = "is a folder, not a checkpoint file" if path.is_dir() else "does not exist"
        raise PolicyLoadError(f"--{role.replace('_', '-')} checkpoint {path} {what}")
    if is_torchrl_archive(path):
        return load_trainer_checkpoint(role, path, planner_fallback=planner_fallback)
    meta_file = metadata_path(path)
    if not meta_file.is_file():
        hint = _describe_torch_file(path)
        raise PolicyLoadError(
            f"checkpoint {path} is neither an mrt_train checkpoint (a .torchrl archive: "
            "runs/checkpoints/<preset>/best.torchrl) nor a state dict with a metadata file "
            f"{meta_file}; a bare state dict (a torch.save of module weights) does not say "
            "which network it belongs to. Write the metadata JSON described in "
            f"mrt_deploy/policies.py beside it. {hint}")
    try:
        meta = json.loads(meta_file.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise PolicyLoadError(f"policy metadata {meta_file} is not valid JSON ({err})") from err
    if not isinstance(meta, dict) or meta.get("format") != METADATA_FORMAT:
        raise PolicyLoadError(f"{meta_file} is not policy metadata (expected \"format\": "
                              f"\"{METADATA_FORMAT}\")")
    if meta.get("role") != role:
        raise PolicyLoadError(f"checkpoint {path} is a {meta.get('role')!r} policy (per "
                              f"{meta_file}) but was given as the {role}")
    name = meta.get("loader")
    if name not in CHECKPOINT_LOADERS:
        raise PolicyLoadError(f"{meta_file}: loader {name!r} is unknown; known loaders: "
                              f"{sorted(CHECKPOINT_LOADERS)} (a learned planner comes as an "
                              "mrt_train GridPath .torchrl checkpoint)")
    return CHECKPOINT_LOADERS[name](path, meta, role, robot)


def _describe_torch_file(path: Path) -> str:
    try:
        obj = torch.load(path, weights_only=True, map_location="cpu")
    except Exception as err:  # noqa: BLE001 - any failure is reported, nothing is run
        return f"It cannot be read with torch.load(weights_only=True) either: {err}"
    if isinstance(obj, dict):
        keys = sorted(str(k) for k in obj)[:8]
        return f"It holds a dict with keys {keys}."
    return f"It holds a {type(obj).__name__}."


def _state_dict(path: Path, meta: dict) -> dict[str, torch.Tensor]:
    try:
        obj = torch.load(path, weights_only=True, map_location="cpu")
    except Exception as err:  # noqa: BLE001
        raise PolicyLoadError(f"cannot load checkpoint {path} with torch.load(weights_only="
                              f"True): {err}") from err
    key = meta.get("state_dict_key")
    if key:
        if not isinstance(obj, dict) or key not in obj:
            raise PolicyLoadError(f"checkpoint {path} has no entry {key!r} (state_dict_key in "
                                  f"{metadata_path(path)})")
        obj = obj[key]
    if not isinstance(obj, dict) or not all(isinstance(v, torch.Tensor) for v in obj.values()):
        raise PolicyLoadError(f"checkpoint {path}: expected a state dict of tensors")
    prefix = meta.get("key_prefix") or ""
    return {k[len(prefix):]: v for k, v in obj.items() if k.startswith(prefix)}


_ACTIVATIONS = {"relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU, "silu": nn.SiLU}


@dataclass
class MlpPolicy:
    """obs [..., obs_dim] -> action [..., 2] (v mm/s, w rad/s): MLP, optional tanh, scale."""

    net: nn.Module
    squash: bool
    scale: torch.Tensor

    @torch.no_grad()
    def __call__(self, obs: torch.Tensor) -> torch.Tensor:
        out = self.net(obs.float())
        if self.squash:
            out = torch.tanh(out)
        return out * self.scale


@register_loader("mlp_state_dict")
def load_mlp_state_dict(path: Path, meta: dict, role: str, robot: RobotConfig) -> MlpPolicy:
    """A plain MLP (Linear layers, indices 0, 2, 4, ... of an nn.Sequential) for a follower role."""
    meta_file = metadata_path(path)
    if role not in ROLE_OBS_DIM:
        raise PolicyLoadError(f"{meta_file}: the mlp_state_dict loader serves the followers, "
                              f"not the {role}")
    obs_mode = meta.get("obs_mode", "extended")
    if obs_mode != ROLE_OBS_MODE[role]:
        raise PolicyLoadError(f"{meta_file}: obs_mode {obs_mode!r}, but the mission feeds the "
                              f"{role} the {ROLE_OBS_MODE[role]!r} observation")
    obs_dim, act_dim = meta.get("obs_dim"), meta.get("act_dim")
    if obs_dim != ROLE_OBS_DIM[role] or act_dim != ROLE_ACT_DIM[role]:
        raise PolicyLoadError(f"{meta_file}: obs_dim={obs_dim}, act_dim={act_dim}; the {role} "
                              f"needs obs_dim={ROLE_OBS_DIM[role]}, act_dim={ROLE_ACT_DIM[role]}")
    act = _ACTIVATIONS.get(meta.get("activation", "relu"))
    if act is None:
        raise PolicyLoadError(f"{meta_file}: activation must be one of {sorted(_ACTIVATIONS)}")
    sizes = [obs_dim, *[int(h) for h in meta.get("hidden", [])], act_dim]
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2:
            layers.append(act())
    net = nn.Sequential(*layers)
    state = _state_dict(path, meta)
    try:
        net.load_state_dict(state, strict=True)
    except RuntimeError as err:
        want = {k: tuple(v.shape) for k, v in net.state_dict().items()}
        got = {k: tuple(v.shape) for k, v in state.items()}
        raise PolicyLoadError(f"checkpoint {path} does not match the network described in "
                              f"{meta_file}: expected {want}, found {got}") from err
    net.eval()
    scale = meta.get("action_scale", [robot.v_max_mm_s, robot.w_max_rad_s])
    if len(scale) != act_dim:
        raise PolicyLoadError(f"{meta_file}: action_scale needs {act_dim} numbers")
    squash = meta.get("squash", "tanh")
    if squash not in ("tanh", "none"):
        raise PolicyLoadError(f"{meta_file}: squash must be 'tanh' or 'none', got {squash!r}")
    return MlpPolicy(net, squash == "tanh", torch.tensor(scale, dtype=torch.float32))


# ----------------------------------------------------------------------------- mrt_train checkpoints


class TrainedPolicy:
    """An mrt_train policy module with its training env's transforms, deterministic.

    ``__call__(obs [B, *obs_shape])`` -> action [B, *action_shape] in the env's own units: the
    observation goes through the env's ``ObservationNorm`` (``env.obs_scale``), the policy runs
    under ``ExplorationType.DETERMINISTIC`` (argmax Q, the Beta / Gaussian mean, the tanh of the
    actor), and the action back through ``ResidualAction``'s (``env.residual``) and
    ``ActionScaling``'s inverses (continuous actions), exactly as the training env's ``step`` does.

    A residual trained with ``env.residual_smoothing`` < 1 filters its correction, and the env
    appends the filter's state to the observation; this wrapper does the same with its own state
    (the correction of its previous call, zeros after ``reset()`` or when the batch's shape
    changes), so ``obs`` is the env's observation without those entries, as the mission builds it.
    """

    def __init__(self, policy: Any, env: Any, path: Path, meta: dict) -> None:
        from torchrl.envs import ActionScaling, ObservationNorm

        from mrt_train.residual import CORRECTION_KEY, ResidualAction

        self.policy, self.env, self.path = policy, env, path
        self.meta = meta
        self.env_id = meta["signature"]["env_id"]
        self.obs_shape = tuple(meta["signature"]["observation_shape"])
        # multi-agent (Formation-v0): the robots' observations and actions live under "agents"
        self.agents = self.env_id == FORMATION_ENV
        transforms = list(env.transform) if hasattr(env, "transform") else []
        self.obs_transforms = [t for t in transforms if isinstance(t, ObservationNorm)]
        # the inverses in reverse order, as the env's Compose: a residual is added in the
        # normalised box before ActionScaling maps it to (v, w) (mrt_train.residual)
        self.action_transforms = [t for t in transforms if isinstance(t, (ActionScaling, ResidualAction))][::-1]
        # a filtered residual's state: the correction it applied last (mrt_train.residual)
        self.filter = next((t for t in transforms if isinstance(t, ResidualAction) and t.filtered), None)
        self._correction: torch.Tensor | None = None
        self._correction_key = CORRECTION_KEY  # where the filter's inverse leaves its new state

    def reset(self) -> None:
        """A new episode: a filtered residual's correction starts from zero again."""
        self._correction = None

    @torch.no_grad()
    def __call__(self, obs: torch.Tensor) -> torch.Tensor:
        from torchrl.envs.utils import ExplorationType, set_exploration_type

        if self.agents:
            agents = TensorDict({"observation": obs}, batch_size=obs.shape[:2])
            td = TensorDict({"agents": agents}, batch_size=obs.shape[:1])
        else:
            td = TensorDict({"observation": obs}, batch_size=obs.shape[:1])
        for t in self.obs_transforms:
            td = t(td)
        if self.filter is not None:  # the env appends the filter's state after ObservationNorm
            key = self.filter.observation_key
            x = td.get(key)
            last = self._correction
            if last is None or last.shape != (*x.shape[:-1], 2):
                last = x.new_zeros(*x.shape[:-1], 2)
            td.set(key, torch.cat((x, last.to(x.dtype)), dim=-1))
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            td = self.policy(td)
        for t in self.action_transforms:
            td = t.inv(td)
        if self.filter is not None:
            self._correction = td.get(self._correction_key).detach().clone()
        return td.get(("agents", "action") if self.agents else "action")


def load_trainer_checkpoint(role: str, path: str | Path, planner_fallback: str = "none") -> Any:
    """An mrt_train ``.torchrl`` checkpoint -> the object the sequencer calls for ``role``
    (see the module docstring); PolicyLoadError naming the mismatch if it cannot serve it."""
    from mrt_train.checkpointing import (CheckpointCorrupt, CheckpointMismatch, load_components, read_metadata,
                                         run_signature)
    from mrt_train.common import make_env
    from mrt_train.evaluate import build_policy, checkpoint_config

    path = Path(path)
    flag = f"--{role.replace('_', '-')}"
    try:
        meta = read_metadata(path)
    except CheckpointCorrupt as err:
        raise PolicyLoadError(f"{flag} checkpoint {path} is corrupted or not a torchrl checkpoint: {err}") from err
    if not isinstance(meta.get("config"), dict) or not isinstance(meta.get("signature"), dict):
        raise PolicyLoadError(f"{flag} checkpoint {path} has no run config or signature in its manifest "
                              "(not written by mrt_train?)")
    env_id = str(meta["signature"].get("env_id"))
    if env_id not in ROLE_ENVS[role]:
        serves = [r for r, ids in ROLE_ENVS.items() if env_id in ids]
        what = f"a {serves[0].replace('_', ' ')} checkpoint" if serves else "no mission role"
        raise PolicyLoadError(f"{flag} checkpoint {path} was trained on {env_id} ({what}); the "
                              f"{role.replace('_', ' ')} needs a {' or '.join(ROLE_ENVS[role])} checkpoint")
    try:
        cfg = checkpoint_config(path, meta)
    except CheckpointMismatch as err:
        raise PolicyLoadError(f"{flag} checkpoint {err}") from err
    obs_mode = _check_observation(role, path, cfg, meta["signature"])
    if env_id == FORMATION_ENV:
        from mrt_train.formation import make_formation_env as env_factory
    else:
        env_factory = make_env
    try:  # the config came from the file: an env or network it cannot build is the file's fault
        env = env_factory(cfg.env, int(cfg.experiment.seed), num_envs=1)
        policy = build_policy(cfg, env)
    except (ValueError, TypeError, KeyError) as err:
        raise PolicyLoadError(f"{flag} checkpoint {path}: its run config does not build an env and policy "
                              f"({type(err).__name__}: {err})") from err
    try:
        load_components(path, {"policy": policy}, run_signature(cfg, env))
    except (CheckpointMismatch, CheckpointCorrupt) as err:
        raise PolicyLoadError(f"{flag} checkpoint {path} cannot be loaded: {err}") from err
    policy.eval()
    trained = TrainedPolicy(policy, env, path, meta)
    if role == "planner":
        fallback = AStarPlanner() if planner_fallback == "astar" else None
        crop = tuple((cfg.env.kwargs or {}).get("crop", (43, 75)))
        return LearnedGridPlanner(trained, obs_mode=obs_mode, fallback=fallback, crop=crop)
    last_command = bool((cfg.env.kwargs or {}).get("last_command", False))
    preview = int((cfg.env.kwargs or {}).get("preview_steps") or 0)
    return TrainedFollower(trained, role, OBS_COLUMNS[obs_mode], last_command=last_command, preview_steps=preview)


def _check_observation(role: str, path: Path, cfg: Any, signature: dict) -> str:
    """The trained obs_mode, if the mission can build that observation for ``role``."""
    kwargs = dict(cfg.env.kwargs or {})
    shape = list(signature.get("observation_shape") or [])
    flag = f"--{role.replace('_', '-')}"
    if role == "planner":
        mode = str(kwargs.get("obs_mode", "compact"))
        if mode not in ("compact", "thesis"):
            raise PolicyLoadError(f"{flag} checkpoint {path}: GridPath obs_mode {mode!r} is unknown")
        return mode
    env_id = str(signature.get("env_id"))
    mode = str(kwargs.get("obs_mode", ENV_DEFAULT_OBS_MODE[env_id]))
    if mode not in OBS_COLUMNS:
        raise PolicyLoadError(f"{flag} checkpoint {path}: trained on obs_mode {mode!r}; the mission builds the "
                              f"{sorted(OBS_COLUMNS)} observations only")
    robots: list[int] = []
    if env_id == FORMATION_ENV:  # [n robots, D] per world
        if kwargs.get("neighbours"):
            raise PolicyLoadError(f"{flag} checkpoint {path}: trained with neighbours=True (the other robots' "
                                  "positions in the observation); the mission's formation observation has no "
                                  "neighbour positions, so this policy cannot be deployed")
        robots, shape = shape[:1], shape[1:]
    preview = int(kwargs.get("preview_steps") or 0)  # the mission's core previews as many steps
    if preview and role != "point_follower":
        raise PolicyLoadError(f"{flag} checkpoint {path}: trained with preview_steps={preview}, which only the "
                              "point follower's (formation) observation has")
    extra = 2 if kwargs.get("last_command") else 0  # the follower appends its own last command
    width = len(OBS_COLUMNS[mode]) + 2 * preview + extra
    # a filtered residual's state, appended after the observation scale by TrainedPolicy
    filtered = 2 if cfg.env.get("residual") and float(cfg.env.get("residual_smoothing", 1.0)) < 1 else 0
    if shape != [width + filtered]:
        raise PolicyLoadError(f"{flag} checkpoint {path}: observation shape {robots + shape} does not match "
                              f"obs_mode {mode!r} ({len(OBS_COLUMNS[mode])} values"
                              f"{f' + {preview} preview points' if preview else ''}"
                              f"{' + the last command' if extra else ''}"
                              f"{' + the filtered correction' if filtered else ''}), which the mission builds")
    if list(signature.get("action_shape") or []) != [*robots, 2]:
        raise PolicyLoadError(f"{flag} checkpoint {path}: action shape {signature.get('action_shape')}; the "
                              f"{role.replace('_', ' ')} must output (v, w) per robot")
    scale = cfg.env.get("obs_scale")
    if scale and len(scale) not in (1, width):
        raise PolicyLoadError(f"{flag} checkpoint {path}: env.obs_scale has {len(scale)} entries for a "
                              f"{width}-value observation")
    return mode


class TrainedFollower:
    """A PathFollow / PointFollow / Formation checkpoint as the sequencer's path or point follower.

    Takes the mission's "extended" observation [..., 7] (``[n, 7]`` for the path follower,
    ``[1, n, 7]`` for the point follower), keeps the trained obs_mode's columns, runs every robot
    through the single-robot policy as one batch (a Formation-v0 policy: the formation of n
    robots as one world, so n must be the number it was trained with), and returns
    (v mm/s, w rad/s) [..., 2].

    ``last_command``: the policy was trained with the env's ``last_command`` observation (the
    (v, w) sent on the previous step: the command in flight under an actuation delay). The
    mission's observation has no such entries, so the follower appends its own previous output,
    zeros after ``reset()`` (which the sequencer calls when the formation phase starts). That is
    the command this follower returned, not what a safety layer downstream may have sent instead.

    ``preview_steps``: the policy was trained with the env's ``preview_steps`` observation (where
    each reference will be after each of the next k steps). The mission builds it when the
    follower asks: its formation core is made with the follower's ``preview_steps``, and the
    observation is then [..., 7 + 2 k], the preview after the extended columns.
    """

    def __init__(self, trained: TrainedPolicy, role: str, columns: tuple[int, ...],
                 last_command: bool = False, preview_steps: int = 0) -> None:
        self.trained, self.role = trained, role
        self.preview_steps = preview_steps
        width = len(OBS_COLUMNS["extended"])
        self.columns = torch.tensor((*columns, *range(width, width + 2 * preview_steps)), dtype=torch.long)
        # robots per formation a Formation-v0 policy was trained for (None: any number)
        self.num_robots: int | None = int(trained.obs_shape[0]) if trained.agents else None
        self.last_command = last_command
        self._last: torch.Tensor | None = None  # the previous output; None: zeros

    def reset(self) -> None:
        """A new episode: no command in flight (the robots stand), no filtered correction."""
        self._last = None
        self.trained.reset()

    def _run(self, x: torch.Tensor, lead: tuple[int, ...]) -> torch.Tensor:
        """The policy on x [..., columns] (+ the last command) -> (v, w) [*lead, 2]."""
        if self.last_command:
            last = self._last  # the previous output, in x's layout [..., 2]
            if last is None or last.shape != (*x.shape[:-1], 2):  # a new episode, or other robots
                last = x.new_zeros(*x.shape[:-1], 2)
            x = torch.cat((x, last), dim=-1)
        out = self.trained(x).float()
        if self.last_command:
            self._last = out.detach().reshape(*x.shape[:-1], 2).clone()
        return out.reshape(*lead, 2)

    def __call__(self, obs: torch.Tensor) -> torch.Tensor:
        obs = torch.as_tensor(obs, dtype=torch.float32)
        width = len(OBS_COLUMNS["extended"]) + 2 * self.preview_steps
        if obs.shape[-1] != width:
            preview = f" with preview_steps={self.preview_steps}" if self.preview_steps else ""
            raise ValueError(f"{self.role}: expected the mission's extended observation{preview} [..., {width}], "
                             f"got {tuple(obs.shape)}")
        lead = obs.shape[:-1]
        if self.trained.agents:
            n = self.trained.obs_shape[0]
            if obs.ndim != 3 or obs.shape[1] != n:
                raise ValueError(f"{self.role}: {self.trained.path} is a formation policy of {n} robots; the "
                                 f"observation {tuple(obs.shape)} is not [1, {n}, {width}]")
            return self._run(obs.index_select(2, self.columns), lead)
        return self._run(obs.reshape(-1, obs.shape[-1]).index_select(1, self.columns), lead)


class LearnedGridPlanner:
    """A GridPath checkpoint as the mission's ``Planner`` (see the module docstring).

    Args:
        trained: the loaded policy.
        obs_mode: the GridPath observation it was trained on ("compact" | "thesis").
        crop: the robot-centred crop (rows, cols) it was trained on (env kwarg ``crop``).
        fallback: the planner for the queries the policy fails (None: raise PlanningError).
        max_moves: rollout limit (None: rows x cols of the queried grid).
        decoding: one of ``mrt_train.decoding.DECODINGS`` ("greedy", "loop_free", and the two on
            the reflection-averaged Q, "mirrored" and "mirrored_loop_free"; a policy without Q-values
            plays greedily whatever this says).

    ``events`` collects one message per fallback (the ``MissionSequencer`` moves them into its events);
    ``queries`` and ``fallbacks`` count the queries and those planned by the fallback (never
    drained); ``last_rollout`` says how the last query went ({"moves", "reached", "why"}).
    """

    def __init__(self, trained: TrainedPolicy, obs_mode: str = "compact", fallback: Planner | None = None,
                 max_moves: int | None = None, crop: tuple[int, int] = (43, 75), decoding: str = "greedy") -> None:
        self.trained, self.obs_mode, self.fallback, self.max_moves = trained, obs_mode, fallback, max_moves
        self.crop = crop
        self._decoded: dict[tuple[int, int], TrainedPolicy] = {}
        self.set_decoding(decoding)
        self.name = trained.path.name
        self.events: list[str] = []
        self.queries = self.fallbacks = 0
        self.last_rollout: dict[str, Any] = {}
        self._cores: dict[tuple[int, int], Any] = {}

    def set_decoding(self, decoding: str) -> str:
        """Decode the policy ``decoding`` (one of ``mrt_train.decoding.DECODINGS``) from now on; returns the decoding
        in use (a policy without Q-values plays greedily whatever is asked)."""
        from mrt_train.decoding import DECODINGS, q_value_module

        if decoding not in DECODINGS:
            raise PolicyLoadError(f"--planner-decoding {decoding!r}: use one of {', '.join(DECODINGS)}")
        try:
            q_value_module(self.trained.policy)
        except ValueError:
            decoding = "greedy"  # no Q-values to decode (a PPO planner): its mode
        self.decoding = decoding
        return decoding

    def plan(self, free: np.ndarray, start: tuple[int, int], goal: tuple[int, int]) -> list[tuple[int, int]] | None:
        free = np.asarray(free, dtype=bool)
        start, goal = (int(start[0]), int(start[1])), (int(goal[0]), int(goal[1]))
        self.queries += 1
        if not (_inside(free, start) and _inside(free, goal) and free[start] and free[goal]):
            return None
        if start == goal:
            return [start]
        core = self._core(free.shape)
        if not _load_grid(core, free, start, goal):
            return None  # unreachable: the same answer as A*
        path, why = self._rollout(core, self._policy(core, free.shape), start, int(self.max_moves or free.size))
        if path is not None:
            return path
        msg = (f"learned planner {self.name}: no path from {start} to {goal}: {why}")
        if self.fallback is None:
            raise PlanningError(f"{msg}; train it longer, or pass --planner-fallback astar to plan such "
                                "queries with A*")
        self.fallbacks += 1
        self.events.append(f"{msg}; planned with A* instead")
        return self.fallback.plan(free, start, goal)

    def _core(self, shape: tuple[int, int]) -> Any:
        from mrt_envs.envs.factories import grid_core

        if shape not in self._cores:
            self._cores[shape] = grid_core(1, rows=int(shape[0]), cols=int(shape[1]), num_obstacles=0,
                                           min_start_goal_cells=1.0, obs_mode=self.obs_mode, crop=self.crop)
        return self._cores[shape]

    def _policy(self, core: Any, shape: tuple[int, int]) -> TrainedPolicy:
        """The policy the rollouts on ``core`` play: the trained one, or it decoded loop-free on that core."""
        from mrt_train.decoding import decode_on_core

        if self.decoding == "greedy":
            return self.trained
        if shape not in self._decoded:
            t = self.trained
            self._decoded[shape] = TrainedPolicy(decode_on_core(t.policy, core, self.decoding), t.env, t.path, t.meta)
        return self._decoded[shape]

    def _rollout(self, core: Any, policy: TrainedPolicy, start: tuple[int, int],
                 limit: int) -> tuple[list | None, str]:
        from mrt_envs.core.grid import FRAMES, NUM_ACTIONS

        cells = [start] * FRAMES  # the observation stacks the crops of the last FRAMES cells
        seen = {tuple(cells)}  # the windows of a greedy rollout (a decoded one remembers more: its limit ends it)
        for move in range(1, limit + 1):
            action = policy(core.observation())
            if action.ndim == 2 and action.shape[-1] == NUM_ACTIONS:  # one-hot
                action = action.argmax(-1)
            _, terminated, _ = core.step(action.reshape(1).long())
            cells.append(tuple(int(v) for v in core.pos[0]))
            if bool(terminated[0]):
                self.last_rollout = {"moves": move, "reached": True, "why": None}
                return _without_detours(cells[FRAMES - 1:]), ""
            state = tuple(cells[-FRAMES:])
            if not getattr(getattr(policy, "policy", None), "stateful", False) and state in seen:  # a fixed policy: a loop
                why = f"the policy loops (state repeated after {move} moves)"
                self.last_rollout = {"moves": move, "reached": False, "why": why}
                return None, why
            seen.add(state)
        why = f"goal not reached within {limit} moves"
        self.last_rollout = {"moves": limit, "reached": False, "why": why}
        return None, why


def _inside(free: np.ndarray, cell: tuple[int, int]) -> bool:
    return 0 <= cell[0] < free.shape[0] and 0 <= cell[1] < free.shape[1]


def _without_detours(cells: list[tuple[int, int]]) -> list[tuple[int, int]]:
    """Visited cells -> a path: bumps (staying put) dropped, and every loop the robot closed cut."""
    path: list[tuple[int, int]] = []
    where: dict[tuple[int, int], int] = {}
    for cell in cells:
        if cell in where:
            for dropped in path[where[cell] + 1:]:
                del where[dropped]
            del path[where[cell] + 1:]
        else:
            where[cell] = len(path)
            path.append(cell)
    return path


def _load_grid(core: Any, free: np.ndarray, start: tuple[int, int], goal: tuple[int, int]) -> bool:
    """Put the mission grid, start and goal into the one-world ``GridPathCore`` (False: unreachable)."""
    from mrt_envs.maps import MapBatch, cost_to_go

    free_t = torch.from_numpy(free.copy()).unsqueeze(0)
    start_t, goal_t = torch.tensor([start]), torch.tensor([goal])
    cost = cost_to_go(free_t, goal_t)
    if not bool(torch.isfinite(cost[0, start[0], start[1]])):
        return False
    core.load(torch.zeros(1, dtype=torch.long), MapBatch(
        free=free_t, obstacles=torch.zeros(1, core.cfg.num_obstacles, 4, dtype=torch.long),
        start=start_t, goal=goal_t, cost_to_go=cost))
    return True


def resolve_bundle(role: str, spec: str, disturbance: bool = False) -> str:
    """``bundled`` / ``bundled:NAME`` for ``role`` -> the bundle's name; PolicyLoadError if it does
    not serve the role or is not shipped."""
    flag = f"--{role.replace('_', '-')}"
    name = spec.partition(":")[2] or bundles.bundle_for(role, disturbance)
    if spec.startswith("bundled:") and not spec[len("bundled:"):]:
        raise PolicyLoadError(f"{flag} {spec!r}: name the bundle, e.g. bundled:{bundles.bundle_for(role)}")
    bundle = bundles.BUNDLES.get(name)
    if bundle is None or bundle.role != role:
        serves = [n for n, b in bundles.BUNDLES.items() if b.role == role]
        raise PolicyLoadError(f"{flag} {spec!r}: the {role.replace('_', ' ')} bundles are {serves}")
    if not bundles.is_bundled(name):
        shipped = [n for n in bundles.available() if bundles.BUNDLES[n].role == role]
        wanted = bundles.PREFERENCE[(role, bool(disturbance))] if spec == "bundled" else (name,)
        raise PolicyLoadError(
            f"{flag} {spec}: no {' or '.join(wanted)} policy is bundled (in {bundles.policy_path(name).parent}; "
            f"shipped for this role: {shipped or 'none'}); use a checkpoint:PATH, or bundle one with "
            f"python -m mrt_deploy.bundle --role {name} --checkpoint PATH")
    return name


def load_bundled(role: str, name: str, planner_fallback: str = "none", folder: Path | None = None) -> Any:
    """Bundle ``name`` for ``role`` (from ``folder``, default the package's): its SHA-256 against its
    provenance's, then the checkpoint loader; a planner plays the decoding its provenance names
    (``bundled_decoding``), so every caller (``mrt demo``, the benchmarks, the tests) plans as the
    mission does."""
    path = bundles.policy_path(name, folder)
    flag = f"--{role.replace('_', '-')}"
    try:
        prov = bundles.read_provenance(name, folder)
    except ValueError as err:
        raise PolicyLoadError(f"{flag} bundled:{name}: {err}") from err
    if prov.get("sha256") != bundles.sha256(path):
        raise PolicyLoadError(f"{flag} bundled:{name}: {path} is not the file its provenance "
                              f"{bundles.provenance_path(name, folder)} describes (SHA-256 differs); rebuild it with "
                              f"python -m mrt_deploy.bundle --role {name} --checkpoint PATH")
    policy = load_trainer_checkpoint(role, path, planner_fallback=planner_fallback)
    if role == "planner" and hasattr(policy, "set_decoding"):
        policy.set_decoding(str(prov.get("decoding") or "greedy"))
    return policy


def make_policy(role: str, spec: str, robot: RobotConfig | None = None,
                planner_fallback: str = "none", disturbance: bool = False) -> Any:
    """``spec`` (a classical name, ``checkpoint:PATH``, ``bundled`` or ``bundled:NAME``) -> the
    object the sequencer calls.

    ``planner_fallback`` ("none" | "astar") is what a learned planner does when its rollout
    fails: raise PlanningError, or plan that query with A* (logged as an event).
    ``disturbance``: ``bundled`` means the follower bundle trained with the disturbance on."""
    robot = robot or RobotConfig()
    if role not in ROLES:
        raise PolicyLoadError(f"unknown role {role!r}; roles: {ROLES}")
    if planner_fallback not in PLANNER_FALLBACKS:
        raise PolicyLoadError(f"--planner-fallback {planner_fallback!r}: use one of {PLANNER_FALLBACKS}")
    if spec.startswith("checkpoint:"):
        return load_checkpoint(role, spec[len("checkpoint:"):], robot, planner_fallback)
    if spec == "bundled" or spec.startswith("bundled:"):
        return load_bundled(role, resolve_bundle(role, spec, disturbance), planner_fallback)
    factory = CLASSICAL[role].get(spec)
    if factory is None:
        raise PolicyLoadError(f"--{role.replace('_', '-')} {spec!r}: use one of "
                              f"{sorted(CLASSICAL[role])}, bundled[:NAME] or checkpoint:PATH")
    return factory(robot)


def bundled_decoding(spec: str, folder: Path | None = None) -> str:
    """The decoding a planner bundle names in its provenance (``python -m mrt_deploy.bundle
    --decoding``), for ``spec`` ``bundled:NAME``; "greedy" for a bundle that names none and for a
    checkpoint."""
    if not spec.startswith("bundled:"):
        return "greedy"
    return str(bundles.read_provenance(spec[len("bundled:"):], folder).get("decoding") or "greedy")


def is_learned(spec: str) -> bool:
    """A checkpoint or bundled spec (not a classical controller)."""
    return spec.startswith("checkpoint:") or spec == "bundled" or spec.startswith("bundled:")


@dataclass
class Policies:
    """The three role policies of one run, plus their specs (logged)."""

    planner: Any
    path_follower: Any
    point_follower: Any
    specs: dict[str, str]

    def check_robots(self, n: int) -> None:
        """PolicyLoadError if a policy was trained for formations of another size than ``n`` robots."""
        for role in ("path_follower", "point_follower"):
            trained_n = getattr(getattr(self, role), "num_robots", None)
            if trained_n is not None and trained_n != n:
                raise PolicyLoadError(f"--{role.replace('_', '-')} {self.specs[role]}: a formation policy of "
                                      f"{trained_n} robots, but the vision config has {n}; deploy a PointFollow "
                                      "checkpoint (any number of robots) or one trained for this formation")

    @classmethod
    def from_specs(cls, planner: str = "astar", path_follower: str = "purepursuit",
                   point_follower: str = "kanayama", robot: RobotConfig | None = None,
                   planner_fallback: str = "none", disturbance: bool = False,
                   planner_decoding: str | None = None) -> Policies:
        """Every role's policy (``make_policy``); a ``bundled`` spec is recorded as the
        ``bundled:NAME`` it resolved to (``disturbance``: the followers trained with it).
        ``planner_decoding``: how a learned planner's Q-values become moves
        (``LearnedGridPlanner.set_decoding``: "greedy", the thesis's test, "loop_free", ...; None:
        the bundle's own, ``bundled_decoding``, else greedy); PolicyLoadError if one is given for a
        classical planner, which has none."""
        if planner_decoding is not None and not is_learned(planner):
            raise PolicyLoadError(f"--planner-decoding {planner_decoding}: only a learned planner has Q-values to "
                                  f"decode, --planner {planner} is classical; drop the option or pass a learned "
                                  "planner (bundled or checkpoint:PATH)")
        specs = {"planner": planner, "path_follower": path_follower,
                 "point_follower": point_follower}
        for role, spec in specs.items():
            if spec == "bundled":
                specs[role] = f"bundled:{resolve_bundle(role, spec, disturbance)}"
        made = {role: make_policy(role, spec, robot, planner_fallback, disturbance) for role, spec in specs.items()}
        if is_learned(planner):
            specs["planner_fallback"] = planner_fallback
            specs["planner_decoding"] = made["planner"].set_decoding(planner_decoding or bundled_decoding(specs["planner"]))
        return cls(specs=specs, **made)
