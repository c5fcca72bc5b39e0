"""mrt_train.symmetry: the reflected GridPath transition is the transition of the reflected map."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from mrt_envs.core.grid import NUM_ACTIONS, GridPathCore
from mrt_envs.geometry import ACTION_DELTAS
from mrt_envs.maps import MapBatch, MapConfig, cost_to_go, sample_maps
from mrt_train.symmetry import MIRRORS, PERMUTATIONS, mirror, random_mirror


def reflect_maps(maps: MapBatch, flip_rows: bool, flip_cols: bool) -> MapBatch:
    rows, cols = maps.free.shape[-2:]
    dims = [d for d, f in ((-2, flip_rows), (-1, flip_cols)) if f]
    free = maps.free.flip(dims)

    def cell(rc: torch.Tensor) -> torch.Tensor:
        r, c = rc.unbind(-1)
        return torch.stack((rows - 1 - r if flip_rows else r, cols - 1 - c if flip_cols else c), -1)

    start, goal = cell(maps.start), cell(maps.goal)
    return MapBatch(free, maps.obstacles, start, goal, cost_to_go(free, goal))


def test_move_permutations_reflect_the_deltas_and_are_involutions():
    for (flip_rows, flip_cols), perm in zip(MIRRORS, PERMUTATIONS):
        assert sorted(perm.tolist()) == list(range(NUM_ACTIONS))
        assert torch.equal(perm[perm], torch.arange(NUM_ACTIONS))
        for a, (dr, dc) in enumerate(ACTION_DELTAS):
            assert ACTION_DELTAS[perm[a]] == (-dr if flip_rows else dr, -dc if flip_cols else dc)
    assert PERMUTATIONS[1].tolist() == [2, 1, 0, 4, 3, 7, 6, 5]  # left-right: (-1,-1) <-> (-1,1), ...


@pytest.mark.parametrize("which", [1, 2, 3])
def test_reflected_map_steps_as_the_reflected_transitions(which):
    """On the env itself: the reflected map's crops, shortest-path move sets and rewards are those
    of the original reflected, step for step along random moves (bumps into obstacles included);
    ``mirror`` maps the original's transitions onto the reflected map's."""
    n, steps = 6, 40
    gen = torch.Generator().manual_seed(which)
    maps = sample_maps(MapConfig(), n, gen)
    kw = dict(crop=(47, 79), max_steps=1000)
    core, core_m = GridPathCore(n, **kw), GridPathCore(n, **kw)
    core.load(torch.arange(n), maps)
    core_m.load(torch.arange(n), reflect_maps(maps, *MIRRORS[which]))
    which_t = torch.full((n,), which)
    perm = PERMUTATIONS[which]
    for t in range(steps):
        action = torch.randint(0, NUM_ACTIONS, (n,), generator=gen)
        batch = TensorDict(observation=core.observation().clone(), optimal_actions=core.optimal_actions(),
                           expert_action=core.expert_action(), action=action, batch_size=[n])
        mirrored = mirror(batch, which_t)
        assert torch.equal(mirrored["observation"], core_m.observation()), t
        assert torch.equal(mirrored["optimal_actions"], core_m.optimal_actions()), t
        # the tie-broken A* move may differ, but the reflected one is a shortest-path move there
        assert bool(core_m.optimal_actions().gather(1, mirrored["expert_action"][:, None]).all()), t
        reward, terminated, _ = core.step(action)
        reward_m, terminated_m, _ = core_m.step(mirrored["action"])
        assert torch.allclose(reward, reward_m, atol=1e-5) and torch.equal(terminated, terminated_m), t
        if bool(terminated.any()):
            break
    assert not torch.equal(mirrored["observation"], batch["observation"])  # the reflection did something


def test_mirror_leaves_the_input_and_the_identity_rows_alone():
    n = 8
    obs = torch.randint(-1, 3, (n, 4, 5, 7)).to(torch.int8)
    opt = torch.rand(n, NUM_ACTIONS) < 0.3
    batch = TensorDict(observation=obs, action=torch.arange(n) % NUM_ACTIONS, optimal_actions=opt,
                       reward=torch.randn(n, 1), next=TensorDict(observation=obs.roll(1, 0), batch_size=[n]),
                       batch_size=[n])
    before = batch.clone()
    which = torch.tensor([0, 1, 2, 3, 0, 1, 2, 3])
    out = mirror(batch, which)
    assert (batch == before).all()  # the input is not written
    keep = which == 0
    assert torch.equal(out["observation"][keep], obs[keep]) and torch.equal(out["action"][keep], batch["action"][keep])
    assert torch.equal(out["reward"], batch["reward"])
    assert torch.equal(out["observation"][1], obs[1].flip(-1)) and torch.equal(out["observation"][2], obs[2].flip(-2))
    assert torch.equal(out["next", "observation"][3], obs.roll(1, 0)[3].flip(-2, -1))
    assert int(out["action"][1]) == int(PERMUTATIONS[1][1]) and torch.equal(out["optimal_actions"][3], opt[3][PERMUTATIONS[3]])
    with pytest.raises(ValueError, match="1-D batch"):
        mirror(batch, which[:3])
    with pytest.raises(KeyError, match="observation"):
        mirror(batch.exclude("observation"), which)
    torch.manual_seed(0)
    drawn = random_mirror(batch)
    assert not torch.equal(drawn["observation"], obs)  # 8 draws of 4: some reflected


def test_map_distribution_is_mirror_symmetric():
    """What the augmentation assumes of the task: each row (column) of the arena is blocked as
    often as its mirror image. 4,000 maps, seeds 1-3: the largest gap of the row / column
    frequencies 0.0036-0.0050; an obstacle corner drawn from [0, rows - h) instead of
    [0, rows - h] (the last row never covered but by inflation) makes it 0.016 / 0.019."""
    maps = sample_maps(MapConfig(), 4000, torch.Generator().manual_seed(1))
    blocked = (~maps.free).float().mean(0)
    for marginal in (blocked.mean(1), blocked.mean(0)):
        assert float((marginal - marginal.flip(0)).abs().max()) < 0.01
    starts = torch.zeros(24, 40).index_put_((maps.start[:, 0], maps.start[:, 1]), torch.ones(4000), accumulate=True)
    assert abs(float(starts[:, :20].sum() - starts[:, 20:].sum())) < 4 * 4000 ** 0.5  # left / right halves
    assert abs(float(starts[:12].sum() - starts[12:].sum())) < 4 * 4000 ** 0.5  # top / bottom


@pytest.mark.parametrize("preset", ["pathfollow_best", "gridpath_ppo_fast"])
def test_config_refuses_mirror_outside_gridpath_dqn(preset):
    from mrt_train.config import ConfigError, load_config, validate

    validate(load_config("gridpath_best", ["buffer.mirror=true"]))
    with pytest.raises(ConfigError, match="buffer.mirror"):
        validate(load_config(preset, ["buffer.mirror=true"]))


def test_mirrored_training_learns_the_toy_grid():
    """buffer.mirror=true through the trainer (margin loss and double DQN on reflected batches):
    the stand-in grid task is still learned."""
    from mrt_train.algorithms.dqn import train_dqn
    from mrt_train.config import load_config

    cfg = load_config("standin/toygrid_ddqn_astar", ["buffer.mirror=true", "demo.margin_loss=true"])
    result, _ = train_dqn(cfg)
    before, after = result.eval_returns[0][1], result.eval_returns[-1][1]
    assert after >= before + 10, result.eval_returns  # the bar of test_train_dqn.py's unmirrored run


def _random_q_policy(obs_numel: int, seed: int):
    """A Q-actor on the raw crop: a random linear map, no symmetry of its own."""
    from tensordict.nn import TensorDictModule
    from torchrl.data import Categorical
    from torchrl.modules import QValueActor

    w = torch.randn(obs_numel, NUM_ACTIONS, generator=torch.Generator().manual_seed(seed)) / obs_numel ** 0.5

    class RandomQ(torch.nn.Module):
        def forward(self, observation):
            return observation.flatten(-3).float() @ w

    net = TensorDictModule(RandomQ(), in_keys=["observation"], out_keys=["action_value"])
    return QValueActor(net, in_keys=["observation"], spec=Categorical(NUM_ACTIONS), action_space="categorical")


def test_mirrored_q_is_invariant_under_the_reflections_the_plain_net_is_not():
    """MirroredQ(s)[a] == MirroredQ(m(s))[m(a)] for every reflection m, on crops of real maps;
    the net it averages breaks that (so the check can fail: a wrong move permutation breaks it)."""
    from mrt_train.decoding import MirroredQ

    n = 16
    maps = sample_maps(MapConfig(), n, torch.Generator().manual_seed(11))
    core = GridPathCore(n, crop=(47, 79), max_steps=1000)
    core.load(torch.arange(n), maps)
    obs = core.observation().clone()
    policy = _random_q_policy(int(obs[0].numel()), 3)
    mirrored = MirroredQ(policy)
    q = mirrored(TensorDict(observation=obs, batch_size=[n]))["action_value"]
    plain = policy(TensorDict(observation=obs, batch_size=[n]))["action_value"]
    for (flip_rows, flip_cols), perm in list(zip(MIRRORS, PERMUTATIONS))[1:]:
        reflected = obs.flip([d for d, f in ((-2, flip_rows), (-1, flip_cols)) if f])
        out = mirrored(TensorDict(observation=reflected, batch_size=[n]))
        assert torch.allclose(out["action_value"][:, perm], q, atol=1e-5)
        assert torch.equal(out["action"], perm[q.argmax(-1)])  # the reflected state's move is the reflected move
        plain_m = policy(TensorDict(observation=reflected, batch_size=[n]))["action_value"]
        assert not torch.allclose(plain_m[:, perm], plain, atol=1e-3)
    one = mirrored(TensorDict(observation=obs[0], batch_size=[]))  # an unbatched state: the same values
    assert torch.allclose(one["action_value"], q[0], atol=1e-5)
    with pytest.raises(ValueError, match="odd in both sizes"):
        mirrored(TensorDict(observation=obs[..., :-1], batch_size=[n]))


@pytest.mark.parametrize("which", [1, 3])
def test_mirrored_decoding_plays_the_reflected_map_move_for_reflected_move(which):
    """Greedy on MirroredQ, on a map and on its reflection: the same returns, each move the
    reflected one, step for step (the plain greedy net does not: its moves on the two differ)."""
    from mrt_train.decoding import MirroredQ

    n, steps = 8, 60
    maps = sample_maps(MapConfig(), n, torch.Generator().manual_seed(20 + which))
    kw = dict(crop=(47, 79), max_steps=1000)
    core, core_m = GridPathCore(n, **kw), GridPathCore(n, **kw)
    core.load(torch.arange(n), maps)
    core_m.load(torch.arange(n), reflect_maps(maps, *MIRRORS[which]))
    policy = _random_q_policy(int(core.observation()[0].numel()), 5)
    mirrored, perm = MirroredQ(policy), PERMUTATIONS[which]
    plain_differs = False
    for t in range(steps):
        action = mirrored(TensorDict(observation=core.observation().clone(), batch_size=[n]))["action"]
        action_m = mirrored(TensorDict(observation=core_m.observation().clone(), batch_size=[n]))["action"]
        assert torch.equal(action_m, perm[action]), t
        plain = policy(TensorDict(observation=core.observation().clone(), batch_size=[n]))["action"]
        plain_m = policy(TensorDict(observation=core_m.observation().clone(), batch_size=[n]))["action"]
        plain_differs |= not torch.equal(plain_m, perm[plain])
        reward, terminated, _ = core.step(action)
        reward_m, terminated_m, _ = core_m.step(action_m)
        assert torch.allclose(reward, reward_m, atol=1e-5) and torch.equal(terminated, terminated_m), t
    assert plain_differs
