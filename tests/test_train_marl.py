"""Formation training (mrt_train.marl): the thesis's one-point-follower-per-robot adapter, and
IPPO / MAPPO with shared parameters. The learning tests assert measured outcomes with margin
(fixed seeds, one torch thread); the numbers they were sized on are in the comments. The
thesis approach on a trained point follower is tested in tests/test_train_learning.py, which
trains that follower anyway."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from torchrl.modules import MultiAgentMLP

from mrt_train.config import ConfigError, load_config
from mrt_train.distributions import ScaledBeta
from mrt_train.evaluate import main as eval_main
from mrt_train.marl import (PerRobotPolicy, formation_env_for, load_marl_config, main, make_formation_env,
                            make_marl_ppo, train_marl)

QUIET = ["logger.backend=''", "checkpoint.dir=''"]


def _app(cwd: Path, *args: str, timeout: int = 180) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mrt_train.app", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout)


pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py


def _tiny(preset: str, *overrides: str):
    return load_marl_config(preset, [*QUIET, "env.num_envs=4", "collector.frames_per_batch=128",
                                     "collector.total_frames=256", "buffer.batch_size=64", "loss.epochs=1",
                                     "logger.eval_episodes=2", "logger.eval_num_envs=2",
                                     "env.kwargs.max_steps=50", *overrides])


def test_formation_presets_load_and_validate():
    for name in ("formation_ippo", "formation_mappo", "formation_ippo_fast", "formation_mappo_fast"):
        cfg = load_marl_config(name)
        assert cfg.experiment.algorithm in ("ippo", "mappo") and cfg.env.id == "mrt_envs/Formation-v0"
    with pytest.raises(ConfigError, match="loss.critic_input"):
        load_marl_config("formation_mappo_fast", ["loss.critic_input=leader"])
    with pytest.raises(ConfigError, match="buffer.batch_size"):
        load_marl_config("formation_mappo_fast", ["buffer.batch_size=300"])


def test_shared_actor_and_critics_per_algorithm():
    cfg = _tiny("formation_mappo_fast")
    env = make_formation_env(cfg.env, 0)
    mappo = make_marl_ppo(cfg, env)
    actor_mlp = mappo.policy.module[0].module[0]
    assert isinstance(actor_mlp, MultiAgentMLP) and actor_mlp.share_params and not actor_mlp.centralized
    assert mappo.critic.module.centralized and mappo.critic.module.share_params
    td = mappo.policy(env.reset())
    assert td["agents", "action"].shape == (4, 3, 2) and td["agents", "action"].abs().max() <= 1.0
    assert isinstance(mappo.policy.get_dist(td), ScaledBeta)
    ippo = make_marl_ppo(_tiny("formation_ippo_fast"), env)
    assert not ippo.critic.module.centralized
    state = make_marl_ppo(_tiny("formation_mappo_fast", "loss.critic_input=state"), env)
    assert state.critic.in_keys == ["state"]
    assert state.critic(env.reset())["agents", "state_value"].shape == (4, 3, 1)


@pytest.mark.parametrize("preset,extra", [("formation_ippo_fast", []), ("formation_mappo_fast", ["loss.critic_input=state"]),
                                          ("formation_mappo_fast", ["loss.policy=tanh_normal"])])
def test_marl_smoke(preset, extra):
    result, parts = train_marl(_tiny(preset, *extra))
    assert result.frames == 256 and result.updates == 2 * 2
    assert len(result.eval_returns) == len(result.eval_line_errors) == len(result.eval_success) == 2
    assert all(torch.isfinite(p).all() for p in parts.loss.parameters())


def test_marl_cli_prints_a_summary(capsys):
    assert main(["formation_mappo_fast", *QUIET, "env.num_envs=4", "collector.frames_per_batch=128",
                 "collector.total_frames=128", "buffer.batch_size=64", "loss.epochs=1", "logger.eval_episodes=2",
                 "logger.eval_num_envs=2", "env.kwargs.max_steps=50"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["frames"] == 128 and len(summary["eval_line_errors"]) == 2


def test_formation_presets_need_no_marl_import():
    """ippo / mappo are config.ALGORITHMS with their loss schema in config.LOSS_SCHEMAS: a fresh
    interpreter loads a formation preset without importing mrt_train.marl; a single-agent
    algorithm on the formation env fails, naming the key."""
    code = ("import sys; from mrt_train.config import load_config; c = load_config('formation_ippo_fast'); "
            "assert c.loss.policy == 'beta' and 'mrt_train.marl' not in sys.modules; print('ok')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.stdout.strip() == "ok", out.stderr[-2000:]
    with pytest.raises(ConfigError, match="experiment.algorithm"):
        load_config("pointfollow_fast", ["env.id=mrt_envs/Formation-v0"])
    with pytest.raises(ConfigError, match="env.id"):
        load_config("formation_mappo_fast", ["env.id=mrt_envs/PointFollow-v0"])


def test_mrt_train_app_trains_mappo_then_resumes_and_mrt_eval_reports_line_errors(tmp_path, capsys):
    """The Hydra entry point on a formation preset, tiny budget: summary, CSV log in the four
    namespaces, checkpoints and the best model; a resume through the app continues from the saved
    frames; mrt-eval on the best model prints the thesis figures with the formation line errors."""
    tiny = ["env.num_envs=4", "collector.frames_per_batch=128", "buffer.batch_size=64", "loss.epochs=1",
            "logger.eval_episodes=2", "logger.eval_num_envs=2", "env.kwargs.max_steps=50", "eval.final_episodes=4",
            "eval.final_num_envs=2", "logger.progress_bar=false", f"checkpoint.dir={tmp_path / 'ck'}",
            "checkpoint.interval_frames=128", f"logger.log_dir={tmp_path / 'runs'}"]
    out = _app(tmp_path, "experiment=formation_mappo_fast", "seed=1", "collector.total_frames=256", *tiny)
    assert out.returncode == 0, out.stderr[-3000:]
    summary = json.loads(out.stdout.strip().splitlines()[-1])
    assert summary["frames"] == 256 and summary["updates"] == 4 and len(summary["eval_line_errors"]) == 2
    assert {"reward_mean", "success_rate", "line_error_mean_mm"} <= set(summary["final_eval"])
    run_dir = Path(summary["run_dir"])
    for ns in ("train", "eval", "loss", "time", "eval_final"):
        assert (run_dir / "scalars" / ns).is_dir(), ns
    assert (run_dir / "scalars" / "eval" / "line_error_mean_mm.csv").exists()
    ckpts = sorted((tmp_path / "ck").glob("checkpoint-*.torchrl"))
    assert [p.name for p in ckpts] == ["checkpoint-000000000128.torchrl", "checkpoint-000000000256.torchrl"]
    assert (tmp_path / "ck" / "best.torchrl").exists()

    out = _app(tmp_path, "experiment=formation_mappo_fast", "seed=1", "collector.total_frames=384",
               "checkpoint.resume=auto", *tiny)
    assert out.returncode == 0, out.stderr[-3000:]
    resumed = json.loads(out.stdout.strip().splitlines()[-1])
    assert resumed["resumed_from"].endswith("checkpoint-000000000256.torchrl") and resumed["frames"] == 384
    assert resumed["updates"] == 6 and resumed["episodes"] > summary["episodes"]

    capsys.readouterr()
    assert eval_main([str(tmp_path / "ck" / "best.torchrl"), "--episodes", "4", "--num-envs", "2"]) == 0
    table = capsys.readouterr().out
    assert "formation_mappo_fast on mrt_envs/Formation-v0" in table and "mean formation line error" in table
    assert eval_main([str(tmp_path / "ck" / "checkpoint-000000000384.torchrl"), "--episodes", "4", "--json"]) == 0
    figures = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert figures["episodes"] == 4 and figures["line_error_min_mm"] <= figures["line_error_mean_mm"]


def test_per_robot_policy_runs_a_single_agent_policy_on_every_robot():
    seen = []

    class Recorder(torch.nn.Module):
        def forward(self, obs):
            seen.append(obs.shape)
            return torch.tanh(obs[..., :2])

    from tensordict.nn import TensorDictModule

    policy = PerRobotPolicy(TensorDictModule(Recorder(), in_keys=["observation"], out_keys=["action"]))
    env = formation_env_for(load_config("pointfollow_fast").env, seed=0, num_envs=3)
    td = policy(env.reset())
    assert seen == [torch.Size([3, 3, 2])] and td["agents", "action"].shape == (3, 3, 2)
    env.step(td)


def test_mappo_learns_the_formation():
    """MAPPO fast preset cut to 81,920 frames (~40 s alone on 2 cores). Measured on the maps of
    the mission's footprint rule (issue 12; 16 eval episodes at 0, 20k, 41k, 61k, 82k frames):
    seed 0 return -168 -> 429, success 0, 0, 0.19, 0.25, 0.81; seed 1 -197 -> 510, success 0, 0,
    0.44, 0.50, 0.56; mean |line error| 11.5 -> 10.4 and 11.3 -> 10.0 mm (the untrained robots
    abort after ~20 steps, so their short episodes show small line errors). At the former 61,440
    frames seed 0 reached 0.25, under this test's 0.4."""
    result, _ = train_marl(load_marl_config("formation_mappo_fast", [*QUIET, "collector.total_frames=81920"]))
    (_, before), (_, after) = result.eval_returns[0], result.eval_returns[-1]
    assert after >= before + 300, result.eval_returns
    assert result.eval_success[-1][1] >= 0.4 > result.eval_success[0][1], result.eval_success
    assert result.eval_line_errors[-1][1] < 15.0, result.eval_line_errors
    assert result.mean_return(last=20) >= result.mean_return(first=20) + 200


def test_ippo_learns_the_formation():
    """IPPO (one shared actor, a decentralised critic on each robot's own observation), the fast
    preset cut to 61,440 frames (~30 s alone). Measured, seeds 0 / 1 / 2: eval return -139 -> 504,
    -154 -> 521, -168 -> 536 (16 episodes at 0, 20k, 41k, 61k frames; the first 20k frames stay
    at the untrained level: -174, -261 at 20k for seeds 1 and 2)."""
    result, parts = train_marl(load_marl_config("formation_ippo_fast", [*QUIET, "collector.total_frames=61440"]))
    assert not parts.critic.module.centralized
    (_, before), (_, after) = result.eval_returns[0], result.eval_returns[-1]
    assert after >= before + 300, result.eval_returns
    assert result.eval_success[-1][1] >= 0.4 > result.eval_success[0][1], result.eval_success
    assert result.mean_return(last=20) >= result.mean_return(first=20) + 200
