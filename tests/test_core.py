"""World, geometry, planners and dynamics: the maths every env stands on."""

import heapq
import math

import numpy as np
import pytest
import torch

from mrt_envs.core.grid import GridPathCore
from mrt_envs.dynamics import (
    Actuation,
    DisturbanceConfig,
    RobotConfig,
    step_pose,
    twist_from_wheels,
    wheels_from_twist,
)
from mrt_envs.geometry import ACTION_COSTS, ACTION_DELTAS, ACTION_NAMES, compose, to_local, wrap_angle
from mrt_envs.maps import MapConfig, astar, cost_to_go, descend, path_cost, sample_maps


def dijkstra(free: np.ndarray, start, goal) -> float:
    """Plain Dijkstra written separately from both planners under test."""
    rows, cols = free.shape
    dist = {tuple(start): 0.0}
    heap = [(0.0, tuple(start))]
    while heap:
        d, (r, c) = heapq.heappop(heap)
        if (r, c) == tuple(goal):
            return d
        if d > dist.get((r, c), math.inf):
            continue
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                if dr == dc == 0:
                    continue
                nr, nc = r + dr, c + dc
                if 0 <= nr < rows and 0 <= nc < cols and free[nr, nc]:
                    nd = d + math.hypot(dr, dc)
                    if nd < dist.get((nr, nc), math.inf) - 1e-12:
                        dist[(nr, nc)] = nd
                        heapq.heappush(heap, (nd, (nr, nc)))
    return math.inf


def test_astar_and_cost_to_go_are_exact_on_many_maps():
    gen = torch.Generator().manual_seed(1)
    maps = sample_maps(MapConfig(), 150, gen)
    for i in range(150):
        free = maps.free[i].numpy()
        s, g = tuple(maps.start[i].tolist()), tuple(maps.goal[i].tolist())
        ref = dijkstra(free, s, g)
        path = astar(free, s, g)
        assert path is not None and path[0] == s and path[-1] == g
        assert all(free[r, c] for r, c in path)
        assert all(max(abs(a[0] - b[0]), abs(a[1] - b[1])) == 1 for a, b in zip(path, path[1:]))
        assert path_cost(path) == pytest.approx(ref, abs=1e-6)
        assert maps.cost_to_go[i, s[0], s[1]].item() == pytest.approx(ref, abs=1e-4)


def test_astar_on_random_obstacle_fields_including_unreachable():
    rng = np.random.default_rng(0)
    unreachable = 0
    for _ in range(60):
        free = rng.random((12, 15)) > 0.45
        cells = np.argwhere(free)
        s, g = map(tuple, cells[rng.choice(len(cells), 2, replace=False)])
        ref = dijkstra(free, s, g)
        path = astar(free, s, g)
        field = cost_to_go(torch.from_numpy(free)[None], torch.tensor([g]))[0, s[0], s[1]].item()
        if math.isinf(ref):
            unreachable += 1
            assert path is None and math.isinf(field)
        else:
            assert path_cost(path) == pytest.approx(ref, abs=1e-6)
            assert field == pytest.approx(ref, abs=1e-4)
    assert unreachable > 0  # the case was exercised


def test_descend_gives_optimal_paths():
    gen = torch.Generator().manual_seed(2)
    maps = sample_maps(MapConfig(), 20, gen)
    paths, lengths = descend(maps.cost_to_go, maps.start)
    for i in range(20):
        cells = [tuple(p) for p in paths[i, : lengths[i]].tolist()]
        assert cells[0] == tuple(maps.start[i].tolist()) and cells[-1] == tuple(maps.goal[i].tolist())
        assert path_cost(cells) == pytest.approx(maps.cost_to_go[i, cells[0][0], cells[0][1]].item(), abs=1e-4)


def test_maps_follow_the_thesis_rules():
    cfg = MapConfig(inflate_cells=0)
    gen = torch.Generator().manual_seed(3)
    maps = sample_maps(cfg, 200, gen)
    r, c, h, w = maps.obstacles.unbind(-1)
    assert ((h >= 2) & (h <= 4) & (w >= 2) & (w <= 4)).all()
    assert ((r >= 0) & (r + h <= 24) & (c >= 0) & (c + w <= 40)).all()
    for i in range(200):  # no two obstacles overlap: rasterised area equals the summed areas
        assert int((~maps.free[i]).sum()) == int((h[i] * w[i]).sum())
    d = torch.hypot(*(maps.start - maps.goal).float().unbind(-1))
    assert (d >= 32).all()
    idx = torch.arange(200)
    assert maps.free[idx, maps.start[:, 0], maps.start[:, 1]].all()
    assert maps.free[idx, maps.goal[:, 0], maps.goal[:, 1]].all()


