"""Soft Actor-Critic: classic (experts) and finite-horizon (IL-flOw) over one implementation.

``from ilflow_hub.sac import Trainer, SACConfig, PAPER, CPU``. Submodules: ``config``
(hyperparameters and presets), ``networks`` (flat-parameter actor and twin critics),
``buffer`` (replay), ``agent`` (the update and the horizon rule), ``trainer`` (env loop,
evaluation, checkpoints). Importing this package does not import torch; its names do.
"""

from __future__ import annotations

from ilflow_hub.lazy import lazy_exports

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

__getattr__, __all__ = lazy_exports(__name__, _EXPORTS)

