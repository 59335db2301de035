"""Expert policies: the artifact format, training with SAC, and the bundled experts.

``save_policy`` / ``load_policy`` / ``Policy.act`` (artifact), ``train_expert`` (classic
SAC on the env reward), ``builtin_expert`` / ``manifest`` (what ships). Importing this
package imports no torch; its names do.
"""

from __future__ import annotations

from ilflow_hub.lazy import lazy_exports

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

__getattr__, __all__ = lazy_exports(__name__, _EXPORTS)

