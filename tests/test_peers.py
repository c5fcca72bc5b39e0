"""benchmarks/peers.py on tiny budgets: the interleaving, the held-out episodes every method shares,
SB3's copy of our network and settings, and each part end to end. The tests that need the peers
(``pip install -e ".[peers]"``) skip without them."""

from __future__ import annotations

import functools
import sys
import time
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
        ours = next(r for r in runs if r["method"] == peers.OURS_PATH[alg])  # both scored on the task's env
        assert ours["eval_kwargs"] == sb3["eval_kwargs"] and "cross_track_weight" not in ours["eval_kwargs"]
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
    monkeypatch.setattr(peers, "curve_figures", lambda record: [])  # the repo's PNGs stay as they are
    assert peers.main(["--report", "--out", str(peers.RESULTS_JSON)]) == 0
    assert any("SB3" in line for line in written["peers"])
    with pytest.raises(SystemExit):
        peers.main(["--report", "--out", str(tmp_path / "none.json")])


def _burn(cpu_s: float) -> None:
    """Spends ``cpu_s`` of this process's CPU time (the snapshots' clock)."""
    end = time.process_time() + cpu_s
    while time.process_time() < end:
        pass


def test_snapshots_copy_the_weights_once_per_interval_and_the_curve_puts_the_final_ones_back():
    net = torch.nn.Linear(2, 1, bias=False)
    snaps = peers.Snapshots(0.02)
    snaps.attach(net)
    snaps.begin()
    snaps(10)  # before the first interval: nothing
    assert snaps.points == []
    for value, frames in ((1.0, 20), (2.0, 30)):
        with torch.no_grad():
            net.weight.fill_(value)
        _burn(0.05)  # more than two intervals: still one copy per call
        snaps(frames)
    with torch.no_grad():
        net.weight.fill_(3.0)
    snaps(30)  # the last batch's frames again, within the interval: no copy
    snaps.stop(30)
    assert [p["frames"] for p in snaps.points] == [20, 30]
    assert [float(p["state"]["weight"][0, 0]) for p in snaps.points] == [1.0, 2.0]  # copies, not views
    assert snaps.points[0]["cpu_s"] < snaps.points[1]["cpu_s"] <= snaps.end["cpu_s"]

    seen = []

    def evaluate():
        seen.append(float(net.weight[0, 0]))
        return {"success_rate": float(net.weight[0, 0]) / 4, "reward_mean": 0.0, "other": 1}

    points = peers.curve(snaps, evaluate, {"success_rate": 0.75, "cpu_s": 99.0, "wall_s": 99.0, "frames": 30})
    # the snapshot at the end's frames is the final policy: scored once, as the final point
    assert seen == [1.0] and [p["frames"] for p in points] == [20, 30]
    assert points[0]["success_rate"] == 0.25 and "other" not in points[0]
    assert points[-1]["final"] and points[-1]["success_rate"] == 0.75 and points[-1]["cpu_s"] == snaps.end["cpu_s"]
    assert float(net.weight[0, 0]) == 3.0  # the final weights are back
    with pytest.raises(ValueError, match="snapshot interval"):
        peers.Snapshots(-1.0)


def test_time_to_needs_every_condition_of_a_target_at_once():
    points = [{"cpu_s": 10.0, "frames": 100, "success_rate": 0.5, "tracking_error_mean_mm": 1.0},
              {"cpu_s": 20.0, "frames": 200, "success_rate": 0.96, "tracking_error_mean_mm": 4.0},
              {"cpu_s": 30.0, "frames": 300, "success_rate": 0.97, "tracking_error_mean_mm": 2.5}]
    success = (("success_rate", 0.95, True),)
    both = (("success_rate", 0.95, True), ("tracking_error_mean_mm", 3.0, False))
    assert peers.time_to(points, success) == {"cpu_s": 20.0, "frames": 200}
    assert peers.time_to(points, both) == {"cpu_s": 30.0, "frames": 300}  # not the 1 mm of a failing policy
    assert peers.time_to(points, (("success_rate", 0.99, True),)) is None
    assert peers.target_text(both) == "success >= 0.95 and cross-track error <= 3 mm"


