"""The noise-conditioned transition flow ``p̃(s'|s,h)`` and state flow ``p̃(s'|h)`` in state units.

:class:`NoiseConditionedFlow` wraps :class:`~ilflow_hub.flow.coupling.SplineCouplingFlows`
(flow 0 the transition flow, flow 1 the optional state flow) with what turns a density
on the flows' inputs into a density of ``s'`` in the original state units:

- standardization with the training set's statistics (so ``h`` is in standard
  deviations): ``z = (s - mean) / std``;
- the transition target ``t = z' - z`` (increment) or ``z'``, centred with its mean and
  divided by ``sqrt(var + k h²)`` (``k = 2`` for increments, 1 otherwise);
- contexts: ``[h / h_max, z / sqrt(1 + h²)]`` for the transition flow; the state flow
  reads only ``h / h_max`` (the first column of the same context);
- with ``transition_flow=False`` only the state flow is built (a flow of which only the
  state density is ever read; its row is then the only one);
- the log-determinants of all these affine maps, added back.

References:
    | IL-flOw: Imitation Learning from Observation using Normalizing Flows (Chang et al., 2022)
    | https://arxiv.org/abs/2205.09251
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor, nn

from ilflow_hub.errors import IlflowError
from ilflow_hub.flow.config import FlowConfig
from ilflow_hub.flow.coupling import SplineCouplingFlows

STAT_NAMES = ("state_mean", "state_std", "target_mean", "target_var", "state_target_mean", "state_target_var")

# Variances below this (in squared standard deviations) are floored: a dimension that never
# changes in the data would otherwise get an infinitely sharp density.
_MIN_VAR = 1e-6


def _as_tensor(a, dtype: torch.dtype, device: torch.device | str = "cpu") -> Tensor:
    """``a`` (numpy, torch or a number) as a tensor of ``dtype`` on ``device`` (the flow's)."""
    if isinstance(a, Tensor):
        return a.detach().to(dtype=dtype, device=device)
    return torch.as_tensor(np.asarray(a), dtype=dtype, device=device)


def dataset_statistics(s: np.ndarray, s_next: np.ndarray, *, increment: bool) -> dict[str, np.ndarray]:
    """Standardization statistics of transitions ``s, s_next`` (N, d): each value (d,) float64.

    ``state_*`` standardize states (over ``s`` and ``s_next`` together); ``target_*`` are
    the mean and variance of the standardized transition target; ``state_target_*`` of
    the standardized next state.
    """
    states = np.concatenate([s, s_next]).astype(np.float64)
    mean, std = states.mean(0), states.std(0)
    std = np.where(std > 1e-12 * (1 + np.abs(mean)), std, 1.0)
    z, z_next = (s - mean) / std, (s_next - mean) / std
    target = z_next - z if increment else z_next
    return {
        "state_mean": mean,
        "state_std": std,
        "target_mean": target.mean(0),
        "target_var": np.maximum(target.var(0), _MIN_VAR),
        "state_target_mean": z_next.mean(0),
        "state_target_var": np.maximum(z_next.var(0), _MIN_VAR),
    }


class NoiseConditionedFlow(nn.Module):
    """Densities ``log p̃(s'|s,h)`` and (with a state flow) ``log p̃(s'|h)`` of states in their own units.

    Args:
        config: the flow configuration.
        dim: state dimension d.
        stats: :func:`dataset_statistics` of the training transitions.

    Example:
        >>> s = np.random.randn(100, 3).astype(np.float32)
        >>> flow = NoiseConditionedFlow(FlowConfig(), 3, dataset_statistics(s[:-1], s[1:], increment=True))
        >>> flow.log_prob(s[:-1], s[1:], 0.5).shape
        torch.Size([99])
    """

    def __init__(self, config: FlowConfig, dim: int, stats: dict[str, np.ndarray]):
        super().__init__()
        self.config, self.dim = config, dim
        for name in STAT_NAMES:
            value = _as_tensor(stats[name], torch.float32)
            if value.shape != (dim,):
                raise ValueError(f"{name}: expected shape ({dim},), got {tuple(value.shape)}")
            self.register_buffer(name, value)
        contexts = ((dim + 1,) if config.transition_flow else ()) + ((1,) if config.state_flow else ())
        self.flows = SplineCouplingFlows(
            dim,
            contexts,
            transforms=config.transforms,
            bins=config.bins,
            hidden=config.hidden,
            activation=config.activation,
            omega0=config.omega0,
            spectral_norm=config.spectral_norm,
            bound=config.spline_bound,
            min_size=config.min_bin_size,
        )
        self._k = 2.0 if config.increment else 1.0

    @staticmethod
    def tensor_shapes(config: FlowConfig, dim: int) -> dict[str, tuple[int, ...]]:
        """The ``state_dict`` shapes of ``NoiseConditionedFlow(config, dim, ...)``, computed without building it."""
        contexts = ((dim + 1,) if config.transition_flow else ()) + ((1,) if config.state_flow else ())
        flows = SplineCouplingFlows.tensor_shapes(dim, contexts, transforms=config.transforms, bins=config.bins,
                                                  hidden=config.hidden, spectral_norm=config.spectral_norm)
        return {**{name: (dim,) for name in STAT_NAMES}, **{f"flows.{k}": v for k, v in flows.items()}}

    @property
    def has_state_flow(self) -> bool:
        """Whether the unconditional state flow is present."""
        return self.config.state_flow

    @property
    def has_transition_flow(self) -> bool:
        """Whether the conditional transition flow is present."""
        return self.config.transition_flow

    @property
    def state_row(self) -> int:
        """The state flow's row in :meth:`log_probs` (1 beside a transition flow, else 0)."""
        return 1 if self.config.transition_flow else 0

    def standardize(self, s: Tensor) -> Tensor:
        """States (N, d) in original units -> standard deviations from the dataset mean."""
        return (s - self.state_mean) / self.state_std

    def flow_inputs(self, z: Tensor, z_next: Tensor, h: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Flow inputs for standardized (possibly noisy) ``z, z_next`` (N, d) at noise levels ``h`` (N, 1).

        Returns ``x`` (F, N, d), context ``c`` (F, N, d + 1) (a broadcast view), and the
        log-determinant (F, N) from state units to the flows' inputs.
        """
        h2 = h.square()
        target = z_next - z if self.config.increment else z_next
        target_var = self.target_var + self._k * h2 if self.config.scale_targets else self.target_var.expand_as(z)
        x = (target - self.target_mean) * target_var.rsqrt()
        c = torch.cat((h / max(self.config.h_max, 1e-12), z * (1 + h2).rsqrt()), dim=1)
        log_std = self.state_std.log().sum()
        logdet = -0.5 * target_var.log().sum(1) - log_std
        if not self.config.state_flow:
            return x[None], c[None], logdet[None]
        state_var = self.state_target_var + h2 if self.config.scale_targets else self.state_target_var.expand_as(z)
        x_state = (z_next - self.state_target_mean) * state_var.rsqrt()
        state_logdet = -0.5 * state_var.log().sum(1) - log_std
        if not self.config.transition_flow:
            return x_state[None], c[None, :, :1], state_logdet[None]
        return torch.stack((x, x_state)), c.expand(2, -1, -1), torch.stack((logdet, state_logdet))

    def _prepare(self, s, s_next, h) -> tuple[Tensor, Tensor, Tensor]:
        s = _as_tensor(s, self.state_mean.dtype, self.state_mean.device)
        s_next = _as_tensor(s_next, self.state_mean.dtype, s.device)
        if s.ndim != 2 or s.shape[1] != self.dim or s_next.shape != s.shape:
            raise IlflowError(
                f"states: this flow models {self.dim}-dim states as two (N, {self.dim}) arrays, "
                f"got {tuple(s.shape)} and {tuple(s_next.shape)}"
            )
        h = _as_tensor(h, s.dtype, s.device).reshape(-1, 1).expand(s.shape[0], 1)
        return self.flow_inputs(self.standardize(s), self.standardize(s_next), h)

    def log_probs(self, s, s_next, h, flows: slice = slice(None)) -> Tensor:
        """Both flows in one pass: (F, N) with row 0 ``log p̃(s'|s,h)`` and row 1 ``log p̃(s'|h)`` if present
        (a state-only flow has the one row ``log p̃(s'|h)``; see :attr:`state_row`).

        Args:
            s, s_next: states (N, d), numpy or torch (on any device: moved to the flow's), original units.
            h: noise level, a scalar or (N,).
            flows: which rows to compute (all by default).
        """
        x, c, logdet = self._prepare(s, s_next, h)
        return self.flows.log_prob(x[flows], c[flows], flows) + logdet[flows]

    def log_prob(self, s, s_next, h) -> Tensor:
        """``log p̃(s'|s,h)`` of transitions ``s, s_next`` (N, d) at noise ``h`` (scalar or (N,)), shape (N,)."""
        if not self.has_transition_flow:
            raise IlflowError("log_prob: this flow models states only (transition_flow=False); use state_log_prob")
        return self.log_probs(s, s_next, h, slice(0, 1))[0]

    def state_log_prob(self, s_next, h) -> Tensor:
        """``log p̃(s'|h)`` of states ``s_next`` (N, d) at noise ``h`` (scalar or (N,)), shape (N,)."""
        if not self.has_state_flow:
            raise IlflowError("state_log_prob: this model was trained without a state flow (state_flow=False)")
        row = self.state_row
        return self.log_probs(s_next, s_next, h, slice(row, row + 1))[0]

    @torch.no_grad()
    def sample(self, s, h, generator: torch.Generator | None = None) -> Tensor:
        """Draw one next state (N, d) per state in ``s`` (N, d) from ``p̃(s'|s,h)``, original units."""
        if not self.has_transition_flow:
            raise IlflowError("sample: this flow models states only (transition_flow=False)")
        s = _as_tensor(s, self.state_mean.dtype, self.state_mean.device)
        z = self.standardize(s)
        h = _as_tensor(h, s.dtype, s.device).reshape(-1, 1).expand(s.shape[0], 1)
        _, c, _ = self.flow_inputs(z, z, h)
        x = self.flows.sample(c, generator=generator)[0]
        scale = (self.target_var + self._k * h.square()).sqrt() if self.config.scale_targets else self.target_var.sqrt()
        target = x * scale + self.target_mean
        z_next = z + target if self.config.increment else target
        return z_next * self.state_std + self.state_mean

