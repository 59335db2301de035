"""The noise-conditioned flow: spline numerics, the flow contract (both flows), and a linear-Gaussian fit."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F
import zuko
from safetensors.torch import load_file, save_file

from ilflow_hub.errors import IlflowError
from ilflow_hub.flow import FlowConfig, NoiseConditionedFlow, dataset_statistics, train_flow
from ilflow_hub.flow.model import STAT_NAMES
from ilflow_hub.flow.spline import rqs_forward, rqs_inverse, spline_params

BINS = 8
# One thread: these tiny models lose time to thread hand-offs, and the test machines are shared.
torch.set_num_threads(1)


def _zuko_spline(phi: torch.Tensor, bound: float, min_size: float) -> zuko.transforms.MonotonicRQSTransform:
    """zuko's RQ spline with knots set from ``phi`` (3K - 1, M) in the NSF (nflows) parametrization."""
    p = phi.T
    widths = min_size + (1 - BINS * min_size) * torch.softmax(p[:, :BINS], -1)
    heights = min_size + (1 - BINS * min_size) * torch.softmax(p[:, BINS : 2 * BINS], -1)
    derivatives = min_size + F.softplus(p[:, 2 * BINS :])
    zeros = torch.zeros(p.shape[0], BINS, dtype=p.dtype)
    t = zuko.transforms.MonotonicRQSTransform(zeros, zeros, zeros[:, 1:], bound=bound)
    t.horizontal = bound * (2 * F.pad(widths.cumsum(-1), (1, 0)) - 1)
    t.vertical = bound * (2 * F.pad(heights.cumsum(-1), (1, 0)) - 1)
    t.derivatives = F.pad(derivatives, (1, 1), value=1.0)
    return t


@pytest.mark.parametrize("scale", [1.0, 4.0])
def test_spline_matches_zuko_forward_inverse_and_gradients(scale):
    gen = torch.Generator().manual_seed(0)
    x = (3 * torch.randn(500, generator=gen, dtype=torch.float64)).requires_grad_()  # some beyond the bound
    phi = (scale * torch.randn(spline_params(BINS), 500, generator=gen, dtype=torch.float64)).requires_grad_()
    ours_y, ours_ladj = rqs_forward(x, phi, bins=BINS, bound=5.0)
    ref = _zuko_spline(phi, 5.0, 1e-3)
    ref_y, ref_ladj = ref.call_and_ladj(x)
    torch.testing.assert_close(ours_y, ref_y, rtol=0, atol=1e-10)
    torch.testing.assert_close(ours_ladj, ref_ladj, rtol=0, atol=1e-10)
    gy, gl = torch.randn_like(x), torch.randn_like(x)
    ours = torch.autograd.grad((ours_y * gy + ours_ladj * gl).sum(), (x, phi))
    theirs = torch.autograd.grad((ref_y * gy + ref_ladj * gl).sum(), (x, phi))
    for a, b in zip(ours, theirs, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-7, atol=1e-8)
    torch.testing.assert_close(rqs_inverse(ours_y.detach(), phi.detach(), bins=BINS), x.detach(), rtol=0, atol=1e-7)


def test_spline_backward_passes_gradcheck():
    gen = torch.Generator().manual_seed(1)
    x = (3 * torch.randn(24, generator=gen, dtype=torch.float64)).requires_grad_()
    phi = (2 * torch.randn(spline_params(BINS), 24, generator=gen, dtype=torch.float64)).requires_grad_()
    assert torch.autograd.gradcheck(lambda a, b: rqs_forward(a, b, bins=BINS), (x, phi))


def _model(dim: int = 3, dtype=torch.float64) -> NoiseConditionedFlow:
    """A small model with both flows and non-trivial (perturbed) output layers."""
    rng = np.random.default_rng(0)
    s = rng.normal(size=(200, dim))
    s_next = 0.9 * s + 0.1 * rng.normal(size=(200, dim))
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        model = NoiseConditionedFlow(FlowConfig(), dim, dataset_statistics(s, s_next, increment=True))
        with torch.no_grad():
            for p in [*model.flows.out_weights, *model.flows.out_biases]:
                p.normal_(0, 0.05)
    return model.to(dtype).eval()


