"""The GridPath planner's ingredients (mrt_train/configs/gridpath_best.yaml): the margin loss on
every sampled state against its stored A* move (``demo.margin_states=all``) and the dueling head.
One torch thread; bounds sized on measured runs, quoted beside them."""

from __future__ import annotations

import pytest
import torch
from torchrl.collectors import Collector
from torchrl.envs.utils import RandomPolicy

from mrt_train.algorithms.dqn import make_dqn
from mrt_train.common import make_env, make_replay_buffer, setup
from mrt_train.config import ConfigError, load_config
from mrt_train.networks import DuelingQNet

from test_train_learning import _small_grid_cfg

ALL_STATES = {"ratio": 0.0, "margin_loss": True, "margin_states": "all"}


pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py


def _random_transitions(cfg, seed: int, frames: int):
    """``frames`` transitions of uniform random moves on the config's env (expert_action stored)."""
    env = make_env(cfg.env, seed)
    collector = Collector(env, RandomPolicy(env.action_spec), frames_per_batch=frames, total_frames=frames,
                          auto_register_policy_transforms=False)
    data = next(iter(collector)).reshape(-1)
    collector.shutdown()
    data.names = None
    return data


def _agreement(policy, data) -> float:
    """Fraction of ``data``'s states where the greedy action is one of A*'s (``optimal_actions``)."""
    with torch.no_grad():
        q = policy(data.select("observation").clone())["action_value"]
    greedy = q.argmax(-1).reshape(-1, 1)
    return float(data["optimal_actions"].reshape(greedy.shape[0], -1).gather(-1, greedy).float().mean())


def _agreement_after_updates(states: str, updates: int = 300) -> tuple[float, float, dict]:
    cfg = _small_grid_cfg(env={"num_envs": 16, "kwargs": {"rows": 8, "cols": 12, "min_start_goal_cells": 5,
                                                             "num_obstacles": 2, "max_steps": 60, "crop": [15, 23]}},
                          demo={**ALL_STATES, "margin_states": states}, network={"head_cells": [128], "dueling": True})
    setup(cfg)
    env = make_env(cfg.env, 0)
    parts = make_dqn(cfg, env)
    assert isinstance(parts.policy.module[0].module, DuelingQNet)
    buffer = make_replay_buffer(4096, 64)
    buffer.extend(_random_transitions(cfg, 1, 2048))
    held_out = _random_transitions(cfg, 2, 1024)
    before = _agreement(parts.policy, held_out)
    for _ in range(updates):
        metrics = parts.update(buffer.sample())
    return before, _agreement(parts.policy, held_out), metrics


def test_margin_on_every_state_imitates_astar_where_the_agent_has_been():
    """No A* episode at all (demo.ratio=0): 2,048 states visited by random moves on the small map
    of tests/test_train_learning.py (15 x 23 crop), 300 updates of 64, same seed. Measured: the
    greedy action is one of A*'s shortest-path moves on 0.24 -> 0.78 of 1,024 held-out states
    (another seed) with margin_states=all, 0.24 -> 0.58 with the DQfD margin on demo transitions
    only (there are none: the shaped TD loss alone, table 3.3's reward pointing at the goal,
    teaches that much)."""
    before, with_all, metrics = _agreement_after_updates("all")
    assert "loss/margin" in metrics
    _, with_demo, metrics = _agreement_after_updates("demo")
    assert "loss/margin" not in metrics  # no demo transitions: DQfD's margin never applies
    assert before < 0.35 and with_all >= 0.65 and with_all >= with_demo + 0.1, (before, with_all, with_demo)


def test_margin_states_all_labels_each_transition_with_its_expert_action():
    """The margin term reads the stored A* moves (``optimal_actions``, the set of shortest-path
    moves), not the (agent's) ``action``: positive when the greedy move is outside the set, zero
    when the set holds every move."""
    cfg = _small_grid_cfg(demo=ALL_STATES)
    env = make_env(cfg.env, 0, num_envs=4)
    parts = make_dqn(cfg, env)
    td = env.rand_step(env.reset())
    with torch.no_grad():
        q = parts.policy(td.select("observation").clone())["action_value"]
    td.set("action", q.argmax(-1))
    td.set("expert_action", (q.argmax(-1) + 1) % 8)
    td.set("optimal_actions", torch.nn.functional.one_hot((q.argmax(-1) + 1) % 8, 8).bool())
    assert parts.update(td.clone())["loss/margin"] > 0.0
    td.set("optimal_actions", torch.ones(4, 8, dtype=torch.bool))  # every move optimal: nothing to push
    assert parts.update(td.clone())["loss/margin"] == pytest.approx(0.0, abs=1e-6)


def test_margin_states_is_validated():
    with pytest.raises(ConfigError, match="demo.margin_states"):
        load_config("gridpath_fast", ["demo.margin_states=some"])
    cfg = load_config("gridpath_best")
    assert cfg.demo.margin_states == "all" and cfg.network.dueling and list(cfg.env.kwargs.crop) == [47, 79]
