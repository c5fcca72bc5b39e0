"""Networks of the thesis (section 3.3, figs 3.8-3.13; section 3.4, figs 3.16-3.18).

Everything here is plain ``torch.nn`` (no torchvision). Image encoders accept any number of
leading batch dimensions (``[*B, C, H, W]``), which TorchRL needs: a collector batch is
``[envs, time]`` and a replay-buffer sample is ``[batch]``.

The thesis's figures give the layer types and counts but not every width, so the widths below
are this project's choice and are constructor arguments:

* :func:`conv_qnet` - "ordinary" conv net, fig. 3.8: five conv layers + four FC layers (ReLU),
  then a linear output layer.
* :func:`resnet18` / :func:`resnet50` - figs 3.9-3.12: basic residual blocks (two 3x3 convs) or
  bottleneck blocks (1x1-3x3-1x1), each in a size-preserving and a downsampling variant
  (1x1 projection shortcut); the final FC layer replaced by five FC layers.
* :func:`compact_qnet` - the project's default for the compact 4x43x75 GridPath
  observation, picked for CPU speed (``benchmarks/encoders.py`` times them all).
* :class:`DuelingQNet` - a dueling Q head over any of these encoders (not in the thesis).
* :class:`GridPathActorCritic` - fig. 3.13 as one module, a shared trunk with a softmax actor head
  and a value head; the PPO trainer builds the same shape from TorchRL parts
  (``ActorValueOperator`` in ``algorithms.ppo``).
* control MLPs for figs 3.16-3.18 (PPO Beta actor and critic, DDPG actor/critic, SAC actor/Q/V).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import nn

from torchrl.modules import MLP

# GridPath cell labels, thesis table 3.1.
GRID_LABELS = (-1, 0, 1, 2)  # obstacle, free, goal, robot


# ----------------------------------------------------------------------------------------------
# observation preprocessing
# ----------------------------------------------------------------------------------------------
class GridPreprocess(nn.Module):
    """int8 label maps ``[*B, F, H, W]`` (labels of table 3.1) -> float ``[*B, C, H, W]``.

    ``mode="onehot"`` (default) gives one channel per (frame, label): ``C = F * 4``, the labels
    being categories, not magnitudes. ``mode="scale"`` keeps ``C = F`` and maps the label to
    ``label / 2`` in [-0.5, 1] (the thesis feeds the raw label map to its nets).
    """

    def __init__(self, mode: str = "onehot") -> None:
        super().__init__()
        if mode not in ("onehot", "scale"):
            raise ValueError(f"GridPreprocess mode must be 'onehot' or 'scale', got {mode!r}")
        self.mode = mode
        self.register_buffer("labels", torch.tensor(GRID_LABELS, dtype=torch.float32), persistent=False)

    def out_channels(self, frames: int) -> int:
        return frames * len(GRID_LABELS) if self.mode == "onehot" else frames

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        if self.mode == "scale":
            return obs.to(torch.float32) / 2.0
        # [*B, F, H, W] -> [*B, F, L, H, W] -> [*B, F*L, H, W]; compared in the observation's own
        # dtype (int8): no float copy of the label map first
        onehot = (obs.unsqueeze(-3) == self.labels.to(obs.dtype).view(-1, 1, 1)).to(torch.float32)
        return onehot.flatten(-4, -3)


def fc_stack(in_features: int, num_cells: Sequence[int], out_features: int | None) -> nn.Sequential:
    """Linear+ReLU for each width in ``num_cells``; then a linear output layer if ``out_features``."""
    layers: list[nn.Module] = []
    width = in_features
    for cells in num_cells:
        layers += [nn.Linear(width, cells), nn.ReLU()]
        width = cells
    if out_features is not None:
        layers.append(nn.Linear(width, out_features))
    return nn.Sequential(*layers)


def _flat_size(module: nn.Module, in_shape: Sequence[int]) -> int:
    with torch.no_grad():
        try:
            return int(module(torch.zeros(1, *in_shape)).flatten(1).shape[1])
        except RuntimeError as err:
            raise ValueError(f"input {tuple(in_shape)} is too small for this conv body (fig. 3.8's net expects "
                             f"4x172x300: use obs_mode='thesis' or network.encoder=compact): {err}") from err


class ImageNet(nn.Module):
    """preprocess -> conv body -> flatten -> FC head, over any leading batch dims.

    The body's flat output size is measured once on a dummy input of ``in_shape``.
    ``out_features=None`` makes an encoder (its last hidden layer is the output, ReLU'd).
    """

    def __init__(
        self,
        body: nn.Module,
        in_shape: Sequence[int],
        head_cells: Sequence[int],
        out_features: int | None,
        preprocess: nn.Module | None = None,
    ) -> None:
        super().__init__()
        self.preprocess = preprocess if preprocess is not None else nn.Identity()
        self.body = body
        flat = _flat_size(body, in_shape)
        self.head = fc_stack(flat, head_cells, out_features)
        self.out_features = out_features if out_features is not None else (head_cells[-1] if head_cells else flat)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        x = self.preprocess(obs)
        batch = x.shape[:-3]
        y = self.body(x.reshape(-1, *x.shape[-3:])).flatten(1)
        y = self.head(y)
        return y.reshape(*batch, y.shape[-1])


# ----------------------------------------------------------------------------------------------
# fig. 3.8: ordinary convolution network
# ----------------------------------------------------------------------------------------------
def conv_body(in_channels: int, channels: Sequence[int] = (32, 64, 64, 128, 128),
              kernels: Sequence[int] = (8, 4, 3, 3, 3), strides: Sequence[int] = (4, 2, 2, 2, 1)) -> nn.Sequential:
    """Five conv layers with ReLU (fig. 3.8); widths/kernels/strides are this project's choice."""
    if not len(channels) == len(kernels) == len(strides):
        raise ValueError("channels, kernels and strides must have the same length")
    layers: list[nn.Module] = []
    width = in_channels
    for c, k, s in zip(channels, kernels, strides):
        layers += [nn.Conv2d(width, c, k, stride=s), nn.ReLU()]
        width = c
    return nn.Sequential(*layers)


def conv_qnet(in_shape: Sequence[int] = (4, 172, 300), num_actions: int = 8,
              head_cells: Sequence[int] = (512, 256, 128, 64), preprocess: str = "onehot") -> ImageNet:
    """Fig. 3.8: 5 conv (ReLU) + 4 FC (ReLU) + linear layer giving ``num_actions`` Q-values.

    ``in_shape`` is the int8 observation shape ``(frames, H, W)``.
    """
    pre = GridPreprocess(preprocess)
    c_in = pre.out_channels(in_shape[0])
    return ImageNet(conv_body(c_in), (c_in, *in_shape[1:]), head_cells, num_actions, pre)


# ----------------------------------------------------------------------------------------------
# figs 3.9-3.12: ResNet18 / ResNet50 with a five-layer FC head
# ----------------------------------------------------------------------------------------------
class BasicBlock(nn.Module):
    """Residual block of fig. 3.10: two 3x3 convs (BN, ReLU) plus the shortcut.

    ``stride == 1`` and equal widths preserve the feature-map size (identity shortcut);
    otherwise the block downsamples and the shortcut is a strided 1x1 conv + BN.
    """

    expansion = 1

    def __init__(self, in_channels: int, channels: int, stride: int = 1) -> None:
        super().__init__()
        out = channels * self.expansion
        self.conv1 = nn.Conv2d(in_channels, channels, 3, stride=stride, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(channels)
        self.conv2 = nn.Conv2d(channels, out, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(out)
        self.shortcut = _shortcut(in_channels, out, stride)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = torch.relu(self.bn1(self.conv1(x)))
        y = self.bn2(self.conv2(y))
        return torch.relu(y + self.shortcut(x))


class Bottleneck(nn.Module):
    """Bottleneck block of fig. 3.11: 1x1 reduce, 3x3 (carries the stride), 1x1 expand (x4)."""

    expansion = 4

    def __init__(self, in_channels: int, channels: int, stride: int = 1) -> None:
        super().__init__()
        out = channels * self.expansion
        self.conv1 = nn.Conv2d(in_channels, channels, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(channels)
        self.conv2 = nn.Conv2d(channels, channels, 3, stride=stride, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(channels)
        self.conv3 = nn.Conv2d(channels, out, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(out)
        self.shortcut = _shortcut(in_channels, out, stride)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = torch.relu(self.bn1(self.conv1(x)))
        y = torch.relu(self.bn2(self.conv2(y)))
        y = self.bn3(self.conv3(y))
        return torch.relu(y + self.shortcut(x))


def _shortcut(in_channels: int, out_channels: int, stride: int) -> nn.Module:
    if stride == 1 and in_channels == out_channels:
        return nn.Identity()  # "preserved feature map size"
    return nn.Sequential(nn.Conv2d(in_channels, out_channels, 1, stride=stride, bias=False),
                         nn.BatchNorm2d(out_channels))


def resnet_body(block: type[BasicBlock] | type[Bottleneck], layers: Sequence[int], in_channels: int,
                width: int = 64) -> nn.Sequential:
    """ResNet trunk (He et al., 2016): 7x7/2 stem conv, 3x3/2 max-pool, four stages, global avg-pool."""
    modules: list[nn.Module] = [
        nn.Conv2d(in_channels, width, 7, stride=2, padding=3, bias=False),
        nn.BatchNorm2d(width), nn.ReLU(), nn.MaxPool2d(3, stride=2, padding=1),
    ]
    c_in = width
    for stage, n_blocks in enumerate(layers):
        channels = width * 2**stage
        for i in range(n_blocks):
            stride = 2 if (i == 0 and stage > 0) else 1
            modules.append(block(c_in, channels, stride))
            c_in = channels * block.expansion
    modules += [nn.AdaptiveAvgPool2d(1), nn.Flatten()]
    return nn.Sequential(*modules)


def resnet18(in_shape: Sequence[int] = (4, 172, 300), num_actions: int = 8,
             head_cells: Sequence[int] = (256, 128, 64, 32), width: int = 64, preprocess: str = "onehot") -> ImageNet:
    """Fig. 3.9: ResNet18 (8 basic blocks, [2, 2, 2, 2]) with the last FC layer replaced by five
    FC layers (four Linear+ReLU of ``head_cells`` and the linear output layer)."""
    pre = GridPreprocess(preprocess)
    c_in = pre.out_channels(in_shape[0])
    body = resnet_body(BasicBlock, (2, 2, 2, 2), c_in, width)
    return ImageNet(body, (c_in, *in_shape[1:]), head_cells, num_actions, pre)


def resnet50(in_shape: Sequence[int] = (4, 172, 300), num_actions: int = 8,
             head_cells: Sequence[int] = (512, 256, 128, 64), width: int = 64, preprocess: str = "onehot") -> ImageNet:
    """Fig. 3.12: ResNet50 (16 bottleneck blocks, [3, 4, 6, 3]) with the five-layer FC head."""
    pre = GridPreprocess(preprocess)
    c_in = pre.out_channels(in_shape[0])
    body = resnet_body(Bottleneck, (3, 4, 6, 3), c_in, width)
    return ImageNet(body, (c_in, *in_shape[1:]), head_cells, num_actions, pre)


# ----------------------------------------------------------------------------------------------
# compact default encoder for the 4x43x75 observation
# ----------------------------------------------------------------------------------------------
COMPACT_CHANNELS = (16, 32, 32)  # conv widths of the compact encoder (see compact_qnet for why these)


def compact_body(in_channels: int, channels: Sequence[int] = COMPACT_CHANNELS) -> nn.Sequential:
    """Three 3x3 stride-2 convs: 43x75 -> 22x38 -> 11x19 -> 6x10."""
    layers: list[nn.Module] = []
    width = in_channels
    for c in channels:
        layers += [nn.Conv2d(width, c, 3, stride=2, padding=1), nn.ReLU()]
        width = c
    return nn.Sequential(*layers)


def compact_qnet(in_shape: Sequence[int] = (4, 43, 75), num_actions: int = 8,
                 head_cells: Sequence[int] = (256,), channels: Sequence[int] = COMPACT_CHANNELS,
                 preprocess: str = "onehot") -> ImageNet:
    """The project's CPU default for the compact GridPath observation (not in the thesis).

    Widths 16-32-32 (before: 32-32-64): on one CPU thread a forward pass costs ~0.22 ms per
    observation against ~0.33 ms, forward + backward of a 64-batch ~30 ms against ~50-60 ms,
    and DDQN on the small GridPath of tests/test_train_learning.py reached a success rate of
    0.48 against 0.53 on the same budget (random moves: 0.08). A stride-3 first layer was
    cheaper still (~0.18 ms) but reached only 0.34; the "scale" input (4 channels, ~0.09 ms)
    learned worse with the old widths (0.31)."""
    pre = GridPreprocess(preprocess)
    c_in = pre.out_channels(in_shape[0])
    return ImageNet(compact_body(c_in, channels), (c_in, *in_shape[1:]), head_cells, num_actions, pre)


ENCODERS = {"conv": conv_qnet, "resnet18": resnet18, "resnet50": resnet50, "compact": compact_qnet}


class NewestFrames(nn.Module):
    """``[*B, F, H, W]`` -> ``[*B, k, H, W]``, the newest ``k`` frames (GridPath's frame ``F - 1`` is
    the newest). A static map with the robot at the crop's centre is Markov in its newest frame;
    the first conv then reads a quarter of the channels, which makes a training update of the
    compact net about 2.4x cheaper on a CPU (``benchmarks/encoders.py --update`` times both)."""

    def __init__(self, k: int) -> None:
        super().__init__()
        self.k = k

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return obs[..., -self.k:, :, :]


def grid_net_options(network: Any) -> dict[str, Any]:
    """The ``network`` config's keyword arguments of :func:`make_grid_net` besides the widths (a run
    config written before ``network.frames`` existed reads all frames)."""
    return {"preprocess": network.preprocess, "frames": network.get("frames", 0)}


def make_grid_net(name: str, in_shape: Sequence[int], out_features: int | None, frames: int = 0,
                  **kwargs) -> ImageNet:
    """Builds one of :data:`ENCODERS`; ``out_features=None`` returns the trunk without output layer.
    ``frames=k`` (``network.frames``) feeds it only the observation's newest ``k`` frames (0: all)."""
    if name not in ENCODERS:
        raise ValueError(f"network.encoder must be one of {sorted(ENCODERS)}, got {name!r}")
    if not 0 <= frames <= in_shape[0]:
        raise ValueError(f"network.frames must be in [0, {in_shape[0]}] (the observation has {in_shape[0]} "
                         f"frames; 0 uses all of them), got {frames}")
    if frames == 0 or frames == in_shape[0]:
        return ENCODERS[name](in_shape, out_features, **kwargs)
    net = ENCODERS[name]((frames, *in_shape[1:]), out_features, **kwargs)
    net.preprocess = nn.Sequential(NewestFrames(frames), net.preprocess)  # no parameters: same state_dict keys
    return net


class DuelingQNet(nn.Module):
    """Dueling Q head (Wang et al., 2016, eq. 9) over an encoder's last hidden layer:
    ``Q(s, a) = V(s) + A(s, a) - mean_a' A(s, a')``. Not in the thesis; TorchRL's
    ``DuelingCnnDQNet`` brings its own conv body, this one keeps the project's encoders."""

    def __init__(self, trunk: ImageNet, num_actions: int) -> None:
        super().__init__()
        self.trunk = trunk
        self.value = nn.Linear(trunk.out_features, 1)
        self.advantage = nn.Linear(trunk.out_features, num_actions)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        h = self.trunk(obs)
        adv = self.advantage(h)
        return self.value(h) + adv - adv.mean(-1, keepdim=True)


class GridPathActorCritic(nn.Module):
    """Fig. 3.13: one trunk, a softmax actor head (as logits; softmax lives in the Categorical)
    and a value head, as one module. The PPO trainer assembles the same shape from TorchRL's
    ``ActorValueOperator`` (``algorithms.ppo._discrete_actor_critic``) instead."""

    def __init__(self, encoder: str, in_shape: Sequence[int], num_actions: int,
                 trunk_cells: Sequence[int] = (256,), **kwargs) -> None:
        super().__init__()
        self.trunk = make_grid_net(encoder, in_shape, None, head_cells=trunk_cells, **kwargs)
        self.actor_head = nn.Linear(self.trunk.out_features, num_actions)
        self.value_head = nn.Linear(self.trunk.out_features, 1)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.trunk(obs)
        return self.actor_head(h), self.value_head(h)


# ----------------------------------------------------------------------------------------------
# control MLPs, figs 3.16-3.18
# ----------------------------------------------------------------------------------------------
def mlp(in_features: int | None, out_features: int, num_cells: Sequence[int],
        activation: type[nn.Module] = nn.ReLU) -> MLP:
    """Fully connected layers with ReLU (the thesis uses ReLU everywhere in sec. 3.4)."""
    return MLP(in_features=in_features, out_features=out_features, num_cells=list(num_cells),
               activation_class=activation)


class BetaHead(nn.Module):
    """Fig. 3.16 policy branch output: ``2 * act_dim`` features -> (alpha, beta), each
    ``softplus(x) + 1`` so that the Beta density is unimodal (both concentrations > 1)."""

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        alpha, beta = x.chunk(2, dim=-1)
        return nn.functional.softplus(alpha) + 1.0, nn.functional.softplus(beta) + 1.0


def ppo_beta_actor_net(obs_dim: int | None, act_dim: int, num_cells: Sequence[int] = (64, 64)) -> nn.Sequential:
    """Fig. 3.16 policy branch: MLP -> (alpha, beta) for each of the ``act_dim`` actions."""
    return nn.Sequential(mlp(obs_dim, 2 * act_dim, num_cells), BetaHead())


def value_net(obs_dim: int | None, num_cells: Sequence[int] = (64, 64)) -> MLP:
    """State-value V(s): fig. 3.16 value branch, and (six FC layers) fig. 3.18's V-function."""
    return mlp(obs_dim, 1, num_cells)


class QNet(nn.Module):
    """Q(s, a) over the concatenation of observation and action (figs 3.17, 3.18)."""

    def __init__(self, obs_dim: int | None, act_dim: int, num_cells: Sequence[int] = (256, 256)) -> None:
        super().__init__()
        in_features = None if obs_dim is None else obs_dim + act_dim
        self.net = mlp(in_features, 1, num_cells)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([obs, action], dim=-1))


def ddpg_actor_net(obs_dim: int | None, act_dim: int, num_cells: Sequence[int] = (256, 256)) -> MLP:
    """Fig. 3.17 policy: FC+ReLU layers; the tanh squashing to the action bounds is TorchRL's
    ``TanhModule`` in ``algorithms.ddpg``."""
    return mlp(obs_dim, act_dim, num_cells)


def sac_actor_net(obs_dim: int | None, act_dim: int, num_cells: Sequence[int] = (256, 256, 256, 256)) -> nn.Sequential:
    """Fig. 3.18 policy: five FC layers (four hidden + the two parallel mean/std heads, here one
    Linear split by ``NormalParamExtractor`` into loc and a positive scale)."""
    from tensordict.nn import NormalParamExtractor

    return nn.Sequential(mlp(obs_dim, 2 * act_dim, num_cells), NormalParamExtractor())