def _density(model, which: str):
    """log-density function of the chosen flow, taking (s, s_next, h)."""
    if which == "transition":
        return lambda s, s_next, h: model.log_prob(s, s_next, h)
    return lambda s, s_next, h: model.state_log_prob(s_next, h)


FLOWS = ["transition", "state"]


def _batch(dim=3, n=6, dtype=torch.float64):
    gen = torch.Generator().manual_seed(2)
    return torch.randn(n, dim, generator=gen, dtype=dtype), 2 * torch.randn(n, dim, generator=gen, dtype=dtype)


@pytest.mark.parametrize("which", FLOWS)
def test_log_prob_shape_and_finite(which):
    model = _model()
    s, s_next = _batch()
    lp = _density(model, which)(s, s_next, torch.linspace(0, 4.5, 6))
    assert lp.shape == (6,) and torch.isfinite(lp).all()
    assert _density(model, which)(s.numpy(), s_next.numpy(), 1.0).shape == (6,)


@pytest.mark.parametrize("which", FLOWS)
def test_gradients_reach_every_parameter_of_that_flow_only(which):
    model = _model().train()
    s, s_next = _batch()
    _density(model, which)(s, s_next, 1.0).sum().backward()
    f = FLOWS.index(which)
    for name, p in model.flows.named_parameters():
        grad = p.grad[f]
        if name.startswith("weights.0"):  # the first layer has masked (unused) inputs
            mask = model.flows.mask[f].expand_as(grad).bool()
            assert (grad[~mask] == 0).all(), name
            grad = grad[mask]
        assert (grad != 0).any(), f"{name}: no gradient"
        assert (p.grad[1 - f] == 0).all(), f"{name}: gradient leaks into the other flow"


@pytest.mark.parametrize("which", FLOWS)
def test_inverse_round_trip(which):
    model = _model()
    s, s_next = _batch()
    x, c, _ = model.flow_inputs(model.standardize(s), model.standardize(s_next), torch.full((6, 1), 0.7))
    z = model.flows.transform(x, c)
    torch.testing.assert_close(model.flows.inverse(z, c)[FLOWS.index(which)], x[FLOWS.index(which)], rtol=0, atol=1e-7)


@pytest.mark.parametrize("which", FLOWS)
def test_jacobian_matches_log_det(which):
    model = _model()
    s, s_next = _batch(n=3)
    f = FLOWS.index(which)
    x, c, _ = model.flow_inputs(model.standardize(s), model.standardize(s_next), torch.full((3, 1), 0.7))
    lp = model.flows.log_prob(x, c)[f]
    loc, log_scale = model.flows.base_params(c)
    for n in range(3):

        def to_base(v, n=n):
            xs = x.clone()
            xs[f, n] = v
            return model.flows.transform(xs, c)[f, n]

        jac = torch.autograd.functional.jacobian(to_base, x[f, n])
        z = to_base(x[f, n])
        base = torch.distributions.Normal(loc[f, n], log_scale[f, n].exp()).log_prob(z).sum()
        torch.testing.assert_close(base + torch.linalg.slogdet(jac)[1], lp[n], rtol=0, atol=1e-8)


@pytest.mark.parametrize("which", FLOWS)
@pytest.mark.parametrize(("dim", "points", "tolerance"), [(1, 20001, 1e-3), (2, 401, 1e-2)])
def test_density_integrates_to_one_in_state_units(which, dim, points, tolerance):
    """Riemann sums of exp(log p) over s' are 1: log p is a density of s' in the original units."""
    model = _model(dim=dim)
    lp = _density(model, which)
    s = torch.tensor([[0.3, -0.5][:dim]], dtype=torch.float64)
    axis = torch.linspace(-30 if dim == 1 else -12, 30 if dim == 1 else 12, points, dtype=torch.float64)
    s_next = torch.cartesian_prod(*[axis] * dim).reshape(-1, dim)
    for h in (0.0, 2.0):
        with torch.no_grad():
            mass = lp(s.expand_as(s_next), s_next, h).exp().sum().item() * (axis[1] - axis[0]).item() ** dim
        assert mass == pytest.approx(1.0, abs=tolerance), (h, mass)


