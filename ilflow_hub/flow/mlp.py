"""The flows' small networks: feature-major MLPs with sine activations and spectral normalization.

Feature-major means activations are (features, batch): the conditioner's output is then
directly the parameter-major spline input, and layer inputs are stacked by rows.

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


class Dense(nn.Module):
    """A feature-major linear layer ``W x + b`` on (in, N), optionally spectrally normalized.

    With spectral normalization the weight is divided by its largest singular value,
    estimated with one power iteration per training-mode call and the iterates kept as
    buffers (so a saved model reproduces its outputs exactly), as
    :func:`torch.nn.utils.parametrizations.spectral_norm` does, without its
    parametrization machinery, which costs more than these 8-wide layers.

    Args:
        in_features: input width.
        out_features: output width.
        spectral_norm: divide the weight by its spectral norm.
        gain: constant factor on the (normalized) weight and the bias; the sine's omega0.
        init_scale: factor on the default initialization of the weight.
    """

    def __init__(
        self,
        in_features: int,
        out_features: int,
        *,
        spectral_norm: bool = False,
        gain: float = 1.0,
        init_scale: float = 1.0,
    ):
        super().__init__()
        bound = 1 / math.sqrt(in_features) if in_features else 1.0
        self.weight = nn.Parameter(torch.empty(out_features, in_features).uniform_(-bound, bound) * init_scale)
        self.bias = nn.Parameter(torch.empty(out_features, 1).uniform_(-bound, bound) * init_scale)
        self.spectral_norm, self.gain = spectral_norm, gain
        if spectral_norm:
            self.register_buffer("u", F.normalize(torch.randn(out_features), dim=0))
            self.register_buffer("v", F.normalize(torch.randn(in_features), dim=0))

    def effective(self) -> tuple[Tensor, Tensor]:
        """The weight and bias as applied, (out, in) and (out, 1); in training, one power-iteration step."""
        w = self.weight
        if self.spectral_norm:
            if self.training:
                with torch.no_grad():
                    self.v.copy_(F.normalize(w.t() @ self.u, dim=0))
                    self.u.copy_(F.normalize(w @ self.v, dim=0))
            w = w * (self.gain / (self.u @ (w @ self.v)))
        elif self.gain != 1.0:
            w = w * self.gain
        return w, (self.bias * self.gain if self.gain != 1.0 else self.bias)

    def forward(self, x: Tensor) -> Tensor:
        """Apply to ``x`` (in, N) -> (out, N)."""
        w, b = self.effective()
        return torch.addmm(b, w, x)

    def extra_repr(self) -> str:
        out, inp = self.weight.shape
        return f"in_features={inp}, out_features={out}, spectral_norm={self.spectral_norm}, gain={self.gain:.4g}"


class MLP(nn.Module):
    """A feature-major MLP; hidden activation sine (``sin(omega0 x)``), ReLU or tanh.

    Hidden layers are spectrally normalized when asked (for sine this bounds the
    network's Lipschitz constant by ``omega0 ** depth``); the output layer never is, and
    starts small so a flow built from these networks starts close to the identity. For
    sine, ``omega0`` is folded into the layer (``sin(omega0 W x + omega0 b)``).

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
        super().__init__()
        if activation not in ACTIVATIONS:
            raise ValueError(f"activation {activation!r}: expected one of {', '.join(ACTIVATIONS)}")
        self.activation = {"sine": torch.sin, "relu": torch.relu, "tanh": torch.tanh}[activation]
        gain = omega0 if activation == "sine" else 1.0
        widths = (in_features, *hidden)
        self.hidden = nn.ModuleList(
            Dense(a, b, spectral_norm=spectral_norm, gain=gain) for a, b in zip(widths[:-1], widths[1:], strict=True)
        )
        self.out = Dense(widths[-1], out_features, init_scale=1e-2)

    def forward(self, x: Tensor) -> Tensor:
        """Apply to ``x`` (in, N) -> (out, N)."""
        for layer in self.hidden:
            x = self.activation(layer(x))
        return self.out(x)
