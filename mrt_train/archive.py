"""Reading ``torchrl.checkpoint`` archives without running any code from them.

``torchrl.checkpoint.Checkpoint.load`` hands each component's payload to ``tensordict.load``, which
unpickles ``NonTensorData`` entries (``other.pickle``), and restores replay buffers through
``ReplayBuffer.load``, which unpickles ``prefetch.pkl``. An archive is a file a user downloads or
copies between machines, so loading must not trust it. TorchRL and tensordict have no loader that
refuses pickles, so this module reads the archive itself - only the layout that
``StateDictCheckpointAdapter`` writes (``payload_format="directory"``), which every component of an
mrt_train checkpoint uses:

    components/<index>-<name>/state.json                 the state dict's structure (JSON schema)
    components/<index>-<name>/state/meta.json            {"tensor_00000000": {dtype, shape, ...}, ...}
    components/<index>-<name>/state/tensor_<8 digits>.memmap    raw little-endian tensor bytes

Every entry is checked before its bytes become a tensor: a file outside this layout (a pickle, a
nested TensorDict, a ``state.pt``), a ``meta.json`` entry that is not a plain dense tensor of a
numeric dtype, a byte count that does not match the shape, a schema node of a kind other than
tensors, numbers, strings, lists, tuples and dicts: each is refused with :class:`ArchiveRefused`
naming the component and the entry. Nothing in the archive is ever passed to ``pickle``,
``torch.load`` or ``tensordict.load``; zip member paths are only looked up, never extracted.

:func:`check_against` then compares a decoded state dict with the one the live object has (key
names, shapes, dtypes) and refuses non-finite floating-point weights.
"""

from __future__ import annotations

import hashlib
import json
import re
import zipfile
from collections import OrderedDict
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

MANIFEST = "manifest.json"
ADAPTER = "torchrl.state_dict"  # the only payload adapter accepted
TD_TYPE = "<class 'tensordict._td.TensorDict'>"  # meta.json "_type" of a plain TensorDict
TENSOR_FILE = re.compile(r"state/(tensor_\d{8})\.memmap")
DTYPES = {f"torch.{name}": getattr(torch, name) for name in (
    "float16", "bfloat16", "float32", "float64", "uint8", "int8", "int16", "int32", "int64", "bool")}
NUMPY_DTYPES = {np.dtype(t).str for t in ("u1", "i1", "i2", "i4", "i8", "u2", "u4", "u8", "f2", "f4", "f8", "?")}
MAX_SCHEMA_DEPTH = 64
MAX_MEMBER_BYTES = 8 * 1024**3  # a single tensor above 8 GiB is not one this project writes


class ArchiveRefused(ValueError):
    """The archive holds something other than plain tensors and JSON where a component's state
    belongs; the message names the component and the entry."""


def read_manifest(zf: zipfile.ZipFile, path: str | Path) -> dict[str, Any]:
    try:
        manifest = json.loads(zf.read(MANIFEST))
    except KeyError as err:
        raise ArchiveRefused(f"{path}: no {MANIFEST} (not a torchrl checkpoint archive)") from err
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ArchiveRefused(f"{path}: {MANIFEST} is not valid JSON ({err})") from err
    if not isinstance(manifest, dict) or not isinstance(manifest.get("components"), dict):
        raise ArchiveRefused(f"{path}: {MANIFEST} has no component table")
    return manifest


def read_component(zf: zipfile.ZipFile, manifest: Mapping[str, Any], name: str, path: str | Path) -> Any:
    """The state dict of component ``name``, decoded from plain tensors and JSON only."""
    where = f"{path}: component {name!r}"
    record = manifest["components"].get(name)
    if not isinstance(record, Mapping):
        raise ArchiveRefused(f"{where} is missing from the archive")
    if record.get("adapter") != ADAPTER:
        raise ArchiveRefused(f"{where} is stored by adapter {record.get('adapter')!r}; only {ADAPTER!r} payloads "
                             "(plain tensors + JSON) are read")
    root = record.get("path")
    files = record.get("files")
    if not isinstance(root, str) or not re.fullmatch(r"components/\d{4}-[A-Za-z0-9._-]+", root) \
            or not isinstance(files, list):
        raise ArchiveRefused(f"{where} has an invalid path or file list in {MANIFEST}")
    members = {info.filename: info for info in zf.infolist() if info.filename.startswith(root + "/")}
    listed = {f"{root}/{f}" for f in files if isinstance(f, str)}
    if len(listed) != len(files) or listed != set(members):
        extra = sorted(set(members) ^ listed)
        raise ArchiveRefused(f"{where}: the archive's files and {MANIFEST}'s list differ ({extra[:3]})")
    tensor_files = {}
    for f in files:
        m = TENSOR_FILE.fullmatch(f)
        if m:
            tensor_files[m.group(1)] = members[f"{root}/{f}"]
        elif f not in ("state.json", "state/meta.json"):
            raise ArchiveRefused(f"{where}: entry {f!r} is not a plain tensor (only state.json, state/meta.json and "
                                 "state/tensor_<n>.memmap are read; pickles and nested TensorDicts are refused)")
    meta = _json_member(zf, f"{root}/state/meta.json", where)
    schema = _json_member(zf, f"{root}/state.json", where)
    if not isinstance(meta, dict) or meta.get("_type") != TD_TYPE or meta.get("shape") != []:
        raise ArchiveRefused(f"{where}: state/meta.json does not describe a flat TensorDict of tensors")
    tensors: dict[str, torch.Tensor] = {}
    for key, spec in meta.items():
        if key in ("_type", "shape", "device"):
            continue
        tensors[key] = _read_tensor(zf, tensor_files, key, spec, where)
    if set(tensor_files) - set(tensors):
        raise ArchiveRefused(f"{where}: tensor files {sorted(set(tensor_files) - set(tensors))[:3]} are not in "
                             "state/meta.json")
    used: set[str] = set()
    state = _decode(schema, tensors, used, where, 0)
    if used != set(tensors):
        raise ArchiveRefused(f"{where}: tensors {sorted(set(tensors) - used)[:3]} are not part of the state dict")
    return state


