"""Monotonic rational-quadratic splines with identity tails, fused into one autograd node.

The parametrization is zuko's :class:`zuko.transforms.MonotonicRQSTransform` (soft-clamped
widths, heights and log-derivatives, unit slope at the bounds), so the same unconstrained
parameters give the same transform. The flows here are tiny, so their cost is the number
of tensor operations, not their size: the forward pass gathers all per-bin quantities
with one ``gather``, and the backward pass is written out by hand (about a third of the
operations autograd would record).

Layout: parameters are *parameter-major*, ``phi`` of shape (3K - 1, *) against inputs of
shape (*), so every per-bin operation runs over contiguous slabs.

References:
    | Neural Spline Flows (Durkan et al., 2019)
    | https://arxiv.org/abs/1906.04032
"""

from __future__ import annotations

import math

import torch
from torch import Tensor


def spline_params(bins: int) -> int:
    """Number of unconstrained parameters per transformed feature: K widths, K heights, K - 1 derivatives."""
    return 3 * bins - 1


def _clamp_gain(phi: Tensor, bins: int, slope: float) -> Tensor:
    """The factor ``1 / (1 + c |phi|)`` of zuko's soft clamp ``phi / (1 + c |phi|)``, shape of ``phi``."""
    limit = -math.log(slope)
    c = phi.new_empty(phi.shape[0], *[1] * (phi.dim() - 1))
    c[: 2 * bins] = 2 / limit
    c[2 * bins :] = 1 / limit
    return (c * phi.abs()).add_(1).reciprocal_()


