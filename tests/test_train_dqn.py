"""DQN / DDQN: learning on a stand-in, A* demonstration injection, DQfD margin loss, CLI."""

from __future__ import annotations

import json
import math

import pytest
import torch
from tensordict import TensorDict

from torchrl.checkpoint import Checkpoint
from torchrl.collectors import Collector
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import HardUpdate

from mrt_train import networks as N
from mrt_train.algorithms.demos import ExpertMixer, ExpertPolicy, large_margin_loss
from mrt_train.algorithms.dqn import make_dqn, train_dqn
from mrt_train.common import evaluate, make_env, setup
from mrt_train.config import load_config
from mrt_train.train import main


def test_ddqn_learns_cartpole():
    """standin/cartpole_dqn: deterministic eval return of the trained Q-net vs. the untrained one."""
    cfg = load_config("standin/cartpole_dqn")
    result, parts = train_dqn(cfg)
    assert isinstance(parts.target_updater, HardUpdate)
    before, after = result.eval_returns[0][1], result.eval_returns[-1][1]
    assert after >= before + 100, result.eval_returns
    assert result.mean_return(last=10) >= result.mean_return(first=10) + 80
    # CPU time, not wall time: the loop's cost, whatever else runs on the machine (measured:
    # ~55 CPU-s, 123 s wall beside two other jobs on 2 cores)
    assert result.cpu_seconds < 90, (result.cpu_seconds, result.seconds)


THESIS_DQN_PRESETS = {"gridpath_dqn_conv": None, "gridpath_dqn_resnet18": N.BasicBlock, "gridpath_dqn_resnet50": N.Bottleneck}


def test_thesis_dqn_has_no_target_network_and_runs():
    """Algorithm 1's loss settings (the gridpath_dqn_* presets' loss section) on the CartPole
    stand-in: DQNLoss(delay_value=False), no updater, and it trains."""
    preset = load_config("gridpath_dqn_conv").loss
    assert (preset.double_dqn, preset.delay_value, preset.target_update_period) == (False, False, 0)
    cfg = load_config("standin/cartpole_dqn", [f"loss.double_dqn={str(preset.double_dqn).lower()}",
                                               f"loss.delay_value={str(preset.delay_value).lower()}",
                                               f"loss.target_update_period={preset.target_update_period}",
                                               "collector.total_frames=600", "collector.learning_starts=100"])
    result, parts = train_dqn(cfg)
    assert parts.target_updater is None and result.updates > 0 and result.frames == 600


@pytest.mark.parametrize("preset, block", list(THESIS_DQN_PRESETS.items()))
def test_thesis_gridpath_dqn_presets_build_algorithm_1(preset, block):
    """Each gridpath_dqn_* preset as the trainer builds it: DQNLoss without a target network
    (delay_value=False, no updater), on the thesis's 4x172x300 view, with its fig. 3.8-3.12 encoder."""
    cfg = load_config(preset, ["logger.backend=''", "checkpoint.dir=''"])
    env = make_env(cfg.env, 0)
    parts = make_dqn(cfg, env)
    assert parts.target_updater is None and parts.loss.delay_value is False
    assert tuple(env.observation_spec["observation"].shape[-3:]) == (4, 172, 300)
    modules = list(parts.loss.value_network.modules())
    if block is None:  # fig. 3.8: five convolutions, no residual blocks
        assert sum(isinstance(m, torch.nn.Conv2d) for m in modules) == 5
        assert not any(isinstance(m, (N.BasicBlock, N.Bottleneck)) for m in modules)
    else:
        assert sum(isinstance(m, block) for m in modules) == (8 if block is N.BasicBlock else 16)


def test_thesis_gridpath_dqn_conv_preset_trains():
    """gridpath_dqn_conv itself for a few frames (the ResNets cost seconds per update here)."""
    cfg = load_config("gridpath_dqn_conv", ["logger.backend=''", "checkpoint.dir=''", "collector.total_episodes=-1",
                                            "collector.total_frames=8", "collector.learning_starts=4",
                                            "buffer.batch_size=4", "env.kwargs.max_steps=4", "logger.eval_episodes=1"])
    result, parts = train_dqn(cfg)
    assert parts.target_updater is None and result.updates > 0 and result.frames == 8