def _json_member(zf: zipfile.ZipFile, member: str, where: str) -> Any:
    try:
        return json.loads(zf.read(member))
    except KeyError as err:
        raise ArchiveRefused(f"{where}: {member} is missing") from err
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ArchiveRefused(f"{where}: {member} is not valid JSON ({err})") from err


def _read_tensor(zf: zipfile.ZipFile, files: dict[str, zipfile.ZipInfo], key: str, spec: Any,
                 where: str) -> torch.Tensor:
    if not re.fullmatch(r"tensor_\d{8}", key):
        kind = spec.get("_type", "a nested entry") if isinstance(spec, dict) else type(spec).__name__
        raise ArchiveRefused(f"{where}: entry {key!r} is not a plain tensor ({kind}); refused")
    if (not isinstance(spec, dict) or set(spec) != {"device", "shape", "dtype", "is_nested"}
            or spec["is_nested"] is not False or spec["dtype"] not in DTYPES or not isinstance(spec["shape"], list)
            or not all(isinstance(d, int) and not isinstance(d, bool) and d >= 0 for d in spec["shape"])):
        raise ArchiveRefused(f"{where}: entry {key!r} is not a plain dense tensor of a numeric dtype ({spec!r})")
    dtype = DTYPES[spec["dtype"]]
    numel = int(np.prod(spec["shape"], dtype=np.int64)) if spec["shape"] else 1
    nbytes = numel * torch.empty((), dtype=dtype).element_size()
    if key not in files:
        if numel == 0:  # tensordict writes no file for an empty tensor
            return torch.empty(spec["shape"], dtype=dtype)
        raise ArchiveRefused(f"{where}: entry {key!r} has no tensor file")
    info = files[key]
    if info.file_size != nbytes or nbytes > MAX_MEMBER_BYTES:
        raise ArchiveRefused(f"{where}: entry {key!r} holds {info.file_size} bytes, its shape {spec['shape']} of "
                             f"{spec['dtype']} needs {nbytes}")
    raw = bytearray(zf.read(info))
    if nbytes == 0:
        return torch.empty(spec["shape"], dtype=dtype)
    return torch.frombuffer(raw, dtype=dtype).reshape(spec["shape"])


