"""LeRobot config for IL-flOw flow rewards: registers the reward-model type ``"ilflow_flow"``."""

from __future__ import annotations

import math
from dataclasses import dataclass

from lerobot.configs.rewards import RewardModelConfig

from ilflow_hub.errors import IlflowError


@RewardModelConfig.register_subclass("ilflow_flow")
@dataclass
class IlflowFlowConfig(RewardModelConfig):
    """How LeRobot scores transitions with an ilflow reward artifact.

    The artifact itself (``model.safetensors`` + ilflow's ``ilflow_reward.json``) is named
    by ``pretrained_path`` (a local folder or ``user/name``, with ``pretrained_revision``);
    everything about the flow is read from it, so only the scoring knobs live here. The
    artifact's ``config.json`` is this config, so ``RewardModelConfig.from_pretrained(dir)``
    returns it.

    Args:
        form: the reward form, ``contrast`` or ``paper``; ``None`` takes the artifact's
            default form, the one ``ilflow policy train`` trains with (an artifact's own
            ``config.json`` names it). :meth:`compute_reward` returns that form's training
            reward, the one ``FlowReward`` gives per step. Another name (one of the research
            forms that left ilflow-hub, say) is refused in one line.
        h: the noise level of the form ``paper`` (the one with the h-action), in ``[0, h_max]``
            of the artifact (0: the sharpest density); other forms are scored at h = 0 and
            refuse another.
        state_weight: w of the state-density term, a knob of ``form="paper"`` only (refused
            otherwise, also without a form: ``ℓ = log p̃(s'|s,h) + w · log p̃(s'|h)``); ``None`` is
            the form's own (0 for the paper).
        device: only ``"cpu"``: ilflow's flow evaluates on CPU tensors.
        pad_reward: the reward of a padded frame (``observation.state_is_pad``: s' lies past
            the episode's end, so there is no transition to score); 0 by default, so that
            sums and means over a batch stay finite. Read the ``_is_pad`` mask to drop them.
    """

    device: str | None = "cpu"
    form: str | None = None
    h: float = 0.0
    state_weight: float | None = None
    pad_reward: float = 0.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.device != "cpu":
            raise IlflowError(f"ilflow_flow: device {self.device!r} is not supported; ilflow's flow runs on 'cpu'")
        if not (math.isfinite(self.h) and self.h >= 0):
            raise IlflowError(f"ilflow_flow: h = {self.h} must be a finite noise level >= 0")
        if not math.isfinite(self.pad_reward):
            raise IlflowError(f"ilflow_flow: pad_reward = {self.pad_reward} must be finite")
        if self.form is not None:
            from ilflow_hub.reward.shaping import form_named

            if not (isinstance(self.form, str) and self.form):
                raise IlflowError(f"ilflow_flow: form = {self.form!r} must be the name of a reward form, or null for "
                                  "the reward's default")
            try:
                form_named(self.form)
            except IlflowError as e:
                raise IlflowError(f"ilflow_flow: {e}") from e
        if self.state_weight is not None and not math.isfinite(self.state_weight):
            raise IlflowError(f"ilflow_flow: state_weight = {self.state_weight} must be finite")

    @classmethod
    def from_pretrained(cls, pretrained_name_or_path, **kwargs) -> IlflowFlowConfig:
        """LeRobot's loader, through the base class: the file carries the ``type`` key that a
        subclass's draccus decoding would reject."""
        config = RewardModelConfig.from_pretrained(pretrained_name_or_path, **kwargs)
        if not isinstance(config, cls):
            raise IlflowError(f"{pretrained_name_or_path}: config.json is a {config.type!r} reward config, "
                              f"not {cls.__name__}")
        return config

    @property
    def observation_delta_indices(self) -> list[int]:
        # A reward scores a transition: LeRobot datasets then give observation.state as (s, s').
        return [0, 1]
