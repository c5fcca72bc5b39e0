"""A Beta distribution scaled to an action box, for the thesis's PPO policy (fig. 3.16).

TorchRL ships no Beta distribution. :class:`ScaledBeta` is a
``TransformedDistribution(Independent(Beta(c1, c0), 1), AffineTransform(low, high - low))``
that a ``ProbabilisticActor`` can use as ``distribution_class`` with
``distribution_kwargs={"low": ..., "high": ...}`` and ``in_keys=["concentration1", "concentration0"]``.

    y = low + (high - low) * x,   x ~ Beta(c1, c0) per action dimension
    log p(y) = sum_i [ log Beta(x_i; c1_i, c0_i) - log(high_i - low_i) ]
"""

from __future__ import annotations

import torch
from torch import distributions as D


class ScaledBeta(D.TransformedDistribution):
    """Product of independent Beta(c1, c0) laws, affinely mapped to ``[low, high]``.

    Args:
        concentration1: alpha, ``[*B, act_dim]``, > 0 (the thesis's heads give softplus(x) + 1).
        concentration0: beta, same shape.
        low, high: action bounds, broadcastable to ``[act_dim]``.
        eps: ``log_prob`` evaluates values clamped into ``[low + eps*(high-low), high - eps*(high-low)]``,
            so that an action sitting on a bound (float rounding, a clipped env action) stays finite.
    """

    arg_constraints = {"concentration1": D.constraints.positive, "concentration0": D.constraints.positive}
    has_rsample = True

    def __init__(self, concentration1: torch.Tensor, concentration0: torch.Tensor,
                 low: torch.Tensor | float = 0.0, high: torch.Tensor | float = 1.0, eps: float = 1e-6,
                 validate_args: bool | None = None) -> None:
        dev, dt = concentration1.device, concentration1.dtype
        low = torch.as_tensor(low, device=dev, dtype=dt)
        high = torch.as_tensor(high, device=dev, dtype=dt)
        low, high = torch.broadcast_tensors(low, high)
        self.low, self.high, self.eps = low, high, eps
        self.scale = high - low
        base = D.Independent(D.Beta(concentration1, concentration0, validate_args=validate_args), 1)
        super().__init__(base, [D.AffineTransform(low, self.scale, event_dim=1)], validate_args=validate_args)

    @property
    def concentration1(self) -> torch.Tensor:
        return self.base_dist.base_dist.concentration1

    @property
    def concentration0(self) -> torch.Tensor:
        return self.base_dist.base_dist.concentration0

    @property
    def support(self):  # noqa: D401 - the scaled box
        return D.constraints.independent(D.constraints.interval(self.low, self.high), 1)

    @property
    def mean(self) -> torch.Tensor:
        return self.low + self.scale * self.base_dist.mean

    @property
    def mode(self) -> torch.Tensor:
        """Argmax of the density: ``(c1 - 1) / (c1 + c0 - 2)`` when both concentrations exceed 1;
        for other concentrations the Beta mode sits on a bound or is not unique, and the mean is
        returned instead (the heads here always give c1, c0 > 1)."""
        c1, c0 = self.concentration1, self.concentration0
        unimodal = (c1 > 1) & (c0 > 1)
        x = torch.where(unimodal, (c1 - 1) / (c1 + c0 - 2).clamp_min(1e-8), c1 / (c1 + c0))
        return self.low + self.scale * x

    @property
    def deterministic_sample(self) -> torch.Tensor:
        """What ``ExplorationType.DETERMINISTIC`` evaluation plays: the mean."""
        return self.mean

    def log_prob(self, value: torch.Tensor) -> torch.Tensor:
        margin = self.eps * self.scale
        value = torch.maximum(torch.minimum(value, self.high - margin), self.low + margin)
        return super().log_prob(value)

    def entropy(self) -> torch.Tensor:
        """Differential entropy: H[Beta] + sum(log(high - low)) (an affine map shifts it by log|J|)."""
        return self.base_dist.entropy() + torch.log(self.scale).sum(-1).expand(self.batch_shape)
