"""Networks of figs 3.8-3.13 and 3.16-3.18: shapes, batch handling, preprocessing, cost, the presets' networks."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch

from mrt_train import networks as N

THESIS_SHAPE = (4, 172, 300)
COMPACT_SHAPE = (4, 43, 75)


def _labels(*shape: int) -> torch.Tensor:
    return torch.randint(-1, 3, shape, generator=torch.Generator().manual_seed(0)).to(torch.int8)


def test_onehot_preprocess_marks_each_label():
    obs = torch.tensor([[[[-1, 0], [1, 2]]]], dtype=torch.int8)  # [1, F=1, 2, 2]
    x = N.GridPreprocess("onehot")(obs)
    assert x.shape == (1, 4, 2, 2) and x.dtype == torch.float32
    # channel k is 1 exactly where the label equals GRID_LABELS[k]
    for k, label in enumerate(N.GRID_LABELS):
        torch.testing.assert_close(x[0, k], (obs[0, 0] == label).float())
    torch.testing.assert_close(N.GridPreprocess("scale")(obs), obs.float() / 2)


def test_conv_net_fig_3_8_layer_counts_and_output():
    net = N.conv_qnet(THESIS_SHAPE, 8)
    convs = [m for m in net.modules() if isinstance(m, torch.nn.Conv2d)]
    linears = [m for m in net.head if isinstance(m, torch.nn.Linear)]
    assert len(convs) == 5 and len(linears) == 5  # 5 conv; 4 FC + the linear Q layer
    assert net(_labels(2, *THESIS_SHAPE)).shape == (2, 8)


@pytest.mark.parametrize("name, blocks, block_type", [("resnet18", 8, N.BasicBlock), ("resnet50", 16, N.Bottleneck)])
def test_resnets_figs_3_9_to_3_12(name, blocks, block_type):
    net = N.make_grid_net(name, THESIS_SHAPE, 8)
    found = [m for m in net.modules() if isinstance(m, block_type)]
    assert len(found) == blocks
    # both block variants exist: size-preserving (identity shortcut) and downsampling (projection)
    assert any(isinstance(b.shortcut, torch.nn.Identity) for b in found)
    assert any(not isinstance(b.shortcut, torch.nn.Identity) for b in found)
    assert sum(isinstance(m, torch.nn.Linear) for m in net.head) == 5  # last FC replaced by five FC layers
    net.eval()
    with torch.no_grad():
        assert net(_labels(1, *THESIS_SHAPE)).shape == (1, 8)


def test_image_nets_accept_any_leading_batch_dims():
    net = N.compact_qnet(COMPACT_SHAPE, 8)
    assert net(_labels(*COMPACT_SHAPE)).shape == (8,)
    assert net(_labels(3, 5, *COMPACT_SHAPE)).shape == (3, 5, 8)


def _multiply_adds(net: torch.nn.Module, obs: torch.Tensor) -> int:
    """Multiply-accumulates of one forward pass of conv and linear layers (a machine-free proxy for speed)."""
    total = 0

    def count(module, _inputs, out):
        nonlocal total
        if isinstance(module, torch.nn.Conv2d):
            k = module.kernel_size[0] * module.kernel_size[1] * module.in_channels // module.groups
            total += out.numel() * k
        elif isinstance(module, torch.nn.Linear):
            total += out.numel() * module.in_features

    hooks = [m.register_forward_hook(count) for m in net.modules() if isinstance(m, (torch.nn.Conv2d, torch.nn.Linear))]
    with torch.no_grad():
        net(obs)
    for h in hooks:
        h.remove()
    return total


def test_compact_encoder_costs_a_fraction_of_fig_3_8():
    """The reason it is the default: far fewer multiply-adds per observation than fig. 3.8's conv
    net on the thesis's 4x172x300 view (wall-clock timings: benchmarks/encoders.py; measured ~50 ms
    for a 64-batch forward + backward on 2 cores, against ~0.6 s for fig. 3.8)."""
    compact = _multiply_adds(N.compact_qnet(COMPACT_SHAPE, 8), _labels(1, *COMPACT_SHAPE))
    conv = _multiply_adds(N.conv_qnet(THESIS_SHAPE, 8), _labels(1, *THESIS_SHAPE))
    assert 0 < compact * 5 < conv, (compact, conv)


def _trunk_gradient_from(net_out: torch.Tensor, params: list[torch.nn.Parameter]) -> float:
    grads = torch.autograd.grad(net_out, params, allow_unused=True, retain_graph=True)
    assert all(g is not None for g in grads)  # every trunk parameter is on this head's path
    return float(sum(g.abs().sum() for g in grads))


def test_gridpath_actor_critic_fig_3_13_shares_its_trunk():
    net = N.GridPathActorCritic("compact", COMPACT_SHAPE, 8)
    logits, value = net(_labels(4, *COMPACT_SHAPE))
    assert logits.shape == (4, 8) and value.shape == (4, 1)
    trunk = list(net.trunk.parameters())
    # each head alone sends gradient into the same trunk parameters
    assert _trunk_gradient_from(logits.sum(), trunk) > 0
    assert _trunk_gradient_from(value.sum(), trunk) > 0
    (logits.sum() + value.sum()).backward()
    trunk_grads = [p.grad for p in net.trunk.parameters()]
    assert all(g is not None for g in trunk_grads)


def test_ppo_gridpath_preset_actor_and_critic_share_one_trunk():
    """Fig. 3.13 as the PPO trainer builds it (TorchRL's ActorValueOperator): the policy and the
    value operator hold the same trunk parameter objects, and each one's output reaches them."""
    from mrt_train.algorithms.ppo import _discrete_actor_critic
    from mrt_train.common import make_env
    from mrt_train.config import load_config

    cfg = load_config("gridpath_ppo_fast", ["logger.backend=''", "checkpoint.dir=''"])
    env = make_env(cfg.env, 0, num_envs=2)
    policy, value = _discrete_actor_critic(cfg, env)
    policy_params, value_params = list(policy.parameters()), list(value.parameters())
    shared = [p for p in policy_params if any(p is q for q in value_params)]
    trunk = list(policy.module[0].module.parameters())
    assert len(shared) == len(trunk) > 0 and all(any(p is t for t in trunk) for p in shared)
    # the heads are separate: one parameter set each besides the trunk
    assert len(policy_params) > len(shared) and len(value_params) > len(shared)
    td = env.reset()
    assert _trunk_gradient_from(policy(td.clone())["logits"].sum(), trunk) > 0
    assert _trunk_gradient_from(value(td.clone())["state_value"].sum(), trunk) > 0


def test_control_mlps_figs_3_16_to_3_18():
    obs, act = torch.randn(7, 2), torch.rand(7, 2)
    c1, c0 = N.ppo_beta_actor_net(2, 2)(obs)
    assert c1.shape == c0.shape == (7, 2) and bool((c1 > 1).all() and (c0 > 1).all())
    assert N.value_net(2)(obs).shape == (7, 1)
    assert N.QNet(2, 2)(obs, act).shape == (7, 1)
    assert N.ddpg_actor_net(2, 2)(obs).shape == (7, 2)
    loc, scale = N.sac_actor_net(2, 2)(obs)
    assert loc.shape == scale.shape == (7, 2) and bool((scale > 0).all())
    sac_pi = N.sac_actor_net(2, 2)
    assert sum(isinstance(m, torch.nn.Linear) for m in sac_pi.modules()) == 5  # fig 3.18: five FC layers
    q3 = N.QNet(2, 2)
    assert sum(isinstance(m, torch.nn.Linear) for m in q3.modules()) == 3  # default widths; presets use six


@pytest.mark.parametrize("preset", ["pointfollow_sac", "pathfollow_sac"])
def test_sac_presets_build_the_six_layer_q_network_of_fig_3_18(preset):
    """The SAC presets' twin critics as the trainer builds them: six fully connected layers,
    (observation, action) -> 5 x 256 -> Q."""
    from mrt_train.algorithms.sac import make_sac
    from mrt_train.common import make_env, obs_shape
    from mrt_train.config import load_config

    cfg = load_config(preset, ["logger.backend=''", "checkpoint.dir=''"])
    env = make_env(cfg.env, 0, num_envs=2)
    loss = make_sac(cfg, env).loss
    params = loss.qvalue_network_params.flatten_keys()
    weights = [params[k] for k in sorted(params.keys(), key=lambda k: int(k.split(".")[-2])) if k.endswith("weight")]
    in_dim = obs_shape(env)[-1] + env.action_spec_unbatched.shape[-1]
    assert [tuple(w.shape[1:]) for w in weights] == [(256, in_dim)] + [(256, 256)] * 4 + [(1, 256)]
    assert all(w.shape[0] == 2 for w in weights)  # twin Q networks (num_qvalue_nets=2)


def test_unknown_encoder_names_the_choices():
    with pytest.raises(ValueError, match="network.encoder"):
        N.make_grid_net("vgg", COMPACT_SHAPE, 8)


def test_network_frames_feeds_only_the_newest_frames():
    """network.frames=1: the Q-values depend on the observation's newest frame alone (GridPath's
    frame 3), and the first conv reads 4 one-hot channels instead of 16."""
    torch.manual_seed(0)
    net, full = N.make_grid_net("compact", (4, 15, 23), 8, frames=1), N.make_grid_net("compact", (4, 15, 23), 8)
    assert net.body[0].in_channels == 4 and full.body[0].in_channels == 16
    obs = torch.randint(-1, 3, (5, 4, 15, 23), dtype=torch.int8)
    older = obs.clone()
    older[:, :3] = torch.randint(-1, 3, (5, 3, 15, 23), dtype=torch.int8)
    newest = obs.clone()
    newest[:, 3] = torch.randint(-1, 3, (5, 15, 23), dtype=torch.int8)
    with torch.no_grad():
        assert torch.equal(net(obs), net(older))
        assert not torch.allclose(net(obs), net(newest))
    assert net.state_dict().keys() == full.state_dict().keys()  # same names: loaders need no special case


@pytest.mark.parametrize("frames", [5, -1])
def test_network_frames_out_of_range_is_refused_by_name(frames):
    with pytest.raises(ValueError, match=r"network.frames must be in \[0, 4\]"):
        N.make_grid_net("compact", COMPACT_SHAPE, 8, frames=frames)
    from mrt_train.config import ConfigError, load_config

    with pytest.raises(ConfigError, match="network.frames"):
        load_config("gridpath_best", [f"network.frames={frames}"])


def test_a_checkpoint_trained_on_the_newest_frame_loads_with_it(tmp_path):
    """A planner trained with network.frames=1 comes back from its checkpoint through the safe
    loader with the one-frame net (the config in the checkpoint rebuilds it)."""
    from _tiny_runs import tiny_run, train_tiny

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from planner import load_policy

    path = train_tiny({"planner": tiny_run("planner", "network.frames=1")}, tmp_path)["planner"]
    cfg, policy, _ = load_policy(path)
    assert cfg.network.frames == 1
    convs = [m for m in policy.modules() if isinstance(m, torch.nn.Conv2d)]
    assert convs[0].in_channels == 4
