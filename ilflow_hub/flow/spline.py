"""Monotonic rational-quadratic splines with identity tails, fused into one autograd node.

The parametrization is Neural Spline Flows' own (Durkan et al.'s ``nflows``): bin widths
and heights ``min + (1 - K min) softmax(raw)``, knot derivatives ``min + softplus(raw)``,
derivative 1 at both bounds so the spline joins its identity tails smoothly.

The flows here are tiny, so their cost is the number of tensor passes, not their size.
The implementation therefore

- works *parameter-major*: ``phi`` of shape (3K - 1, M) against inputs (M), so per-bin
  work runs over contiguous slabs;
- touches the (3K - 1)-row parameters only for ``exp``, one cumulative sum, the bin
  search and one ``gather``; the softmax normalization and the floors are applied to the
  gathered bin only;
- evaluates the spline at the input clamped to the bound and adds back the overshoot,
  which is the identity tail without any masking (the end derivatives are 1);
- writes the backward pass out in closed form instead of letting autograd record ~100
  nodes, and passes constants as cached 0-dim tensors (a Python scalar costs more than
  the arithmetic on these sizes).

References:
    | Neural Spline Flows (Durkan et al., 2019)
    | https://arxiv.org/abs/1906.04032
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

# Width/height logits are clipped before exp (gradients pass straight through): softmax is
# saturated long before, and it keeps exp finite without a max-subtraction pass.
_LOGIT_CLIP = 50.0


def spline_params(bins: int) -> int:
    """Number of unconstrained parameters per transformed feature: K widths, K heights, K - 1 derivatives."""
    return 3 * bins - 1


@dataclass(frozen=True)
class _Constants:
    half: Tensor  # 0.5
    one: Tensor
    mins: Tensor  # (2, 1): min width, min height
    scales: Tensor  # (2, 1): 1 - K min
    min_derivative: Tensor
    boundary_raw: float  # raw derivative whose derivative is exactly 1
    offsets: Tensor  # (2, 1): the bin's two knots
    knot_terms: Tensor  # (2, K - 1, 1): i * min / (1 - K min) for interior knots i


@functools.lru_cache(maxsize=64)
def _constants(bins, min_width, min_height, min_derivative, dtype, device) -> _Constants:
    def t(v):
        return torch.tensor(v, dtype=dtype, device=device)

    mins = t([[min_width], [min_height]])
    scales = 1 - bins * mins
    knots = torch.arange(1, bins, dtype=dtype, device=device)
    return _Constants(
        half=t(0.5),
        one=t(1.0),
        mins=mins,
        scales=scales,
        min_derivative=t(min_derivative),
        boundary_raw=math.log(math.expm1(1 - min_derivative)),
        offsets=torch.tensor([[0], [1]], device=device),
        knot_terms=(knots * (mins / scales))[:, :, None],
    )


def _table(phi: Tensor, bins: int, c: _Constants) -> tuple[Tensor, Tensor]:
    """Knot table (3, K + 1, M) and exp of the clamped width/height logits (2, K, M).

    Table rows: cumulative exp-widths and exp-heights with a leading 0, raw derivatives
    padded with the value whose derivative is 1.
    """
    m = phi.shape[1]
    e = phi[: 2 * bins].clamp(-_LOGIT_CLIP, _LOGIT_CLIP).exp_().view(2, bins, m)
    table = phi.new_empty(3, bins + 1, m)
    table[:2, 0] = 0
    torch.cumsum(e, dim=1, out=table[:2, 1:])
    table[2, 1:bins] = phi[2 * bins :]
    table[2, 0::bins] = c.boundary_raw
    return table, e


def _bin(table: Tensor, v: Tensor, row: int, c: _Constants) -> tuple[Tensor, ...]:
    """Find and describe the bin of unit-scale ``v`` (M) on the x (row 0) or y (row 1) knots.

    Returns the knot comparisons (K - 1, M), the gather index (2, M), the gathered ends
    (3, 2, M), the inverse totals (2, M), and the bin's unit-scale left knots (2, M),
    sizes (2, M) and end derivatives (2, M), rows x then y.
    """
    bins = table.shape[1] - 1
    total = table[row, bins]
    # Knot i sits at i min + (1 - K min) C_i / T: compare in cumulative units, no division pass.
    below = torch.add(table[row, 1:bins], c.knot_terms[row] * total) < v * (total / c.scales[row])
    k = below.sum(dim=0)
    index = k + c.offsets
    ends = table.gather(1, index.expand(3, 2, -1))
    inv_total = table[:2, bins].reciprocal()
    left = torch.addcmul(k * c.mins, ends[:2, 0] * inv_total, c.scales)
    size = torch.addcmul(c.mins, (ends[:2, 1] - ends[:2, 0]) * inv_total, c.scales)
    derivative = F.softplus(ends[2]).add_(c.min_derivative)
    return below, index, ends, inv_total, left, size, derivative


class _RQSpline(torch.autograd.Function):
    """Forward spline with its closed-form backward; see :func:`rqs_forward`."""

    @staticmethod
    def forward(ctx, x, phi, bins, bound, min_width, min_height, min_derivative):
        shape = x.shape
        x, phi = x.reshape(-1), phi.reshape(phi.shape[0], -1)
        c = _constants(bins, min_width, min_height, min_derivative, x.dtype, x.device)
        table, e = _table(phi, bins, c)
        u = torch.add(c.half, x, alpha=1 / (2 * bound)).clamp_(0, 1)
        below, index, ends, inv_total, left, size, derivative = _bin(table, u, 0, c)
        (xl, yl), (w, hh), (dl, dr) = left, size, derivative
        s = hh / w
        z = ((u - xl) / w).clamp_(0, 1)
        omz = c.one - z
        zz, z2, omz2 = z * omz, z * z, omz * omz
        c2 = torch.sub(dl + dr, s, alpha=2)
        den = torch.addcmul(s, c2, zz)
        num = torch.addcmul(s * z2, dl, zz)
        jac = torch.addcmul(torch.addcmul(dl * omz2, dr, z2), s, zz, value=2)
        r = num / den
        # Spline at the clamped input plus the overshoot: the identity outside the bound.
        y = torch.add(x, torch.addcmul(yl, hh, r).sub_(u), alpha=2 * bound)
        ladj = (s / den).square_().mul_(jac).log_()
        ctx.save_for_backward(
            x, u, e, below, index, ends, inv_total, xl, w, hh, s, z, omz, zz, z2, omz2, dl, dr, c2, den, jac, r
        )
        ctx.constants = bins, bound, c
        return y.view(shape), ladj.view(shape)

    @staticmethod
    def backward(ctx, g_y, g_ladj):
        (x, u, e, below, index, ends, inv_total, xl, w, hh, s, z, omz, zz, z2, omz2, dl, dr, c2, den, jac, r) = (
            ctx.saved_tensors
        )
        bins, bound, c = ctx.constants
        shape, g_y, g_ladj = g_y.shape, g_y.reshape(-1), g_ladj.reshape(-1)
        # Zero gradients outside the bound, where the clamped input does not move.
        inside = (u == torch.add(c.half, x, alpha=1 / (2 * bound))).to(x.dtype)
        gy = g_y * (2 * bound)
        gl = g_ladj * inside
        # y_unit = yl + hh num / den;  ladj = 2 log s + log jac - 2 log den.
        a_num = gy * hh / den
        a_den = torch.addcmul(a_num * r, gl, den.reciprocal(), value=2)  # minus dL/d den
        a_jac = gl / jac
        om2z = c.one - 2 * z
        g_z = (
            a_num * torch.addcmul(dl * om2z, s, z, value=2)
            - a_den * c2 * om2z
            + 2 * a_jac * torch.addcmul(s * om2z - dl * omz, dr, z)
        )
        g_s = a_num * z2 - a_den * (c.one - 2 * zz) + 2 * (a_jac * zz + gl / s)
        g_dl = (a_num - a_den) * zz + a_jac * omz2
        g_dr = a_jac * z2 - a_den * zz
        # s = hh / w and z = (u - xl) / w.
        g_hh = gy * r + g_s / w
        g_w = -(g_s * s + g_z * z) / w
        g_u = g_z / w
        g_left = torch.stack((-g_u, gy))
        g_size = torch.stack((g_w, g_hh))
        # left = k min + (1 - K min) C_k / T and size = min + (1 - K min) (C_{k+1} - C_k) / T.
        scale = c.scales * inv_total
        g_cl = (g_left - g_size) * scale
        g_cr = g_size * scale
        g_total = -(g_left * ends[:2, 0] + g_size * (ends[:2, 1] - ends[:2, 0])) * (scale * inv_total)
        # C_k sums e_j over j < k, C_{k+1} over j <= k, T over all j; below[i - 1] is [i <= k].
        # Outside the bound these terms cancel exactly (the clamped end knot is fixed), so no mask.
        steps = below.to(x.dtype)
        g_e = g_total[:, None].expand(2, bins, -1).clone()
        g_e[:, 0] += g_cr
        g_e[:, 1:].addcmul_(g_cr[:, None], steps)
        g_e[:, :-1].addcmul_(g_cl[:, None], steps)
        g_phi = e.new_empty(3 * bins - 1, e.shape[-1])
        torch.mul(g_e, e, out=g_phi[: 2 * bins].view(2, bins, -1))
        g_raw = torch.stack((g_dl, g_dr)).mul_(torch.sigmoid(ends[2]))
        g_phi[2 * bins :] = e.new_zeros(bins + 1, e.shape[-1]).scatter_add_(0, index, g_raw)[1:bins]
        # y = x + 2B (y_unit - u): dy/dx = 1 + [inside] (dy_unit/du - 1).
        g_x = torch.addcmul(g_y, g_u / (2 * bound) - g_y, inside)
        return g_x.view(shape), g_phi.view(-1, *shape), None, None, None, None, None


def rqs_forward(
    x: Tensor,
    phi: Tensor,
    *,
    bins: int,
    bound: float = 5.0,
    min_width: float = 1e-3,
    min_height: float = 1e-3,
    min_derivative: float = 1e-3,
) -> tuple[Tensor, Tensor]:
    """Apply the spline elementwise; identity outside ``[-bound, bound]``.

    Args:
        x: inputs, shape (*).
        phi: unconstrained parameters, shape (3K - 1, *): K widths, K heights, K - 1 interior derivatives.
        bins: number of bins K.
        bound: half-width B of the spline's (co)domain.
        min_width: smallest bin width, as a fraction of 2B.
        min_height: smallest bin height, as a fraction of 2B.
        min_derivative: smallest knot derivative.

    Returns:
        ``(y, ladj)``: outputs (*) and elementwise log |dy/dx| (*).

    Example:
        >>> y, ladj = rqs_forward(torch.tensor([0.5, 7.0]), torch.zeros(23, 2), bins=8)
        >>> y.shape, y[1].item(), abs(ladj[1].item()) < 1e-6  # 7 is beyond the bound 5: identity
        (torch.Size([2]), 7.0, True)
    """
    return _RQSpline.apply(x, phi, bins, bound, min_width, min_height, min_derivative)


@torch.no_grad()
def rqs_inverse(
    y: Tensor,
    phi: Tensor,
    *,
    bins: int,
    bound: float = 5.0,
    min_width: float = 1e-3,
    min_height: float = 1e-3,
    min_derivative: float = 1e-3,
) -> Tensor:
    """Invert :func:`rqs_forward` (without gradients): the ``x`` (*) with ``rqs_forward(x, phi)[0] == y``."""
    shape = y.shape
    y, phi = y.reshape(-1), phi.reshape(phi.shape[0], -1)
    c = _constants(bins, min_width, min_height, min_derivative, y.dtype, y.device)
    table, _ = _table(phi, bins, c)
    v = torch.add(c.half, y, alpha=1 / (2 * bound)).clamp_(0, 1)
    (xl, yl), (w, hh), (dl, dr) = _bin(table, v, 1, c)[4:]
    s = hh / w
    dy = v - yl
    # Solve the bin's quadratic a z^2 + b z + c = 0 in its numerically stable root form.
    a = hh * (s - dl) + dy * (dl + dr - 2 * s)
    b = hh * dl - dy * (dl + dr - 2 * s)
    q = -s * dy
    z = (2 * q / (-b - (b * b - 4 * a * q).clamp(min=0).sqrt())).clamp(0, 1)
    # Same overshoot rule as the forward pass.
    return torch.add(y, (xl + z * w) - v, alpha=2 * bound).view(shape)
