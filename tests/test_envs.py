"""The Gymnasium envs, their TorchRL batched twins, and the baselines that solve them."""

import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from torchrl.envs.utils import check_env_specs

import mrt_envs
from mrt_envs.baselines import Kanayama, PurePursuit
from mrt_envs.core.grid import GridPathCore
from mrt_envs.torchrl_envs import BATCHED

GYM_IDS = list(mrt_envs.ENV_IDS)


@pytest.mark.filterwarnings("ignore::UserWarning")
@pytest.mark.parametrize("env_id", GYM_IDS)
def test_gymnasium_checker(env_id):
    env = gym.make(env_id)
    check_env(env.unwrapped, skip_render_check=False)


@pytest.mark.parametrize("env_id, kwargs", [(i, {}) for i in GYM_IDS] + [("mrt_envs/PathFollow-v0", {"obs_mode": "extended", "disturbance": True})])
def test_observations_stay_in_the_documented_space(env_id, kwargs):
    env = gym.make(env_id, **kwargs)
    obs, _ = env.reset(seed=3)
    for _ in range(200):
        assert env.observation_space.contains(obs), obs
        obs, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            obs, _ = env.reset()


@pytest.mark.parametrize("env_id", GYM_IDS)
def test_same_seed_same_rollout(env_id):
    def rollout(seed):
        env = gym.make(env_id)
        env.action_space.seed(seed)
        obs, _ = env.reset(seed=seed)
        out = [obs.copy()]
        for _ in range(60):
            obs, r, term, trunc, _ = env.step(env.action_space.sample())
            out.append(np.append(obs.ravel().astype(np.float64), r))
            if term or trunc:
                obs, _ = env.reset()
        return out

    a, b, c = rollout(5), rollout(5), rollout(6)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not all(np.array_equal(x, y) for x, y in zip(a, c))


@pytest.mark.parametrize("env_id, steps", [("mrt_envs/GridPath-v0", 1000), ("mrt_envs/PathFollow-v0", 400),
                                           ("mrt_envs/PointFollow-v0", 400)])
def test_time_limits_are_the_thesis_max_steps(env_id, steps):
    """"Max step" of tables 3.4-3.6 (1000) and 3.7-3.9 (400, path and point following), the same
    in the Gymnasium registration and the batched view."""
    assert gym.spec(env_id).max_episode_steps == steps == mrt_envs.TIME_LIMITS[env_id]
    assert mrt_envs.make_batched(env_id, 2).core.max_steps == steps


def test_envs_import_and_step_without_the_optional_packages():
    """`pip install mrt` without extras: mrt_envs imports and every env steps with OpenCV, pyserial,
    matplotlib and imageio absent (they come with the `render` / `deploy` extras)."""
    code = """
import importlib.abc, sys
class Absent(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in {'cv2', 'serial', 'matplotlib', 'imageio'}:
            raise ImportError(f'{name} is not installed')
sys.meta_path.insert(0, Absent())
import gymnasium, mrt_envs
from mrt_envs import formation_v0
for env_id in mrt_envs.ENV_IDS:
    env = gymnasium.make(env_id)
    env.reset(seed=0)
    env.step(env.action_space.sample())
par = formation_v0.parallel_env()
par.reset(seed=0)
par.step({a: par.action_space(a).sample() for a in par.agents})
mrt_envs.make_batched('mrt_envs/GridPath-v0', 2).rollout(3)
from mrt_envs.mission import run_mission
assert run_mission(3).success
env = gymnasium.make('mrt_envs/GridPath-v0', render_mode='rgb_array')
env.reset(seed=0)
try:
    env.render()
    raise AssertionError('rendered without OpenCV')
except ImportError as err:  # drawing names the extra that brings OpenCV
    assert 'mrt[render]' in str(err), err
print('ok', 'cv2' in sys.modules)
"""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split() == ["ok", "False"]


def test_formation_time_limit_is_one_number_in_both_views():
    """60 s at 10 Hz: PettingZoo's max_cycles and the batched view's max_steps (mrt_envs.TIME_LIMITS)."""
    from mrt_envs import formation_v0

    limit = mrt_envs.TIME_LIMITS["mrt_envs/Formation-v0"]
    assert formation_v0.parallel_env().max_cycles == limit == mrt_envs.make_batched("mrt_envs/Formation-v0", 2).core.max_steps == 600


