"""A stack of conditional neural spline flows, evaluated in lockstep.

Each flow is the paper's: rational-quadratic spline coupling layers with alternating
binary masks (layer ``i`` transforms the even- or odd-indexed features, ``i % 2``, with a
spline whose parameters an MLP computes from the other half and the context) over a
conditional diagonal normal base whose mean and log-std an MLP computes from the context.

``F`` such flows with the same features and sizes (here: the transition flow
``p(s'|s,h)`` and the state flow ``p(s'|h)``) share every tensor operation: parameters
carry a leading flow dimension, as :class:`zuko.nn.Linear`'s ``stack`` does. With
8-wide networks the count of operations, not their size, is the cost, so two flows
train in little more than the time of one. Flows may read different context widths:
flow ``f`` sees the first ``contexts[f]`` columns of the (padded) context.

Inside, activations are feature-major, (F, features, N): each conditioner's output is
then directly the parameter-major input of :func:`ilflow_hub.flow.spline.rqs_forward`.

References:
    | Neural Spline Flows (Durkan et al., 2019)
    | https://arxiv.org/abs/1906.04032

    | Implicit Neural Representations with Periodic Activation Functions (Sitzmann et al., 2020)
    | https://arxiv.org/abs/2006.09661

    | Spectral Normalization for Generative Adversarial Networks (Miyato et al., 2018)
    | https://arxiv.org/abs/1802.05957
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ilflow_hub.flow.config import ACTIVATIONS
from ilflow_hub.flow.spline import rqs_forward, rqs_inverse, spline_params

_HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)


class _Weights(NamedTuple):
    """Effective weights of one pass, sine gain and spectral norm applied.

    ``hidden``: (weight (F, nets, out, in), bias (F, nets, out, 1)) per depth; ``out``: (weight
    (F, out, h), bias (F, out, 1)) per net; ``context``/``context_bias``: the first layers'
    context columns and biases of all nets stacked, (F, nets h0, context) and (F, nets h0, 1).
    """

    hidden: list[tuple[Tensor, Tensor]]
    out: list[tuple[Tensor, Tensor]]
    context: Tensor
    context_bias: Tensor


class SplineCouplingFlows(nn.Module):
    """``F`` densities ``p_f(x | c_f)`` on ``R^features``; splines are the identity outside ``[-bound, bound]``.

    Every network (one conditioner per coupling layer, one base network) is an MLP with
    the same hidden widths; hidden layers use ``sin(omega0 x)`` (or ReLU/tanh) and, with
    ``spectral_norm``, have their weights divided by their spectral norm (one power
    iteration per training step); output layers start near zero, so each flow starts
    as the identity over a standard normal.

    Args:
        features: dimension of ``x``.
        contexts: context width of each flow; its length is ``F``.
        transforms: number of coupling layers.
        bins: spline bins per layer.
        hidden: hidden widths of every network.
        activation: one of ``ACTIVATIONS``.
        omega0: sine frequency.
        spectral_norm: spectrally normalize the hidden layers.
        bound: spline bound B.
        min_size: smallest bin width and height (fraction of 2B) and knot derivative.

    Example:
        >>> flows = SplineCouplingFlows(3, contexts=(4, 1))
        >>> flows.log_prob(torch.randn(2, 5, 3), torch.randn(2, 5, 4)).shape
        torch.Size([2, 5])
    """

    def __init__(
        self,
        features: int,
        contexts: Sequence[int],
        *,
        transforms: int = 3,
        bins: int = 8,
        hidden: Sequence[int] = (8, 8),
        activation: str = "sine",
        omega0: float = 2 * math.pi,
        spectral_norm: bool = True,
        bound: float = 5.0,
        min_size: float = 1e-3,
    ):
        super().__init__()
        if activation not in ACTIVATIONS:
            raise ValueError(f"activation {activation!r}: expected one of {', '.join(ACTIVATIONS)}")
        if not hidden:
            raise ValueError("hidden: at least one hidden layer is needed")
        self.features, self.contexts = features, tuple(contexts)
        self.bins, self.spectral_norm = bins, spectral_norm
        self.spline = dict(bins=bins, bound=bound, min_width=min_size, min_height=min_size, min_derivative=min_size)
        self.activation = {"sine": torch.sin, "relu": torch.relu, "tanh": torch.tanh}[activation]
        self.gain = omega0 if activation == "sine" else 1.0
        n_flows, context = len(self.contexts), max(self.contexts)
        self.sizes = sizes = ((features + 1) // 2, features // 2)
        # Layer i transforms half i % 2; with one feature the empty odd half gets no layers.
        self.halves = [i % 2 for i in range(transforms) if sizes[i % 2] > 0]
        nets = len(self.halves) + 1  # the conditioners, then the base network
        self.x_width = sizes[0]

        # First hidden layer of every net: [other-half columns | context columns], masked per net and flow.
        mask = torch.zeros(n_flows, nets, 1, self.x_width + context)
        for i, half in enumerate(self.halves):
            mask[:, i, :, : sizes[1 - half]] = 1
        for f, width in enumerate(self.contexts):
            mask[f, :, :, self.x_width : self.x_width + width] = 1
        self.register_buffer("mask", mask, persistent=False)
        widths = (self.x_width + context, *hidden)
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for depth, (fan_in, fan_out) in enumerate(zip(widths[:-1], widths[1:], strict=True)):
            if activation == "sine":  # SIREN's initialization, omega0 folded out
                limit = 1 / fan_in if depth == 0 else math.sqrt(6 / fan_in) / omega0
            else:
                limit = 1 / math.sqrt(fan_in)
            weight = torch.empty(n_flows, nets, fan_out, fan_in).uniform_(-limit, limit)
            self.weights.append(nn.Parameter(weight * mask if depth == 0 else weight))
            self.biases.append(nn.Parameter(torch.empty(n_flows, nets, fan_out, 1).uniform_(-1, 1) / math.sqrt(fan_in)))
            if spectral_norm:
                self.register_buffer(f"sn_u{depth}", F.normalize(torch.randn(n_flows, nets, fan_out), dim=-1))
                self.register_buffer(f"sn_v{depth}", F.normalize(torch.randn(n_flows, nets, fan_in), dim=-1))
        outs = [sizes[half] * spline_params(bins) for half in self.halves] + [2 * features]
        limit = 1e-2 / math.sqrt(hidden[-1])
        self.out_weights = nn.ParameterList(
            nn.Parameter(torch.empty(n_flows, out, hidden[-1]).uniform_(-limit, limit)) for out in outs
        )
        self.out_biases = nn.ParameterList(nn.Parameter(torch.zeros(n_flows, out, 1)) for out in outs)
        self._cache: tuple | None = None

    @staticmethod
    def tensor_shapes(features: int, contexts: Sequence[int], *, transforms: int = 3, bins: int = 8,
                      hidden: Sequence[int] = (8, 8), spectral_norm: bool = True) -> dict[str, tuple[int, ...]]:
        """The ``state_dict`` shapes of the flows these arguments build, computed without building them.

        A loader compares them with a weights file's header before it allocates anything.

        Example:
            >>> SplineCouplingFlows.tensor_shapes(3, (4, 1), transforms=1)["out_weights.0"]
            (2, 46, 8)
        """
        n_flows, context = len(contexts), max(contexts)
        sizes = ((features + 1) // 2, features // 2)
        halves = [i % 2 for i in range(transforms) if sizes[i % 2] > 0]
        nets = len(halves) + 1
        widths = (sizes[0] + context, *hidden)
        shapes: dict[str, tuple[int, ...]] = {}
        for depth, (fan_in, fan_out) in enumerate(zip(widths[:-1], widths[1:], strict=True)):
            shapes[f"weights.{depth}"] = (n_flows, nets, fan_out, fan_in)
            shapes[f"biases.{depth}"] = (n_flows, nets, fan_out, 1)
            if spectral_norm:
                shapes[f"sn_u{depth}"] = (n_flows, nets, fan_out)
                shapes[f"sn_v{depth}"] = (n_flows, nets, fan_in)
        outs = [sizes[half] * spline_params(bins) for half in halves] + [2 * features]
        for i, out in enumerate(outs):
            shapes[f"out_weights.{i}"] = (n_flows, out, hidden[-1])
            shapes[f"out_biases.{i}"] = (n_flows, out, 1)
        return shapes

    @property
    def flows(self) -> int:
        """Number of stacked flows F."""
        return len(self.contexts)

    def _weights(self, flows: slice) -> _Weights:
        """Effective weights of ``flows`` for one pass.

        In eval mode without gradients (reward inference) they are computed once and reused
        until a parameter or buffer changes. A pass in training mode or with gradients drops the
        cache: an optimizer step may follow that changes the weights without bumping their
        version counters (fused Adam does not), which the cache's key reads.
        """
        if self.training or torch.is_grad_enabled():
            self._cache = None
            weights = self._compute_weights()
        else:
            key = tuple((t.data_ptr(), t._version, t.dtype) for t in (*self.parameters(), *self.buffers()))
            if self._cache is None or self._cache[0] != key:
                self._cache = (key, self._compute_weights())
            weights = self._cache[1]
        if flows == slice(None):
            return weights
        return _Weights(
            [(w[flows], b[flows]) for w, b in weights.hidden],
            [(w[flows], b[flows]) for w, b in weights.out],
            weights.context[flows],
            weights.context_bias[flows],
        )

    def _compute_weights(self) -> _Weights:
        hidden = []
        for depth, (weight, bias) in enumerate(zip(self.weights, self.biases, strict=True)):
            w = weight * self.mask if depth == 0 else weight
            if self.spectral_norm:
                u, v = getattr(self, f"sn_u{depth}"), getattr(self, f"sn_v{depth}")
                if self.training:
                    # Fresh iterates (not the buffers) enter the graph, so buffers may change before backward.
                    with torch.no_grad():
                        v = F.normalize((u[..., None, :] @ w).squeeze(-2), dim=-1)
                        u = F.normalize((w @ v[..., None]).squeeze(-1), dim=-1)
                        getattr(self, f"sn_u{depth}").copy_(u)
                        getattr(self, f"sn_v{depth}").copy_(v)
                sigma = u[..., None, :] @ w @ v[..., None]
                w = w * (self.gain / sigma)
            elif self.gain != 1.0:
                w = w * self.gain
            hidden.append((w, bias * self.gain if self.gain != 1.0 else bias))
        w, b = hidden[0]
        n_flows, nets, h0, _ = w.shape
        context = w[..., self.x_width :].reshape(n_flows, nets * h0, -1)
        out = list(zip(self.out_weights, self.out_biases, strict=True))
        return _Weights(hidden, out, context, b.reshape(n_flows, nets * h0, 1))

    def _mlp(self, weights: _Weights, net: int, first: Tensor) -> Tensor:
        """Run net ``net`` from its first-layer pre-activation (F, h0, N) to its output (F, out, N)."""
        a = self.activation(first)
        for w, b in weights.hidden[1:]:
            a = self.activation(torch.baddbmm(b[:, net], w[:, net], a))
        w, b = weights.out[net]
        return torch.baddbmm(b, w, a)

    def _context_terms(self, weights: _Weights, ct: Tensor) -> Tensor:
        """First-layer context terms plus biases of every net at once, (F, nets, h0, N)."""
        w = weights.hidden[0][0]
        return torch.baddbmm(weights.context_bias, weights.context, ct).view(*w.shape[:3], -1)

    def _phi(self, weights: _Weights, pre_c: Tensor, layer: int, halves: list[Tensor]) -> Tensor:
        """Spline parameters of ``layer``, parameter-major (3K - 1, F, features_half, N)."""
        half = self.halves[layer]
        other = halves[1 - half]
        w_x = weights.hidden[0][0][:, layer, :, : other.shape[1]]
        out = self._mlp(weights, layer, torch.baddbmm(pre_c[:, layer], w_x, other))
        n_flows, _, n = out.shape
        return out.view(n_flows, spline_params(self.bins), -1, n).transpose(0, 1).contiguous()

    def _prepare(self, x: Tensor, c: Tensor, flows: slice) -> tuple[_Weights, Tensor, list[Tensor]]:
        weights = self._weights(flows)
        ct = c.transpose(1, 2)
        if ct.shape[1] != weights.context.shape[-1]:
            raise ValueError(f"context: expected width {weights.context.shape[-1]}, got {ct.shape[1]}")
        xt = x.transpose(1, 2)
        return weights, self._context_terms(weights, ct), [xt[:, 0::2], xt[:, 1::2]]

    def _base(self, weights: _Weights, pre_c: Tensor) -> tuple[Tensor, Tensor]:
        """Base mean and log-std, (F, features, N) each, features ordered [even half, odd half]."""
        return self._mlp(weights, len(self.halves), pre_c[:, -1]).chunk(2, dim=1)

    def log_prob(self, x: Tensor, c: Tensor, flows: slice = slice(None)) -> Tensor:
        """Log-densities of ``x`` (F', N, features) given ``c`` (F', N, max(contexts)), shape (F', N).

        ``flows`` picks the F' flows evaluated (all by default); inputs hold those only.
        """
        weights, pre_c, halves = self._prepare(x, c, flows)
        total = None
        for layer, half in enumerate(self.halves):
            phi = self._phi(weights, pre_c, layer, halves)
            halves[half], ladj = rqs_forward(halves[half], phi, **self.spline)
            total = ladj.sum(dim=1) if total is None else total + ladj.sum(dim=1)
        loc, log_scale = self._base(weights, pre_c)
        z = torch.cat(halves, dim=1)
        quad = ((z - loc) * torch.exp(-log_scale)).square().sum(dim=1)
        logp = -0.5 * quad - log_scale.sum(dim=1) - self.features * _HALF_LOG_2PI
        return logp if total is None else logp + total

    def transform(self, x: Tensor, c: Tensor) -> Tensor:
        """Map data ``x`` (F, N, features) to base space given ``c``; same shape."""
        weights, pre_c, halves = self._prepare(x, c, slice(None))
        for layer, half in enumerate(self.halves):
            halves[half] = rqs_forward(halves[half], self._phi(weights, pre_c, layer, halves), **self.spline)[0]
        return self._merge(halves)

    def inverse(self, z: Tensor, c: Tensor) -> Tensor:
        """Map base-space ``z`` (F, N, features) back to data given ``c``; same shape."""
        weights, pre_c, halves = self._prepare(z, c, slice(None))
        for layer in reversed(range(len(self.halves))):
            half = self.halves[layer]
            halves[half] = rqs_inverse(halves[half], self._phi(weights, pre_c, layer, halves), **self.spline)
        return self._merge(halves)

    def base_params(self, c: Tensor) -> tuple[Tensor, Tensor]:
        """Mean and log-std of the base normal given ``c`` (F, N, max(contexts)), each (F, N, features)."""
        weights = self._weights(slice(None))
        loc, log_scale = self._base(weights, self._context_terms(weights, c.transpose(1, 2)))
        return self._merge(loc.split(self.sizes, dim=1)), self._merge(log_scale.split(self.sizes, dim=1))

    def sample(self, c: Tensor, generator: torch.Generator | None = None) -> Tensor:
        """Draw one ``x`` (F, N, features) per context row of ``c`` (F, N, max(contexts))."""
        loc, log_scale = self.base_params(c)
        eps = torch.randn(loc.shape, generator=generator, dtype=loc.dtype, device=loc.device)
        return self.inverse(loc + log_scale.exp() * eps, c)

    def _merge(self, halves: Sequence[Tensor]) -> Tensor:
        """Feature-major halves (F, features_half, N) -> (F, N, features)."""
        even, odd = halves
        x = even.new_empty(even.shape[0], even.shape[2], self.features)
        x[:, :, 0::2], x[:, :, 1::2] = even.transpose(1, 2), odd.transpose(1, 2)
        return x
