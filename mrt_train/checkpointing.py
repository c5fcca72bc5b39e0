"""Checkpoints through ``torchrl.checkpoint``: save every N frames, resume, load safely.

A training checkpoint is one ZIP archive ``<checkpoint.dir>/checkpoint-<frames>.torchrl``
(``Checkpoint(format="archive")``, rotated by ``CheckpointRotation(keep_last=k)``) holding

* ``policy``, ``loss`` (every network of the loss, target networks included), ``optimizer``,
  ``target_updater`` (HardUpdate's step counter), ``exploration`` (epsilon / noise scale),
  ``expert_mixer`` (with A* demos: ``ExpertMixer``'s episode counter and running-episode mask),
  ``state`` (:class:`TrainState`: frames, updates, episode returns, best moving average, eval
  history), ``rng`` (python, numpy, torch), ``env`` / ``eval_env`` (the simulation state of the
  training and eval envs) and ``collector`` (the TensorDict the collector carries between
  batches; ``env`` and ``collector`` with ``collector.backend=local`` only), and optionally
  ``replay_buffer``. Which resumes are bit-exact, and what the others lose: :mod:`mrt_train.runner`;
* a JSON manifest whose metadata holds the run's signature (env id, observation and action
  shapes, algorithm, network), the resolved config and the latest evaluation figures.

The best model (moving average of the last ``checkpoint.best_window`` training episodes' reward,
the thesis's rule) is ``<checkpoint.dir>/best.torchrl`` beside them: policy only, same metadata.

Loading never unpickles and never runs code from the file: :mod:`mrt_train.archive` reads the ZIP
itself, accepts only plain tensors (``state/tensor_<n>.memmap`` of a numeric dtype, sizes checked)
and a JSON schema per component, and refuses anything else (a ``NonTensorData`` pickle, a nested
TensorDict, a ``torch.save`` payload) naming the entry, before any byte becomes an object. The
run signature is compared before any tensor is read, so a checkpoint of another env or network
fails with :class:`CheckpointMismatch` naming the field; a module's entries must then match the
live network's names, shapes and dtypes, and NaN / inf weights are refused. An unreadable file,
or one holding anything but tensors and JSON, fails with :class:`CheckpointCorrupt`. Saving goes
through ``torchrl.checkpoint`` with ``StateDictCheckpointAdapter`` for every component (the replay
buffer too: its default dump adapter writes a pickle), so what this module writes it can read.
"""

from __future__ import annotations

import os
import re
import shutil
import socket
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

import zipfile

import torch

from torchrl.checkpoint import Checkpoint, CheckpointRotation, GlobalRNGState, StateDictCheckpointAdapter
from torchrl.envs import EnvBase

from mrt_train.archive import ArchiveRefused, check_against, check_finite, read_component, read_manifest
from mrt_train.common import obs_shape
from mrt_train.config import MARL_ALGORITHMS
from mrt_train.networks import COMPACT_CHANNELS

BEST_NAME = "best.torchrl"
LOCK_NAME = ".run.lock"  # "<host> <pid>" of the run that writes the folder (RunCheckpointer.acquire)


class CheckpointCorrupt(RuntimeError):
    """The file is not a readable torchrl checkpoint."""


class CheckpointMismatch(ValueError):
    """The checkpoint was written for another env, action space or network; the message names the field."""


class CheckpointDirBusy(RuntimeError):
    """Another live run on this machine writes the same ``checkpoint.dir``."""


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)  # signal 0: no signal sent, only the existence check
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, another user's
        return True
    return True


def _lock_owner() -> str:
    """What this process writes into a run-folder lock (:data:`LOCK_NAME`)."""
    return f"{socket.gethostname()} {os.getpid()}"


def _lock_holder(text: str) -> tuple[str, int]:
    """(host, pid) of a lock's text; ("?", -1) for one that is not "<host> <pid>"."""
    held = text.split()
    return (held[0], int(held[1])) if len(held) == 2 and held[1].isdigit() else ("?", -1)


def _create_lock(lock: Path, content: str) -> bool:
    """Creates ``lock`` holding ``content`` unless it exists (then False). The lock appears with its
    content or not at all where the filesystem has hard links: written to a file of this process's
    own, then linked to the lock's name (link() fails if the name exists), so of runs starting at
    the same moment exactly one creates it; elsewhere an exclusive create, then the content."""
    staged = lock.with_name(f"{lock.name}.{os.getpid()}")
    staged.write_text(content)
    try:
        os.link(staged, lock)
        return True
    except FileExistsError:
        return False
    except OSError:  # no hard links here
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            return False
        with os.fdopen(fd, "w") as f:
            f.write(content)
        return True
    finally:
        staged.unlink(missing_ok=True)