def test_grid_path_reward_table_3_3_and_time_limit():
    env = gym.make("mrt_envs/GridPath-v0")
    assert env.spec.max_episode_steps == 1000
    obs, info = env.reset(seed=0)
    assert obs.shape == (4, 43, 75) and obs.dtype == np.int8
    assert obs[3, 21, 37] == 2 and set(np.unique(obs)) <= {-1, 0, 1, 2}
    assert info["grid"].shape == (24, 40) and info["grid"][info["goal"]] == 1
    core = env.unwrapped.core
    goal = np.array(info["goal"])
    for _ in range(300):
        pos = core.pos[0].numpy().copy()
        a = env.action_space.sample()
        obs, r, term, trunc, info = env.step(a)
        new = core.pos[0].numpy()
        if np.array_equal(new, pos):
            assert r == -3.0  # obstacle or wall: the robot stays
        elif term:
            assert r == 0.0 and np.array_equal(new, goal)
        else:
            d = math.hypot(*(new - pos))
            expect = math.hypot(*(pos - goal)) - math.hypot(*(new - goal)) - d
            assert r == pytest.approx(expect, abs=1e-5)
        if term or trunc:
            break


def test_grid_path_expert_reaches_the_goal_with_the_optimal_return():
    env = gym.make("mrt_envs/GridPath-v0")
    for seed in range(30):
        obs, info = env.reset(seed=seed)
        total, steps = 0.0, 0
        while True:
            obs, r, term, trunc, nxt = env.step(info["expert_action"])
            total, steps, info = total + r, steps + 1, nxt
            if term or trunc:
                break
        assert term, f"seed {seed}: the A* expert did not reach the goal"
        assert total == pytest.approx(info["optimal_return"], abs=1e-4)


def test_grid_path_thesis_observation_is_upscaled():
    env = gym.make("mrt_envs/GridPath-v0", obs_mode="thesis")
    obs, _ = env.reset(seed=0)
    assert obs.shape == (4, 172, 300)
    compact = GridPathCore(1)
    compact.seed(0)
    compact.reset()
    small = compact.observation()[0].numpy()
    assert np.array_equal(obs[:, ::4, ::4], small)


def test_grid_path_crop_option_is_the_centre_of_the_default_crop():
    """`crop=(15, 23)` on an 8 x 12 map: the robot-centred window sees the whole map (the goal is in
    every frame), and equals the middle of the default 43 x 75 crop."""
    small = gym.make("mrt_envs/GridPath-v0", rows=8, cols=12, num_obstacles=2, min_start_goal_cells=5, crop=(15, 23))
    full = gym.make("mrt_envs/GridPath-v0", rows=8, cols=12, num_obstacles=2, min_start_goal_cells=5)
    assert small.observation_space.shape == (4, 15, 23)
    for seed in range(5):
        a, _ = small.reset(seed=seed)
        b, _ = full.reset(seed=seed)
        assert small.observation_space.contains(a)
        assert a[3, 7, 11] == 2 and (a[3] == 1).sum() == 1
        assert np.array_equal(a, b[:, 21 - 7:21 + 8, 37 - 11:37 + 12])
    with pytest.raises(ValueError, match="crop"):
        GridPathCore(1, crop=(14, 23))


def _last_info(env, controller, seed):
    """One episode of `controller` (obs tensor -> action tensor) on the Gymnasium env from
    `seed`: the info of its last step."""
    obs, _ = env.reset(seed=seed)
    while True:
        obs, _, term, trunc, info = env.step(controller(torch.from_numpy(obs)).numpy())
        if term or trunc:
            return info


def test_pure_pursuit_completes_path_following():
    env = gym.make("mrt_envs/PathFollow-v0", obs_mode="extended")
    pp = PurePursuit()
    successes = sum(_last_info(env, pp, seed)["is_success"] for seed in range(20))
    assert successes >= 19