def _toy_cfg(*overrides: str):
    return load_config("standin/toygrid_ddqn_astar", list(overrides))


@pytest.mark.parametrize("ratio", [0.0, 0.25, 0.5, 1.0])
def test_demo_ratio_of_episodes_and_transitions(ratio):
    cfg = _toy_cfg(f"demo.ratio={ratio}", "collector.total_frames=1600", "collector.learning_starts=100000")
    result, parts = train_dqn(cfg)
    c = result.counts
    assert c["agent_transitions"] + c["demo_transitions"] == result.frames == 1600
    episodes = c["agent_episodes"] + c["demo_episodes"]
    assert episodes > 40
    # the k-th started episode is a demo iff floor(k p) > floor((k-1) p); at most num_envs are unfinished
    assert abs(c["demo_episodes"] - ratio * episodes) <= cfg.env.num_envs + 1
    if ratio == 0.0:
        assert c["demo_transitions"] == 0
    if ratio == 1.0:
        assert c["agent_transitions"] == 0


def test_demo_transitions_carry_the_expert_action_in_the_replay_buffer():
    cfg = _toy_cfg("demo.ratio=0.5", "collector.learning_starts=100000")
    setup(cfg)
    env = make_env(cfg.env, 0)
    parts = make_dqn(cfg, env)
    collector = Collector(env, parts.exploration_policy, frames_per_batch=400, total_frames=400,
                          auto_register_policy_transforms=False)
    data = next(iter(collector)).reshape(-1)
    collector.shutdown()
    demo = data["demo"].squeeze(-1)
    assert demo.any() and (~demo).any()
    assert bool((data["action"][demo] == data["expert_action"][demo]).all())
    # the flag is constant within an episode: it may only change at an episode start
    flags = data.reshape(env.batch_size[0], -1)
    changes = flags["demo"][:, 1:] != flags["demo"][:, :-1]
    assert bool((~changes | flags["is_init"][:, 1:]).all())


def test_expert_mixer_is_deterministic_in_episode_count():
    mixer = ExpertMixer(0.25)
    starts = [mixer._is_demo_episode(k) for k in range(1, 101)]
    assert sum(starts) == 25 and starts[3] and not starts[0]
    td = TensorDict({"action": torch.zeros(4, dtype=torch.long), "expert_action": torch.full((4,), 7),
                     "episode": torch.arange(1, 5).unsqueeze(-1)}, [4])
    out = mixer(td)
    assert out["demo"].shape == (4, 1) and int(out["demo"].sum()) == 1
    assert int(out["action"][out["demo"].squeeze(-1)]) == 7
    # a second call on the same step (a collector's probe) changes nothing: the ids decide
    again = mixer(td.clone())
    assert torch.equal(again["demo"], out["demo"]) and mixer.episodes_started == 4
    ids = torch.arange(1, 1001)
    assert mixer.is_demo(ids).tolist() == [mixer._is_demo_episode(k) for k in range(1, 1001)]


def test_large_margin_loss_matches_dqfd_formula():
    q = torch.tensor([[1.0, 2.0, 0.5], [0.0, 0.0, 3.0]])
    a_e = torch.tensor([0, 2])
    demo = torch.tensor([True, True])
    # row 0: max(1+0, 2+0.8, 0.5+0.8) - 1 = 1.8; row 1: max(0.8, 0.8, 3) - 3 = 0
    assert math.isclose(float(large_margin_loss(q, a_e, demo, 0.8)), 0.9, rel_tol=1e-6)
    assert float(large_margin_loss(q, a_e, torch.tensor([False, False]), 0.8)) == 0.0