def _decode(node: Any, tensors: Mapping[str, torch.Tensor], used: set[str], where: str, depth: int) -> Any:
    """The inverse of torchrl's state-dict schema, for the JSON-safe kinds only."""
    if depth > MAX_SCHEMA_DEPTH:
        raise ArchiveRefused(f"{where}: state.json nests deeper than {MAX_SCHEMA_DEPTH}")
    if not isinstance(node, dict) or not isinstance(node.get("kind"), str):
        raise ArchiveRefused(f"{where}: state.json has a malformed node {str(node)[:80]!r}")
    kind = node["kind"]
    if kind == "tensor":
        key = node.get("key")
        if key not in tensors:
            raise ArchiveRefused(f"{where}: state.json names tensor {key!r}, which state/meta.json lacks")
        used.add(key)
        return tensors[key]
    if kind == "numpy":
        key, dtype = node.get("key"), node.get("dtype")
        if key not in tensors or dtype not in NUMPY_DTYPES:
            raise ArchiveRefused(f"{where}: numpy entry {key!r} of dtype {dtype!r} refused (numeric dtypes only)")
        used.add(key)
        return tensors[key].numpy().astype(np.dtype(dtype), copy=True)
    if kind == "value":
        value = node.get("value")
        if value is not None and not isinstance(value, (bool, int, float, str)):
            raise ArchiveRefused(f"{where}: state.json value {str(value)[:80]!r} is not a JSON scalar")
        return value
    if kind in ("dict", "ordered_dict"):
        out: dict[Any, Any] = OrderedDict() if kind == "ordered_dict" else {}
        for item in _items(node, where):
            if not isinstance(item, list) or len(item) != 2:
                raise ArchiveRefused(f"{where}: state.json has a malformed mapping item")
            key = _decode(item[0], tensors, used, where, depth + 1)
            if not isinstance(key, (str, int, float, bool, type(None), tuple)):
                raise ArchiveRefused(f"{where}: state.json mapping key of type {type(key).__name__} refused")
            out[key] = _decode(item[1], tensors, used, where, depth + 1)
        if node.get("metadata") is not None:  # nn.Module state dicts carry _metadata (versions)
            out._metadata = _decode(node["metadata"], tensors, used, where, depth + 1)  # type: ignore[attr-defined]
        return out
    if kind in ("list", "tuple"):
        items = [_decode(item, tensors, used, where, depth + 1) for item in _items(node, where)]
        return items if kind == "list" else tuple(items)
    if kind == "torch_size":
        items = _items(node, where)
        if not all(isinstance(d, int) and not isinstance(d, bool) for d in items):
            raise ArchiveRefused(f"{where}: state.json torch_size {items!r} refused")
        return torch.Size(items)
    if kind == "torch_device":
        value = node.get("value")
        if not isinstance(value, str) or not re.fullmatch(r"(cpu|cuda|mps|xpu|meta)(:\d+)?", value):
            raise ArchiveRefused(f"{where}: state.json device {str(value)[:40]!r} refused")
        return torch.device(value)
    if kind == "torch_dtype":
        value = node.get("value")
        if f"torch.{value}" not in DTYPES:
            raise ArchiveRefused(f"{where}: state.json dtype {str(value)[:40]!r} refused (numeric dtypes only)")
        return DTYPES[f"torch.{value}"]
    raise ArchiveRefused(f"{where}: state.json node kind {kind!r} refused (tensors, numbers, strings, lists, tuples, "
                         "dicts, devices and dtypes only)")


def _items(node: dict, where: str) -> list:
    items = node.get("items")
    if not isinstance(items, list):
        raise ArchiveRefused(f"{where}: state.json node {node.get('kind')!r} has no item list")
    return items


def _leaves(value: Any, prefix: str = "") -> dict[str, Any]:
    """``{"a.b": leaf}`` of a nested state dict (tensors and scalars), for comparisons."""
    if isinstance(value, Mapping):
        out: dict[str, Any] = {}
        for k, v in value.items():
            out.update(_leaves(v, f"{prefix}{k}."))
        return out
    if isinstance(value, (list, tuple)):
        out = {}
        for i, v in enumerate(value):
            out.update(_leaves(v, f"{prefix}{i}."))
        return out
    return {prefix[:-1]: value}


def check_finite(state: Any, where: str) -> None:
    """Refuses NaN or inf in any floating-point tensor of ``state``, naming the first such entry."""
    for key, leaf in _leaves(state).items():
        if isinstance(leaf, torch.Tensor) and leaf.is_floating_point() and not bool(torch.isfinite(leaf).all()):
            bad = int((~torch.isfinite(leaf)).sum())
            raise ArchiveRefused(f"{where}: entry {key!r} holds {bad} NaN or inf value(s); the weights are "
                                 "unusable (the run diverged, or the file was altered)")


def check_against(state: Mapping[str, Any], expected: Mapping[str, Any], where: str) -> None:
    """Refuses a module state dict whose keys, shapes or dtypes differ from ``expected`` (the live
    module's ``state_dict()``), naming the first differing entry."""
    missing = [k for k in expected if k not in state]
    extra = [k for k in state if k not in expected]
    if missing or extra:
        raise ArchiveRefused(f"{where}: entries differ from this network's: missing {missing[:3]}, unexpected "
                             f"{extra[:3]}")
    for key, want in expected.items():
        got = state[key]
        if isinstance(want, torch.Tensor):
            if not isinstance(got, torch.Tensor) or got.shape != want.shape or got.dtype != want.dtype:
                desc = (f"{tuple(got.shape)} {got.dtype}" if isinstance(got, torch.Tensor) else type(got).__name__)
                raise ArchiveRefused(f"{where}: entry {key!r} is {desc}, this network has "
                                     f"{tuple(want.shape)} {want.dtype}")


def file_sha256(path: str | Path) -> str:
    """The SHA-256 of a file's bytes, read in 1 MiB blocks (a checkpoint, a bundle)."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()