@pytest.mark.parametrize("which", FLOWS)
def test_save_load_gives_identical_log_probs(which, tmp_path):
    model = _model(dtype=torch.float32)
    s, s_next = _batch(dtype=torch.float32)
    save_file(model.state_dict(), tmp_path / "model.safetensors")
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(123)  # a different initialization, overwritten by the load
        fresh = NoiseConditionedFlow(model.config, 3, {name: np.ones(3) for name in STAT_NAMES})
    fresh.load_state_dict(load_file(tmp_path / "model.safetensors"))
    fresh.eval()
    loaded, original = _density(fresh, which)(s, s_next, 0.5), _density(model, which)(s, s_next, 0.5)
    torch.testing.assert_close(loaded, original, rtol=0, atol=0)


def _state_only_model(dim: int = 1) -> NoiseConditionedFlow:
    rng = np.random.default_rng(0)
    s = rng.normal(size=(200, dim))
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        model = NoiseConditionedFlow(FlowConfig(transition_flow=False), dim,
                                     dataset_statistics(s[:-1], s[1:], increment=True))
        with torch.no_grad():
            for p in [*model.flows.out_weights, *model.flows.out_biases]:
                p.normal_(0, 0.05)
    return model.double().eval()


def test_state_only_flow_is_one_normalized_state_density():
    """transition_flow=False builds the state flow alone: one row, a density of s' that integrates to one."""
    model = _state_only_model()
    assert model.flows.flows == 1 and model.state_row == 0 and model.has_state_flow
    axis = torch.linspace(-30, 30, 20001, dtype=torch.float64)[:, None]
    for h in (0.0, 2.0):
        with torch.no_grad():
            mass = model.state_log_prob(axis, h).exp().sum().item() * (axis[1] - axis[0]).item()
        assert mass == pytest.approx(1.0, abs=1e-3), (h, mass)
    assert model.log_probs(axis[:4], axis[:4], 0.5).shape == (1, 4)
    with pytest.raises(IlflowError, match="states only"):
        model.log_prob(axis[:4], axis[:4], 0.0)
    with pytest.raises(IlflowError, match="states only"):
        model.sample(axis[:4], 0.0)
    with pytest.raises(IlflowError, match="nothing to fit"):
        FlowConfig(transition_flow=False, state_flow=False)


@pytest.mark.slow
def test_state_only_fit_learns_the_state_density_as_well_as_beside_a_transition_flow():
    """Fitted alone, the state flow reaches the held-out log-likelihood it reaches as the second flow."""
    rng = np.random.default_rng(1)
    mix, mean = np.array([[1.0, 0.6], [0.0, 0.5]]), np.array([2.0, -1.0])
    states = rng.normal(size=(2001, 2)) @ mix + mean
    s, s_next = states[:-1].astype(np.float32), states[1:].astype(np.float32)
    held = (rng.normal(size=(500, 2)) @ mix + mean).astype(np.float32)
    cov = mix.T @ mix
    d = held - mean
    truth = (-0.5 * np.einsum("ni,ij,nj->n", d, np.linalg.inv(cov), d) - 0.5 * np.log(np.linalg.det(2 * np.pi * cov))).mean()
    lls = {}
    for alone in (True, False):
        config = FlowConfig(h_max=1.0, lr=2e-3, epochs=60, batch_size=512, transition_flow=not alone)
        model, history = train_flow(s, s_next, config, seed=0)
        with torch.no_grad():
            lls[alone] = model.state_log_prob(held, 0.0).mean().item()
        if alone:
            assert history["train_ll"] and not history["state_train_ll"]
    assert lls[True] == pytest.approx(truth, abs=0.08) and lls[False] == pytest.approx(truth, abs=0.08), (lls, truth)