def test_kanayama_tracks_the_moving_point():
    env = gym.make("mrt_envs/PointFollow-v0", obs_mode="extended")
    k = Kanayama()
    means = []
    for seed in range(10):
        info = _last_info(env, k, seed)
        assert info["is_success"], f"seed {seed}"
        means.append(info["episode_error_mm"]["mean"])
    assert np.mean(means) < 5.0


def test_batched_baselines_with_disturbance():
    env = mrt_envs.make_batched("mrt_envs/PathFollow-v0", 64, obs_mode="extended", disturbance=True)
    env.set_seed(0)
    pp = PurePursuit()
    td = env.reset()
    done = succ = 0
    for _ in range(300):
        td["action"] = pp(td["observation"])
        td, td_next = env.step_and_maybe_reset(td), None
        td, td_next = td
        done += int(td["next", "done"].sum())
        succ += int(td["next", "is_success"].sum())
        td = td_next
    assert done > 30 and succ / done > 0.9


@pytest.mark.parametrize("env_id", list(BATCHED))
def test_batched_specs_and_determinism(env_id):
    def rollout(seed):
        env = mrt_envs.make_batched(env_id, 6)
        env.set_seed(seed)
        torch.manual_seed(seed)
        return env.rollout(40, break_when_any_done=False)

    env = mrt_envs.make_batched(env_id, 6)
    env.set_seed(0)
    check_env_specs(env)
    a, b = rollout(1), rollout(1)
    assert (a == b).all()
    assert a.batch_size == (6, 40)


def test_batched_partial_reset_keeps_other_envs():
    env = mrt_envs.make_batched("mrt_envs/GridPath-v0", 4)
    env.set_seed(0)
    td = env.reset()
    goal_before = env.core.goal.clone()
    td["_reset"] = torch.tensor([[True], [False], [False], [False]])
    env.reset(td)
    assert torch.equal(env.core.goal[1:], goal_before[1:])
    assert not torch.equal(env.core.goal[0], goal_before[0])


def _step_summing(env, td, ret, finished):
    """Step the batched env on td["action"], add each unfinished env's reward to `ret` [B] and mark
    the terminated ones in `finished` [B] (both in place); the next step's td."""
    td = env.step(td)
    ret += td["next", "reward"].squeeze(-1) * (~finished)
    finished |= td["next", "terminated"].squeeze(-1)
    return td["next"].exclude("reward", "done", "terminated", "truncated")


def test_grid_batched_expert_and_optimal_return_keys():
    env = mrt_envs.make_batched("mrt_envs/GridPath-v0", 16)
    env.set_seed(2)
    td = env.reset()
    ret = torch.zeros(16)
    finished = torch.zeros(16, dtype=torch.bool)
    opt = td["optimal_return"].squeeze(-1).clone()
    for _ in range(80):
        td["action"] = td["expert_action"]
        td = _step_summing(env, td, ret, finished)
        if finished.all():
            break
    assert finished.all()
    assert torch.allclose(ret, opt, atol=1e-3)


def test_grid_optimal_actions_are_exactly_the_moves_on_shortest_paths():
    """Any of the `optimal_actions` at every step reaches A*'s return; every other legal move
    costs more (cost-to-go checked on the core's own table); `expert_action` is in the set."""
    from mrt_envs.geometry import ACTION_COSTS, ACTION_DELTAS

    env = mrt_envs.make_batched("mrt_envs/GridPath-v0", 32)
    env.set_seed(5)
    td = env.reset()
    gen = torch.Generator().manual_seed(0)
    ret, finished = torch.zeros(32), torch.zeros(32, dtype=torch.bool)
    opt = td["optimal_return"].squeeze(-1).clone()
    ties = 0
    core = env.core
    for _ in range(120):
        oa = td["optimal_actions"]
        assert oa.any(-1).all() and oa.gather(-1, td["expert_action"].unsqueeze(-1)).all()
        ties += int((oa.sum(-1) > 1).sum())
        pos, cost = core.pos, core.cost
        for i in range(0, 32, 8):  # the set against the cost-to-go of each neighbour
            if finished[i]:  # at the goal: no move is asked for
                continue
            r, c = pos[i].tolist()
            here = float(cost[i, r, c])
            for a, ((dr, dc), step) in enumerate(zip(ACTION_DELTAS, ACTION_COSTS)):
                rr, cc = r + dr, c + dc
                inside = 0 <= rr < cost.shape[1] and 0 <= cc < cost.shape[2]
                via = step + float(cost[i, rr, cc]) if inside and bool(core.free[i, rr, cc]) else float("inf")
                assert bool(oa[i, a]) == (abs(via - here) < 1e-3), (i, a, via, here)
        td["action"] = torch.multinomial(oa.float(), 1, generator=gen).squeeze(-1)
        td = _step_summing(env, td, ret, finished)
        if finished.all():
            break
    assert finished.all() and ties > 0
    assert torch.allclose(ret, opt, atol=1e-3)


