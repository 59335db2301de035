"""Conditional neural spline flow: RQ-spline coupling layers over a conditional diagonal normal.

Alternating binary masks split the features into the even- and odd-indexed halves; layer
``i`` transforms the half ``i % 2`` with a spline whose parameters an MLP computes from the
other half and the context. The pass keeps the two halves apart, feature-major
(features, N), from start to end instead of masking and scattering per layer: with 8-wide
networks, the number of tensor operations is the cost.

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
        self.sizes = sizes = ((features + 1) // 2, features // 2)
        mlp = dict(hidden=tuple(hidden), activation=activation, omega0=omega0, spectral_norm=spectral_norm)
        # Layer i transforms half i % 2; with one feature the empty odd half has no layers.
        self.halves = [i % 2 for i in range(transforms) if sizes[i % 2] > 0]
        self.conditioners = nn.ModuleList(
            MLP(sizes[1 - half] + context, sizes[half] * spline_params(bins), **mlp) for half in self.halves
        )
        self.base = MLP(context, 2 * features, **mlp)

    def _split(self, x: Tensor) -> list[Tensor]:
        """(N, features) -> feature-major even and odd halves, (features_half, N) each."""
        return [x[:, 0::2].t(), x[:, 1::2].t()]

    def _merge(self, halves: list[Tensor]) -> Tensor:
        """Inverse of :meth:`_split`."""
        x = halves[0].new_empty(halves[0].shape[1], self.features)
        x[:, 0::2], x[:, 1::2] = halves[0].t(), halves[1].t()
        return x

    def _spline(self, layer: int, halves: list[Tensor], c: Tensor) -> Tensor:
        """Spline parameters (3K - 1, features_half, N) of ``layer`` from the other half and ``c`` (context, N)."""
        half = self.halves[layer]
        phi = self.conditioners[layer](torch.cat((halves[1 - half], c)))
        return phi.view(spline_params(self.bins), -1, phi.shape[-1])

    def _base(self, c: Tensor) -> tuple[list[Tensor], list[Tensor]]:
        """Base mean and log-std for ``c`` (context, N), each split into halves like the data."""
        loc_even, loc_odd, ls_even, ls_odd = self.base(c).split(2 * self.sizes)
        return [loc_even, loc_odd], [ls_even, ls_odd]

    def log_prob(self, x: Tensor, c: Tensor) -> Tensor:
        """Log-density of ``x`` (N, features) given ``c`` (N, context), shape (N,)."""
        halves, ct = self._split(x), c.t()
        total = 0.0
        for layer, half in enumerate(self.halves):
            halves[half], ladj = rqs_forward(
                halves[half], self._spline(layer, halves, ct), bins=self.bins, bound=self.bound, slope=self.slope
            )
            total = total + ladj.sum(dim=0)
        loc, log_scale = self._base(ct)
        for z, mu, ls in zip(halves, loc, log_scale, strict=True):
            total = total - (0.5 * ((z - mu) * torch.exp(-ls)).square() + ls).sum(dim=0)
        return total - self.features * _HALF_LOG_2PI

    def transform(self, x: Tensor, c: Tensor) -> Tensor:
        """Map data ``x`` (N, features) to the base space given ``c`` (N, context)."""
        halves, ct = self._split(x), c.t()
        for layer, half in enumerate(self.halves):
            phi = self._spline(layer, halves, ct)
            halves[half] = rqs_forward(halves[half], phi, bins=self.bins, bound=self.bound, slope=self.slope)[0]
        return self._merge(halves)

    def inverse(self, z: Tensor, c: Tensor) -> Tensor:
        """Map base-space ``z`` (N, features) back to data given ``c`` (N, context)."""
        halves, ct = self._split(z), c.t()
        for layer in reversed(range(len(self.halves))):
            half = self.halves[layer]
            phi = self._spline(layer, halves, ct)
            halves[half] = rqs_inverse(halves[half], phi, bins=self.bins, bound=self.bound, slope=self.slope)
        return self._merge(halves)

    def sample(self, c: Tensor, generator: torch.Generator | None = None) -> Tensor:
        """Draw one ``x`` (N, features) per context row of ``c`` (N, context)."""
        loc, log_scale = self._base(c.t())
        loc, log_scale = self._merge(loc), self._merge(log_scale)
        eps = torch.randn(loc.shape, generator=generator, dtype=loc.dtype, device=loc.device)
        return self.inverse(loc + log_scale.exp() * eps, c)
