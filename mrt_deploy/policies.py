"""Pluggable policies per mission role: ``--planner``, ``--path-follower``, ``--point-follower``.

A spec is either a classical controller from ``mrt_envs`` or ``checkpoint:PATH``::

    | role           | classical              | what the MissionSequencer calls                    |
    |----------------|------------------------|----------------------------------------------------|
    | planner        | astar (AStarPlanner)   | .plan(free [R, C] bool, start, goal) -> cells      |
    | path_follower  | purepursuit            | obs [n, 7] "extended" -> (v mm/s, w rad/s) [n, 2]  |
    | point_follower | kanayama               | obs [1, n, 7] "extended" -> [1, n, 2]              |

Checkpoints are read with ``torch.load(path, weights_only=True)`` only (no pickle code runs).
A state dict alone does not say which network it belongs to, so a policy file needs a small
JSON metadata file beside it (``policy.pt`` -> ``policy.json``)::

    {"format": "mrt-policy", "version": 1, "role": "path_follower",
     "loader": "mlp_state_dict", "obs_mode": "extended", "obs_dim": 7, "act_dim": 2,
     "hidden": [256, 256], "activation": "relu", "squash": "tanh",
     "action_scale": [200.0, 2.0], "state_dict_key": "policy", "key_prefix": ""}

``loader`` picks a function from ``CHECKPOINT_LOADERS`` (add one with
``@register_loader("name")``). The trainers' (``mrt_train``) deployment format is not settled
yet: ``mrt_train.common.save_checkpoint`` stores bare state dicts of the training modules, and
a file without metadata is refused with a message that says so. No learned planner loader
exists yet (a GridPath policy needs a rollout wrapper around the env's observation).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

from mrt_envs.baselines import Kanayama, PurePursuit
from mrt_envs.dynamics import RobotConfig
from mrt_envs.mission import AStarPlanner

ROLES = ("planner", "path_follower", "point_follower")
METADATA_FORMAT = "mrt-policy"
# The observation the MissionSequencer builds for each follower role ("extended" mode), and
# the action it expects back: (v mm/s, w rad/s).
ROLE_OBS_MODE = {"path_follower": "extended", "point_follower": "extended"}
ROLE_OBS_DIM = {"path_follower": 7, "point_follower": 7}
ROLE_ACT_DIM = {"path_follower": 2, "point_follower": 2}

CLASSICAL: dict[str, dict[str, Callable[[RobotConfig], Any]]] = {
    "planner": {"astar": lambda robot: AStarPlanner()},
    "path_follower": {"purepursuit": lambda robot: PurePursuit(robot=robot)},
    "point_follower": {"kanayama": lambda robot: Kanayama(robot=robot)},
}


class PolicyLoadError(ValueError):
    """A policy spec or checkpoint that cannot be used for its role (the message names the file)."""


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


def load_checkpoint(role: str, path: str | Path, robot: RobotConfig) -> Any:
    """The policy for ``role`` stored at ``path`` (+ its metadata JSON); PolicyLoadError if not."""
    path = Path(path)
    if not path.is_file():
        raise PolicyLoadError(f"--{role.replace('_', '-')} checkpoint {path} does not exist")
    meta_file = metadata_path(path)
    if not meta_file.is_file():
        hint = _describe_torch_file(path)
        raise PolicyLoadError(
            f"checkpoint {path} has no metadata file {meta_file}. The deployment format of "
            "trained policies is not settled yet (mrt_train saves bare state dicts), so the "
            "network cannot be rebuilt from the weights alone; write the metadata JSON "
            f"described in mrt_deploy/policies.py beside it. {hint}")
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
                              f"{sorted(CHECKPOINT_LOADERS)} (none exists yet for the planner)")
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


def make_policy(role: str, spec: str, robot: RobotConfig | None = None) -> Any:
    """``spec`` (a classical name or ``checkpoint:PATH``) -> the object the sequencer calls."""
    robot = robot or RobotConfig()
    if role not in ROLES:
        raise PolicyLoadError(f"unknown role {role!r}; roles: {ROLES}")
    if spec.startswith("checkpoint:"):
        return load_checkpoint(role, spec[len("checkpoint:"):], robot)
    factory = CLASSICAL[role].get(spec)
    if factory is None:
        raise PolicyLoadError(f"--{role.replace('_', '-')} {spec!r}: use one of "
                              f"{sorted(CLASSICAL[role])} or checkpoint:PATH")
    return factory(robot)


@dataclass
class Policies:
    """The three role policies of one run, plus their specs (logged)."""

    planner: Any
    path_follower: Any
    point_follower: Any
    specs: dict[str, str]

    @classmethod
    def from_specs(cls, planner: str = "astar", path_follower: str = "purepursuit",
                   point_follower: str = "kanayama", robot: RobotConfig | None = None) -> Policies:
        specs = {"planner": planner, "path_follower": path_follower,
                 "point_follower": point_follower}
        made = {role: make_policy(role, spec, robot) for role, spec in specs.items()}
        return cls(specs=specs, **made)