def test_inflation_grows_obstacles_by_the_robot_radius():
    gen = torch.Generator().manual_seed(4)
    a = sample_maps(MapConfig(inflate_cells=0), 10, torch.Generator().manual_seed(4))
    b = sample_maps(MapConfig(inflate_cells=1), 10, gen)
    assert int((~b.free).sum()) > int((~a.free).sum())


@pytest.mark.parametrize(
    "kwargs, fragment",
    [
        ({"min_start_goal_cells": 60}, "diagonal"),
        ({"obstacle_min_cells": 5, "obstacle_max_cells": 3}, "obstacle sides"),
        ({"num_obstacles": 100, "obstacle_min_cells": 4}, "more than half"),
        ({"obstacle_max_cells": 30}, "does not fit"),
        ({"rows": 1}, "at least 2 x 2"),
        ({"inflate_cells": -1}, "inflate_cells"),
    ],
)
def test_impossible_map_parameters_fail_at_once(kwargs, fragment):
    with pytest.raises(ValueError, match=fragment):
        MapConfig(**kwargs)


def test_astar_rejects_bad_cells():
    free = np.ones((5, 5), dtype=bool)
    free[2, 2] = False
    with pytest.raises(ValueError, match="outside"):
        astar(free, (0, 0), (9, 9))
    with pytest.raises(ValueError, match="obstacle"):
        astar(free, (2, 2), (0, 0))


# Table 3.2 in image coordinates (rows grow downward): name -> (d_row, d_col).
TABLE_3_2 = {
    "up-left": (-1, -1), "up": (-1, 0), "up-right": (-1, 1), "left": (0, -1),
    "right": (0, 1), "down-left": (1, -1), "down": (1, 0), "down-right": (1, 1),
}


def test_action_table_matches_table_3_2():
    assert ACTION_DELTAS[1] == (-1, 0)  # up
    assert ACTION_DELTAS[4] == (0, 1)  # right
    assert ACTION_DELTAS[7] == (1, 1)  # down-right
    assert ACTION_COSTS[0] == pytest.approx(math.sqrt(2))
    # all eight, in the table's order, with their costs (1 orthogonal, sqrt 2 diagonal)
    assert list(ACTION_NAMES) == list(TABLE_3_2) and list(ACTION_DELTAS) == list(TABLE_3_2.values())
    for (dr, dc), cost in zip(ACTION_DELTAS, ACTION_COSTS):
        assert cost == pytest.approx(math.sqrt(2) if dr and dc else 1.0)


@pytest.mark.parametrize("action, name", list(enumerate(TABLE_3_2)))
def test_grid_core_moves_the_robot_by_each_action_delta(action, name):
    """The GridPath core moves by table 3.2: from a free interior cell, action k lands on the
    cell k's delta away, with table 3.3's reward for a move (S_prev - S_cur - d)."""
    core = GridPathCore(1, map_cfg=MapConfig(num_obstacles=0))
    core.seed(0)
    core.reset()
    cols = core.cfg.cols
    r, c = 5, 5
    dr, dc = TABLE_3_2[name]
    assert divmod(int(core.goal_cell[0]), cols) not in ((r, c), (r + dr, c + dc))  # no termination on the move
    core.cell = torch.tensor([r * cols + c])
    core.s_cur = core.dist_goal[0, r * cols + c].reshape(1).clone()
    s_prev = float(core.s_cur[0])
    reward, terminated, _ = core.step(torch.tensor([action]))
    assert divmod(int(core.cell[0]), cols) == (r + dr, c + dc)
    s_cur = float(core.dist_goal[0, (r + dr) * cols + c + dc])
    assert float(reward[0]) == pytest.approx(s_prev - s_cur - math.hypot(dr, dc), abs=1e-5) and not bool(terminated[0])


