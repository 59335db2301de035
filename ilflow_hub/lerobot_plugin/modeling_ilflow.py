"""LeRobot reward model wrapping :class:`~ilflow_hub.reward.FlowRewardModel` (type ``"ilflow_flow"``).

LeRobot's ``make_reward_model`` finds :class:`IlflowFlowRewardModel` by its naming
convention (``IlflowFlowConfig`` in ``configuration_ilflow`` → ``IlflowFlowRewardModel``
in ``modeling_ilflow``) and calls :meth:`IlflowFlowRewardModel.from_pretrained`, which
reads ilflow's own artifact with ilflow's loader and its checks (never a pickle).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from lerobot.configs import FeatureType, PolicyFeature
from lerobot.rewards.pretrained import PreTrainedRewardModel
from lerobot.utils.constants import OBS_STATE

from ilflow_hub.errors import IlflowError
from ilflow_hub.lerobot_plugin.configuration_ilflow import IlflowFlowConfig

#: LeRobot's padding flags for ``observation.state`` (B, 2): True where s' lies past the episode.
OBS_STATE_IS_PAD = OBS_STATE + "_is_pad"


class IlflowFlowRewardModel(PreTrainedRewardModel):
    """IL-flOw's training reward of one form behind LeRobot's reward-model API.

    :meth:`compute_reward` returns what ``ilflow policy train`` labels transitions with and
    ``FlowReward`` gives per step (:class:`~ilflow_hub.reward.shaping.LearnedReward`): the
    artifact's default form unless the config names another. Zero-shot from LeRobot's side:
    the flow is fitted by ``ilflow reward train``, so ``lerobot-train`` does not train it.

    Args:
        config: the scoring knobs (``form``, ``h``, ``state_weight``) and where the artifact lives.
        flow_reward: the loaded artifact; :meth:`from_pretrained` supplies it.
        **kwargs: what ``make_reward_model`` and ``from_pretrained`` forward (``dataset_stats``,
            ``dataset_meta``, download options); unused: the flow carries its own standardization.
    """

    name = "ilflow_flow"
    config_class = IlflowFlowConfig

    def __init__(self, config: IlflowFlowConfig, flow_reward=None, **kwargs: Any):
        from ilflow_hub.reward.shaping import LearnedReward

        super().__init__(config)
        if flow_reward is None:
            raise IlflowError("ilflow_flow: set pretrained_path to a reward artifact (a folder or user/name); "
                              "train one with `ilflow reward train`")
        self.flow_reward = flow_reward
        self.flow = flow_reward.flow  # submodules, so LeRobot's .to(), .eval() and state_dict() reach the weights
        if flow_reward.contrast is not None:
            self.contrast = flow_reward.contrast
        self.state_dim = int(flow_reward.config["state_dim"])
        if config.h > flow_reward.h_max:
            raise IlflowError(f"ilflow_flow: h = {config.h} is above the h_max {flow_reward.h_max} the flow was "
                              f"trained on ({flow_reward.source})")
        try:
            self.learned = LearnedReward.of(flow_reward, config.form, state_weight=config.state_weight,
                                            option="state_weight")
            self.learned.check_h(config.h, option="h")
        except IlflowError as e:
            raise IlflowError(f"ilflow_flow: {e}") from e
        config.input_features = {OBS_STATE: PolicyFeature(type=FeatureType.STATE, shape=(self.state_dim,))}
        config.output_features = {"reward": PolicyFeature(type=FeatureType.REWARD, shape=(1,))}

    def train(self, mode: bool = True) -> IlflowFlowRewardModel:
        """LeRobot's mode switch; the flows stay in eval mode: they were fitted by ``ilflow reward
        train`` and are never trained here, and a training-mode pass would run their spectral
        norm's power iteration, rewriting its buffers and so the reward."""
        super().train(mode)
        self.flow.eval()
        if self.flow_reward.contrast is not None:
            self.contrast.eval()
        return self

    @property
    def form(self) -> str:
        """The reward form :meth:`compute_reward` scores with."""
        return self.learned.form

    @classmethod
    def from_pretrained(
        cls,
        pretrained_name_or_path: str | Path,
        *,
        config: IlflowFlowConfig | None = None,
        revision: str | None = None,
        **kwargs: Any,
    ) -> IlflowFlowRewardModel:
        """Load an ilflow reward artifact (a folder, or ``user/name`` on the Hub at ``revision``), in eval mode.

        LeRobot's other download options (``token``, ``cache_dir``, ...) are not used:
        the Hub is reached through ``huggingface_hub``'s environment, as everywhere in ilflow.
        """
        from ilflow_hub.hub import resolve
        from ilflow_hub.reward import FlowRewardModel

        ref = str(pretrained_name_or_path)
        if revision and not Path(ref).expanduser().exists():
            ref = f"{ref}@{revision}"
        path = resolve(ref, kind="model").path
        flow_reward = FlowRewardModel.from_pretrained(path)
        if config is None:
            config = _saved_config(path) or IlflowFlowConfig()
            config.pretrained_path, config.pretrained_revision = str(pretrained_name_or_path), revision
        model = cls(config, flow_reward, **kwargs)
        return model.to(config.device).eval()

    def _save_pretrained(self, save_directory: Path) -> None:
        # ilflow's artifact format (so ilflow and LeRobot both load what LeRobot saves),
        # then LeRobot's config.json with this model's scoring knobs.
        self.flow_reward.save_pretrained(save_directory)
        self.config._save_pretrained(save_directory)

    def compute_reward(self, batch: dict[str, Tensor]) -> Tensor:
        """Training rewards ``(B,)`` of the form, for the transitions in ``batch[OBS_STATE]``
        ``(B, 2, d)`` = ``(s, s')``.

        That is the layout a LeRobot dataset yields with this config's
        ``observation_delta_indices`` ``[0, 1]``. Where ``batch["observation.state_is_pad"]``
        ``(B, 2)`` marks s' as padding (an episode's last frame: no transition) the reward is
        the config's ``pad_reward`` (0 unless set).
        """
        states = batch.get(OBS_STATE)
        if states is None:
            raise IlflowError(f"ilflow_flow: the batch has no {OBS_STATE!r}; it needs (s, s') as "
                              f"(B, 2, {self.state_dim})")
        states = torch.as_tensor(states)
        if states.ndim != 3 or states.shape[1:] != (2, self.state_dim):
            raise IlflowError(f"ilflow_flow: {OBS_STATE} has shape {tuple(states.shape)}, expected (B, 2, "
                              f"{self.state_dim}) = (s, s'); load the dataset with delta_timestamps from "
                              "this config's observation_delta_indices [0, 1]")
        with torch.no_grad():
            reward = self.learned(states[:, 0], states[:, 1], self.config.h)
        pad = batch.get(OBS_STATE_IS_PAD)
        if pad is not None:
            reward = reward.masked_fill(torch.as_tensor(pad, dtype=torch.bool)[:, 1].to(reward.device),
                                        float(self.config.pad_reward))
        return reward


