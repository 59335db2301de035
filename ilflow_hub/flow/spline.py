"""Monotonic rational-quadratic splines with identity tails, fused into one autograd node.

The parametrization is zuko's :class:`zuko.transforms.MonotonicRQSTransform` (soft-clamped
widths, heights and log-derivatives, unit slope at the bounds), so the same unconstrained
parameters give the same transform. The flows here are tiny, so their cost is the count
of tensor operations, not their size. Three choices keep that count low:

- parameters are *parameter-major*, ``phi`` of shape (3K - 1, *) against inputs (*), so
  per-bin work runs over contiguous slabs;
- one matrix product builds the whole knot table (unnormalized cumulative widths and
  heights, padded log-derivatives) and one ``gather`` picks a bin's six ends; the
  softmax normalization is applied after the gather, on (*)-sized tensors;
- the backward pass is written out by hand instead of recorded by autograd.

References:
    | Neural Spline Flows (Durkan et al., 2019)
    | https://arxiv.org/abs/1906.04032
"""

from __future__ import annotations

import functools
import math

import torch
from torch import Tensor


def spline_params(bins: int) -> int:
    """Number of unconstrained parameters per transformed feature: K widths, K heights, K - 1 derivatives."""
    return 3 * bins - 1


@functools.lru_cache(maxsize=32)
def _tables(bins: int, slope: float, dtype: torch.dtype, device: torch.device) -> tuple[Tensor, Tensor, Tensor]:
    """Constants: the (3(K + 1), 3K - 1) knot-table matrix, the soft-clamp scale (3K - 1, 1), and row offsets (6, 1)."""
    k = bins
    table = torch.zeros(3 * (k + 1), 3 * k - 1, dtype=dtype, device=device)
    lower = torch.tril(torch.ones(k, k, dtype=dtype, device=device))
    table[1 : k + 1, :k] = lower  # cumulative widths, with a leading zero knot
    table[k + 2 : 2 * k + 2, k : 2 * k] = lower  # cumulative heights
    table[2 * k + 3 : 3 * k + 2, 2 * k :] = torch.eye(k - 1, dtype=dtype, device=device)  # log-derivatives, 0 at ends
    limit = -math.log(slope)
    scale = torch.full((3 * k - 1, 1), 2 / limit, dtype=dtype, device=device)
    scale[2 * k :] = 1 / limit
    offsets = torch.tensor([0, 1, k + 1, k + 2, 2 * k + 2, 2 * k + 3], device=device)[:, None]
    return table, scale, offsets


def _knots(phi: Tensor, bins: int, slope: float) -> tuple[Tensor, Tensor, Tensor]:
    """Knot table (3(K + 1), M) of ``phi`` (3K - 1, M), the soft-clamp gain (3K - 1, M) and ``exp`` of the clamped widths/heights."""
    matrix, scale, _ = _tables(bins, slope, phi.dtype, phi.device)
    gain = (scale * phi.abs()).add_(1).reciprocal_()
    v = phi * gain
    v[: 2 * bins].exp_()
    return matrix @ v, gain, v[: 2 * bins]


def _ends(table: Tensor, v: Tensor, bins: int, slope: float, row: int) -> tuple[Tensor, ...]:
    """Gather the bin of ``v`` (M) (unit scale, on the x knots for row 0, y knots for row 1).

    Returns the gather index (6, M), the bin's unnormalized left/right x and y knots and raw
    left/right log-derivatives (each (M)), and the width and height totals (M).
    """
    offsets = _tables(bins, slope, table.dtype, table.device)[2]
    total_x, total_y = table[bins], table[2 * bins + 1]
    edges = table[1:bins] if row == 0 else table[bins + 2 : 2 * bins + 1]
    k = (edges < v * (total_x if row == 0 else total_y)).sum(dim=0)
    index = k + offsets
    return (index, *table.gather(0, index), total_x, total_y)