def test_wheel_conversions_are_inverse_and_follow_eq_3_1_3_2():
    v, w = torch.tensor([100.0, -50.0]), torch.tensor([0.5, -1.0])
    vl, vr = wheels_from_twist(v, w, 90.0)
    assert torch.allclose((vl + vr) / 2, v) and torch.allclose((vl - vr) / 90.0, w)
    v2, w2 = twist_from_wheels(vl, vr, 90.0)
    assert torch.allclose(v2, v) and torch.allclose(w2, w)


def test_step_pose_is_eq_3_5():
    pose = torch.tensor([[100.0, 200.0, 0.3]])
    v, w, dt = torch.tensor([150.0]), torch.tensor([0.8]), 0.1
    out = step_pose(pose, v, w, dt)[0]
    mid = 0.3 + 0.8 * dt / 2
    assert out[0].item() == pytest.approx(100 + 150 * dt * math.cos(mid), abs=1e-4)
    assert out[1].item() == pytest.approx(200 + 150 * dt * math.sin(mid), abs=1e-4)
    assert out[2].item() == pytest.approx(0.3 + 0.8 * dt, abs=1e-6)


def test_left_wheel_faster_turns_toward_plus_y():
    pose = torch.zeros(1, 3)
    v, w = twist_from_wheels(torch.tensor([120.0]), torch.tensor([80.0]), 90.0)
    for _ in range(5):
        pose = step_pose(pose, v, w, 0.1)
    assert pose[0, 2] > 0 and pose[0, 1] > 0


def test_frames_and_composition():
    assert wrap_angle(torch.tensor([3 * math.pi])).abs().item() == pytest.approx(math.pi, abs=1e-5)
    lx, ly = to_local(torch.tensor([0.0]), torch.tensor([10.0]), torch.tensor([math.pi / 2]))
    assert lx.item() == pytest.approx(10.0, abs=1e-5) and ly.item() == pytest.approx(0.0, abs=1e-5)
    p = compose(torch.tensor([100.0, 100.0, math.pi / 2]), torch.tensor([50.0, 0.0]))
    assert torch.allclose(p, torch.tensor([100.0, 150.0]), atol=1e-4)


def test_disturbance_is_off_by_default_and_changes_motion_when_on():
    gen = torch.Generator().manual_seed(0)
    robot = RobotConfig()
    off = Actuation((4,), robot, DisturbanceConfig(), "cpu")
    v, w = torch.full((4,), 100.0), torch.zeros(4)
    assert torch.equal(torch.stack(off.apply(v, w, gen)), torch.stack((v, w)))
    on = Actuation((4,), robot, DisturbanceConfig.default_on(delay_steps=2), "cpu")
    on.reset(torch.ones(4, dtype=torch.bool), gen)
    first = torch.stack(on.apply(v, w, gen))
    assert torch.equal(first, torch.zeros_like(first))  # two periods of radio delay
    on.apply(v, w, gen)
    third = torch.stack(on.apply(v, w, gen))
    assert not torch.allclose(third, torch.stack((v, w)))  # gains, biases and slip
    assert (third[0] - 100).abs().max() < 40


def test_wheel_saturation_keeps_the_turn_radius():
    robot = RobotConfig(wheel_max_mm_s=100.0)
    act = Actuation((1,), robot, DisturbanceConfig(), "cpu")
    v, w = act.apply(torch.tensor([200.0]), torch.tensor([1.0]), torch.Generator())
    vl, vr = wheels_from_twist(v, w, robot.wheel_base_mm)
    assert max(abs(vl.item()), abs(vr.item())) == pytest.approx(100.0, abs=1e-4)
    assert (v / w).item() == pytest.approx(200.0, rel=1e-5)


@pytest.mark.parametrize("field, value", [("dt_s", 0.0), ("wheel_base_mm", -1.0), ("v_max_mm_s", float("nan"))])
def test_bad_robot_parameters(field, value):
    with pytest.raises(ValueError, match=field):
        RobotConfig(**{field: value})


def test_bad_disturbance_parameters():
    with pytest.raises(ValueError, match="delay_steps"):
        DisturbanceConfig(delay_steps=1.5)
    with pytest.raises(ValueError, match="pose_noise_mm"):
        DisturbanceConfig(pose_noise_mm=-1)
    with pytest.raises(TypeError, match="disturbance"):
        DisturbanceConfig.coerce("yes")
