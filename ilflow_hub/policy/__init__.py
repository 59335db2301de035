"""The policy artifact, whoever trained it (``expert train``, ``policy train``, a Hub pull).

``save_policy`` / ``load_policy`` / ``Policy.act`` (the artifact: safetensors + JSON,
never a pickle), ``policy_config`` (what ``config.json`` records), ``evaluate_policy``
(deterministic returns from fixed seeds), ``policy_card_text`` (the model card).
Importing this package imports no torch; its names do.
"""

from __future__ import annotations

from ilflow_hub.lazy import lazy_exports

_EXPORTS = {
    "Policy": "artifact",
    "save_policy": "artifact",
    "load_policy": "artifact",
    "policy_config": "artifact",
    "evaluate_policy": "artifact",
    "policy_card_text": "card",
}

__getattr__, __all__ = lazy_exports(__name__, _EXPORTS)