def test_the_time_to_quality_table_says_who_got_there_first_and_the_figure_is_drawn(tmp_path):
    def run(method, r, curve):
        return {"method": method, "run": r, "curve": [{"cpu_s": c, "frames": f, "success_rate": s} for c, f, s in curve]}

    runs = [run("ours", 0, [(30, 1000, 0.5), (60, 2000, 0.92), (90, 3000, 0.96)]),
            run("peer", 0, [(30, 900, 0.4), (60, 1800, 0.7), (120, 3600, 0.93)]),
            run("peer", 1, [(30, 900, 0.91), (60, 1800, 0.92)]),
            run("ours", 1, [(30, 1000, 0.8), (60, 2000, 0.9)])]
    targets = [[["success_rate", 0.9, True]], [["success_rate", 0.95, True]]]
    lines = peers.curve_lines(runs, targets, "ours", "peer", 30, 500, "x.png")
    assert "| ours | 0 | 60 (2,000) | 90 (3,000) | 3 |" in lines
    assert "| peer | 0 | 120 (3,600) | not reached | 3 |" in lines
    verdict = lines[-1]
    # >= 0.9: run 0 ours first (60 vs 120 CPU-s), run 1 the peer (30 vs 60); >= 0.95: only ours reached it
    assert "success >= 0.9: ours first in 1 of 2 pairs; where both did, the peer took 2.00x, 0.50x ours" in verdict
    assert "success >= 0.95: ours first in 1 of 2 pairs." in verdict
    assert peers.curve_lines([run("ours", 0, [(30, 1, 0.5)])], targets, "ours", "peer", 30, 5, "x") == []
    assert peers.plot_curves(runs, "ours", tmp_path / "c.png", "test") == tmp_path / "c.png"
    assert (tmp_path / "c.png").stat().st_size > 1000


def test_our_trainer_gives_the_snapshots_its_weights_along_the_run():
    """A GridPath run of a few seconds: the points come in order of frames and CPU time, and each
    scores on the held-out episodes with its own weights (the untrained start differs from the end)."""
    snaps = peers.Snapshots(0.5)
    cfg, policy, rec = peers.train_ours("gridpath_fast", 4.0, 0, TINY_GRID, snapshots=snaps)
    frames = [p["frames"] for p in snaps.points]
    assert len(frames) >= 2 and frames == sorted(frames) and frames[-1] <= rec["frames"] == snaps.end["frames"]
    first = snaps.points[0]["state"]
    final = {k: v.clone() for k, v in policy.state_dict().items()}
    assert any(not torch.equal(first[k], final[k]) for k in final)  # it trained between the points
    score = functools.partial(peers.held_out, policy, cfg.env, 123, 4)
    points = peers.curve(snaps, score, {**rec, **score()})
    assert all(0 <= p["success_rate"] <= 1 for p in points) and points[-1]["final"]
    assert all(torch.equal(v, final[k]) for k, v in policy.state_dict().items())


def test_each_gridpath_preset_keeps_its_own_part_section_and_figure():
    assert peers.grid_key(peers.GRID_PRESET) == "gridpath"
    assert peers.grid_key("gridpath_fast_margin") == "gridpath/gridpath_fast_margin"
    assert peers.grid_figure("gridpath_fast_margin").name == "peers_gridpath_gridpath_fast_margin_curve.png"
    record = {"gridpath/gridpath_fast_margin": {"preset": "gridpath_fast_margin"}, "vmas": {},
              "gridpath": {"preset": peers.GRID_PRESET}}
    assert [g["preset"] for g in peers.gridpath_parts(record)] == [peers.GRID_PRESET, "gridpath_fast_margin"]
    cfg = load_config("gridpath_fast_margin")  # the peer's task and replay ratio, gridpath_best's margin
    fast = load_config(peers.GRID_PRESET)
    assert cfg.env.kwargs == fast.env.kwargs  # and the same sampled transitions per collected frame:
    assert cfg.optim.updates_per_batch * cfg.buffer.batch_size == fast.optim.updates_per_batch * fast.buffer.batch_size
    assert cfg.demo.margin_loss and cfg.demo.margin_states == "all" and cfg.network.frames == 1