def _saved_config(path: Path) -> IlflowFlowConfig | None:
    """The LeRobot config a format-2 artifact carries in ``config.json`` (None for format 1)."""
    from ilflow_hub.jsonfile import read_json
    from ilflow_hub.reward.model import LEROBOT_CONFIG_FILE, LEROBOT_TYPE

    file = Path(path) / LEROBOT_CONFIG_FILE
    if not file.is_file():
        return None  # no LeRobot config to read (the reward's own loading names what is wrong)
    try:
        saved = read_json(file)
    except IlflowError as strict:  # torn JSON, or NaN: refused in a LeRobot config, not read as "none"
        lenient = read_json(file, nonfinite_ok=("$",))  # a format-1 config.json (ilflow's) may hold NaN
        if isinstance(lenient, dict) and lenient.get("type") == LEROBOT_TYPE:
            raise strict from None
        return None
    if not isinstance(saved, dict) or saved.get("type") != LEROBOT_TYPE:
        return None
    try:
        config = IlflowFlowConfig.from_pretrained(path)
    except Exception as e:  # draccus raises its own parsing errors: one line, naming the file
        raise IlflowError(f"{Path(path) / LEROBOT_CONFIG_FILE}: not a valid {LEROBOT_TYPE} config ({e})") from e
    return config
