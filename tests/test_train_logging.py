"""Logging backends (TorchRL's loggers, the ``logging`` extra): a tiny training with
``logger.backend=tensorboard`` and one with ``logger.backend=wandb`` offline, each read back to
check the scalars of the four namespaces (train/, eval/, loss/, time/) are there. CSV, the
default, is checked in tests/test_train_runs.py."""

from __future__ import annotations

import struct
import time
from pathlib import Path

import pytest

from mrt_train.algorithms.dqn import train_dqn
from mrt_train.config import load_config

TOY = "standin/toygrid_ddqn_astar"
TINY = ["collector.total_frames=320", "logger.progress_bar=false", "logger.eval_episodes=2", "checkpoint.dir=''",
        "eval.final_episodes=2", "eval.final_num_envs=2"]
EXPECTED = {"train/episode_reward", "train/reward_ma", "train/episodes", "eval/episode_return", "eval/reward_mean",
            "eval/success_rate", "loss/q", "loss/grad_norm", "time/fps", "time/elapsed_s", "eval_final/reward_mean"}


def _namespaces(tags: set[str]) -> set[str]:
    return {t.split("/", 1)[0] for t in tags if "/" in t}


def test_tensorboard_event_file_holds_the_namespaced_scalars(tmp_path):
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    result, _ = train_dqn(load_config(TOY, [*TINY, "logger.backend=tensorboard", f"logger.log_dir={tmp_path}"]))
    run_dir = Path(result.run_dir)
    assert list(run_dir.glob("events.out.tfevents.*")), list(run_dir.iterdir())
    events = EventAccumulator(str(run_dir), size_guidance={"scalars": 0})
    events.Reload()
    tags = set(events.Tags()["scalars"])
    assert EXPECTED - {"eval/success_rate"} <= tags, sorted(tags)
    assert {"train", "eval", "loss", "time"} <= _namespaces(tags)
    rewards = events.Scalars("train/episode_reward")
    assert len(rewards) == len(result.episode_returns)  # one point per finished training episode
    assert [e.value for e in rewards] == pytest.approx(result.episode_returns, rel=1e-5)
    assert events.Scalars("time/fps")[-1].step == result.frames
    assert list(run_dir.rglob("events.out.tfevents.*")) != list(run_dir.glob("events.out.tfevents.*"))  # + hparams


def _wandb_records(path: Path):
    """The records of a ``run-*.wandb`` file (wandb's LevelDB-style log: a 7-byte header, 32 KiB
    blocks of chunks with a 7-byte header crc32 / length / type), parsed as wandb's Record protos."""
    from wandb.proto import wandb_internal_pb2

    raw, pos, block, parts = path.read_bytes(), 7, 32768, b""
    assert raw[:4] == b":W&B", raw[:7]
    while pos + 7 <= len(raw):
        if block - pos % block < 7:  # block trailer padding
            pos += block - pos % block
            continue
        _, length, kind = struct.unpack("<IHB", raw[pos:pos + 7])
        if pos + 7 + length > len(raw):  # a chunk still being written
            return
        data, pos = raw[pos + 7:pos + 7 + length], pos + 7 + length
        if kind in (1, 4):  # full record, or the last chunk of one
            record = wandb_internal_pb2.Record()
            record.ParseFromString(parts + data)
            parts = b""
            yield record
        elif kind in (2, 3):  # first / middle chunk
            parts += data


def test_wandb_offline_run_holds_the_namespaced_keys(tmp_path, monkeypatch):
    pytest.importorskip("wandb")
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    monkeypatch.setenv("WANDB_DIR", str(tmp_path))
    result, _ = train_dqn(load_config(TOY, [*TINY, "logger.backend=wandb", f"logger.log_dir={tmp_path}",
                                            "logger.wandb_project=mrt-test"]))
    run_dir = Path(result.run_dir)
    assert run_dir.name.startswith("offline-run-"), run_dir
    (store,) = run_dir.glob("run-*.wandb")
    # wandb's service process writes the transaction log after run.finish() returns (a CI run once
    # read it before the last history row): wait for the exit record, which it writes last
    deadline, records = time.monotonic() + 60.0, []
    while not any(r.WhichOneof("record_type") == "exit" for r in records) and time.monotonic() < deadline:
        time.sleep(0.2 if records else 0.0)
        records = list(_wandb_records(store))
    assert any(r.WhichOneof("record_type") == "exit" for r in records), "no exit record 60 s after finish()"
    keys, config, runs = set(), "", []
    for record in records:
        kind = record.WhichOneof("record_type")
        if kind == "history":
            keys |= {item.key or "/".join(item.nested_key) for item in record.history.item}
        elif kind == "config":
            config += "".join(item.key for item in record.config.update)
        elif kind == "run":
            runs.append(record.run)
    assert EXPECTED - {"eval/success_rate"} <= keys, sorted(keys)
    assert {"train", "eval", "loss", "time"} <= _namespaces(keys)
    assert "optim" in config and "experiment" in config  # the hyperparameters, logged at start
    assert runs and runs[0].project == "mrt-test" and runs[0].display_name.startswith("fake_ToyGridPath_")
