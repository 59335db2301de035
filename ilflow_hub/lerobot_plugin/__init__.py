"""IL-flOw flow rewards as a LeRobot reward-model plugin (type ``"ilflow_flow"``).

LeRobot's triad: ``configuration_ilflow`` (:class:`IlflowFlowConfig`, registered with
``@RewardModelConfig.register_subclass("ilflow_flow")``), ``modeling_ilflow``
(:class:`IlflowFlowRewardModel`, found by LeRobot's naming convention) and
``processor_ilflow`` (``make_ilflow_flow_pre_post_processors``). Importing this package
registers the type, and so does LeRobot's ``--*.discover_packages_path=
ilflow_hub.lerobot_plugin`` (it imports every submodule)::

    import ilflow_hub.lerobot_plugin  # registers "ilflow_flow"
    from lerobot.configs.rewards import RewardModelConfig
    from lerobot.rewards import make_reward_model

    config = RewardModelConfig.from_pretrained("rewards/pendulum")  # -> IlflowFlowConfig
    config.pretrained_path = "rewards/pendulum"
    reward = make_reward_model(config).compute_reward({"observation.state": states})  # (B, 2, d): s, s'

This package is the one place that imports LeRobot on import (the config class must be
registered before LeRobot decodes a ``config.json``); ``import ilflow_hub`` and every other
subpackage stay free of it. The model and processor classes load on first use.
"""

from __future__ import annotations

from ilflow_hub.lazy import lazy_exports
from ilflow_hub.lerobot_plugin.configuration_ilflow import IlflowFlowConfig  # noqa: F401  (registers the type)

_EXPORTS = {
    "IlflowFlowRewardModel": "ilflow_hub.lerobot_plugin.modeling_ilflow",
    "make_ilflow_flow_pre_post_processors": "ilflow_hub.lerobot_plugin.processor_ilflow",
}

_lazy_getattr, _lazy_names = lazy_exports(__name__, _EXPORTS)
__getattr__ = _lazy_getattr
__all__ = sorted(["IlflowFlowConfig", *_lazy_names])
