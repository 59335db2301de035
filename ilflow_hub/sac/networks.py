"""Actor and twin critics whose parameters each live in one flat tensor.

One flat tensor per network makes the hot path cheap: Adam steps one tensor, Polyak
averaging is a single ``lerp_``, the acting copy of the actor is a detached view that is
always current, and a checkpoint is one array per network. The twin critics are an
ensemble of two MLPs evaluated together with batched matmuls (``baddbmm``), which is
what ``torch.vmap`` over two stacked modules would compute, without its dispatch cost.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0
LAYER_NORM_EPS = 1e-5  # torch.nn.LayerNorm's
_ACTIVATIONS = {"relu": torch.relu, "tanh": torch.tanh}


class FlatMLP(nn.Module):
    """``ensemble`` MLPs of the same shape, all parameters in one flat ``nn.Parameter``.

    Args:
        sizes: layer widths ``[in, hidden..., out]``.
        activation: ``"relu"`` or ``"tanh"`` between layers (none after the last).
        ensemble: number of stacked MLPs; 1 gives inputs ``(B, in)`` → ``(B, out)``,
            more gives ``(B, in)`` or ``(E, B, in)`` → ``(E, B, out)``.
        layer_norm: normalize every hidden layer's pre-activation over its units (LayerNorm
            without a learned gain or bias, eps 1e-5) before the activation.

    Weights are laid out as ``torch.nn.Linear`` stores them, ``(out, in)`` (``(E, out, in)``
    for an ensemble), which is also the faster layout for the skinny output layers on
    CPU. Initialisation matches ``nn.Linear``'s default (uniform ±1/sqrt(fan_in)).
    """

    def __init__(self, sizes: list[int], activation: str, ensemble: int = 1, layer_norm: bool = False):
        super().__init__()
        self.sizes = [int(s) for s in sizes]
        self.activation = activation
        self.ensemble = ensemble
        self.layer_norm = bool(layer_norm)
        self._act = _ACTIVATIONS[activation]
        e = ensemble
        self._shapes: list[tuple[int, ...]] = []  # weight, bias, weight, bias, ...
        for fan_in, fan_out in zip(self.sizes[:-1], self.sizes[1:]):
            self._shapes += [(fan_out, fan_in), (fan_out,)] if e == 1 else [(e, fan_out, fan_in), (e, 1, fan_out)]
        self._numels = [math.prod(shape) for shape in self._shapes]
        self.flat = nn.Parameter(torch.empty(sum(self._numels)))
        with torch.no_grad():
            for (weight, bias), fan_in in zip(self.layers(self.flat), self.sizes[:-1]):
                bound = 1.0 / math.sqrt(fan_in)
                weight.uniform_(-bound, bound)
                bias.uniform_(-bound, bound)

    def layers(self, flat: Tensor) -> list[tuple[Tensor, Tensor]]:
        """Views ``(weight (out, in) or (E, out, in), bias (out,) or (E, 1, out))`` into ``flat``."""
        # One split, not one slice per tensor: its backward is a single concatenation
        # instead of a full-size zero gradient per slice.
        views = [chunk.view(shape) for chunk, shape in zip(flat.split(self._numels), self._shapes)]
        return list(zip(views[0::2], views[1::2]))

    def forward(self, x: Tensor, flat: Tensor | None = None) -> Tensor:
        """Evaluate with this module's parameters or with another flat vector of the same layout."""
        layers = self.layers(self.flat if flat is None else flat)
        last = len(layers) - 1
        if self.ensemble == 1:
            for i, (w, b) in enumerate(layers):
                x = F.linear(x, w, b)
                if i < last:
                    x = self._act(self._normalize(x))
            return x
        if x.dim() == 2:
            x = x.unsqueeze(0).expand(self.ensemble, -1, -1)
        for i, (w, b) in enumerate(layers):
            if w.shape[1] == 1:  # a scalar head: multiply-and-sum beats a skinny matmul on CPU
                x = (x * w).sum(-1, keepdim=True) + b
            else:
                x = torch.baddbmm(b, x, w.transpose(1, 2))
            if i < last:
                x = self._act(self._normalize(x))
        return x

    def _normalize(self, z: Tensor) -> Tensor:
        return F.layer_norm(z, z.shape[-1:], eps=LAYER_NORM_EPS) if self.layer_norm else z


    # ── a forward that keeps what its backward needs, and that backward, without autograd ──
    #
    # SAC's update is a dozen small matmuls; autograd's per-op bookkeeping was a large share
    # of it (issue 18). These two functions compute the same numbers (tests/test_sac.py
    # checks them against autograd in float64) with one matmul per weight gradient and one per
    # input gradient, the activation derivative read from the saved outputs.

    def forward_saving(self, x: Tensor, flat: Tensor) -> tuple[Tensor, list]:
        """Output and the input of every layer (``[x, h1, h2, ...]``), for :meth:`backward`
        (with ``layer_norm``, each hidden layer's normalized pre-activation and inverse std too)."""
        layers = self.layers(flat)
        last = len(layers) - 1
        if self.ensemble > 1 and x.dim() == 2:
            x = x.unsqueeze(0).expand(self.ensemble, -1, -1)
        saved: list = []
        norms: list[tuple[Tensor, Tensor]] = []
        for i, (w, b) in enumerate(layers):
            saved.append(x)
            if self.ensemble == 1:
                x = torch.addmm(b, x, w.t())
            elif w.shape[1] == 1:
                x = (x * w).sum(-1, keepdim=True) + b
            else:
                x = torch.baddbmm(b, x, w.transpose(1, 2))
            if i < last:
                if self.layer_norm:
                    var, mean = torch.var_mean(x, dim=-1, keepdim=True, correction=0)
                    rstd = (var + LAYER_NORM_EPS).rsqrt()
                    x = (x - mean) * rstd
                    norms.append((x, rstd))
                x = self._act(x)
        if self.layer_norm:
            saved.append(norms)
        return x, saved

    def backward(self, saved: list[Tensor], grad_out: Tensor, flat: Tensor, *, grad_flat: Tensor | None = None,
                 input_columns: slice | None = None) -> Tensor | None:
        """Backpropagate ``grad_out`` (the gradient of the output of :meth:`forward_saving`).

        Args:
            saved: what :meth:`forward_saving` returned with the output.
            grad_out: ``(B, out)`` or ``(E, B, out)``.
            flat: the parameters the forward used.
            grad_flat: where to write the parameter gradient (``flat``'s shape); None: skip
                the weight gradients (the actor's loss reads the critic through its input only).
            input_columns: also return the gradient of these input columns (summed over an
                ensemble); None: no input gradient.
        """
        layers = self.layers(flat)
        grads = self.layers(grad_flat) if grad_flat is not None else None
        norms = saved[-1] if self.layer_norm else None
        g = grad_out
        for i in range(len(layers) - 1, -1, -1):
            w, _ = layers[i]
            x = saved[i]
            if grads is not None:
                gw, gb = grads[i]
                if self.ensemble == 1:
                    torch.mm(g.t(), x, out=gw)
                    torch.sum(g, 0, out=gb)
                else:
                    torch.bmm(g.transpose(1, 2), x, out=gw)
                    torch.sum(g, 1, keepdim=True, out=gb)
            if i == 0:
                if input_columns is None:
                    return None
                w_in = w[..., input_columns]
                return g @ w_in if self.ensemble == 1 else torch.bmm(g, w_in).sum(0)
            if self.ensemble > 1 and w.shape[1] == 1:
                g = g * w  # (E, B, 1) * (E, 1, H)
            else:
                g = g @ w if self.ensemble == 1 else torch.bmm(g, w)
            # the derivative of the activation, from its output
            g = torch.ops.aten.threshold_backward(g, x, 0.0) if self.activation == "relu" else \
                torch.ops.aten.tanh_backward(g, x)
            if norms is not None:  # LayerNorm's: rstd (g - mean(g) - n mean(g n)), over the units
                n, rstd = norms[i - 1]
                g = rstd * (g - g.mean(-1, keepdim=True) - n * (g * n).mean(-1, keepdim=True))
        return None


