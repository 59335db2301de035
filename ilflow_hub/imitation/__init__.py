"""IL-flOw policy learning: finite-horizon SAC against a pulled flow reward.

``run_policy`` (``ilflow policy train``: a :class:`PolicyRunConfig` in a run directory; ``train_policy``
is its keyword form) and ``evaluate_run``/``evaluate_artifact`` (``ilflow policy eval``); a run's ``run.json`` reads back
as a :class:`PolicyRun`.
Importing this package imports no torch; its names do.
"""

from __future__ import annotations

from ilflow_hub.lazy import lazy_exports

_EXPORTS = {
    "PolicyRunConfig": "config",
    "PolicyRun": "run",
    "run_policy": "train",
    "train_policy": "train",
    "evaluate_run": "run",
    "evaluate_artifact": "run",
}

__getattr__, __all__ = lazy_exports(__name__, _EXPORTS)

