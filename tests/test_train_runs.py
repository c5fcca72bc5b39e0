"""Runs users can trust: checkpoints and a bit-exact resume after SIGKILL (or a stop), leftovers of
killed saves cleaned, safe loading with named mismatches, the best model, thesis evaluation
figures, mrt-eval / mrt-train-plot, seeding, and the Hydra app (mrt-train)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from torchrl.collectors import Collector

from mrt_train.algorithms.dqn import make_dqn, train_dqn
from mrt_train.checkpointing import CheckpointCorrupt, CheckpointMismatch, RunCheckpointer, TrainState, read_metadata
from mrt_train.common import evaluate_episodes, make_env, setup, summarize_episodes
from mrt_train.config import load_config
from mrt_train.evaluate import main as eval_main, plot_run

REPO = Path(__file__).resolve().parents[1]
PY = sys.executable
TOY = "standin/toygrid_ddqn_astar"


def _toy(tmp_path: Path, *overrides: str):
    return load_config(TOY, [f"checkpoint.dir={tmp_path / 'ckpt'}", "checkpoint.interval_frames=320",
                             "logger.progress_bar=false", "logger.eval_episodes=4", *overrides])


def _restore(cfg, path):
    """A fresh DQN of ``cfg`` with ``path`` loaded: (state, epsilon, policy state dict)."""
    setup(cfg)
    env = make_env(cfg.env, 0)
    parts = make_dqn(cfg, env)
    state = TrainState()
    comps = {"policy": parts.policy, "loss": parts.loss, "optimizer": parts.optimizer,
             "target_updater": parts.target_updater, "state": state, "exploration0": parts.extras["egreedy"]}
    RunCheckpointer(cfg, env, comps, parts.policy).load(path)
    return state, float(parts.extras["egreedy"].eps), parts.policy.state_dict()


def _ckpt(directory: Path, frames: int) -> Path:
    return directory / f"checkpoint-{frames:012d}.torchrl"


def test_resume_after_sigkill_continues_from_the_saved_frames(tmp_path):
    killed_dir = tmp_path / "killed"
    args = [PY, "-m", "mrt_train.train", TOY, "collector.total_frames=100000", f"checkpoint.dir={killed_dir}",
            "checkpoint.interval_frames=320", "checkpoint.save_buffer=true", "logger.progress_bar=false"]
    proc = subprocess.Popen(args, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 45
        while time.monotonic() < deadline and not list(killed_dir.glob("checkpoint-*.torchrl")):
            assert proc.poll() is None, "training exited before its first checkpoint"
            time.sleep(0.2)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=10)
    saved = sorted(killed_dir.glob("checkpoint-*.torchrl"))
    assert saved, "no checkpoint within 45 s"
    frames = read_metadata(saved[-1])["frames"]
    assert frames % 320 == 0 and frames >= 320

    # resume: continues from the saved frame count up to the new budget
    common = ["checkpoint.interval_frames=320", "checkpoint.save_buffer=true", "logger.progress_bar=false"]
    total = frames + 640
    cfg = load_config(TOY, common + [f"checkpoint.dir={killed_dir}", "checkpoint.resume=auto",
                                     f"collector.total_frames={total}"])
    result, _ = train_dqn(cfg)
    assert result.resumed_from == str(saved[-1]) and result.start_frames == frames and result.frames == total

    # the uninterrupted run of the same seed: identical checkpoint at the kill, and bit for bit the
    # same run after it (episodes in flight, demo pattern, buffer, RNG streams all continue)
    ref_dir = tmp_path / "ref"
    ref_cfg = load_config(TOY, common + [f"checkpoint.dir={ref_dir}", f"collector.total_frames={total}"])
    ref, _ = train_dqn(ref_cfg)
    s_kill, eps_kill, pol_kill = _restore(cfg, _ckpt(killed_dir, frames))
    s_ref, eps_ref, pol_ref = _restore(ref_cfg, _ckpt(ref_dir, frames))
    assert s_kill.frames == s_ref.frames and s_kill.updates == s_ref.updates and eps_kill == eps_ref
    assert s_kill.episode_returns == s_ref.episode_returns
    assert all(torch.equal(pol_kill[k], pol_ref[k]) for k in pol_ref)
    for at in (frames + 320, total):
        s_res, eps_res, pol_res = _restore(cfg, _ckpt(killed_dir, at))
        s_ref, eps_ref, pol_ref = _restore(ref_cfg, _ckpt(ref_dir, at))
        assert (s_res.frames, s_res.updates, eps_res, s_res.counts) == (s_ref.frames, s_ref.updates, eps_ref, s_ref.counts)
        assert s_res.episode_returns == s_ref.episode_returns and s_res.eval_history == s_ref.eval_history
        assert all(torch.equal(pol_res[k], pol_ref[k]) for k in pol_ref), f"policy differs at {at} frames"
    assert eps_res < eps_kill
    assert result.episode_returns == ref.episode_returns and result.counts == ref.counts


# Tiny budgets (2 checkpoints, a few updates) of one algorithm x task each, all on envs whose
# state_dict holds their simulation: (preset, overrides, total frames).
TINY_MOTION = ["env.kwargs.max_steps=60", "collector.frames_per_batch=64", "collector.learning_starts=128",
               "optim.updates_per_batch=4", "buffer.batch_size=32"]
TINY_ONPOLICY = ["env.num_envs=4", "env.kwargs.max_steps=40", "collector.frames_per_batch=64", "buffer.capacity=64",
                 "buffer.batch_size=32", "loss.epochs=2"]
TINY_GRID = ["env.num_envs=4", "env.kwargs.max_steps=30", "env.kwargs.rows=8", "env.kwargs.cols=12",
             "env.kwargs.crop=[15,23]", "env.kwargs.min_start_goal_cells=3"]
RESUME_CASES = {
    "ddqn_astar": (TOY, ["collector.learning_starts=128"], 640),
    "ppo_gridpath": ("gridpath_ppo_fast", TINY_ONPOLICY + TINY_GRID[2:], 256),
    "ddpg": ("pointfollow_fast", TINY_MOTION, 512),
    "sac": ("pointfollow_fast", ["experiment.algorithm=sac", *TINY_MOTION], 512),
    "mappo": ("formation_mappo_fast", TINY_ONPOLICY, 256),
}


def _tiny_run(name: str, directory: Path, total: int, *overrides: str):
    """Trains RESUME_CASES[name] for ``total`` frames with checkpoints every half of its budget and
    evaluations every quarter; returns (result, parts)."""
    from mrt_train.algorithms.ddpg import train_ddpg
    from mrt_train.algorithms.ppo import train_ppo
    from mrt_train.algorithms.sac import train_sac
    from mrt_train.marl import train_marl

    preset, case, budget = RESUME_CASES[name]
    cfg = load_config(preset, [*case, f"checkpoint.dir={directory}", f"checkpoint.interval_frames={budget // 2}",
                               "checkpoint.save_buffer=true", "checkpoint.keep_last=10", "logger.backend=''",
                               "logger.progress_bar=false", f"logger.eval_interval_frames={budget // 4}",
                               "logger.eval_episodes=2", "logger.eval_num_envs=2", "eval.final_episodes=0",
                               f"collector.total_frames={total}", *overrides])
    run = {"dqn": train_dqn, "ppo": train_ppo, "ddpg": train_ddpg, "sac": train_sac}.get(cfg.experiment.algorithm,
                                                                                     train_marl)
    return run(cfg)


def _weights(parts) -> dict[str, torch.Tensor]:
    """Every network of the run: the policy and the loss module (critics, target networks)."""
    return {**{f"policy.{k}": v for k, v in parts.policy.state_dict().items()},
            **{f"loss.{k}": v for k, v in parts.loss.state_dict().items() if isinstance(v, torch.Tensor)}}


@pytest.mark.parametrize("name", list(RESUME_CASES))
def test_resume_is_bit_identical_to_the_uninterrupted_run(tmp_path, name):
    """A run stopped at its checkpoint halfway and resumed with checkpoint.resume=auto ends with the
    uninterrupted run's weights, episodes, evaluations and counters, bit for bit."""
    budget = RESUME_CASES[name][2]
    ref, ref_parts = _tiny_run(name, tmp_path / "ref", budget)
    _tiny_run(name, tmp_path / "cut", budget // 2)  # stops (and saves) halfway
    res, res_parts = _tiny_run(name, tmp_path / "cut", budget, "checkpoint.resume=auto")
    assert res.start_frames == budget // 2 and res.frames == ref.frames == budget
    assert res.updates == ref.updates > 0 and res.counts == ref.counts
    assert res.episode_returns == ref.episode_returns and res.eval_returns == ref.eval_returns
    want, got = _weights(ref_parts), _weights(res_parts)
    assert want.keys() == got.keys()
    differ = [k for k in want if not torch.equal(want[k], got[k])]
    assert not differ, f"{len(differ)} tensors differ after the resume, e.g. {differ[:3]}"


def test_resume_keeps_the_lr_schedule_of_the_whole_budget(tmp_path, monkeypatch):
    """optim.lr_schedule follows the frames of the configured budget: a run stopped halfway (its
    total_frames unchanged, unlike the cut above, which would change the schedule) and resumed
    ends bit for bit like the uninterrupted one."""
    from mrt_train.runner import RunTracker

    sched = ("optim.lr_schedule=cosine", "optim.lr_end_factor=0.1")
    budget = RESUME_CASES["ddqn_astar"][2]
    ref, ref_parts = _tiny_run("ddqn_astar", tmp_path / "ref", budget, *sched)
    step = RunTracker.step
    with monkeypatch.context() as m:  # a stop after the halfway checkpoint, like a kill
        m.setattr(RunTracker, "step", lambda self, *a: step(self, *a) or self.state.frames >= budget // 2)
        _tiny_run("ddqn_astar", tmp_path / "cut", budget, *sched)
    res, res_parts = _tiny_run("ddqn_astar", tmp_path / "cut", budget, *sched, "checkpoint.resume=auto")
    assert res.start_frames == budget // 2 and res.updates == ref.updates > 0
    assert res.episode_returns == ref.episode_returns and res.eval_returns == ref.eval_returns
    want, got = _weights(ref_parts), _weights(res_parts)
    assert not [k for k in want if not torch.equal(want[k], got[k])]
    lrs = [g["lr"] for g in ref_parts.optimizer.param_groups]
    assert lrs == [g["lr"] for g in res_parts.optimizer.param_groups] and lrs[0] < ref_parts.optimizer.param_groups[0]["base_lr"]


def test_env_state_dict_continues_episodes_in_flight_bit_for_bit():
    """Every batched env's state_dict (the simulation, through nn.Module's extra state) restored
    into a fresh env of the same arguments continues the same steps, resets included."""
    import mrt_envs
    from mrt_train.fakes import ToyGridPath
    from torchrl.envs import InitTracker, TransformedEnv

    makers = {"toy": lambda: ToyGridPath(num_envs=3, max_steps=12)}
    for env_id, kwargs in (("mrt_envs/GridPath-v0", {"max_steps": 20, "rows": 8, "cols": 12, "crop": [15, 23],
                                                    "min_start_goal_cells": 3}),
                           ("mrt_envs/PathFollow-v0", {"disturbance": True, "max_steps": 30}),
                           ("mrt_envs/PointFollow-v0", {"disturbance": True, "max_steps": 30}),
                           ("mrt_envs/Formation-v0", {"max_steps": 30})):
        makers[env_id] = lambda env_id=env_id, kwargs=kwargs: mrt_envs.make_batched(env_id, 3, **kwargs)
    for env_id, make in makers.items():
        env = TransformedEnv(make(), InitTracker())
        env.set_seed(3)
        td = env.rollout(25, break_when_any_done=False, return_contiguous=False)[..., -1]["next"].clone()
        state, carried = env.base_env.state_dict(), td.clone()
        torch.manual_seed(1)
        actions = [env.rand_action(td.clone()).get(env.action_key) for _ in range(40)]

        def steps(e, td):
            out = []
            for action in actions:
                td.set(e.action_key, action)
                _, td = e.step_and_maybe_reset(td)
                out.append(td.clone())
            return out

        want = steps(env, td)
        other = TransformedEnv(make(), InitTracker())
        other.set_seed(99)
        other.rollout(7, break_when_any_done=False)
        other.base_env.load_state_dict(state)
        got = steps(other, carried)
        for i, (a, b) in enumerate(zip(want, got)):
            for key in a.keys(True, True):
                assert torch.equal(a[key], b[key]), f"{env_id}: {key} differs at step {i}"


def test_leftovers_of_a_killed_save_are_removed_at_the_next_start(tmp_path, caplog):
    """torchrl.checkpoint's staging folder, temporary archive and tombstone that a SIGKILL during a
    save leaves in checkpoint.dir are removed when a run starts there (a backup whose destination
    the kill left missing is put back); nothing else is touched; the log says so."""
    import logging

    ckpt = tmp_path / "ckpt"
    hexes = iter(f"{i:032x}" for i in range(1, 10))
    stage = ckpt / f".checkpoint-000000000320.torchrl.stage-{next(hexes)}"
    (stage / "components" / "0000-policy").mkdir(parents=True)
    (stage / "components" / "0000-policy" / "state.json").write_text("{}")
    archive = ckpt / f".checkpoint-000000000320.torchrl.archive-{next(hexes)}"
    archive.write_bytes(b"PK partial")
    tombstone = ckpt / f".checkpoint-000000000000.torchrl.delete-{next(hexes)}"
    tombstone.write_bytes(b"old")
    backup = ckpt / f".best.torchrl.backup-{next(hexes)}"
    backup.write_bytes(b"the previous best")
    keep = [ckpt / "notes.stage-1234", ckpt / ".gitignore", ckpt / f".x.stage-{'z' * 32}"]
    for path in keep:
        path.write_text("mine")
    with caplog.at_level(logging.WARNING, logger="mrt_train.runner"):
        train_dqn(_toy(tmp_path, "collector.total_frames=32", "logger.eval_episodes=1"))
    assert not stage.exists() and not archive.exists() and not tombstone.exists() and not backup.exists()
    assert all(path.read_text() == "mine" for path in keep)
    assert (ckpt / "best.torchrl").exists()  # put back, then replaced by this run's best
    log = caplog.text
    for path in (stage, archive, tombstone):
        assert f"removed {path.name}" in log
    assert f"restored best.torchrl from the backup {backup.name}" in log


def test_a_checkpoint_dir_that_a_live_run_writes_is_refused_and_a_dead_runs_is_taken_over(
        tmp_path, monkeypatch, caplog):
    """Two runs in one checkpoint.dir overwrite each other's best.torchrl: a folder whose lock
    names a live process of this host is refused before anything is written; a dead process's
    lock is taken over (the log says so); the lock names this run while it saves and is gone after."""
    import logging
    import socket

    from mrt_train.checkpointing import LOCK_NAME, CheckpointDirBusy

    ckpt = tmp_path / "ckpt"
    ckpt.mkdir()
    lock = ckpt / LOCK_NAME
    host = socket.gethostname()
    live = subprocess.Popen([PY, "-c", "import time; time.sleep(60)"])
    try:
        lock.write_text(f"{host} {live.pid}")
        with pytest.raises(CheckpointDirBusy, match=rf"in use by the run of process {live.pid}.*hydra.run.dir"):
            train_dqn(_toy(tmp_path, "collector.total_frames=32", "logger.eval_episodes=1"))
        assert sorted(p.name for p in ckpt.iterdir()) == [LOCK_NAME]  # nothing written, the lock kept
        assert lock.read_text() == f"{host} {live.pid}"
    finally:
        live.kill()
        live.wait()
    seen = []
    save = RunCheckpointer.save
    monkeypatch.setattr(RunCheckpointer, "save", lambda self, *a, **k: (seen.append(lock.read_text()),
                                                                         save(self, *a, **k))[1])
    with caplog.at_level(logging.WARNING, logger="mrt_train.runner"):
        train_dqn(_toy(tmp_path, "collector.total_frames=32", "logger.eval_episodes=1"))
    assert f"took over {lock} from a run that is gone ({host} {live.pid})" in caplog.text
    assert seen and set(seen) == {f"{host} {os.getpid()}"}
    assert not lock.exists() and (ckpt / "best.torchrl").exists()


_RACE = """
import sys, time
from pathlib import Path
from types import SimpleNamespace
from mrt_train.checkpointing import CheckpointDirBusy, RunCheckpointer
ns = SimpleNamespace(dir=Path(sys.argv[1]))
ns._busy = lambda pid: RunCheckpointer._busy(ns, pid)
print("ready", flush=True)
go = Path(sys.argv[2])
while not go.exists():
    pass
try:
    RunCheckpointer.acquire(ns)
    print("mine", flush=True)
except CheckpointDirBusy:
    print("busy", flush=True)
time.sleep(3)  # alive while the others look
"""


def test_of_runs_starting_at_one_moment_exactly_one_gets_the_folder(tmp_path):
    go = tmp_path / "go"
    procs = [subprocess.Popen([PY, "-c", _RACE, str(tmp_path / "ckpt"), str(go)], stdout=subprocess.PIPE,
                              text=True) for _ in range(6)]
    try:
        assert all(p.stdout.readline().strip() == "ready" for p in procs)
        go.touch()  # every process spins on this file, so their acquire() calls coincide
        outs = sorted(p.stdout.readline().strip() for p in procs)
    finally:
        for p in procs:
            p.kill()
            p.wait()
    assert outs == ["busy"] * 5 + ["mine"]
    assert [p.name for p in (tmp_path / "ckpt").iterdir()] == [".run.lock"]  # no per-process file left


def test_a_checkpoint_of_another_network_or_env_or_a_corrupt_file_is_refused(tmp_path):
    cfg = _toy(tmp_path, "collector.total_frames=320")
    train_dqn(cfg)
    path = _ckpt(tmp_path / "ckpt", 320)
    with pytest.raises(CheckpointMismatch, match="network mismatch"):
        _restore(_toy(tmp_path, "network.head_cells=[64]"), path)
    with pytest.raises(CheckpointMismatch, match="observation_shape mismatch"):
        _restore(_toy(tmp_path, "env.kwargs.width=10"), path)
    bad = tmp_path / "bad.torchrl"
    bad.write_bytes(path.read_bytes()[:2000])  # truncated archive
    with pytest.raises(CheckpointCorrupt, match="bad.torchrl"):
        _restore(cfg, bad)
    assert eval_main([str(bad)]) == 2


def test_no_pickle_in_checkpoints(tmp_path):
    """torchrl.checkpoint's archive holds TensorDict payloads + JSON, never a torch.save pickle."""
    import zipfile

    train_dqn(_toy(tmp_path, "collector.total_frames=320"))
    names = zipfile.ZipFile(_ckpt(tmp_path / "ckpt", 320)).namelist()
    assert names and not any(n.endswith((".pt", ".pkl", ".pickle")) for n in names)
    src = "".join(p.read_text() for p in (REPO / "mrt_train").rglob("*.py"))
    assert "weights_only=False" not in src and "pickle.load" not in src


def test_best_model_by_moving_average_and_mrt_eval_and_plot(tmp_path, capsys):
    cfg = _toy(tmp_path, "collector.total_frames=960", "checkpoint.best_window=10", "checkpoint.best_by=train_ma",
               "logger.backend=csv",
               f"logger.log_dir={tmp_path / 'runs'}", "eval.final_episodes=8")
    result, _ = train_dqn(cfg)
    best = tmp_path / "ckpt" / "best.torchrl"
    meta = read_metadata(best)
    returns = result.episode_returns
    # the best is checked after each collector batch: the max of the logged moving averages
    scalars = Path(result.run_dir) / "scalars" / "train"
    rows = lambda name: dict(tuple(map(float, line.split(","))) for line in (scalars / name).read_text().splitlines())
    episodes, mas = rows("episodes.csv"), rows("reward_ma.csv")
    best_ma = max(v for step, v in mas.items() if episodes[step] >= 10)
    assert meta["eval"]["train_reward_ma"] == pytest.approx(best_ma)
    assert best_ma == pytest.approx(max(sum(returns[i - 10:i]) / 10 for i in range(10, len(returns) + 1)), abs=50)
    assert result.final_eval["episodes"] == 8
    last = read_metadata(_ckpt(tmp_path / "ckpt", 960))
    assert last["eval"]["final"]["episodes"] == 8 and last["eval"]["episodes"] == 4  # final and periodic eval
    assert last["signature"]["env_id"] == "fake/ToyGridPath"

    assert eval_main([str(best), "--episodes", "6", "--json"]) == 0
    figures = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert figures["episodes"] == 6 and figures["reward_min"] <= figures["reward_mean"] <= figures["reward_max"]
    png = plot_run(result.run_dir)
    assert png.exists() and png.stat().st_size > 10_000
    csv = next(Path(result.run_dir).rglob("scalars/train/episode_reward.csv"))
    assert len(csv.read_text().splitlines()) == len(returns)
    for ns in ("train", "eval", "loss", "time"):
        assert (Path(result.run_dir) / "scalars" / ns).is_dir()


def test_thesis_eval_figures_on_gridpath_and_pointfollow():
    pytest.importorskip("mrt_envs.torchrl_envs")
    from mrt_train.algorithms.demos import ExpertPolicy

    cfg = load_config("gridpath_fast")
    env = make_env(cfg.env, 10_000, num_envs=4)
    fig = summarize_episodes(evaluate_episodes(ExpertPolicy(), env, 8))
    assert fig["episodes"] == 8 and fig["success_rate"] == 1.0
    assert abs(fig["optimality_gap"]) < 1e-3 and fig["optimal_rate"] == 1.0  # A* itself reaches A*'s return
    cfg = load_config("pointfollow_fast", ["env.kwargs.max_steps=50"])
    env = make_env(cfg.env, 10_000, num_envs=2)
    setup(cfg)
    from mrt_train.algorithms.ddpg import make_ddpg

    fig = summarize_episodes(evaluate_episodes(make_ddpg(cfg, env).policy, env, 4))
    assert fig["distance_error_min_mm"] <= fig["distance_error_mean_mm"] <= fig["distance_error_max_mm"]
    assert 0.0 <= fig["success_rate"] <= 1.0


def _first_batches(seed: int, n: int = 2):
    cfg = load_config(TOY, [f"experiment.seed={seed}"])
    setup(cfg)
    env = make_env(cfg.env, seed)
    parts = make_dqn(cfg, env)
    collector = Collector(env, parts.exploration_policy, frames_per_batch=64, total_frames=64 * n,
                          auto_register_policy_transforms=False)
    batches = [b.clone() for b in collector]
    collector.shutdown()
    return batches, parts.policy.state_dict()


def test_same_seed_gives_the_same_first_batches():
    (a, wa), (b, wb), (c, _) = _first_batches(0), _first_batches(0), _first_batches(1)
    for x, y in zip(a, b):
        for key in (("observation",), ("action",), ("next", "reward"), ("next", "observation"), ("demo",)):
            assert torch.equal(x[key], y[key]), key
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    assert not torch.equal(a[0]["observation"], c[0]["observation"])


def _app(tmp_path: Path, *args: str, timeout: int = 120) -> subprocess.CompletedProcess:
    return subprocess.run([PY, "-m", "mrt_train.app", *args], cwd=tmp_path, capture_output=True, text=True,
                          timeout=timeout)


def test_app_help_lists_the_experiments(tmp_path):
    out = _app(tmp_path, "--help")
    assert out.returncode == 0, out.stderr
    for name in ("gridpath_ddqn_astar25", "pointfollow_sac_dist", "standin/cartpole_dqn"):
        assert f"  {name}\n" in out.stdout


def test_app_bad_value_fails_before_training_naming_the_key(tmp_path):
    out = _app(tmp_path, "experiment=gridpath_ddqn_astar25", "optim.lr=-1")
    assert out.returncode == 2 and "config error: optim.lr: must be > 0" in out.stderr
    assert not list(tmp_path.rglob("*.torchrl")) and not list(tmp_path.rglob("summary.json"))
    out = _app(tmp_path, "experiment=gridpath_fast", "collector.backend=spark")
    assert out.returncode == 2 and "collector.backend" in out.stderr


def test_app_refuses_a_run_folder_that_a_live_run_writes(tmp_path):
    import socket

    from mrt_train.checkpointing import LOCK_NAME

    (tmp_path / "job" / "ck").mkdir(parents=True)
    (tmp_path / "job" / "ck" / LOCK_NAME).write_text(f"{socket.gethostname()} {os.getpid()}")  # pytest: alive
    out = _app(tmp_path, "experiment=standin/toygrid_ddqn_astar", "hydra.run.dir=job", "checkpoint.dir=ck",
               "collector.total_frames=64", "logger.progress_bar=false")
    assert out.returncode == 2, out.stderr[-2000:]
    assert f"checkpoint error: checkpoint.dir {tmp_path / 'job' / 'ck'} is in use by the run of process" in out.stderr
    assert not list(tmp_path.rglob("*.torchrl"))


def test_app_trains_with_overrides_and_a_multirun_sweep(tmp_path):
    tiny = ["collector.total_frames=128", "collector.learning_starts=64", "logger.eval_episodes=2",
            "logger.progress_bar=false", "checkpoint.interval_frames=64"]
    out = _app(tmp_path, "experiment=standin/toygrid_ddqn_astar", "seed=3", "optim.lr=3e-4", *tiny, "checkpoint.dir=ck")
    assert out.returncode == 0, out.stderr[-2000:]
    summary = json.loads(out.stdout.strip().splitlines()[-1])
    assert summary["frames"] == 128
    job = next((tmp_path / "runs").glob("toygrid_ddqn_astar50/*_s3"))
    composed = (job / ".hydra" / "config.yaml").read_text()
    assert "lr: 0.0003" in composed and "seed: 3" in composed
    assert len(list((job / "ck").glob("checkpoint-*.torchrl"))) == 2

    out = _app(tmp_path, "-m", "experiment=standin/toygrid_ddqn_astar", "seed=0,1", *tiny,
               "checkpoint.dir=ck", timeout=180)
    assert out.returncode == 0, out.stderr[-2000:]
    jobs = sorted((tmp_path / "runs" / "multirun").glob("*/*_s[01]"))
    assert [j.name[-2:] for j in jobs] == ["s0", "s1"]
    assert all(json.loads((j / "summary.json").read_text())["frames"] == 128 for j in jobs)
    assert all(list((j / "ck").glob("checkpoint-*.torchrl")) for j in jobs)  # no shared checkpoint folder
