"""The flows' small networks: MLPs with sine activations and spectrally normalized layers.

References:
    | Implicit Neural Representations with Periodic Activation Functions (Sitzmann et al., 2020)
    | https://arxiv.org/abs/2006.09661

    | Spectral Normalization for Generative Adversarial Networks (Miyato et al., 2018)
    | https://arxiv.org/abs/1802.05957
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

ACTIVATIONS = ("sine", "relu", "tanh")


class SpectralLinear(nn.Module):
    """A linear layer whose weight is divided by its largest singular value.

    The singular value comes from one power iteration per training-mode call, with the
    iterates kept as buffers (so a saved model reproduces its outputs exactly), as in
    :func:`torch.nn.utils.parametrizations.spectral_norm` but without its
    parametrization machinery, which costs more than these 8-wide layers themselves.

    Args:
        in_features: input width.
        out_features: output width.
    """

    def __init__(self, in_features: int, out_features: int):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(out_features, in_features))
        self.bias = nn.Parameter(torch.empty(out_features))
        bound = 1 / math.sqrt(in_features)
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)
        self.register_buffer("u", F.normalize(torch.randn(out_features), dim=0))
        self.register_buffer("v", F.normalize(torch.randn(in_features), dim=0))

    def normalized_weight(self) -> Tensor:
        """The weight divided by its spectral norm estimate, shape (out, in); updates u, v in training."""
        w = self.weight
        if self.training:
            with torch.no_grad():
                self.v.copy_(F.normalize(w.t() @ self.u, dim=0))
                self.u.copy_(F.normalize(w @ self.v, dim=0))
        sigma = self.u @ (w @ self.v)
        return w / sigma

    def forward(self, x: Tensor) -> Tensor:
        """Apply the layer to ``x`` (*, in) -> (*, out)."""
        return F.linear(x, self.normalized_weight(), self.bias)


class MLP(nn.Sequential):
    """An MLP whose hidden layers use a sine (``sin(omega0 * x)``), ReLU or tanh activation.

    Hidden layers are spectrally normalized when asked (this bounds the network's
    Lipschitz constant by ``omega0 ** depth`` for sine); the output layer never is, and
    starts small so a flow built from these networks starts close to the identity.

    Args:
        in_features: input width.
        out_features: output width.
        hidden: widths of the hidden layers.
        activation: one of ``ACTIVATIONS``.
        omega0: frequency of the sine activation.
        spectral_norm: spectrally normalize the hidden layers.
    """

    def __init__(
        self,
        in_features: int,
        out_features: int,
        hidden: Sequence[int] = (8, 8),
        *,
        activation: str = "sine",
        omega0: float = 2 * math.pi,
        spectral_norm: bool = True,
    ):
        layers: list[nn.Module] = []
        for before, after in zip((in_features, *hidden), hidden, strict=False):
            layers.append(SpectralLinear(before, after) if spectral_norm else nn.Linear(before, after))
            layers.append(_activation(activation, omega0))
        last = nn.Linear(hidden[-1] if hidden else in_features, out_features)
        with torch.no_grad():
            last.weight.mul_(1e-2)
            last.bias.zero_()
        layers.append(last)
        super().__init__(*layers)


class Sine(nn.Module):
    """``sin(omega0 * x)``."""

    def __init__(self, omega0: float):
        super().__init__()
        self.omega0 = omega0

    def forward(self, x: Tensor) -> Tensor:
        """Apply elementwise."""
        return torch.sin(self.omega0 * x)

    def extra_repr(self) -> str:
        return f"omega0={self.omega0:.4g}"


def _activation(name: str, omega0: float) -> nn.Module:
    if name == "sine":
        return Sine(omega0)
    if name == "relu":
        return nn.ReLU()
    if name == "tanh":
        return nn.Tanh()
    raise ValueError(f"activation {name!r}: expected one of {', '.join(ACTIVATIONS)}")