@dataclass
class TrainState:
    """The counters of a training run (a ``state_dict`` / ``load_state_dict`` component)."""

    frames: int = 0
    updates: int = 0
    episode_returns: list[float] = field(default_factory=list)
    best_ma: float | None = None  # best moving average of the training episode returns
    best_frames: int = -1  # frames when it was reached
    eval_history: list[list[float]] = field(default_factory=list)  # [frames, mean deterministic return]
    counts: dict[str, int] = field(default_factory=dict)
    next_eval: int = 0
    next_ckpt: int = 0

    def state_dict(self) -> dict[str, Any]:
        return asdict(self)

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restores the known counters only; an unknown key or a value of the wrong type is an error."""
        names = {f.name for f in fields(self)}
        unknown = sorted(set(state) - names)
        if unknown:
            raise ValueError(f"unknown training-state fields {unknown[:3]}")
        for key in ("frames", "updates", "best_frames", "next_eval", "next_ckpt"):
            if key in state and (not isinstance(state[key], int) or isinstance(state[key], bool)):
                raise ValueError(f"training-state field {key!r} must be an integer, got {state[key]!r}")
        for key, value in state.items():
            setattr(self, key, value)
        self.best_ma = None if self.best_ma is None else float(self.best_ma)
        self.episode_returns = [float(v) for v in self.episode_returns]
        self.eval_history = [[float(x) for x in v] for v in self.eval_history]
        self.counts = {str(k): int(v) for k, v in self.counts.items()}


def network_name(cfg: DictConfig) -> str:
    """A string that changes whenever the parameter shapes of the algorithm's networks change."""
    n = cfg.network
    if cfg.experiment.algorithm in MARL_ALGORITHMS:
        return (f"{cfg.experiment.algorithm}:actor{list(n.actor_cells)}/critic{list(n.critic_cells)}/{cfg.loss.policy}/"
                f"{cfg.loss.critic_input}")
    if cfg.experiment.algorithm == "dqn" or cfg.env.id.endswith("GridPath-v0"):
        encoder = f"compact{list(COMPACT_CHANNELS)}" if n.encoder == "compact" else n.encoder
        dueling = "/dueling" if n.get("dueling") else ""  # absent before the option existed: same signature
        members = int(n.get("ensemble", 1))
        ensemble = f"/ensemble{members}" if members > 1 else ""
        return f"{cfg.experiment.algorithm}:{encoder}/{n.preprocess}/head{list(n.head_cells)}{dueling}{ensemble}"
    extra = "/v1" if cfg.experiment.algorithm == "sac" and cfg.loss.version == 1 else ""
    shared = "/shared" if cfg.experiment.algorithm == "ppo" and n.shared_critic else ""
    return f"{cfg.experiment.algorithm}:actor{list(n.actor_cells)}/critic{list(n.critic_cells)}{shared}{extra}"


def run_signature(cfg: DictConfig, env: EnvBase) -> dict[str, Any]:
    """What a checkpoint must match to be loaded into this run (multi-agent: the per-world
    ``("agents", ...)`` shapes, robots first)."""
    marl = cfg.experiment.algorithm in MARL_ALGORITHMS
    obs_key, action_key = (("agents", "observation"), ("agents", "action")) if marl else ("observation", "action")
    spec = env.full_action_spec_unbatched[action_key]
    n = getattr(getattr(spec, "space", None), "n", None)
    return {"env_id": str(cfg.env.id), "observation_shape": list(obs_shape(env, obs_key)),
            "action_shape": list(spec.shape), "action_n": int(n) if n is not None else None,
            "algorithm": str(cfg.experiment.algorithm), "network": network_name(cfg)}


def check_signature(path: str | Path, saved: dict[str, Any] | None, current: dict[str, Any]) -> None:
    if not saved:
        raise CheckpointMismatch(f"{path}: no run signature in the checkpoint metadata (not written by mrt_train?)")
    for key, value in current.items():
        if saved.get(key) != value:
            raise CheckpointMismatch(f"{path}: {key} mismatch: checkpoint has {saved.get(key)!r}, this run has "
                                     f"{value!r}")