def test_large_margin_loss_over_a_set_of_expert_moves():
    q = torch.tensor([[1.0, 2.0, 0.5], [0.0, 0.0, 3.0]])
    experts = torch.tensor([[True, True, False], [True, False, False]])
    # row 0: moves 0 and 1 both optimal: max(1, 2, 0.5 + 0.8) - max(1, 2) = 0 (no tie pushed down);
    # row 1: max(0, 0.8, 3.8) - 0 = 3.8
    assert math.isclose(float(large_margin_loss(q, experts, torch.tensor([True, True]), 0.8)), 1.9, rel_tol=1e-6)
    one_hot = torch.tensor([[True, False, False], [False, False, True]])  # a set of one = the single move
    assert math.isclose(float(large_margin_loss(q, one_hot, torch.tensor([True, True]), 0.8)),
                        float(large_margin_loss(q, torch.tensor([0, 2]), torch.tensor([True, True]), 0.8)))


def test_ddqn_with_astar_demos_and_margin_loss_learns_the_toy_grid():
    cfg = _toy_cfg("demo.margin_loss=true")
    result, parts = train_dqn(cfg)
    env = make_env(cfg.env, 123, num_envs=4)
    expert = evaluate(ExpertPolicy(), env, 8)
    before, after = result.eval_returns[0][1], result.eval_returns[-1][1]
    assert after >= before + 10, (result.eval_returns, sum(expert) / len(expert))
    assert result.counts["demo_episodes"] > 0


