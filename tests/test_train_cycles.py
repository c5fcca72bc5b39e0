"""GridPath evaluation ends looping episodes early (mrt_train.cycles): the episodes it reports
must be the ones a full rollout to the time limit reports, and it must step fewer times."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from mrt_train.common import evaluate_episodes, make_env
from mrt_train.config import load_config
from mrt_train.cycles import CycleStopper

pytest.importorskip("mrt_envs.torchrl_envs")


class HalfExpert(TensorDictModuleBase):
    """A deterministic policy that loops on some maps: A*'s move, except two moves further round
    wherever A*'s move is an odd (diagonal) one, so it walks into walls (loops of period 1) and
    oscillates between cells (period 2, cut at an odd step: the closed form's remainder). Counts
    its calls."""

    in_keys, out_keys = ["expert_action"], ["action"]

    def __init__(self) -> None:
        super().__init__()
        self.calls = 0

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        self.calls += 1
        expert = td.get("expert_action")
        return td.set("action", torch.where(expert % 2 == 1, (expert + 2) % 8, expert))


def _episodes(stop_loops: bool, n: int = 24, max_steps: int = 300):
    cfg = load_config("gridpath_fast", [f"env.kwargs.max_steps={max_steps}"])
    env = make_env(cfg.env, 4321, num_envs=n)
    policy = HalfExpert()
    eps = evaluate_episodes(policy, env, n, stop_loops=stop_loops)
    return eps, policy.calls


def test_looping_episodes_end_with_the_figures_of_a_full_rollout():
    full, full_calls = _episodes(stop_loops=False)
    short, short_calls = _episodes(stop_loops=True)
    assert len(full) == len(short) == 24
    assert any(e["success"] == 0.0 for e in full) and any(e["success"] == 1.0 for e in full)  # both kinds
    for a, b in zip(full, short):
        assert a["length"] == b["length"] and a["success"] == b["success"]
        assert a["optimal_return"] == pytest.approx(b["optimal_return"])
        assert a["return"] == pytest.approx(b["return"], rel=1e-5, abs=1e-3)
    assert short_calls < full_calls  # the loops were cut, not stepped out


def test_more_episodes_per_world_keep_counting_after_an_early_end():
    eps, _ = _episodes(stop_loops=True, n=8)
    assert len(eps) == 8
    many = evaluate_episodes(HalfExpert(), make_env(load_config("gridpath_fast", ["env.kwargs.max_steps=300"]).env, 99, num_envs=4), 12)
    assert len(many) == 12 and all(e["length"] <= 300 for e in many)
    assert all(e["success"] == 1.0 or e["length"] == 300 for e in many)  # a failure lasts to the time limit


def test_progress_counts_the_episodes_that_count_and_no_more():
    # 10 episodes on 4 worlds: each world plays ceil(10 / 4) = 3, 12 in all, of which 10 count
    ticks: list[int] = []
    env = make_env(load_config("gridpath_fast", ["env.kwargs.max_steps=300"]).env, 99, num_envs=4)
    eps = evaluate_episodes(HalfExpert(), env, 10, on_episode=ticks.append)
    assert len(eps) == 10 and sum(ticks) == 10


def test_stopper_applies_only_to_gridpath():
    cfg = load_config("pointfollow_fast")
    assert CycleStopper.of(make_env(cfg.env, 0, num_envs=2)) is None
    assert CycleStopper.of(make_env(load_config("gridpath_fast").env, 0, num_envs=2)) is not None
