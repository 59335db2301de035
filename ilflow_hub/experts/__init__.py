"""Expert policies: the artifact format, training with SAC, and the bundled experts.

``save_policy`` / ``load_policy`` / ``Policy.act`` (artifact), ``train_expert`` (classic
SAC on the env reward), ``builtin_expert`` / ``manifest`` (what ships). Importing this
package imports no torch; its names do.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "Policy": "artifact",
    "save_policy": "artifact",
    "load_policy": "artifact",
    "policy_config": "artifact",
    "evaluate_policy": "artifact",
    "train_expert": "train",
    "builtin_expert": "bundled",
    "manifest": "bundled",
    "add_to_bundle": "bundled",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