def read_metadata(path: str | Path) -> dict[str, Any]:
    """The manifest metadata (signature, config, eval figures) without reading any tensor."""
    path = Path(path)
    if not path.is_file():
        what = "a folder, not a .torchrl archive" if path.is_dir() else "no such checkpoint"
        raise CheckpointCorrupt(f"{path}: {what}")
    try:
        with zipfile.ZipFile(path) as zf:
            manifest = read_manifest(zf, path)
    except ArchiveRefused as err:
        raise CheckpointCorrupt(str(err)) from err
    except (OSError, zipfile.BadZipFile, ValueError) as err:
        raise CheckpointCorrupt(f"{path}: not a readable torchrl checkpoint ({type(err).__name__}: {err})") from err
    meta = manifest.get("metadata") or {}
    if not isinstance(meta, dict):
        raise CheckpointCorrupt(f"{path}: the manifest metadata is not a JSON object")
    return dict(meta)


def read_states(path: str | Path, names: list[str]) -> dict[str, Any]:
    """The decoded state dicts of components ``names`` (plain tensors and JSON values only)."""
    path = Path(path)
    try:
        with zipfile.ZipFile(path) as zf:
            manifest = read_manifest(zf, path)
            return {name: read_component(zf, manifest, name, path) for name in names}
    except ArchiveRefused as err:
        raise CheckpointCorrupt(str(err)) from err
    except (OSError, zipfile.BadZipFile, ValueError, RuntimeError) as err:
        raise CheckpointCorrupt(f"{path}: cannot read {names} ({type(err).__name__}: {err})") from err


def load_components(path: str | Path, components: dict[str, Any], signature: dict[str, Any]) -> dict[str, Any]:
    """Checks the signature, reads and checks every component's state (see the module docstring),
    then restores ``components`` in place; returns the metadata. Nothing is restored unless every
    component passed the checks."""
    meta = read_metadata(path)
    check_signature(path, meta.get("signature"), signature)
    states = read_states(path, list(components))
    try:
        for name, component in components.items():
            where = f"{path}: component {name!r}"
            if isinstance(component, torch.nn.Module):
                check_against(states[name], component.state_dict(), where)
            if isinstance(component, (torch.nn.Module, torch.optim.Optimizer)):
                check_finite(states[name], where)
    except ArchiveRefused as err:
        raise CheckpointCorrupt(str(err)) from err
    for name, component in components.items():
        try:
            component.load_state_dict(states[name])
        except Exception as err:  # noqa: BLE001 - whatever the component's own check raises
            raise CheckpointCorrupt(f"{path}: cannot restore component {name!r} ({type(err).__name__}: {err})") from err
    return meta


def state_dict_checkpoint(**components: Any) -> Checkpoint:
    """A ``Checkpoint`` archive with every component stored as a state dict (tensors + JSON), the
    only layout :func:`load_components` reads."""
    ckpt = Checkpoint(format="archive")
    for name, component in components.items():
        ckpt.register(name, component, adapter=StateDictCheckpointAdapter())
    return ckpt


