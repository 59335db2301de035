"""Fit the noise-conditioned flows on arrays of transitions (paper section 3.2).

Per epoch every training transition gets a fresh noise level ``h ~ U[0, h_max]`` and
fresh zero-mean noise on both states, ``s̃ = s + h ε``, ``s̃' = s' + h ε'`` (in standard
deviations), and the flows maximize ``log p̃(s̃'|s̃, h)`` (and ``log p̃(s̃'|h)``). The whole
epoch's noise, permutation and flow inputs are computed up front in a few tensor
operations; the optimizer loop only slices them. All of it happens on one device (the CPU
by default); the trained flow comes back on the CPU, where artifacts are written from.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from ilflow_hub.errors import IlflowError
from ilflow_hub.flow.config import FlowConfig
from ilflow_hub.flow.model import NoiseConditionedFlow, dataset_statistics

Progress = Callable[[int, float, "float | None"], None]


def _check_transitions(name: str, s, s_next) -> tuple[np.ndarray, np.ndarray]:
    s, s_next = np.asarray(s), np.asarray(s_next)
    if s.ndim != 2 or s_next.shape != s.shape:
        raise IlflowError(
            f"{name}: s and s_next must be arrays of the same shape (N, d), got {s.shape} and {s_next.shape}"
        )
    if s.shape[0] < 2:
        raise IlflowError(f"{name}: need at least 2 transitions, got {s.shape[0]}")
    if not (np.isfinite(s).all() and np.isfinite(s_next).all()):
        raise IlflowError(f"{name}: states contain NaN or inf; clean the dataset first")
    return s.astype(np.float32), s_next.astype(np.float32)


def _noise(kind: str, shape: tuple[int, ...], generator: torch.Generator) -> torch.Tensor:
    """Noise of ``kind`` drawn from ``generator`` on its device."""
    if kind == "normal":
        return torch.randn(shape, generator=generator, device=generator.device)
    return torch.empty(shape, device=generator.device).cauchy_(generator=generator)


def train_flow(
    s: np.ndarray,
    s_next: np.ndarray,
    config: FlowConfig = FlowConfig(),
    *,
    val: tuple[np.ndarray, np.ndarray] | None = None,
    seed: int = 0,
    progress: Progress | None = None,
    num_threads: int | None = 1,
    device: str | torch.device = "cpu",
) -> tuple[NoiseConditionedFlow, dict[str, Any]]:
    """Train the noise-conditioned flow(s) on transitions ``s -> s_next``.

    Args:
        s, s_next: training transitions, arrays (N, d) in state units.
        config: architecture and training settings.
        val: held-out transitions ``(s_val, s_next_val)`` for validation log-likelihood at
            ``h = 0`` (and early stopping when ``config.patience`` is set).
        seed: seeds initialization, noise and batch order.
        progress: called after every epoch as ``progress(epoch, train_ll, val_ll)``; log-
            likelihoods are per transition in state units, ``val_ll`` is None on epochs
            without validation.
        num_threads: torch intra-op threads while training (restored afterwards); None
            leaves torch's setting alone. One is the default: these networks are tiny, and
            with two threads on two busy cores an epoch was measured 10x slower (1.5 s
            against 0.15 s for Hopper-sized data) while an SAC run shared the machine.
        device: where to fit: ``cpu`` (the default), ``cuda``, ``cuda:N`` or ``auto`` (CUDA when
            available; :func:`~ilflow_hub.devices.resolve_device`). The initialization is the
            same on every device; the noise and batch order come from a generator on the
            device, so a CUDA fit draws other numbers than a CPU one.

    Returns:
        ``(model, history)``: the trained model in eval mode on the CPU, and a dict with per-epoch
        ``train_ll`` (noisy training data, mixed ``h``; of the transition flow, or of the
        state flow where it is the only one), ``state_train_ll`` (beside a transition flow), validation
        ``val_epochs``/``val_ll``/``state_val_ll``, and ``best_epoch``, ``epochs_run``,
        ``stopped_early``, ``seconds``, ``n_train``, ``n_val``.
    """
    from ilflow_hub.devices import resolve_device
    from ilflow_hub.threads import torch_threads

    device = resolve_device(device, option="device")
    with torch_threads(num_threads):
        return _train_flow(s, s_next, config, val, seed, progress, device)


def _train_flow(s, s_next, config: FlowConfig, val, seed: int, progress: Progress | None, device: torch.device):
    s, s_next = _check_transitions("training transitions", s, s_next)
    if val is not None:
        s_val, s_next_val = _check_transitions("validation transitions", *val)
        if s_val.shape[1] != s.shape[1]:
            raise IlflowError(f"validation transitions: state dim {s_val.shape[1]} != training state dim {s.shape[1]}")
    n, dim = s.shape
    stats = dataset_statistics(s, s_next, increment=config.increment)
    with torch.random.fork_rng(devices=[]):
        torch.default_generator.manual_seed(seed)  # the CPU's alone: the init runs there on any device
        model = NoiseConditionedFlow(config, dim, stats).to(device)
    generator = torch.Generator(device=device).manual_seed(seed)
    # fused: one kernel for all parameters; with ~12 tiny tensors the per-tensor loop costs more than the math.
    optimizer = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay, fused=True)
    z, z_next = (model.standardize(torch.from_numpy(a).to(device)) for a in (s, s_next))
    n_flows = model.flows.flows
    history: dict[str, Any] = {
        "train_ll": [],
        "state_train_ll": [],
        "val_epochs": [],
        "val_ll": [],
        "state_val_ll": [],
        "best_epoch": None,
        "epochs_run": 0,
        "stopped_early": False,
        "n_train": n,
        "n_val": 0 if val is None else len(s_val),
        "batch_size": config.batch_size,
    }
    best_ll, best_state = -math.inf, None
    start = time.perf_counter()
    model.train()
    for epoch in range(1, config.epochs + 1):
        with torch.no_grad():
            perm = torch.randperm(n, generator=generator, device=device)
            h = torch.rand(n, 1, generator=generator, device=device) * config.h_max
            eps = _noise(config.noise, (2, n, dim), generator)
            x, c, logdet = model.flow_inputs(z[perm] + h * eps[0], z_next[perm] + h * eps[1], h)
        total = torch.zeros(n_flows, device=device)
        for i in range(0, n, config.batch_size):
            lp = model.flows.log_prob(x[:, i : i + config.batch_size], c[:, i : i + config.batch_size])
            loss = -lp.mean(dim=1).sum()
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            total += lp.detach().sum(dim=1)
        train_ll = ((total + logdet.sum(dim=1)) / n).tolist()
        history["train_ll"].append(train_ll[0])
        if n_flows > 1:
            history["state_train_ll"].append(train_ll[1])
        history["epochs_run"] = epoch

        val_ll = None
        if val is not None and (epoch % config.validate_every == 0 or epoch == config.epochs):
            model.eval()
            with torch.no_grad():
                lls = model.log_probs(s_val, s_next_val, 0.0).mean(dim=1).tolist()
            model.train()
            val_ll = lls[0]
            history["val_epochs"].append(epoch)
            history["val_ll"].append(val_ll)
            if n_flows > 1:
                history["state_val_ll"].append(lls[1])
            if val_ll > best_ll:
                best_ll, history["best_epoch"] = val_ll, epoch
                if config.patience is not None:
                    best_state = copy.deepcopy(model.state_dict())
        if not all(math.isfinite(v) for v in train_ll):
            raise IlflowError(f"flow training diverged at epoch {epoch} (log-likelihood {train_ll}); lower lr or h_max")
        if progress is not None:
            progress(epoch, train_ll[0], val_ll)
        if (
            config.patience is not None
            and history["best_epoch"] is not None
            and epoch - history["best_epoch"] >= config.patience
        ):
            history["stopped_early"] = True
            break
    if best_state is not None:
        model.load_state_dict(best_state)
    history["seconds"] = time.perf_counter() - start
    return model.cpu().eval(), history
