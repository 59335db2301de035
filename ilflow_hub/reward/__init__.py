"""Flow reward models: the artifact, the gymnasium wrapper, training, scoring, calibration.

``FlowRewardModel`` (load/save, ``reward(s, s', h, state_weight)``), ``FlowReward``
(gymnasium wrapper replacing an env's reward), ``train_reward`` (demo set → artifact).
Names are imported lazily so that importing this package does not import torch.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "FlowRewardModel": "ilflow_hub.reward.model",
    "FlowReward": "ilflow_hub.reward.wrapper",
    "train_reward": "ilflow_hub.reward.fit",
    "score_episodes": "ilflow_hub.reward.score",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'ilflow_hub.reward' has no attribute {name!r}")
