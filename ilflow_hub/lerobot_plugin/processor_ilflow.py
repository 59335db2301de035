"""LeRobot pre/post-processors for ``"ilflow_flow"`` rewards: no normalization, only device moves.

The flow standardizes states with the statistics it was trained with, so LeRobot's
dataset-statistics normalizer must not touch them first.
"""

from __future__ import annotations

from typing import Any

import torch

from lerobot.processor import (
    DeviceProcessorStep,
    PolicyAction,
    PolicyProcessorPipeline,
    policy_action_to_transition,
    transition_to_policy_action,
)

from ilflow_hub.lerobot_plugin.configuration_ilflow import IlflowFlowConfig


def make_ilflow_flow_pre_post_processors(
    config: IlflowFlowConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    """The pipelines LeRobot's ``make_reward_pre_post_processors`` finds by name for this type.

    Args:
        config: the reward's config (its ``device``).
        dataset_stats: ignored; the flow carries its own standardization statistics.
    """
    pre = PolicyProcessorPipeline(steps=[DeviceProcessorStep(device=config.device)],
                                  name="ilflow_flow_preprocessor")
    post = PolicyProcessorPipeline(steps=[DeviceProcessorStep(device="cpu")], name="ilflow_flow_postprocessor",
                                   to_transition=policy_action_to_transition, to_output=transition_to_policy_action)
    return pre, post