# ---- bad input -------------------------------------------------------------------


@pytest.mark.parametrize("env_id", GYM_IDS)
def test_step_before_reset(env_id):
    env = gym.make(env_id, disable_env_checker=True).unwrapped
    with pytest.raises(RuntimeError, match="reset"):
        env.step(env.action_space.sample())


@pytest.mark.parametrize("env_id", GYM_IDS)
def test_unknown_keyword(env_id):
    with pytest.raises(TypeError, match="unknown keyword.*bogus"):
        gym.make(env_id, bogus=1)
    with pytest.raises(TypeError, match="unknown keyword"):
        mrt_envs.make_batched(env_id, 2, bogus=1)


@pytest.mark.parametrize("action", [8, -1, 2.5, np.array([1, 2]), True])
def test_grid_path_invalid_actions(action):
    env = gym.make("mrt_envs/GridPath-v0", disable_env_checker=True)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(action)


@pytest.mark.parametrize("env_id", ["mrt_envs/PathFollow-v0", "mrt_envs/PointFollow-v0"])
@pytest.mark.parametrize("action", [[float("nan"), 0.0], [1e4, 0.0], [0.0, -100.0], [1.0, 2.0, 3.0]])
def test_motion_invalid_actions(env_id, action):
    env = gym.make(env_id, disable_env_checker=True)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(np.array(action, dtype=np.float32))


def test_batched_invalid_actions_and_ids():
    env = mrt_envs.make_batched("mrt_envs/PathFollow-v0", 3)
    td = env.reset()
    td["action"] = torch.full((3, 2), float("inf"))
    with pytest.raises(ValueError, match="NaN or inf"):
        env.step(td)
    grid = mrt_envs.make_batched("mrt_envs/GridPath-v0", 2)
    td = grid.reset()
    td["action"] = torch.tensor([0, 9])
    with pytest.raises(ValueError, match="0..7"):
        grid.step(td)
    with pytest.raises(ValueError, match="unknown env id"):
        mrt_envs.make_batched("mrt_envs/Nope-v0", 2)
    with pytest.raises(ValueError, match="num_envs"):
        mrt_envs.make_batched("mrt_envs/GridPath-v0", 0)
    with pytest.raises(gym.error.Error):
        gym.make("mrt_envs/Nope-v0")


def test_impossible_map_through_the_env():
    with pytest.raises(ValueError, match="min_start_goal_cells"):
        gym.make("mrt_envs/GridPath-v0", min_start_goal_cells=100)
    with pytest.raises(ValueError, match="obs_mode"):
        gym.make("mrt_envs/GridPath-v0", obs_mode="pixels")


@pytest.mark.parametrize("env_id", GYM_IDS)
def test_render_rgb_array(env_id):
    env = gym.make(env_id, render_mode="rgb_array")
    env.reset(seed=0)
    env.step(env.action_space.sample())
    img = env.render()
    assert img.ndim == 3 and img.shape[2] == 3 and img.dtype == np.uint8
    assert img.std() > 5  # something was drawn