def test_train_flow_rejects_bad_arrays():
    s = np.zeros((10, 2), np.float32)
    with pytest.raises(IlflowError, match="same shape"):
        train_flow(s, s[:, :1], FlowConfig(epochs=1))
    bad = s.copy()
    bad[3, 1] = np.nan
    with pytest.raises(IlflowError, match="NaN"):
        train_flow(s, bad, FlowConfig(epochs=1))
    with pytest.raises(IlflowError, match="batch_size"):
        FlowConfig(batch_size=0)


@pytest.mark.slow
def test_linear_gaussian_fit_matches_the_true_density():
    """s' = A s + b + sigma eps: the learned log p(s'|s, h=0) is close to the closed form on held-out data."""
    rng = np.random.default_rng(0)
    a = np.array([[0.9, 0.2], [-0.1, 0.8]])
    b, sigma = np.array([0.5, -0.3]), 0.3

    def transitions(n):
        s = 1.5 * rng.normal(size=(n, 2))
        return s.astype(np.float32), (s @ a.T + b + sigma * rng.normal(size=(n, 2))).astype(np.float32)

    s, s_next = transitions(3000)
    s_val, s_next_val = transitions(1000)
    # Small h_max and a higher lr: the paper's 4.5 smooths the h = 0 fit, which this test does not want.
    config = FlowConfig(h_max=1.0, lr=2e-3, epochs=150, batch_size=512, state_flow=False, validate_every=50)
    model, history = train_flow(s, s_next, config, val=(s_val, s_next_val), seed=0)
    residual = s_next_val.astype(np.float64) - (s_val @ a.T + b)
    truth = (-0.5 * (residual / sigma) ** 2 - math.log(sigma) - 0.5 * math.log(2 * math.pi)).sum(1).mean()
    with torch.no_grad():
        learned = model.log_prob(s_val, s_next_val, 0.0).mean().item()
        noisy = model.log_prob(s_val, s_next_val, 1.0).mean().item()
        far = s_next_val + 3.0
        far_clean = model.log_prob(s_val, far, 0.0).mean().item()
        far_noisy = model.log_prob(s_val, far, 1.0).mean().item()
    assert abs(learned - truth) < 0.15, (learned, truth)
    assert history["val_ll"][-1] == pytest.approx(learned, abs=1e-5)
    assert noisy < learned - 0.5  # larger h: lower log-prob on the data ...
    assert far_noisy > far_clean + 5  # ... and higher far from it


def test_validation_sees_each_epochs_weights_without_spectral_norm():
    """The inference cache keys on parameter versions, which a fused optimizer step does not bump:
    without spectral norm (whose buffers change on every training pass) it must still be dropped
    after training, or validation and the returned model would read stale weights."""
    rng = np.random.default_rng(0)
    s = rng.normal(size=(600, 2)).astype(np.float32)
    s_next = (s + 0.3 * rng.normal(size=(600, 2))).astype(np.float32)
    val = (s[:200] + 0.01, s_next[:200])
    config = FlowConfig(epochs=6, batch_size=128, state_flow=False, spectral_norm=False, validate_every=2)
    model, history = train_flow(s, s_next, config, val=val, seed=0)
    with torch.no_grad():
        cached = model.log_prob(*val, 0.0).mean().item()
        for module in model.modules():
            if hasattr(module, "_cache"):
                module._cache = None
        fresh = model.log_prob(*val, 0.0).mean().item()
    assert cached == fresh
    assert history["val_ll"][-1] == pytest.approx(fresh, abs=1e-5)
    assert len(set(history["val_ll"])) == len(history["val_ll"])  # each validation saw new weights
