"""IL-flOw policy learning: finite-horizon SAC against a pulled flow reward.

``train_policy`` (``ilflow policy train``) and ``evaluate_run`` (``ilflow policy eval``).
Importing this package imports no torch; its names do.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "train_policy": "train",
    "evaluate_run": "evaluate",
    "RewardShaping": "shaping",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