def _knots(phi: Tensor, bins: int, slope: float) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Knot table (3, K + 1, *): unit-scale x edges, y edges and log-derivatives, plus clamp gain, exp and totals."""
    gain = _clamp_gain(phi, bins, slope)
    q = phi * gain
    e = q[: 2 * bins].exp().unflatten(0, (2, bins))
    cum = e.cumsum(dim=1)
    total = cum[:, -1:]
    table = phi.new_zeros(3, bins + 1, *phi.shape[1:])
    torch.div(cum, total, out=table[:2, 1:]) if table.is_contiguous() and False else table[:2, 1:].copy_(cum / total)
    table[2, 1:bins] = q[2 * bins :]
    return table, gain, e, total


def _bin(table: Tensor, v: Tensor, row: int) -> tuple[Tensor, Tensor]:
    """Bin index of unit-scale ``v`` (*) on the edges of ``table[row]``, and the gathered (3, 2, *) bin ends."""
    bins = table.shape[1] - 1
    k = (table[row, 1:bins] < v).sum(dim=0)
    index = torch.stack((k, k + 1)).expand(3, 2, *k.shape)
    return index, table.gather(1, index)


class _RQSpline(torch.autograd.Function):
    """Forward spline with its hand-written backward; see :func:`rqs_forward`."""

    @staticmethod
    def forward(ctx, x: Tensor, phi: Tensor, bins: int, bound: float, slope: float) -> tuple[Tensor, Tensor]:
        table, gain, e, total = _knots(phi, bins, slope)
        inside = (x > -bound) & (x < bound)
        xu = (x + bound) / (2 * bound)
        index, ends = _bin(table, xu, 0)
        (xl, xr), (yl, yr), (dl, dr) = ends[0], ends[1], ends[2].exp()
        w, hh = xr - xl, yr - yl
        s = hh / w
        z = torch.where(inside, (xu - xl) / w, 0.5)
        zz = z * (1 - z)
        den = s + (dl + dr - 2 * s) * zz
        num = s * z * z + dl * zz
        jac_num = 2 * s * zz + dl * (1 - z).square() + dr * z.square()
        y = torch.where(inside, (2 * bound) * (yl + hh * num / den) - bound, x)
        ladj = torch.where(inside, (s.square() * jac_num / den.square()).log(), 0.0)
        ctx.save_for_backward(inside, index, gain, e, total, table, z, w, hh, s, dl, dr, den, num, jac_num)
        ctx.bins, ctx.bound = bins, bound
        return y, ladj

    @staticmethod
    def backward(ctx, g_y: Tensor, g_ladj: Tensor) -> tuple[Tensor | None, ...]:
        inside, index, gain, e, total, table, z, w, hh, s, dl, dr, den, num, jac_num = ctx.saved_tensors
        bins, bound = ctx.bins, ctx.bound
        gy = torch.where(inside, g_y, 0.0) * (2 * bound)
        gl = torch.where(inside, g_ladj, 0.0)
        # y = 2B (yl + hh R) - B with R = num / den;  ladj = 2 log s + log jac_num - 2 log den.
        r = num / den
        a_den = gy * hh * r / den + 2 * gl / den  # -dL/dden
        a_num = gy * hh / den
        a_jac = gl / jac_num
        one_m_2z = 1 - 2 * z
        g_z = (
            a_num * (2 * s * z + dl * one_m_2z)
            - a_den * (dl + dr - 2 * s) * one_m_2z
            + a_jac * (2 * s * one_m_2z - 2 * dl * (1 - z) + 2 * dr * z)
        )
        zz = z * (1 - z)
        g_s = a_num * z * z - a_den * (1 - 2 * zz) + a_jac * 2 * zz + 2 * gl / s
        g_dl = (a_num - a_den) * zz + a_jac * (1 - z).square()
        g_dr = -a_den * zz + a_jac * z.square()
        # s = hh / w, z = (xu - xl) / w, w = xr - xl, hh = yr - yl.
        g_hh = gy * r + g_s / w
        g_w = -(g_s * s + g_z * z) / w
        g_xu = g_z / w
        grads = torch.stack((
            torch.stack((-g_xu - g_w, g_w)),
            torch.stack((gy - g_hh, g_hh)),
            torch.stack((g_dl * dl, g_dr * dr)),
        ))
        g_table = torch.zeros_like(table).scatter_add_(1, index, grads)
        # Knots u_i = C_i / C_K with C the cumulative sum of e = exp(q): back through the normalization.
        g_u = g_table[:2, 1:]
        rev = g_u.flip(1).cumsum(1).flip(1)
        dot = (g_u * table[:2, 1:]).sum(dim=1, keepdim=True)
        g_q = torch.empty_like(gain)
        g_q[: 2 * bins] = ((rev - dot) / total * e).flatten(0, 1)
        g_q[2 * bins :] = g_table[2, 1:bins]
        g_phi = g_q * gain.square() if ctx.needs_input_grad[1] else None
        g_x = torch.where(inside, g_xu / (2 * bound), g_y) if ctx.needs_input_grad[0] else None
        return g_x, g_phi, None, None, None


def rqs_forward(x: Tensor, phi: Tensor, *, bins: int, bound: float = 5.0, slope: float = 1e-3) -> tuple[Tensor, Tensor]:
    """Apply the spline elementwise; identity outside ``[-bound, bound]``.

    Args:
        x: inputs, shape (*).
        phi: unconstrained parameters, shape (3K - 1, *): K widths, K heights, K - 1 derivatives.
        bins: number of bins K.
        bound: half-width B of the spline's (co)domain.
        slope: minimum slope of the transform.

    Returns:
        ``(y, ladj)``: outputs (*) and elementwise log |dy/dx| (*).

    Example:
        >>> y, ladj = rqs_forward(torch.zeros(4), torch.zeros(23, 4), bins=8)
        >>> y, ladj
        (tensor([0., 0., 0., 0.]), tensor([0., 0., 0., 0.]))
    """
    return _RQSpline.apply(x, phi, bins, bound, slope)


def rqs_inverse(y: Tensor, phi: Tensor, *, bins: int, bound: float = 5.0, slope: float = 1e-3) -> Tensor:
    """Invert :func:`rqs_forward`: the ``x`` (*) with ``rqs_forward(x, phi)[0] == y``, arguments as there."""
    table = _knots(phi, bins, slope)[0]
    inside = (y > -bound) & (y < bound)
    yu = (y + bound) / (2 * bound)
    ends = _bin(table, yu, 1)[1]
    (xl, xr), (yl, yr), (dl, dr) = ends[0], ends[1], ends[2].exp()
    w, hh = xr - xl, yr - yl
    s = hh / w
    dy = torch.where(inside, yu - yl, 0.5 * hh)
    # Solve the bin's quadratic a z^2 + b z + c = 0 in its numerically stable root form.
    a = hh * (s - dl) + dy * (dl + dr - 2 * s)
    b = hh * dl - dy * (dl + dr - 2 * s)
    c = -s * dy
    z = 2 * c / (-b - (b * b - 4 * a * c).clamp(min=0).sqrt())
    return torch.where(inside, (2 * bound) * (xl + z * w) - bound, y)
