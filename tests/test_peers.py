"""benchmarks/peers.py on tiny budgets: the interleaving, the held-out episodes every method shares,
SB3's copy of our network and settings, and each part end to end. The tests that need the peers
(``pip install -e ".[peers]"``) skip without them."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch
from tensordict.nn import TensorDictModuleBase

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import peers  # noqa: E402

from mrt_train.algorithms.demos import ExpertPolicy  # noqa: E402
from mrt_train.config import load_config  # noqa: E402

# a GridPath run that starts learning within a second: 8 envs, batches of 64 frames
TINY_GRID = ["env.num_envs=8", "collector.frames_per_batch=64", "collector.learning_starts=64",
             "buffer.capacity=2000", "optim.updates_per_batch=1", "logger.eval_episodes=2", "logger.eval_num_envs=2"]


def test_alternate_runs_abba_and_pairs_ratios_run_by_run():
    calls = []

    def make(method, value):
        def fn(r):
            calls.append((r, method))
            return {"method": method, "x": value * (r + 1)}
        return fn

    records = peers.alternate(3, make("ours", 2.0), make("peer", 1.0))
    assert calls == [(0, "ours"), (0, "peer"), (1, "peer"), (1, "ours"), (2, "ours"), (2, "peer")]
    assert all({"load_before", "load_after", "side", "run"} <= set(r) for r in records)
    assert peers.paired_ratios(records, "ours", "peer", "x") == [2.0, 2.0, 2.0]


class RandomPolicy(TensorDictModuleBase):
    in_keys, out_keys = ["observation"], ["action"]

    def forward(self, td):
        return td.set("action", torch.randint(0, 8, td.batch_size))


def test_held_out_gives_every_policy_the_same_gridpath_episodes():
    """One episode per world: A*'s optimal return matches episode by episode for two different
    policies, and A* itself scores exactly the optimal return on each."""
    cfg = load_config("gridpath_fast")
    expert = peers.held_out(ExpertPolicy(), cfg.env, 123, 12)
    random = peers.held_out(RandomPolicy(), cfg.env, 123, 12)
    assert expert["episodes"] == random["episodes"] == 12
    assert expert["optimal_returns"] == random["optimal_returns"]
    assert expert["success_rate"] == 1.0 and expert["optimality_gap"] == pytest.approx(0.0, abs=1e-4)
    assert random["success_rate"] < 1.0 and random["success_ci"][0] <= random["success_rate"] <= random["success_ci"][1]
    other = peers.held_out(ExpertPolicy(), cfg.env, 124, 12)
    assert other["optimal_returns"] != expert["optimal_returns"]  # the seed picks the episodes


def test_sb3_dqn_learns_our_network_with_the_presets_settings():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import DQN

    from mrt_train.algorithms.dqn import make_q_network
    from mrt_train.common import make_env

    cfg = load_config("gridpath_fast")
    settings = peers.sb3_dqn_settings(cfg)
    # 12 gradient steps per 1,024 frames (8 steps of 128 envs); a target copy every 250 gradient steps
    assert settings["train_freq"] == (8, "step") and settings["gradient_steps"] == 12
    assert settings["target_update_interval"] == round(250 / 12 * 1024)
    venv = peers.sb3_vec_env(cfg.env.id, 2, 0, dict(cfg.env.kwargs))
    model = DQN("MlpPolicy", venv, device="cpu", **{**settings, "buffer_size": 100})
    ours = make_q_network(cfg, make_env(cfg.env, 0, num_envs=1))
    shapes = lambda net: sorted(tuple(p.shape) for p in net.parameters())  # noqa: E731
    assert shapes(model.q_net) == shapes(ours)
    obs = torch.as_tensor(venv.reset())
    assert model.q_net(obs.float()).shape == (2, 8)
    venv.close()


def test_gridpath_part_end_to_end_on_a_tiny_budget():
    pytest.importorskip("stable_baselines3")
    out = peers.gridpath_runs(1.0, 1, 6, ours_overrides=TINY_GRID)
    assert out["same_episodes"] and out["num_envs"] == 8
    assert [r["method"] for r in out["runs"]] == ["gridpath_fast", "sb3_dqn"]
    for r in out["runs"]:
        assert r["frames"] > 0 and r["fps_cpu"] > 0 and r["episodes"] == 6 and 0 <= r["success_rate"] <= 1
    assert len(out["fps_ratio_by_run"]) == 1
    head = {"commit": "abc", "load_before": 1.0, "load_after": 1.5, "command": "peers.py", "date": "today"}
    lines = peers.section_lines({"machine": "test", "gridpath": {**head, **out}})
    assert sum(line.startswith("| gridpath_fast |") or line.startswith("| sb3_dqn |") for line in lines) == 2


def test_pathfollow_part_end_to_end_on_a_tiny_budget():
    pytest.importorskip("stable_baselines3")
    out = peers.pathfollow_runs(1.0, 1, 3)
    for alg in ("ppo", "sac"):
        runs = out["algorithms"][alg]["runs"]
        assert {r["method"] for r in runs} == {peers.OURS_PATH[alg], f"sb3_{alg}"}
        for r in runs:
            assert r["frames"] > 0 and r["episodes"] == 3 and r["distance_error_mean_mm"] >= 0
        from omegaconf import OmegaConf

        sb3 = next(r for r in runs if r["method"] == f"sb3_{alg}")  # SB3 learns on our preset's env
        assert sb3["train_kwargs"] == OmegaConf.to_container(load_config(peers.OURS_PATH[alg]).env.kwargs)
    head = {"commit": "abc", "load_before": 1.0, "load_after": 1.5, "command": "peers.py", "date": "today"}
    assert any("sb3_sac" in line for line in peers.section_lines({"pathfollow": {**head, **out}}))


def test_vmas_part_times_both_envs():
    pytest.importorskip("vmas")
    out = peers.vmas_rates([8], 2, budget=160)
    w = out["worlds"]["8"]
    assert w["steps_per_run"] == 20 and all(len(v) == 2 for v in w["rates"].values())
    m = w["median"]
    assert min(m.values()) > 0
    assert w["ratio_mrt_over_vmas"] == pytest.approx(m["mrt formation core"] / m["vmas navigation (3 agents)"])


def test_path_wrap_scales_like_pathfollow_fast():
    pytest.importorskip("stable_baselines3")
    import gymnasium as gym
    import numpy as np

    import mrt_envs  # noqa: F401

    scale = peers.path_obs_scale()
    raw, wrapped = gym.make("mrt_envs/PathFollow-v0"), peers.path_wrap(gym.make("mrt_envs/PathFollow-v0"), scale)
    o_raw, _ = raw.reset(seed=3)
    o, _ = wrapped.reset(seed=3)
    assert scale == list(load_config("pathfollow_fast").env.obs_scale)
    assert np.allclose(o, o_raw * np.array(scale, dtype=np.float32))
    assert np.allclose(wrapped.action_space.low, -1) and np.allclose(wrapped.action_space.high, 1)


def test_the_sb3_env_text_uses_the_recorded_reward_shift_not_todays_preset():
    base = {"preset": "pathfollow_best", "sb3_train_kwargs": {"max_steps": 400}, "sb3_obs_scale": [1.0]}
    said = peers._sb3_env_text({"algorithms": {"ppo": {**base, "preset_reward_shift": -2.5}}})
    assert "reward_shift: -2.5" in said  # the preset says -1 today
    assert "reward_shift" not in peers._sb3_env_text({"algorithms": {"ppo": {**base, "preset_reward_shift": 0.0}}})
    assert "not recorded" in peers._sb3_env_text({"algorithms": {"ppo": base}})


def test_report_rewrites_the_section_from_the_saved_record_only(tmp_path, monkeypatch):
    written = {}
    monkeypatch.setattr(peers, "write_section", lambda name, lines: written.setdefault(name, lines))
    assert peers.main(["--report", "--out", str(peers.RESULTS_JSON)]) == 0
    assert any("SB3" in line for line in written["peers"])
    with pytest.raises(SystemExit):
        peers.main(["--report", "--out", str(tmp_path / "none.json")])