def test_held_observations_never_change_while_buffers_are_reused():
    """GridPathCore.observation's guarantee: a held observation, a view of it or a numpy array
    made from it never changes, while the memory of frame strips nobody holds any more is reused
    (held ones pin their strip; in between, none is held and released strips come back)."""
    core = GridPathCore(8, max_steps=30)
    core.seed(0)
    core.reset()
    g = torch.Generator().manual_seed(0)
    held, copies, strips, switches = [], [], set(), 0
    last = None
    for t in range(400):
        reward, term, trunc = core.step(torch.randint(0, 8, (8,), generator=g))
        obs = core.observation()
        ptr = obs.untyped_storage().data_ptr()
        switches += ptr != last
        strips.add(ptr)
        last = ptr
        keep = t < 100 or 250 <= t < 300
        if keep and t % 3 == 0:
            held.append(obs)
            copies.append(obs.clone())
        if keep and t % 5 == 0:
            view = obs[2:4, 1:]  # a view alone also pins the strip
            held.append(view)
            copies.append(view.clone())
        if keep and t % 7 == 0:
            array = obs.numpy()[5]  # and so does a numpy array made from it
            held.append(array)
            copies.append(array.copy())
        del obs
        done = term | trunc
        if done.any():
            core.reset(done)
    assert switches > len(strips)  # strips were reused
    for h, c in zip(held, copies):
        assert (h == c).all()
    assert len(held) > 50


def test_grid_numpy_and_torch_moves_agree():
    """Small CPU batches move through numpy views; both paths give identical rollouts."""
    cores = [GridPathCore(6, max_steps=40) for _ in range(2)]
    cores[1].numpy_step = False
    assert cores[0].numpy_step
    for core in cores:
        core.seed(3)
        core.reset()
    g = torch.Generator().manual_seed(0)
    for _ in range(120):
        action = torch.randint(0, 8, (6,), generator=g)
        a, b = (core.step(action) for core in cores)
        for x, y in zip(a, b):
            assert x.dtype == y.dtype
            torch.testing.assert_close(x, y, rtol=0, atol=0)
        assert torch.equal(cores[0].observation(), cores[1].observation())
        assert torch.equal(cores[0].steps, cores[1].steps)
        done = a[1] | a[2]
        if bool(done.any()):
            for core in cores:
                core.reset(done)


def test_grid_core_loads_a_given_map():
    from mrt_envs.maps import MapBatch, cost_to_go

    core = GridPathCore(2)
    free = torch.ones(2, 24, 40, dtype=torch.bool)
    free[:, 5:15, 20] = False
    start, goal = torch.tensor([[10, 2], [0, 0]]), torch.tensor([[10, 37], [23, 39]])
    maps = MapBatch(free, torch.zeros(2, 3, 4, dtype=torch.long), start, goal, cost_to_go(free, goal))
    core.load(torch.arange(2), maps)
    assert torch.equal(core.free, free) and torch.equal(core.start, start) and torch.equal(core.goal, goal)
    # the expert walks the given map to its goal with exactly the A* return
    for b in range(2):
        total, done = 0.0, False
        for _ in range(200):
            action = core.expert_action()
            reward, terminated, _ = core.step(action)
            total += float(reward[b])
            if bool(terminated[b]):
                done = True
                break
        assert done and abs(total - float(core.optimal_return[b])) < 1e-4
        core.load(torch.arange(2), maps)
    blocked = free.clone()
    blocked[0, :, 20] = False
    with pytest.raises(ValueError, match="unreachable"):
        core.load(torch.arange(2), MapBatch(blocked, maps.obstacles, start, goal, cost_to_go(blocked, goal)))
    with pytest.raises(ValueError, match="shape"):
        core.load(torch.arange(1), maps)


def test_grid_episode_ids_number_episodes_in_start_order():
    """GridPathCore.episode: the k-th episode the core started has id k (env order within a
    reset), carried through the TorchRL view's `episode` key and the core's state."""
    core = GridPathCore(4, max_steps=5)
    core.seed(0)
    core.reset()
    assert core.episode.tolist() == [1, 2, 3, 4]
    core.reset(torch.tensor([False, True, False, True]))
    assert core.episode.tolist() == [1, 5, 3, 6] and int(core.episodes_started) == 6
    other = GridPathCore(4, max_steps=5)
    other.load_state_dict(core.state_dict())
    other.reset(torch.tensor([True, False, False, False]))
    assert other.episode.tolist() == [7, 5, 3, 6]
    env = mrt_envs.make_batched("mrt_envs/GridPath-v0", 3)
    td = env.reset()
    assert td["episode"].tolist() == [[1], [2], [3]]
