"""Expert policies: training with SAC on the env reward, the bundled experts, SB3 experts.

``train_expert`` (classic SAC on the env reward), ``builtin_expert`` / ``manifest`` (what
ships), ``load_sb3_policy`` (a Stable-Baselines3 ``.zip``, read without unpickling). The
artifact an expert is saved as lives in :mod:`ilflow_hub.policy` (its names
are re-exported here). Importing this package imports no torch; its names do.
"""

from __future__ import annotations

from ilflow_hub.lazy import lazy_exports

_EXPORTS = {
    "Policy": "ilflow_hub.policy.artifact",
    "save_policy": "ilflow_hub.policy.artifact",
    "load_policy": "ilflow_hub.policy.artifact",
    "policy_config": "ilflow_hub.policy.artifact",
    "evaluate_policy": "ilflow_hub.policy.artifact",
    "train_expert": "train",
    "builtin_expert": "bundled",
    "manifest": "bundled",
    "add_to_bundle": "bundled",
    "SB3Policy": "sb3",
    "load_sb3_policy": "sb3",
}

__getattr__, __all__ = lazy_exports(__name__, _EXPORTS)

