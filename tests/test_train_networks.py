"""Networks of figs 3.8-3.13 and 3.16-3.18: shapes, batch handling, preprocessing, speed."""

from __future__ import annotations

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


def test_compact_encoder_is_fast_on_cpu():
    """The reason it is the default: forward + backward of a 64-batch well under a second
    (measured ~50 ms on 2 cores, against ~0.6 s for fig. 3.8 and >10 s for the ResNets at 4x172x300)."""
    net = N.compact_qnet(COMPACT_SHAPE, 8)
    seconds = N.time_forward_backward(net, _labels(64, *COMPACT_SHAPE), repeats=3)
    assert seconds < 1.0


def test_gridpath_actor_critic_fig_3_13_shares_its_trunk():
    net = N.GridPathActorCritic("compact", COMPACT_SHAPE, 8)
    logits, value = net(_labels(4, *COMPACT_SHAPE))
    assert logits.shape == (4, 8) and value.shape == (4, 1)
    (logits.sum() + value.sum()).backward()
    trunk_grads = [p.grad for p in net.trunk.parameters()]
    assert all(g is not None for g in trunk_grads)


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
    q6 = N.QNet(2, 2)
    assert sum(isinstance(m, torch.nn.Linear) for m in q6.modules()) == 3  # default widths; presets use six


def test_unknown_encoder_names_the_choices():
    with pytest.raises(ValueError, match="network.encoder"):
        N.make_grid_net("vgg", COMPACT_SHAPE, 8)