class _RQSpline(torch.autograd.Function):
    """Forward spline with its hand-written backward; see :func:`rqs_forward`."""

    @staticmethod
    def forward(ctx, x: Tensor, phi: Tensor, bins: int, bound: float, slope: float) -> tuple[Tensor, Tensor]:
        shape = x.shape
        x, phi = x.reshape(-1), phi.reshape(phi.shape[0], -1)
        table, gain, e = _knots(phi, bins, slope)
        inside = (x > -bound) & (x < bound)
        xu = (x + bound) / (2 * bound)
        index, cxl, cxr, cyl, cyr, ql, qr, tx, ty = _ends(table, xu, bins, slope, 0)
        xl, xr, yl, yr, dl, dr = cxl / tx, cxr / tx, cyl / ty, cyr / ty, ql.exp(), qr.exp()
        w, hh = xr - xl, yr - yl
        s = hh / w
        z = torch.where(inside, (xu - xl) / w, 0.5)
        zz = z * (1 - z)
        den = s + (dl + dr - 2 * s) * zz
        num = s * z * z + dl * zz
        jac_num = 2 * s * zz + dl * (1 - z).square() + dr * z.square()
        y = torch.where(inside, (2 * bound) * (yl + hh * num / den) - bound, x)
        ladj = torch.where(inside, (s.square() * jac_num / den.square()).log(), 0.0)
        ctx.save_for_backward(inside, index, gain, e, xl, xr, yl, yr, tx, ty, z, s, dl, dr, den, num, jac_num)
        ctx.bins, ctx.bound, ctx.slope = bins, bound, slope
        return y.view(shape), ladj.view(shape)

    @staticmethod
    def backward(ctx, g_y: Tensor, g_ladj: Tensor) -> tuple[Tensor | None, ...]:
        inside, index, gain, e, xl, xr, yl, yr, tx, ty, z, s, dl, dr, den, num, jac_num = ctx.saved_tensors
        bins, bound = ctx.bins, ctx.bound
        shape, g_y, g_ladj = g_y.shape, g_y.reshape(-1), g_ladj.reshape(-1)
        w, hh = xr - xl, yr - yl
        gy = torch.where(inside, g_y, 0.0) * (2 * bound)
        gl = torch.where(inside, g_ladj, 0.0)
        # y = 2B (yl + hh num / den) - B;  ladj = 2 log s + log jac_num - 2 log den.
        r = num / den
        a_num = gy * hh / den
        a_den = a_num * r + 2 * gl / den  # minus dL/d den
        a_jac = gl / jac_num
        zz = z * (1 - z)
        one_m_2z = 1 - 2 * z
        g_z = (
            a_num * (2 * s * z + dl * one_m_2z)
            - a_den * (dl + dr - 2 * s) * one_m_2z
            + a_jac * 2 * (s * one_m_2z - dl * (1 - z) + dr * z)
        )
        g_s = a_num * z * z - a_den * (1 - 2 * zz) + a_jac * 2 * zz + 2 * gl / s
        g_dl = (a_num - a_den) * zz + a_jac * (1 - z).square()
        g_dr = -a_den * zz + a_jac * z.square()
        # s = hh / w, z = (xu - xl) / w, w = xr - xl, hh = yr - yl, then knots = cumulative / total.
        g_hh = gy * r + g_s / w
        g_w = -(g_s * s + g_z * z) / w
        g_xu = g_z / w
        g_xl, g_xr = -g_xu - g_w, g_w
        g_yl, g_yr = gy - g_hh, g_hh
        g_tx = -(g_xl * xl + g_xr * xr) / tx
        g_ty = -(g_yl * yl + g_yr * yr) / ty
        grads = torch.stack((g_xl / tx, g_xr / tx, g_yl / ty, g_yr / ty, g_dl * dl, g_dr * dr))
        matrix = _tables(bins, ctx.slope, grads.dtype, grads.device)[0]
        g_table = grads.new_zeros(matrix.shape[0], grads.shape[1]).scatter_add_(0, index, grads)
        g_table[bins] += g_tx
        g_table[2 * bins + 1] += g_ty
        g_phi = None
        if ctx.needs_input_grad[1]:
            g_v = matrix.t() @ g_table
            g_v[: 2 * bins] *= e
            g_phi = (g_v * gain.square()).view(-1, *shape)
        g_x = torch.where(inside, g_xu / (2 * bound), g_y).view(shape) if ctx.needs_input_grad[0] else None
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
        >>> y.abs().max() < 1e-6, ladj.abs().max() < 1e-6
        (tensor(True), tensor(True))
    """
    return _RQSpline.apply(x, phi, bins, bound, slope)


def rqs_inverse(y: Tensor, phi: Tensor, *, bins: int, bound: float = 5.0, slope: float = 1e-3) -> Tensor:
    """Invert :func:`rqs_forward`: the ``x`` (*) with ``rqs_forward(x, phi)[0] == y``, arguments as there."""
    shape = y.shape
    y, phi = y.reshape(-1), phi.reshape(phi.shape[0], -1)
    table = _knots(phi, bins, slope)[0]
    inside = (y > -bound) & (y < bound)
    yu = (y + bound) / (2 * bound)
    _, cxl, cxr, cyl, cyr, ql, qr, tx, ty = _ends(table, yu, bins, slope, 1)
    xl, xr, yl, yr, dl, dr = cxl / tx, cxr / tx, cyl / ty, cyr / ty, ql.exp(), qr.exp()
    w, hh = xr - xl, yr - yl
    s = hh / w
    dy = torch.where(inside, yu - yl, 0.5 * hh)
    # Solve the bin's quadratic a z^2 + b z + c = 0 in its numerically stable root form.
    a = hh * (s - dl) + dy * (dl + dr - 2 * s)
    b = hh * dl - dy * (dl + dr - 2 * s)
    c = -s * dy
    z = 2 * c / (-b - (b * b - 4 * a * c).clamp(min=0).sqrt())
    return torch.where(inside, (2 * bound) * (xl + z * w) - bound, y).view(shape)
