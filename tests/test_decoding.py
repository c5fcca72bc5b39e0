"""Loop-free decoding of GridPath Q-policies (mrt_train.decoding): the move it picks, checked
step by step against the rule, and what it does for a policy that loops and for the shipped planner."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import QValueActor

from mrt_envs.geometry import ACTION_DELTAS
from mrt_train.common import evaluate_episodes, make_env
from mrt_train.config import load_config
from mrt_train.cycles import _grid_core
from mrt_train.decoding import DECODINGS, LoopFreeQ, decode

pytest.importorskip("mrt_envs.torchrl_envs")


class _Q(torch.nn.Module):
    """Q-values from the keys an env writes: a random linear map of the observation (``kind``
    "random", pulled upwards) or "half expert": 2 on a move that loops on some maps (A*'s, turned by 90 degrees
    where A*'s is diagonal: into walls and back and forth), 1 on every optimal move."""

    def __init__(self, kind: str, obs_numel: int) -> None:
        super().__init__()
        self.kind = kind
        self.w = torch.nn.Parameter(torch.randn(obs_numel, 8, generator=torch.Generator().manual_seed(7)))

    def forward(self, observation, expert, optimal):
        if self.kind == "random":  # plus a pull upwards (action 1), so that greedy often pushes into the top wall
            return observation.flatten(-3).float() @ self.w / self.w.shape[0] ** 0.5 + 0.5 * (torch.arange(8) == 1)
        looping = torch.where(expert % 2 == 1, (expert + 2) % 8, expert)
        return 2.0 * torch.nn.functional.one_hot(looping, 8) + optimal.float()


def _env_and_policy(kind: str, seed: int, n: int, max_steps: int = 300):
    cfg = load_config("gridpath_fast", [f"env.kwargs.max_steps={max_steps}"])
    env = make_env(cfg.env, seed, num_envs=n)
    numel = int(np.prod(env.observation_spec["observation"].shape[1:]))
    net = TensorDictModule(_Q(kind, numel), in_keys=["observation", "expert_action", "optimal_actions"],
                           out_keys=["action_value"])
    return env, QValueActor(net, in_keys=["observation", "expert_action", "optimal_actions"],
                            spec=env.action_spec_unbatched)


def _ends(core, world: int) -> list[int]:
    """The cell each of the 8 moves of ``world``'s robot ends in, from the free map (not the core's
    move table): a move off the grid or into an obstacle stays."""
    free = core.free[world].numpy()
    r, c = (int(v) for v in core.pos[world])
    out = []
    for dr, dc in ACTION_DELTAS:
        rr, cc = r + dr, c + dc
        ok = 0 <= rr < free.shape[0] and 0 <= cc < free.shape[1] and free[rr, cc]
        out.append((rr * free.shape[1] + cc) if ok else (r * free.shape[1] + c))
    return out


def test_every_move_goes_to_a_least_visited_cell_and_is_greedy_where_greedy_does():
    env, policy = _env_and_policy("random", 11, 16)
    decoded = LoopFreeQ.of(policy, env)
    core = _grid_core(env)
    visits = [Counter() for _ in range(16)]
    kept = changed = revisits = 0
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        td = env.reset()
        for _ in range(300):
            for i in range(16):
                if int(core.steps[i]) == 0:
                    visits[i] = Counter()
                visits[i][int(core.cell[i])] += 1
            td = decoded(td)
            q, action = td.get("action_value"), td.get("action")
            action = action.argmax(-1) if action.ndim == 2 else action
            for i in range(16):
                counts = [visits[i][end] for end in _ends(core, i)]
                least = [a for a in range(8) if counts[a] == min(counts)]
                a, greedy = int(action[i]), int(q[i].argmax())
                assert a in least  # a new cell while there is one; else a least-visited one
                assert q[i, a] == q[i, least].max()  # the best of those moves
                if greedy in least:
                    assert a == greedy
                    kept += 1
                else:
                    changed += 1
                revisits += min(counts) > 0
            td, _ = env.step_and_maybe_reset(td)
    assert kept > 1000 and changed > 100 and revisits > 10  # every case was exercised


def test_a_policy_that_loops_is_rescued_and_its_episodes_are_stepped_out():
    greedy_env, policy = _env_and_policy("half", 4321, 24)
    greedy = evaluate_episodes(policy, greedy_env, 24)
    env, policy = _env_and_policy("half", 4321, 24)
    decoded = evaluate_episodes(decode(policy, env, "loop_free"), env, 24)
    assert [e["optimal_return"] for e in greedy] == pytest.approx([e["optimal_return"] for e in decoded])
    failed = [i for i, e in enumerate(greedy) if e["success"] == 0.0]
    assert len(failed) >= 3  # the greedy half-expert loops on these maps
    assert all(e["success"] == 1.0 for e in decoded)  # its second choice, A*'s move, leaves every loop
    assert all(d["return"] >= g["return"] - 1e-4 for g, d in zip(greedy, decoded))


def test_bad_decodings_are_refused():
    env, policy = _env_and_policy("half", 0, 2)
    with pytest.raises(ValueError, match="expected one of greedy, loop_free"):
        decode(policy, env, "beam")

    class NotQ(TensorDictModuleBase):
        in_keys, out_keys = ["expert_action"], ["action"]

        def forward(self, td: TensorDictBase) -> TensorDictBase:
            return td.set("action", td.get("expert_action"))

    with pytest.raises(ValueError, match="needs a Q-value policy"):
        decode(NotQ(), env, "loop_free")
    follow = make_env(load_config("pathfollow_fast").env, 0, num_envs=2)
    with pytest.raises(ValueError, match="GridPath env only"):
        decode(policy, follow, "loop_free")


def test_the_shipped_planner_decoded_loop_free_solves_every_seeded_map():
    """The bundled planner on 300 maps of the thesis task (seed 31337: no training, model
    selection or test seed): decoded loop-free, every map solved, and never a worse return than
    greedy; on the reflection-averaged Q (mirrored), fewer greedy failures than on the net's own
    (measured on 2026-12-22's bundle: 1 against 5) and, loop-free, a smaller mean gap to A*
    (0.11 against 0.37)."""
    from mrt_deploy import bundled
    from mrt_train.checkpointing import load_components, read_metadata, run_signature
    from mrt_train.evaluate import build_policy, checkpoint_config

    path = bundled.policy_path("planner", bundled.BUNDLE_DIR)
    meta = read_metadata(path)
    cfg = checkpoint_config(path, meta)
    runs = {}
    for decoding in DECODINGS:
        env = make_env(cfg.env, 31337, num_envs=300)  # one world per episode: the same maps for both
        policy = build_policy(cfg, env)
        load_components(path, {"policy": policy}, run_signature(cfg, env))
        runs[decoding] = evaluate_episodes(decode(policy, env, decoding), env, 300)
    assert all(e["success"] == 1.0 for e in runs["loop_free"] + runs["mirrored_loop_free"])
    for greedy, loop_free in (("greedy", "loop_free"), ("mirrored", "mirrored_loop_free")):
        for g, d in zip(runs[greedy], runs[loop_free]):
            assert g["optimal_return"] == pytest.approx(d["optimal_return"])
            if g["success"]:
                assert d["return"] >= g["return"] - 1e-4

    def failures(d: str) -> int:
        return sum(e["success"] == 0.0 for e in runs[d])

    def gap(d: str) -> float:
        return float(np.mean([e["optimal_return"] - e["return"] for e in runs[d]]))

    assert failures("mirrored") < failures("greedy")
    assert gap("mirrored_loop_free") < gap("loop_free")


def test_the_mission_planner_decoded_loop_free_plans_where_greedy_loops():
    """LearnedGridPlanner(decoding="loop_free") with the shipped planner on mission grids with
    walls of up to 12 cells (it trained on obstacles of 2-4): greedily, its rollout loops on most
    of them (14 of the 20 seeded grids, measured with the planner bundled from the mirrored preset,
    buffer.mirror, on 2026-12-22); loop-free, every one gets a valid path, at most 1.6x A*'s cost
    (measured: 1.0-1.37x, 1.0 wherever greedy plans at all; the two planners bundled before it:
    1.0-2.0x with 14 greedy loops, 1.0-1.51x with 13). The same on the reflection-averaged Q
    (mirrored_loop_free): every grid planned, measured 1.0-1.31x."""
    from mrt_deploy.policies import LearnedGridPlanner, PlanningError, make_policy
    from mrt_envs.maps import astar, path_cost

    bundle = make_policy("planner", "bundled")  # decoded as its bundle names: loop_free since 2026-12-24
    shipped = LearnedGridPlanner(bundle.trained, obs_mode=bundle.obs_mode, crop=bundle.crop, decoding="greedy")
    decoded = LearnedGridPlanner(shipped.trained, obs_mode=shipped.obs_mode, crop=shipped.crop, decoding="loop_free")
    assert bundle.decoding == "loop_free"
    mirrored = LearnedGridPlanner(shipped.trained, obs_mode=shipped.obs_mode, crop=shipped.crop,
                                  decoding="mirrored_loop_free")
    assert decoded.decoding == "loop_free" and shipped.decoding == "greedy"
    rng = np.random.default_rng(5)
    planned = greedy_failed = 0
    for _ in range(20):
        free = np.ones((24, 40), bool)
        for _ in range(4):  # walls of 6-12 cells, a gap somewhere
            r, c = int(rng.integers(2, 20)), int(rng.integers(4, 36))
            if rng.random() < 0.5:
                free[max(r - 6, 0):r + 6, c] = False
            else:
                free[r, max(c - 6, 0):c + 6] = False
        start, goal = (int(rng.integers(0, 24)), 1), (int(rng.integers(0, 24)), 38)
        if not (free[start] and free[goal]) or astar(free, start, goal) is None:
            continue
        best = path_cost(astar(free, start, goal))
        for planner in (mirrored, decoded):
            path = planner.plan(free, start, goal)
            assert path[0] == start and path[-1] == goal and all(free[c] for c in path)
            assert all(max(abs(a[0] - b[0]), abs(a[1] - b[1])) == 1 for a, b in zip(path, path[1:]))
            assert path_cost(path) <= 1.6 * best
        try:
            greedy = shipped.plan(free, start, goal)
        except PlanningError:
            greedy_failed += 1
        else:
            assert path_cost(greedy) >= path_cost(path) - 1e-6
        planned += 1
    assert planned >= 15 and greedy_failed >= planned // 2
    with pytest.raises(ValueError, match="--planner-decoding 'beam': use one of greedy, loop_free"):
        LearnedGridPlanner(shipped.trained, decoding="beam")


def test_mrt_eval_decodes_loop_free_and_refuses_it_for_a_follower(capsys):
    import json

    from mrt_deploy import bundled
    from mrt_train.evaluate import main

    planner = str(bundled.policy_path("planner", bundled.BUNDLE_DIR))
    assert main([planner, "--episodes", "20", "--num-envs", "20", "--seed", "31337", "--decoding", "loop_free",
                 "--no-progress", "--json"]) == 0
    figures = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert figures["episodes"] == 20 and figures["success_rate"] == 1.0
    follower = str(bundled.policy_path("path_follower", bundled.BUNDLE_DIR))
    assert main([follower, "--episodes", "2", "--decoding", "loop_free", "--no-progress"]) == 2
    assert "GridPath env only" in capsys.readouterr().err
