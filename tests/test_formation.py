"""formation_v0: PettingZoo checkers, TorchRL wrapping, determinism, bounds, the Kanayama baseline, errors."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import torch
from pettingzoo.test import api_test, max_cycles_test, parallel_api_test, parallel_seed_test

from mrt_envs import formation_v0
from mrt_envs.baselines import Kanayama
from mrt_envs.maps import GROUP_CLEARANCE_MM, footprint_cells, rasterise
from mrt_envs.mission import MissionConfig, MissionMap, default_offsets

INFO_KEYS = {
    "formation_errors_mm",
    "distance_error_mm",
    "collision",
    "leader_progress",
    "is_success",
    "episode_error_mean_mm",
    "episode_error_max_mm",
    "episode_error_min_mm",
    "rms_line_error_mm",
    "episode_rms_line_error_mm",
}


def run_kanayama(env, seed: int) -> dict:
    """One episode under the Kanayama baseline: mean |line error|, success, steps, contains checks."""
    policy = Kanayama(robot=env.robot)
    obs, infos = env.reset(seed=seed)
    lines, steps = [], 0
    while env.agents:
        batch = torch.as_tensor(np.stack([obs[a] for a in env.agents]))
        act = policy(batch).numpy()
        obs, _, _, _, infos = env.step({a: act[i] for i, a in enumerate(env.agents)})
        assert all(env.observation_space(a).contains(o) for a, o in obs.items()), obs
        lines.append(np.abs(infos["robot_0"]["formation_errors_mm"]))
        steps += 1
    return {
        "mean_line_mm": float(np.mean(lines)),
        "success": infos["robot_0"]["is_success"],
        "steps": steps,
        "episode_mean_mm": [infos[a]["episode_error_mean_mm"] for a in infos],
    }


# ----------------------------------------------------------------------------- official checkers


def test_parallel_api():
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the checker reports API slips as warnings: there must be none
        parallel_api_test(formation_v0.parallel_env(obs_mode="extended", neighbours=True), num_cycles=200)


def test_parallel_seed():
    parallel_seed_test(lambda: formation_v0.parallel_env(obs_mode="extended", disturbance=True), num_cycles=50)


def test_max_cycles():
    max_cycles_test(formation_v0)


def test_aec_api():
    env = formation_v0.env(obs_mode="extended")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # api_test reports style problems as warnings: there must be none
        api_test(env, num_cycles=50)
    raw = formation_v0.raw_env()
    assert raw.unwrapped is not raw and raw.unwrapped.metadata["name"] == "formation_v0"


def test_metadata_and_spaces():
    env = formation_v0.parallel_env()
    assert env.metadata["name"] == "formation_v0" and env.metadata["is_parallelizable"]
    assert env.possible_agents == ["robot_0", "robot_1", "robot_2"]
    for a in env.possible_agents:
        assert env.observation_space(a) is env.observation_space(a)
        assert env.action_space(a) is env.action_space(a)
        assert env.observation_space(a).shape == (2,) and env.observation_space(a).dtype == np.float32
        np.testing.assert_allclose(env.action_space(a).high, [200.0, 2.0])
    ext = formation_v0.parallel_env(obs_mode="extended", neighbours=True)
    assert ext.observation_space("robot_0").shape == (7 + 2 * 2,)
    ext.reset(seed=3)
    assert ext.state().shape == ext.state_space.shape == (3 + 5 * 3 + 2,)
    assert ext.state_space.contains(ext.state())


def test_documented_bounds():
    # the numbers quoted in the FormationEnv docstring
    tri = formation_v0.parallel_env(obs_mode="extended", neighbours=True)
    assert tri.bounds["reach_mm"] == pytest.approx(270.0) and tri.bounds["far_mm"] == pytest.approx(780.0)
    space = tri.observation_space("robot_0")
    np.testing.assert_allclose(space.high[:7], [270.0, math.pi, 270.0, 270.0, math.pi, 200.0, 1.0], rtol=1e-6)
    np.testing.assert_allclose(space.low[7:], -780.0, rtol=1e-6)
    assert tri.core.leader.cfg.turn_max_rad_s == pytest.approx(1.0)
    big = formation_v0.parallel_env(num_robots=16)
    assert big.bounds["far_mm"] == pytest.approx(1155.1, abs=0.1)
    assert big.core.leader.cfg.turn_max_rad_s == pytest.approx(0.39, abs=0.005)
    assert big.core.source.cfg.map.num_obstacles == 1 and tri.core.source.cfg.map.num_obstacles == 3


def test_every_reset_finds_a_clear_group_path():
    env = formation_v0.parallel_env()
    border_mm = env.core.source.cfg.border_cells * 50.0
    for seed in range(40):
        env.reset(seed=seed)
        wp = env.core.leader.paths.wp[0, : int(env.core.leader.paths.count[0])]
        assert (wp >= border_mm).all() and (wp[:, 0] <= 2000 - border_mm).all() and (wp[:, 1] <= 1200 - border_mm).all()
        ref = env.core.references()[0]
        assert (ref >= 50.0).all() and (ref[:, 0] <= 1950).all() and (ref[:, 1] <= 1150).all()


# ----------------------------------------------------------------------------- TorchRL


@pytest.mark.filterwarnings("ignore:PettingZoo in TorchRL is tested")
def test_torchrl_wrapper_rollout():
    from torchrl.envs import PettingZooWrapper
    from torchrl.envs.utils import MarlGroupMapType

    env = PettingZooWrapper(
        env=formation_v0.parallel_env(obs_mode="extended", max_cycles=50),
        group_map=MarlGroupMapType.ALL_IN_ONE_GROUP,
    )
    env.set_seed(0)
    torch.manual_seed(0)  # the rollout's random actions come from torch's global RNG: fixed, whatever ran before
    td = env.rollout(10)
    assert td["agents", "observation"].shape == (10, 3, 7)
    assert td["agents", "action"].shape == (10, 3, 2)
    assert td["next", "agents", "reward"].shape == (10, 3, 1)
    assert td["next", "agents", "info", "formation_errors_mm"].shape == (10, 3, 3)
    assert td["next", "agents", "info", "leader_progress"].shape == (10, 3)
    assert ("next", "done") in td.keys(True) and ("next", "agents", "done") in td.keys(True)


# ----------------------------------------------------------------------------- determinism, bounds, infos


def _rollout(env, seed: int, steps: int) -> list:
    obs, _ = env.reset(seed=seed)
    for i, a in enumerate(env.possible_agents):
        env.action_space(a).seed(seed + i)
    out = [obs]
    for _ in range(steps):
        if not env.agents:
            break
        step = env.step({a: env.action_space(a).sample() * 0.3 for a in env.agents})
        out.append(step)
    return out


def _same(x, y) -> bool:
    if isinstance(x, dict):
        return x.keys() == y.keys() and all(_same(x[k], y[k]) for k in x)
    if isinstance(x, (tuple, list)):
        return len(x) == len(y) and all(_same(a, b) for a, b in zip(x, y))
    return bool(np.array_equal(np.asarray(x), np.asarray(y)))


def test_same_seed_same_episode():
    kw = dict(num_robots=4, obs_mode="extended", disturbance=True)
    a = _rollout(formation_v0.parallel_env(**kw), 11, 30)
    b = _rollout(formation_v0.parallel_env(**kw), 11, 30)
    c = _rollout(formation_v0.parallel_env(**kw), 12, 30)
    assert _same(a, b)
    assert not _same(a[0], c[0])


def test_observations_inside_the_box():
    # random full-range actions drive robots off until the episode aborts: the worst case for the bounds
    env = formation_v0.parallel_env(num_robots=5, obs_mode="extended", neighbours=True, disturbance=True)
    for seed in range(6):
        obs, _ = env.reset(seed=seed)
        for i, a in enumerate(env.possible_agents):
            env.action_space(a).seed(100 * seed + i)
        while True:
            assert all(env.observation_space(a).contains(o) for a, o in obs.items()), obs
            assert env.state_space.contains(env.state())
            if not env.agents:
                break
            obs, *_ = env.step({a: env.action_space(a).sample() for a in env.agents})


def test_reset_infos_and_episode_end():
    env = formation_v0.parallel_env(max_cycles=5)
    obs, infos = env.reset(seed=0)
    assert set(obs) == set(infos) == set(env.possible_agents)
    for info in infos.values():
        assert set(info) == INFO_KEYS
        assert info["formation_errors_mm"].shape == (3,)
        assert info["episode_error_max_mm"] == 0.0
    zero = {a: np.zeros(2, np.float32) for a in env.agents}
    for t in range(5):
        obs, rew, term, trunc, infos = env.step(zero)
        assert set(rew) == set(term) == set(trunc) == set(infos) == set(env.possible_agents)
        assert all(set(i) == INFO_KEYS for i in infos.values())
    assert all(trunc.values()) and not any(term.values())
    assert env.agents == []
    # the same line errors for everybody; episode statistics ordered
    np.testing.assert_array_equal(infos["robot_0"]["formation_errors_mm"], infos["robot_2"]["formation_errors_mm"])
    i1 = infos["robot_1"]
    assert i1["episode_error_min_mm"] <= i1["episode_error_mean_mm"] <= i1["episode_error_max_mm"]
    with pytest.raises(RuntimeError, match="episode is over"):
        env.step(zero)


def test_render_rgb_array():
    env = formation_v0.parallel_env(render_mode="rgb_array")
    env.reset(seed=1)
    env.step({a: np.array([50.0, 0.0], np.float32) for a in env.agents})
    img = env.render()
    assert img.dtype == np.uint8 and img.shape == (480, 800, 3)
    with pytest.warns(UserWarning, match="render_mode"):
        assert formation_v0.parallel_env().render() is None  # no render_mode: a warning, no frame
    env.close()


# ----------------------------------------------------------------------------- baseline


def test_kanayama_holds_the_triangle():
    # Measured (seeds 0-7, "extended"): mean |line error| 1.4-7.6 mm per episode, all succeed.
    env = formation_v0.parallel_env(obs_mode="extended")
    runs = [run_kanayama(env, seed) for seed in range(4)]
    assert max(r["mean_line_mm"] for r in runs) < 25.0, runs
    assert sum(r["success"] for r in runs) >= 3, runs


def test_the_envs_maps_are_the_missions_group_grids_but_the_missions_wall_border():
    """The footprint rule (issue 12): one function (`mrt_envs.maps.footprint_cells`) and one
    clearance (`GROUP_CLEARANCE_MM`) for the env's maps and the mission's group grid (4 cells off
    the obstacles for the triangle), so every leader path the mission can plan is one the env
    trains on. The mission keeps that clearance off the edges too (a border of 4 cells, session
    24's phase-4 robots over an edge), the env its footprint's 3: its grids are the mission's
    plus the ring of cells 3 off the edges, the maps its bundled formation policy trained on."""
    env = formation_v0.parallel_env()
    src = env.core.source.cfg
    assert MissionConfig().group_clearance_mm == GROUP_CLEARANCE_MM
    k, border = footprint_cells(default_offsets(None), env.robot, GROUP_CLEARANCE_MM)
    assert (k, border) == (4, 3) and (src.map.inflate_cells, src.border_cells) == (k, border)
    for seed in range(3):
        env.reset(seed=seed)
        rects = env.core.obstacles[0]
        env_free = ~rasterise(src.map, rects.unsqueeze(0), border_cells=src.border_cells)[0].numpy()
        wider = ~rasterise(src.map, rects.unsqueeze(0), border_cells=src.border_cells + 1)[0].numpy()
        mission_free = MissionMap.from_obstacles(rects, src.map).free_group
        assert np.array_equal(mission_free, wider) and not np.array_equal(mission_free, env_free)
        assert not (mission_free & ~env_free).any()  # no cell the env's maps block
        cells = (env.core.leader.paths.wp[0, : int(env.core.leader.paths.count[0])] // 50.0).long()
        assert env_free[cells[:, 1], cells[:, 0]].all()


def test_sixteen_robots():
    env = formation_v0.parallel_env(num_robots=16, obs_mode="extended", neighbours=True)
    assert len(env.possible_agents) == 16 and env.observation_space("robot_15").shape == (7 + 30,)
    offsets = env.core.offsets.numpy()
    gaps = np.linalg.norm(offsets - np.roll(offsets, 1, axis=0), axis=1)
    assert gaps.min() >= 2.4 * env.robot.radius_mm - 1e-3
    assert env.core.source.cfg.map.inflate_cells == math.ceil((np.linalg.norm(offsets, axis=1).max() + 50.0 + GROUP_CLEARANCE_MM) / 50.0 - 0.5)
    run = run_kanayama(env, seed=2)
    assert run["mean_line_mm"] < 25.0 and run["success"], run
    ref = env.core.references()[0].numpy()
    assert (ref > 0).all() and (ref[:, 0] < 2000).all() and (ref[:, 1] < 1200).all()


def test_custom_offsets():
    offsets = [(150.0, 0.0), (0.0, -150.0), (0.0, 150.0), (-150.0, 0.0)]
    env = formation_v0.parallel_env(offsets_mm=offsets, obs_mode="extended")
    assert env.possible_agents == [f"robot_{i}" for i in range(4)]
    np.testing.assert_allclose(env.core.offsets.numpy(), offsets)
    obs, infos = env.reset(seed=0)
    assert infos["robot_0"]["formation_errors_mm"].shape == (4,)


# ----------------------------------------------------------------------------- errors


def test_bad_input_errors():
    with pytest.raises(TypeError, match=r"unknown keyword argument.*'bogus'.*max_cycles"):
        formation_v0.parallel_env(bogus=1)
    with pytest.raises(TypeError, match="max_cycles"):
        formation_v0.parallel_env(max_steps=10)
    with pytest.raises(ValueError, match="shape"):
        formation_v0.parallel_env(offsets_mm=[(0.0, 0.0, 1.0), (200.0, 0.0, 0.0)])
    with pytest.raises(ValueError, match="finite"):
        formation_v0.parallel_env(offsets_mm=[(0.0, 0.0), (math.nan, 0.0)])
    with pytest.raises(ValueError, match="overlap"):
        formation_v0.parallel_env(offsets_mm=[(0.0, 0.0), (60.0, 0.0)])
    with pytest.raises(ValueError, match="3 offsets"):
        formation_v0.parallel_env(num_robots=2, offsets_mm=[(0.0, 0.0), (200.0, 0.0), (0.0, 200.0)])
    with pytest.raises(ValueError, match="does not fit"):
        formation_v0.parallel_env(formation_radius_mm=700.0)
    with pytest.raises(ValueError, match="num_robots"):
        formation_v0.parallel_env(num_robots=1)
    with pytest.raises(ValueError, match="max_cycles"):
        formation_v0.parallel_env(max_cycles=0)
    with pytest.raises(ValueError, match="render_mode"):
        formation_v0.parallel_env(render_mode="human")

    env = formation_v0.parallel_env()
    ok = {a: np.zeros(2, np.float32) for a in env.possible_agents}
    with pytest.raises(RuntimeError, match="before reset"):
        env.step(ok)
    with pytest.raises(RuntimeError, match="before reset"):
        env.state()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"invalid action for \['robot_1'\].*NaN"):
        env.step({**ok, "robot_1": np.array([math.nan, 0.0])})
    with pytest.raises(ValueError, match=r"invalid action for \['robot_2'\].*outside the bounds.*clip"):
        env.step({**ok, "robot_2": np.array([500.0, 0.0])})
    with pytest.raises(ValueError, match=r"robot_0 has shape \(3,\)"):
        env.step({**ok, "robot_0": np.zeros(3)})
    with pytest.raises(ValueError, match=r"missing \['robot_2'\]"):
        env.step({"robot_0": ok["robot_0"], "robot_1": ok["robot_1"]})
    env.step(ok)  # the env is still usable after the rejected actions
