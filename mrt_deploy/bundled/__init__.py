"""The trained policies that ship with the package: one ``<name>.torchrl`` per bundle, with its
provenance ``<name>.json`` beside it.

    | bundle              | mission role   | trained on                       | disturbance |
    |---------------------|----------------|----------------------------------|-------------|
    | planner             | planner        | mrt_envs/GridPath-v0             | -           |
    | path_follower       | path_follower  | mrt_envs/PathFollow-v0           | off         |
    | path_follower_dist  | path_follower  | mrt_envs/PathFollow-v0           | on          |
    | point_follower      | point_follower | mrt_envs/PointFollow-v0          | off         |
    | point_follower_dist | point_follower | mrt_envs/PointFollow-v0          | on          |
    | formation           | point_follower | mrt_envs/Formation-v0 (ippo/mappo) | off       |

A ``.torchrl`` file here is an ordinary mrt_train checkpoint (policy only) and is loaded like any
``checkpoint:PATH``: ``mrt_deploy.policies.load_trainer_checkpoint`` (``mrt_train.archive``:
plain tensors and JSON, nothing unpickled, NaN / inf refused), after its SHA-256 has been
compared with the one its provenance recorded. The policy spec ``bundled`` picks a role's
bundle for the run's conditions (:func:`bundle_for`, ``PREFERENCE``), ``bundled:NAME`` a named one.

The provenance (written by ``python -m mrt_deploy.bundle``, which is the only way a file gets
here) holds: ``config`` (the run's resolved config), ``seed``, ``commit``, ``retrain`` (the
command that trains it again), ``evaluation`` (the held-out figures it was bundled on), ``check``
(a few seeded episodes that the tests replay), ``source`` (the checkpoint it was copied from) and
``sha256``. A bundle that is missing is simply not shipped: no placeholder is ever written.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

BUNDLE_DIR = Path(__file__).resolve().parent
PROVENANCE_FORMAT = "mrt-bundle"


@dataclass(frozen=True)
class Bundle:
    """What a bundle name stands for: the mission role it serves, its env, its disturbance."""

    role: str
    env_id: str
    disturbance: bool


BUNDLES: dict[str, Bundle] = {
    "planner": Bundle("planner", "mrt_envs/GridPath-v0", False),
    "path_follower": Bundle("path_follower", "mrt_envs/PathFollow-v0", False),
    "path_follower_dist": Bundle("path_follower", "mrt_envs/PathFollow-v0", True),
    "point_follower": Bundle("point_follower", "mrt_envs/PointFollow-v0", False),
    "point_follower_dist": Bundle("point_follower", "mrt_envs/PointFollow-v0", True),
    "formation": Bundle("point_follower", "mrt_envs/Formation-v0", False),
}


# What ``bundled`` means per (role, disturbance), in order of preference: phase 4 (the point
# follower's only phase) prefers the formation policy, trained for exactly that; a run with the
# disturbance takes the followers trained with it only.
PREFERENCE: dict[tuple[str, bool], tuple[str, ...]] = {
    ("planner", False): ("planner",),
    ("planner", True): ("planner",),
    ("path_follower", False): ("path_follower",),
    ("path_follower", True): ("path_follower_dist",),
    ("point_follower", False): ("formation", "point_follower"),
    ("point_follower", True): ("point_follower_dist",),
}


def bundle_for(role: str, disturbance: bool = False, folder: Path | None = None) -> str:
    """The bundle that ``bundled`` means for ``role`` (``disturbance``: a run with the real rig's
    disturbance): the first of ``PREFERENCE`` that ``folder`` ships, else the first one."""
    names = PREFERENCE[(role, bool(disturbance))]
    return next((n for n in names if is_bundled(n, folder)), names[0])


def policy_path(name: str, folder: Path | None = None) -> Path:
    """``<folder>/<name>.torchrl``; ``folder`` None: the package's ``BUNDLE_DIR``."""
    return (folder or BUNDLE_DIR) / f"{name}.torchrl"


def provenance_path(name: str, folder: Path | None = None) -> Path:
    return (folder or BUNDLE_DIR) / f"{name}.json"


def is_bundled(name: str, folder: Path | None = None) -> bool:
    """Both files of bundle ``name`` are there."""
    return policy_path(name, folder).is_file() and provenance_path(name, folder).is_file()


def available(folder: Path | None = None) -> list[str]:
    """The names in ``BUNDLES`` that are shipped, in table order."""
    return [name for name in BUNDLES if is_bundled(name, folder)]


def sha256(path: Path) -> str:
    from mrt_train.archive import file_sha256  # imported here: this module stays light to import

    return file_sha256(path)


def read_provenance(name: str, folder: Path | None = None) -> dict:
    """The provenance JSON of bundle ``name`` (ValueError if it is missing or not one)."""
    path = provenance_path(name, folder)
    try:
        prov = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"bundle {name!r}: cannot read its provenance {path} ({err})") from err
    if not isinstance(prov, dict) or prov.get("format") != PROVENANCE_FORMAT or prov.get("name") != name:
        raise ValueError(f"bundle {name!r}: {path} is not its provenance (expected \"format\": "
                         f"\"{PROVENANCE_FORMAT}\", \"name\": \"{name}\")")
    return prov