class RunCheckpointer:
    """Saves and restores one run's components under ``checkpoint.dir``."""

    def __init__(self, cfg: DictConfig, env: EnvBase, components: dict[str, Any], policy: Any,
                 replay_buffer: Any | None = None) -> None:
        self.cfg = cfg
        self.dir = Path(cfg.checkpoint.dir) if cfg.checkpoint.dir else None
        self.signature = run_signature(cfg, env)
        self.components = {k: v for k, v in components.items() if v is not None}
        self.components["rng"] = GlobalRNGState()
        if replay_buffer is not None and cfg.checkpoint.save_buffer:
            self.components["replay_buffer"] = replay_buffer
        self.policy = policy
        self.rotation = (CheckpointRotation(self.dir, keep_last=cfg.checkpoint.keep_last)
                         if self.dir is not None else None)

    def metadata(self, frames: int, eval_figures: dict[str, Any] | None) -> dict[str, Any]:
        return {"signature": self.signature, "frames": int(frames), "components": sorted(self.components),
                "config": OmegaConf.to_container(self.cfg, resolve=True), "eval": eval_figures or {}}

    # what torchrl.checkpoint writes beside a destination while saving (Checkpoint.save, its
    # _publish_path, CheckpointRotation's removals): ".<name>.<kind>-<uuid4 hex>"
    LEFTOVER = re.compile(r"\.(?P<name>.+)\.(?P<kind>stage|archive|backup|delete)-[0-9a-f]{32}")

    def remove_leftovers(self) -> list[str]:
        """Cleans what a save killed midway left in ``checkpoint.dir`` (torchrl.checkpoint's
        staging folders and temporary archives; nothing else is touched). A ``backup`` is the
        previous file at a destination that the kill left empty: it is put back. Returns one line
        per entry handled, for the log. Call it before this run saves (no save of its own is in
        flight then); two runs sharing one ``checkpoint.dir`` are refused by :meth:`acquire`."""
        if self.dir is None or not self.dir.is_dir():
            return []
        done = []
        for entry in sorted(self.dir.iterdir()):
            m = self.LEFTOVER.fullmatch(entry.name)
            if m is None:
                continue
            destination = self.dir / m["name"]
            if m["kind"] == "backup" and not destination.exists():
                os.replace(entry, destination)
                done.append(f"restored {destination.name} from the backup {entry.name} of an interrupted save")
                continue
            if entry.is_dir() and not entry.is_symlink():
                shutil.rmtree(entry)
            else:
                entry.unlink()
            done.append(f"removed {entry.name}, left by an interrupted save")
        return done

    def acquire(self) -> str | None:
        """Claims ``checkpoint.dir`` for this process with a lock file (:data:`LOCK_NAME`, holding
        "<host> <pid>"). Two runs writing one folder overwrite each other's ``best.torchrl`` and
        rotation (seen here: two ``mrt-train`` started within one second share Hydra's default run
        folder ``runs/<preset>/<time>_s<seed>``), so a folder claimed by a live process of this
        host, this one included, is refused with :class:`CheckpointDirBusy`. A lock left by a dead
        process (a kill, a crash) is taken over, and so is one from another host (its process
        cannot be checked from here; a cluster requeue with ``checkpoint.resume=auto`` lands
        there). Returns a line for the log when a lock was taken over, else None."""
        if self.dir is None:
            return None
        self.dir.mkdir(parents=True, exist_ok=True)
        lock, mine = self.dir / LOCK_NAME, _lock_owner()
        if _create_lock(lock, mine):
            return None
        held = lock.read_text()
        host, pid = _lock_holder(held)
        if host == socket.gethostname() and pid > 0 and _pid_alive(pid):
            raise self._busy(pid)
        staged = self.dir / f"{LOCK_NAME}.{os.getpid()}"
        staged.write_text(mine)
        os.replace(staged, lock)  # a dead run's lock: ours now, unless another run took it at once too
        now = lock.read_text()
        if now != mine:
            raise self._busy(_lock_holder(now)[1])
        return f"took over {lock} from a run that is gone ({held.strip() or 'empty lock'})"

    def _busy(self, pid: int) -> CheckpointDirBusy:
        return CheckpointDirBusy(
            f"checkpoint.dir {self.dir} is in use by the run of process {pid} on this machine; "
            "two runs in one folder overwrite each other's checkpoints. Give this run its own "
            "folder (hydra.run.dir=runs/<unique name>, or checkpoint.dir=<absolute path>), or "
            f"stop process {pid} first")

    def release(self) -> None:
        """Removes this process's lock (:meth:`acquire`); another process's is left alone."""
        if self.dir is None:
            return
        lock = self.dir / LOCK_NAME
        try:
            if lock.read_text() == _lock_owner():
                lock.unlink()
        except FileNotFoundError:
            pass

    def save(self, frames: int, eval_figures: dict[str, Any] | None = None) -> Path | None:
        if self.rotation is None:
            return None
        ckpt = state_dict_checkpoint(**self.components)
        return self.rotation.save(ckpt, step=int(frames), metadata=self.metadata(frames, eval_figures))

    def save_best(self, frames: int, eval_figures: dict[str, Any] | None = None) -> Path | None:
        if self.dir is None:
            return None
        self.dir.mkdir(parents=True, exist_ok=True)
        return state_dict_checkpoint(policy=self.policy).save(self.dir / BEST_NAME,
                                                                     metadata=self.metadata(frames, eval_figures))

    def resume_path(self) -> Path | None:
        """``checkpoint.resume``: "" -> None, "auto" -> the latest in ``checkpoint.dir`` (or None), else the path."""
        resume = self.cfg.checkpoint.resume
        if not resume:
            return None
        if resume == "auto":
            return self.rotation.latest() if self.rotation is not None else None
        return Path(resume)

    def load(self, path: str | Path, names: list[str] | None = None) -> dict[str, Any]:
        """Restores the components ``names`` (default: all) from ``path``; returns its metadata."""
        components = self.components if names is None else {name: self.components[name] for name in names}
        return load_components(path, components, self.signature)
