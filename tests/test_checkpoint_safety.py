"""Checkpoints are files from elsewhere: loading one never runs code from it, its metadata never
steers an import, unusable weights are refused, and the CLIs end with exit 2 and one line.

Each attack is built by rewriting a real archive that the trainer wrote (tiny runs), so the test
breaks if the loader ever goes back to ``torchrl.checkpoint``'s own ``load`` (``tensordict.load``
unpickles ``NonTensorData``; ``ReplayBuffer.load`` unpickles ``prefetch.pkl``)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import warnings
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import tensordict
import torch
from tensordict import NonTensorData, TensorDict

from mrt_deploy.policies import PolicyLoadError, make_policy
from mrt_train.archive import ArchiveRefused, read_component, read_manifest
from mrt_train.checkpointing import BEST_NAME, CheckpointCorrupt, CheckpointMismatch, RunCheckpointer, TrainState
from mrt_train.common import make_env, setup
from mrt_train.config import from_dict, load_config
from mrt_train.evaluate import main as eval_main
from mrt_train.train import train

QUICK = ["logger.backend=''", "logger.eval_episodes=1", "logger.eval_num_envs=1", "eval.final_episodes=0",
         "logger.progress_bar=false", "env.num_envs=2"]


class _Marker:
    """Unpickling this touches a file: the proof that a loader ran code from the archive."""

    def __init__(self, path: str) -> None:
        self.path = path

    def __reduce__(self):
        return (Path.touch, (Path(self.path),))


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """A GridPath planner (best.torchrl) and a toy DDQN checkpoint with optimiser and buffer."""
    root = tmp_path_factory.mktemp("safety")
    train(load_config("gridpath_fast", QUICK + ["collector.total_frames=128", "checkpoint.interval_frames=0",
                                                f"checkpoint.dir={root / 'planner'}"]))
    train(load_config("standin/toygrid_ddqn_astar", QUICK + [
        "collector.total_frames=320", "checkpoint.interval_frames=320", "checkpoint.save_buffer=true",
        f"checkpoint.dir={root / 'toy'}"]))
    return {"planner": root / "planner" / BEST_NAME,
            "toy": sorted((root / "toy").glob("checkpoint-*.torchrl"))[-1]}


def _rewrite(src: Path, dst: Path, edit: Callable[[dict[str, bytes], dict], None]) -> Path:
    """Copies the archive ``src`` to ``dst`` after ``edit(members, manifest)`` changed it in place
    (the manifest's file inventories are rebuilt from the members, as torchrl writes them)."""
    with zipfile.ZipFile(src) as zf:
        members = {n: zf.read(n) for n in zf.namelist() if n != "manifest.json"}
        manifest = json.loads(zf.read("manifest.json"))
    edit(members, manifest)
    for record in manifest["components"].values():
        root = record["path"] + "/"
        record["files"] = sorted(n[len(root):] for n in members if n.startswith(root))
    with zipfile.ZipFile(dst, "w") as zf:
        for name, data in members.items():
            zf.writestr(name, data)
        zf.writestr("manifest.json", json.dumps(manifest))
    return dst


def _component_root(manifest: dict, name: str) -> str:
    return manifest["components"][name]["path"]


def _tensors(members: dict[str, bytes], root: str) -> dict[str, torch.Tensor]:
    meta = json.loads(members[f"{root}/state/meta.json"])
    return {k: torch.frombuffer(bytearray(members[f"{root}/state/{k}.memmap"]),
                                dtype=getattr(torch, v["dtype"].removeprefix("torch."))).reshape(v["shape"]).clone()
            for k, v in meta.items() if k.startswith("tensor_")}


def _with_pickled_entry(component: str, marker: Path) -> Callable[[dict[str, bytes], dict], None]:
    """Re-saves ``component``'s TensorDict payload with a NonTensorData entry, as tensordict does
    (``state/evil/other.pickle``): a valid archive whose load would unpickle ``_Marker``."""
    def edit(members: dict[str, bytes], manifest: dict) -> None:
        root = _component_root(manifest, component)
        td = TensorDict(_tensors(members, root), [])
        td["evil"] = NonTensorData(_Marker(str(marker)))
        with tempfile.TemporaryDirectory() as tmp:
            tensordict.save(td, Path(tmp) / "state")
            for name in [n for n in members if n.startswith(f"{root}/state/")]:
                del members[name]
            for f in (Path(tmp) / "state").rglob("*"):
                if f.is_file():
                    members[f"{root}/{f.relative_to(tmp).as_posix()}"] = f.read_bytes()
        assert any(n.endswith("other.pickle") for n in members)
    return edit


def _restore_toy(path: Path) -> dict:
    """Every component of a resume (optimiser, buffer, counters, ...), as the trainer builds them."""
    from mrt_train.algorithms.dqn import make_dqn
    from mrt_train.common import make_replay_buffer

    cfg = from_dict(json.loads(zipfile.ZipFile(path).read("manifest.json"))["metadata"]["config"])
    setup(cfg)
    env = make_env(cfg.env, 0)
    parts = make_dqn(cfg, env)
    comps = {"policy": parts.policy, "loss": parts.loss, "optimizer": parts.optimizer,
             "target_updater": parts.target_updater, "state": TrainState(), "exploration0": parts.extras["egreedy"]}
    if "expert_mixer" in parts.extras:
        comps["expert_mixer"] = parts.extras["expert_mixer"]
    rb = make_replay_buffer(cfg.buffer.capacity, cfg.buffer.batch_size)
    return RunCheckpointer(cfg, env, comps, parts.policy, rb).load(path)


def test_a_pickled_entry_in_the_policy_never_runs(runs, tmp_path, capsys):
    marker = tmp_path / "ran"
    evil = _rewrite(runs["planner"], tmp_path / "evil.torchrl", _with_pickled_entry("policy", marker))
    assert eval_main([str(evil), "--episodes", "1"]) == 2
    err = capsys.readouterr().err
    assert "'policy'" in err and "evil" in err and "not a plain tensor" in err and err.count("\n") == 1
    with pytest.raises(PolicyLoadError, match="evil"):
        make_policy("planner", f"checkpoint:{evil}")
    assert not marker.exists()
    with pytest.raises(PolicyLoadError, match="is a folder"):
        make_policy("planner", f"checkpoint:{tmp_path}")


@pytest.mark.parametrize("component", ["optimizer", "state", "replay_buffer", "rng"])
def test_a_pickled_entry_in_a_resume_component_never_runs(runs, tmp_path, component):
    marker = tmp_path / "ran"
    evil = _rewrite(runs["toy"], tmp_path / "evil.torchrl", _with_pickled_entry(component, marker))
    with pytest.raises(CheckpointCorrupt, match=f"component '{component}'.*evil"):
        _restore_toy(evil)
    assert not marker.exists()


def test_a_replay_buffer_dump_with_its_pickle_is_refused(runs, tmp_path):
    """torchrl's default buffer adapter (ReplayBuffer.dump) writes prefetch.pkl: never read."""
    def edit(members, manifest):
        root = _component_root(manifest, "replay_buffer")
        members[f"{root}/prefetch.pkl"] = b"\x80\x04K\x01."
    bad = _rewrite(runs["toy"], tmp_path / "buf.torchrl", edit)
    with pytest.raises(CheckpointCorrupt, match="prefetch.pkl"):
        _restore_toy(bad)
    zf = zipfile.ZipFile(runs["toy"])
    assert not any(n.endswith((".pkl", ".pickle", ".pt")) for n in zf.namelist())  # what we write has none
    _restore_toy(runs["toy"])  # and it loads back


def test_the_saved_state_round_trips(runs):
    zf = zipfile.ZipFile(runs["toy"])
    manifest = read_manifest(zf, runs["toy"])
    state = read_component(zf, manifest, "state", runs["toy"])
    assert state["frames"] == 320 and isinstance(state["episode_returns"], list)
    buf = read_component(zf, manifest, "replay_buffer", runs["toy"])
    assert buf["_storage"]["_len"] > 0


def test_metadata_cannot_steer_an_import(runs, tmp_path, monkeypatch, capsys):
    """A gymnasium id ``module:Name`` imports ``module``; only the project's ids are accepted."""
    probe = tmp_path / "mrt_probe_module.py"
    marker = tmp_path / "imported"
    probe.write_text(f"from pathlib import Path\nPath({str(marker)!r}).touch()\n")
    monkeypatch.syspath_prepend(str(tmp_path))

    def edit(members, manifest):
        manifest["metadata"]["config"]["env"]["id"] = "mrt_probe_module:Nope-v0"
        manifest["metadata"]["signature"]["env_id"] = "mrt_probe_module:Nope-v0"
    bad = _rewrite(runs["planner"], tmp_path / "import.torchrl", edit)
    assert eval_main([str(bad)]) == 2
    assert "env.id" in capsys.readouterr().err
    with pytest.raises(PolicyLoadError):
        make_policy("planner", f"checkpoint:{bad}")
    assert not marker.exists() and "mrt_probe_module" not in sys.modules


@pytest.mark.parametrize("value", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_weights_are_refused_at_load(runs, tmp_path, capsys, value):
    def edit(members, manifest):
        root = _component_root(manifest, "policy")
        meta = json.loads(members[f"{root}/state/meta.json"])
        key = next(k for k, v in meta.items() if k.startswith("tensor_") and v["dtype"] == "torch.float32")
        arr = np.frombuffer(members[f"{root}/state/{key}.memmap"], dtype=np.float32).copy()
        arr[len(arr) // 2] = value
        members[f"{root}/state/{key}.memmap"] = arr.tobytes()
    bad = _rewrite(runs["planner"], tmp_path / "nan.torchrl", edit)
    assert eval_main([str(bad)]) == 2
    assert "NaN or inf" in capsys.readouterr().err
    with pytest.raises(PolicyLoadError, match="NaN or inf"):
        make_policy("planner", f"checkpoint:{bad}")


def _retype(members, manifest, change):
    root = _component_root(manifest, "policy")
    meta = json.loads(members[f"{root}/state/meta.json"])
    change(members, root, meta)
    members[f"{root}/state/meta.json"] = json.dumps(meta).encode()


def _shape(members, root, meta):
    spec = meta["tensor_00000001"]
    spec["shape"] = [spec["shape"][0] // 2, 2]  # same bytes, another shape


def _dtype(members, root, meta):
    spec = meta["tensor_00000001"]
    spec["dtype"] = "torch.int32"  # same bytes, another dtype


def _size(members, root, meta):
    members[f"{root}/state/tensor_00000001.memmap"] += b"\0" * 4


def _extra(members, root, meta):
    meta["tensor_99999999"] = dict(meta["tensor_00000001"])
    members[f"{root}/state/tensor_99999999.memmap"] = members[f"{root}/state/tensor_00000001.memmap"]


def _object_dtype(members, root, meta):
    meta["tensor_00000001"]["dtype"] = "object"


def _schema_kind(members, root, meta):
    schema = json.loads(members[f"{root}/state.json"])
    schema["items"][0][1] = {"kind": "bytes", "value": "AAAA"}
    members[f"{root}/state.json"] = json.dumps(schema).encode()


@pytest.mark.parametrize("change, message", [
    (_shape, "is .* this network has"), (_dtype, "is .* this network has"), (_size, "bytes"),
    (_extra, "not part of the state dict"), (_object_dtype, "not a plain dense tensor"),
    (_schema_kind, "node kind 'bytes' refused"),
])
def test_entries_outside_the_expected_key_set_are_refused(runs, tmp_path, change, message):
    bad = _rewrite(runs["planner"], tmp_path / "bad.torchrl", lambda m, man: _retype(m, man, change))
    with pytest.raises(PolicyLoadError, match=message):
        make_policy("planner", f"checkpoint:{bad}")


def test_the_reader_refuses_files_it_does_not_know(runs, tmp_path):
    def edit(members, manifest):
        root = _component_root(manifest, "policy")
        members[f"{root}/state.pt"] = b"PK"
    bad = _rewrite(runs["planner"], tmp_path / "pt.torchrl", edit)
    with zipfile.ZipFile(bad) as zf, pytest.raises(ArchiveRefused, match="state.pt"):
        read_component(zf, read_manifest(zf, bad), "policy", bad)


def _bad_files(runs: dict, tmp_path: Path) -> dict[str, Path]:
    good = runs["planner"].read_bytes()
    files = {"empty": b"", "random": os.urandom(4096), "truncated": good[:3000], "text": b"not a checkpoint\n"}
    out = {name: tmp_path / f"{name}.torchrl" for name in files}
    for name, data in files.items():
        out[name].write_bytes(data)
    out["folder"] = tmp_path / "folder.torchrl"
    out["folder"].mkdir()
    out["missing"] = tmp_path / "missing.torchrl"
    out["manifest_not_json"] = _rewrite(runs["planner"], tmp_path / "mj.torchrl", lambda m, man: None)
    with warnings.catch_warnings(), zipfile.ZipFile(out["manifest_not_json"], "a") as zf:
        warnings.simplefilter("ignore")  # zipfile warns about the second manifest member: the point here
        zf.writestr("manifest.json", "{not json")
    out["config_not_a_dict"] = _rewrite(runs["planner"], tmp_path / "cfg.torchrl",
                                        lambda m, man: man["metadata"].update(config=["a"]))
    out["bad_env_kwarg"] = _rewrite(runs["planner"], tmp_path / "kw.torchrl",
                                    lambda m, man: man["metadata"]["config"]["env"]["kwargs"].update(rows=-3))
    return out


def test_mrt_eval_ends_with_exit_2_and_one_line_on_every_bad_file(runs, tmp_path, capsys):
    files = _bad_files(runs, tmp_path)
    capsys.readouterr()
    for name, path in files.items():
        assert eval_main([str(path)]) == 2, name
        err = capsys.readouterr().err.strip()
        assert err.startswith("mrt-eval:") and "\n" not in err, (name, err)


def test_the_clis_print_no_traceback_on_a_bad_checkpoint(runs, tmp_path):
    """As a user runs them: the installed entry points, a fresh interpreter each."""
    bin_dir = Path(sys.executable).parent
    evil = _rewrite(runs["planner"], tmp_path / "evil.torchrl", _with_pickled_entry("policy", tmp_path / "ran"))
    for argv in ([str(bin_dir / "mrt-eval"), str(evil)],
                 [str(bin_dir / "mrt-deploy"), "sim", "--no-video", "--short", "--out", str(tmp_path / "sim"),
                  "--planner", f"checkpoint:{evil}"]):
        proc = subprocess.run(argv, capture_output=True, text=True, timeout=120, cwd=tmp_path)
        assert proc.returncode == 2, (argv[0], proc.stderr[-2000:])
        assert "Traceback" not in proc.stderr + proc.stdout and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert not (tmp_path / "ran").exists()


def test_mrt_train_resume_from_a_bad_file_ends_with_exit_2(runs, tmp_path):
    bad = tmp_path / "random.torchrl"
    bad.write_bytes(os.urandom(3000))
    proc = subprocess.run([str(Path(sys.executable).parent / "mrt-train"), "experiment=standin/toygrid_ddqn_astar",
                           f"checkpoint.resume={bad}", f"checkpoint.dir={tmp_path / 'ck'}", "logger.backend=''"],
                          capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr and "checkpoint error:" in proc.stderr and str(bad) in proc.stderr
    proc = subprocess.run([str(Path(sys.executable).parent / "mrt-train"), "experiment=standin/toygrid_ddqn_astar",
                           "seed=abc", "logger.backend=''"], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    assert proc.stderr.strip().splitlines() == [proc.stderr.strip()] and "seed" in proc.stderr


def test_plotting_a_run_that_is_not_there_ends_with_exit_2(tmp_path, capsys):
    from mrt_train.evaluate import plot_main

    assert eval_main(["--plot", str(tmp_path / "nothing")]) == 2
    assert plot_main([str(tmp_path / "nothing")]) == 2
    assert "episode_reward.csv" in capsys.readouterr().err


def test_empty_tensors_round_trip(tmp_path):
    """tensordict writes no file for a zero-element tensor (e.g. OU noise's empty device buffer)."""
    from mrt_train.checkpointing import load_components, state_dict_checkpoint

    saved = torch.nn.Module()
    saved.register_buffer("empty", torch.zeros(0))
    saved.register_buffer("w", torch.arange(3.0))
    path = state_dict_checkpoint(m=saved).save(tmp_path / "e.torchrl", metadata={"signature": {"k": 1}})
    loaded = torch.nn.Module()
    loaded.register_buffer("empty", torch.ones(0))
    loaded.register_buffer("w", torch.zeros(3))
    load_components(path, {"m": loaded}, {"k": 1})
    assert loaded.empty.shape == (0,) and torch.equal(loaded.w, saved.w)


def test_mrt_train_names_an_env_keyword_the_env_refuses():
    """The env's own refusal (mrt_envs.validation) reaches the user as a config error, not as
    Hydra's instantiation failure (exit 1)."""
    from hydra import compose, initialize

    from mrt_train.app import register_configs, train_job
    from mrt_train.config import ConfigError

    register_configs()
    with initialize(version_base=None):
        cfg = compose(config_name="mrt_train", overrides=["experiment=gridpath_fast", "+env.kwargs.rows=10.5"])
    with pytest.raises(ConfigError, match=r"env.kwargs: MapConfig.rows=10.5"):
        train_job(cfg)


def test_a_dueling_network_has_its_own_signature():
    from mrt_train.checkpointing import network_name

    plain = load_config("gridpath_fast")
    dueling = load_config("gridpath_fast", ["network.dueling=true"])
    assert network_name(plain) != network_name(dueling) and network_name(dueling).endswith("/dueling")