class Actor(FlatMLP):
    """Tanh-squashed Gaussian policy; outputs mean and log-std for each action dimension.

    Actions are in [-1, 1]; the trainer maps them to the env's bounds.
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...], activation: str):
        super().__init__([obs_dim, *hidden, 2 * act_dim], activation)
        self.obs_dim, self.act_dim = obs_dim, act_dim

    def sample(self, obs: Tensor, noise: Tensor, flat: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """Reparameterised action ``(B, A)`` and its log-probability ``(B,)`` given ``noise (B, A) ~ N(0, I)``."""
        mean, log_std = self._mean_log_std(obs, flat)
        u = mean + log_std.exp() * noise
        # log(1 - tanh(u)^2) written stably: 2 (log 2 - u - softplus(-2u))
        log_prob = (-0.5 * noise.pow(2) - log_std - 0.5 * math.log(2 * math.pi)).sum(-1) - (
            2.0 * (math.log(2.0) - u - F.softplus(-2.0 * u))
        ).sum(-1)
        return torch.tanh(u), log_prob

    def sample_saving(self, obs: Tensor, noise: Tensor, flat: Tensor) -> tuple[Tensor, Tensor, tuple]:
        """:meth:`sample` that also returns what :meth:`sample_backward` needs."""
        out, saved = self.forward_saving(obs, flat)
        mean, raw = out.chunk(2, dim=-1)
        squashed = torch.tanh(raw)
        log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (squashed + 1.0)
        std_noise = log_std.exp() * noise
        u = mean + std_noise
        action = torch.tanh(u)
        log_prob = (-0.5 * noise.pow(2) - log_std - 0.5 * math.log(2 * math.pi)).sum(-1) - (
            2.0 * (math.log(2.0) - u - F.softplus(-2.0 * u))
        ).sum(-1)
        return action, log_prob, (saved, squashed, std_noise, action)

    def sample_backward(self, cache: tuple, grad_action: Tensor, grad_log_prob: Tensor, flat: Tensor,
                        grad_flat: Tensor) -> None:
        """Write into ``grad_flat`` the parameter gradient of a loss with ``dL/daction (B, A)``
        and ``dL/dlog_prob (B,)`` at :meth:`sample_saving`'s outputs."""
        saved, squashed, std_noise, action = cache
        g_lp = grad_log_prob.unsqueeze(-1)
        # d log_prob / du = 2 tanh(u) (the squashing correction), d action / du = 1 - tanh(u)^2
        g_u = grad_action * (1.0 - action * action) + g_lp * 2.0 * action
        # u = mean + exp(log_std) noise; log_prob also holds -log_std directly
        g_log_std = g_u * std_noise - g_lp
        g_raw = g_log_std * (0.5 * (LOG_STD_MAX - LOG_STD_MIN)) * (1.0 - squashed * squashed)
        self.backward(saved, torch.cat([g_u, g_raw], dim=-1), flat, grad_flat=grad_flat)

    def mode(self, obs: Tensor, flat: Tensor | None = None) -> Tensor:
        """Deterministic action ``tanh(mean)`` ``(B, A)``."""
        mean, _ = self._mean_log_std(obs, flat)
        return torch.tanh(mean)

    def _mean_log_std(self, obs: Tensor, flat: Tensor | None) -> tuple[Tensor, Tensor]:
        mean, raw = self(obs, flat).chunk(2, dim=-1)
        log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (torch.tanh(raw) + 1.0)
        return mean, log_std


class TwinCritic(FlatMLP):
    """Two Q networks ``Q_k(s, a)`` evaluated together: ``(B, obs+act)`` → ``(2, B)``."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...], activation: str,
                 layer_norm: bool = False):
        super().__init__([obs_dim + act_dim, *hidden, 1], activation, ensemble=2, layer_norm=layer_norm)

    def q(self, obs: Tensor, action: Tensor, flat: Tensor | None = None) -> Tensor:
        """Both Q values ``(2, B)``."""
        return self(torch.cat([obs, action], dim=-1), flat).squeeze(-1)

    def q_saving(self, obs: Tensor, action: Tensor, flat: Tensor) -> tuple[Tensor, list[Tensor]]:
        """:meth:`q` that also returns what :meth:`backward` needs."""
        out, saved = self.forward_saving(torch.cat([obs, action], dim=-1), flat)
        return out.squeeze(-1), saved
