"""IL-flOw flow rewards as a LeRobot reward-model plugin (type ``"ilflow_flow"``).

LeRobot's triad: ``configuration_ilflow`` (:class:`IlflowFlowConfig`, registered with
``@RewardModelConfig.register_subclass("ilflow_flow")``), ``modeling_ilflow``
(:class:`IlflowFlowRewardModel`, found by LeRobot's naming convention) and
``processor_ilflow`` (``make_ilflow_flow_pre_post_processors``). Touching any name
below registers the type, and so does LeRobot's ``--*.discover_packages_path=
ilflow_hub.lerobot_plugin`` (it imports every submodule)::

    from lerobot.rewards import make_reward_model, make_reward_model_config
    from ilflow_hub.lerobot_plugin import IlflowFlowConfig  # registers "ilflow_flow"

    model = make_reward_model(make_reward_model_config("ilflow_flow", pretrained_path="rewards/pendulum"))
    reward = model.compute_reward({"observation.state": states})  # states (B, 2, d): s, s'
    # policy training's reward of the artifact's default form; form="paper" in the config for the seed's

Names are imported lazily so that importing this package does not import LeRobot.
"""

from __future__ import annotations

from ilflow_hub.lazy import lazy_exports

_EXPORTS = {
    "IlflowFlowConfig": "ilflow_hub.lerobot_plugin.configuration_ilflow",
    "IlflowFlowRewardModel": "ilflow_hub.lerobot_plugin.modeling_ilflow",
    "make_ilflow_flow_pre_post_processors": "ilflow_hub.lerobot_plugin.processor_ilflow",
}

__getattr__, __all__ = lazy_exports(__name__, _EXPORTS)

