"""Conditional neural spline flow: RQ-spline coupling layers over a conditional diagonal normal.

Alternating binary masks split the features into the even- and odd-indexed halves; layer
``i`` transforms the half ``i % 2`` with a spline whose parameters an MLP computes from the
other half and the context. Keeping the two halves apart for the whole pass (instead of
masking and scattering per layer) is what makes the flow cheap.

References:
    | Neural Spline Flows (Durkan et al., 2019)
    | https://arxiv.org/abs/1906.04032
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor, nn

from ilflow_hub.flow.mlp import MLP
from ilflow_hub.flow.spline import rqs_forward, rqs_inverse, spline_params

_HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)


class SplineCouplingFlow(nn.Module):
    """A density ``p(x | c)`` on ``R^features``; spline tails are the identity outside ``[-bound, bound]``.

    Args:
        features: dimension of ``x``.
        context: dimension of ``c``.
        transforms: number of coupling layers.
        bins: spline bins per layer.
        hidden: hidden widths of every conditioner and of the base network.
        activation: hidden activation, see :data:`ilflow_hub.flow.mlp.ACTIVATIONS`.
        omega0: sine frequency.
        spectral_norm: spectrally normalize hidden layers.
        bound: spline bound B.
        slope: minimum spline slope.

    Example:
        >>> flow = SplineCouplingFlow(3, 2)
        >>> flow.log_prob(torch.randn(5, 3), torch.randn(5, 2)).shape
        torch.Size([5])
    """

    def __init__(
        self,
        features: int,
        context: int,
        *,
        transforms: int = 3,
        bins: int = 8,
        hidden: Sequence[int] = (8, 8),
        activation: str = "sine",
        omega0: float = 2 * math.pi,
        spectral_norm: bool = True,
        bound: float = 5.0,
        slope: float = 1e-3,
    ):
        super().__init__()
        self.features, self.context = features, context
        self.bins, self.bound, self.slope = bins, bound, slope
        sizes = ((features + 1) // 2, features // 2)
        mlp = dict(hidden=tuple(hidden), activation=activation, omega0=omega0, spectral_norm=spectral_norm)
        # Layer i transforms half i % 2; with one feature the empty odd half has no layers.
        self.halves = [i % 2 for i in range(transforms) if sizes[i % 2] > 0]
        self.conditioners = nn.ModuleList(
            MLP(sizes[1 - half] + context, sizes[half] * spline_params(bins), **mlp) for half in self.halves
        )
        self.base = MLP(context, 2 * features, **mlp)

    def _split(self, x: Tensor) -> list[Tensor]:
        return [x[..., 0::2], x[..., 1::2]]

    def _merge(self, halves: list[Tensor]) -> Tensor:
        x = halves[0].new_empty(*halves[0].shape[:-1], self.features)
        x[..., 0::2], x[..., 1::2] = halves
        return x

    def _spline(self, layer: int, halves: list[Tensor], c: Tensor) -> Tensor:
        half = self.halves[layer]
        phi = self.conditioners[layer](torch.cat((halves[1 - half], c), dim=-1))
        return phi.unflatten(-1, (halves[half].shape[-1], spline_params(self.bins)))

    def base_params(self, c: Tensor) -> tuple[Tensor, Tensor]:
        """Mean and log standard deviation of the base normal given ``c`` (*, context), each (*, features)."""
        loc, log_scale = self.base(c).chunk(2, dim=-1)
        return loc, log_scale

    def log_prob(self, x: Tensor, c: Tensor) -> Tensor:
        """Log-density of ``x`` (*, features) given ``c`` (*, context), shape (*)."""
        halves = self._split(x)
        ladj = x.new_zeros(x.shape[:-1])
        for layer, half in enumerate(self.halves):
            phi = self._spline(layer, halves, c)
            halves[half], ladj_half = rqs_forward(halves[half], phi, bins=self.bins, bound=self.bound, slope=self.slope)
            ladj = ladj + ladj_half.sum(dim=-1)
        loc, log_scale = (self._split(p) for p in self.base_params(c))
        for z, mu, ls in zip(halves, loc, log_scale, strict=True):
            ladj = ladj - (0.5 * ((z - mu) * torch.exp(-ls)).square() + ls).sum(dim=-1)
        return ladj - self.features * _HALF_LOG_2PI

    def transform(self, x: Tensor, c: Tensor) -> Tensor:
        """Map data ``x`` (*, features) to the base space given ``c`` (*, context)."""
        halves = self._split(x)
        for layer, half in enumerate(self.halves):
            phi = self._spline(layer, halves, c)
            halves[half] = rqs_forward(halves[half], phi, bins=self.bins, bound=self.bound, slope=self.slope)[0]
        return self._merge(halves)

    def inverse(self, z: Tensor, c: Tensor) -> Tensor:
        """Map base-space ``z`` (*, features) back to data given ``c`` (*, context)."""
        halves = self._split(z)
        for layer in reversed(range(len(self.halves))):
            half = self.halves[layer]
            phi = self._spline(layer, halves, c)
            halves[half] = rqs_inverse(halves[half], phi, bins=self.bins, bound=self.bound, slope=self.slope)
        return self._merge(halves)

    def sample(self, c: Tensor, generator: torch.Generator | None = None) -> Tensor:
        """Draw one ``x`` per context row ``c`` (*, context) -> (*, features)."""
        loc, log_scale = self.base_params(c)
        eps = torch.randn(loc.shape, generator=generator, dtype=loc.dtype, device=loc.device)
        return self.inverse(loc + log_scale.exp() * eps, c)
