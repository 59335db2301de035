"""Flow reward models: the artifact, the gymnasium wrapper, training, scoring, calibration.

``FlowRewardModel`` (load/save, ``reward(s, s', h, state_weight)``), ``LearnedReward``
(a model under one form: the training reward every consumer computes), ``FlowReward``
(gymnasium wrapper replacing an env's reward; ``FlowRewardVector`` and
``FlowRewardVecEnv`` for gymnasium and SB3 vector envs), ``train_reward`` (demo set → artifact).
Names are imported lazily so that importing this package does not import torch.
"""

from __future__ import annotations

from ilflow_hub.lazy import lazy_exports

_EXPORTS = {
    "FlowRewardModel": "ilflow_hub.reward.model",
    "FlowReward": "ilflow_hub.reward.wrapper",
    "FlowRewardVector": "ilflow_hub.reward.wrapper",
    "FlowRewardVecEnv": "ilflow_hub.reward.wrapper",
    "train_reward": "ilflow_hub.reward.fit",
    "score_episodes": "ilflow_hub.reward.score",
    "RewardShaping": "ilflow_hub.reward.shaping",
    "LearnedReward": "ilflow_hub.reward.shaping",
}

__getattr__, __all__ = lazy_exports(__name__, _EXPORTS)

