"""Soft Actor-Critic: classic (experts) and finite-horizon (IL-flOw) over one implementation.

``from ilflow_hub.sac import Trainer, SACConfig, PAPER, CPU``. Submodules: ``config``
(hyperparameters and presets), ``networks`` (flat-parameter actor and twin critics),
``buffer`` (replay), ``agent`` (the update and the horizon rule), ``trainer`` (env loop,
evaluation, checkpoints). Importing this package does not import torch; its names do.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "SACConfig": "config",
    "PAPER": "config",
    "CPU": "config",
    "PRESETS": "config",
    "preset": "config",
    "SAC": "agent",
    "bootstrap_mask": "agent",
    "td_target": "agent",
    "Batch": "buffer",
    "ReplayBuffer": "buffer",
    "Trainer": "trainer",
    "EvalResult": "trainer",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