def test_cli_runs_a_preset_with_overrides(capsys):
    assert main(["standin/cartpole_dqn", "collector.total_frames=300", "collector.learning_starts=100",
                 "logger.eval_episodes=1"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["frames"] == 300 and summary["updates"] > 0


def test_checkpoint_and_csv_logger_write_files(tmp_path):
    cfg = load_config("standin/cartpole_dqn", ["collector.total_frames=300", "collector.learning_starts=100",
                                               "logger.backend=csv", f"logger.log_dir={tmp_path / 'runs'}",
                                               f"checkpoint.dir={tmp_path / 'ckpt'}", "logger.eval_episodes=1"])
    result, parts = train_dqn(cfg)
    ckpts = list((tmp_path / "ckpt").glob("checkpoint-*.torchrl"))
    assert len(ckpts) == 1 and (tmp_path / "ckpt" / "best.torchrl").exists()
    manifest = Checkpoint.manifest(ckpts[0])  # JSON only: no tensor is read, nothing is unpickled
    assert {"policy", "loss", "optimizer", "target_updater", "state", "rng"} <= set(manifest["components"])
    assert manifest["metadata"]["frames"] == 300
    assert any((tmp_path / "runs").rglob("*.csv"))


@pytest.mark.parametrize("eps", [1.0, 0.6, 0.1, 0.0])
def test_epsilon_greedy_runs_q_only_where_it_exploits_and_acts_as_the_pair(eps):
    """EpsilonGreedyQ (make_dqn's default) against TorchRL's QValueActor -> EGreedyModule: the same
    actions from the same RNG state, and the Q-network sees only the exploiting rows."""
    cfg = load_config("gridpath_fast", ["demo.ratio=0", "env.num_envs=64"])
    setup(cfg)
    env = make_env(cfg.env, 0)
    new, old = make_dqn(cfg, env), make_dqn(cfg, env, skip_explored_q=False)
    old.policy.load_state_dict(new.policy.state_dict())
    rows = []
    new.policy.module[0].register_forward_hook(lambda m, args, out: rows.append(args[0].shape[0]))
    td = env.reset()
    for _ in range(3):
        for parts in (new, old):
            parts.extras["egreedy"].eps.fill_(eps)
        torch.manual_seed(7)
        a = new.exploration_policy(td.clone())["action"]
        after_new = torch.rand(1)
        torch.manual_seed(7)
        b = old.exploration_policy(td.clone())["action"]
        assert torch.equal(a, b) and torch.equal(after_new, torch.rand(1))  # same draws, same order
        torch.manual_seed(7)
        exploit = int((torch.rand(64) >= eps).sum())
        assert sum(rows) == exploit and (eps < 1.0 or not rows), (rows, exploit)
        rows.clear()
        td = env.step(td.set("action", a))["next"]
    greedy = new.policy(td.clone())["action"]
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        assert torch.equal(new.exploration_policy(td.clone())["action"], greedy)


def test_greedy_envs_always_exploit_and_leave_the_other_rows_draws_alone():
    """exploration.greedy_envs=k: at eps = 1 the first k worlds play the greedy action and the
    others the very actions of k = 0 (the same coins and random actions, drawn in the same order)."""
    k = 5
    cfg = load_config("gridpath_fast", ["demo.ratio=0", "env.num_envs=16"])
    setup(cfg)
    env = make_env(cfg.env, 0)
    plain = make_dqn(cfg, env)
    greedy = make_dqn(load_config("gridpath_fast", ["demo.ratio=0", "env.num_envs=16", f"exploration.greedy_envs={k}"]), env)
    greedy.policy.load_state_dict(plain.policy.state_dict())
    td = env.reset()
    for parts in (plain, greedy):
        parts.extras["egreedy"].eps.fill_(1.0)
    torch.manual_seed(3)
    a = plain.exploration_policy(td.clone())["action"]
    torch.manual_seed(3)
    b = greedy.exploration_policy(td.clone())["action"]
    best = plain.policy(td.clone())["action"]
    assert torch.equal(b[:k], best[:k]) and torch.equal(b[k:], a[k:])
    assert not torch.equal(a[:k], best[:k])  # at eps = 1 the plain rows explore (seed 3: they differ)


@pytest.mark.parametrize("bad", [-1, 16, 20])
def test_greedy_envs_out_of_range_is_refused(bad):
    with pytest.raises(ValueError, match="exploration.greedy_envs"):
        load_config("gridpath_fast", ["env.num_envs=16", f"exploration.greedy_envs={bad}"])


def test_greedy_envs_outside_dqn_is_refused():
    with pytest.raises(ValueError, match="exploration.greedy_envs.*is a DQN setting"):
        load_config("pathfollow_fast", ["exploration.greedy_envs=2"])


@pytest.mark.parametrize("double_dqn", [True, False])
def test_margin_loss_reads_the_q_values_of_the_td_pass(double_dqn, monkeypatch):
    """The update's margin loss on DQNLoss's own Q(s) (``dqn.OnlineQ``, one forward and backward
    fewer) gives the gradients of a second pass over the states; with and without a target net."""
    from mrt_train.algorithms import dqn
    from mrt_train.algorithms.dqn import OnlineQ

    grads: list[list[torch.Tensor]] = []

    def backward_only(optimizer, total, max_norm):  # the update's gradients, before any step
        optimizer.zero_grad()
        total.backward()
        grads.append([p.grad.clone() for group in optimizer.param_groups for p in group["params"]])
        return 0.0

    monkeypatch.setattr(dqn, "clip_and_step", backward_only)
    flag = str(double_dqn).lower()
    cfg = load_config("gridpath_best", ["logger.backend=''", "checkpoint.dir=''", "env.num_envs=4",
                                        f"loss.double_dqn={flag}", f"loss.delay_value={flag}"])
    env = make_env(cfg.env, 0)
    setup(cfg)
    parts = make_dqn(cfg, env)
    setup(cfg)
    own_pass = make_dqn(cfg, env, margin_own_pass=True)
    batch = env.rollout(16, parts.exploration_policy).reshape(-1)
    for variant in (parts, own_pass):
        torch.manual_seed(7)  # the preset's buffer.mirror draws the batch's reflections: the same for both
        variant.update(batch.clone())
    fast, ref = grads
    assert len(fast) == len(ref) > 0 and any(float(g.abs().max()) > 0 for g in ref)
    for gf, gr in zip(fast, ref):
        assert torch.allclose(gf, gr, atol=1e-7, rtol=1e-4)
    with pytest.raises(RuntimeError, match="expected the first over the 5 sampled states"):
        with OnlineQ(torch.nn.Linear(2, 2)) as kept:
            pass
        kept.value(5)
