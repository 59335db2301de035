"""IL-flOw policy learning: finite-horizon SAC against a pulled flow reward.

``train_policy`` (``ilflow policy train``) and ``evaluate_run`` (``ilflow policy eval``).
Importing this package imports no torch; its names do.
"""

from __future__ import annotations

from ilflow_hub.lazy import lazy_exports

_EXPORTS = {
    "train_policy": "train",
    "evaluate_run": "run",
}

__getattr__, __all__ = lazy_exports(__name__, _EXPORTS)

