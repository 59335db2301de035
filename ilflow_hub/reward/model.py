"""The reward artifact: a noise-conditioned flow saved as ``model.safetensors`` + two JSON files.

LeRobot's vocabulary: :meth:`FlowRewardModel.save_pretrained` / :meth:`from_pretrained`.
From format 2 on, ``config.json`` is LeRobot's reward-model config (``"type":
"ilflow_flow"`` and its scoring knobs), so ``RewardModelConfig.from_pretrained(dir)``
reads it, and ilflow's own config (the flow, the data, the calibration, the audit)
lives in ``ilflow_reward.json``. Format 3 lets the contrast flow be a state-only flow
(``transition_flow: false``: format 2 also fitted a conditional flow nothing read).
Format-1 and format-2 artifacts still load, and so do rewards trained with the research
forms' reference flow (``reference.`` tensors, ``--reference`` until it left): checked
like every tensor, then left out (no product form reads it).
Loading reads safetensors and JSON only (never a pickle) and checks everything before
it builds anything: the format version, that no pickle-capable file sits beside the
weights, that every tensor the config implies is there with its shape and finite.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from ilflow_hub import __version__
from ilflow_hub.atomic import atomic_write_bytes, atomic_write_text
from ilflow_hub.errors import IlflowError

FORMAT = "ilflow-flow-reward"
FORMAT_VERSION = 3
MODEL_FILE = "model.safetensors"
CONFIG_FILE = "ilflow_reward.json"  # ilflow's config (format 2 on)
LEROBOT_CONFIG_FILE = "config.json"  # LeRobot's reward-model config (format 2 on); ilflow's in format 1
LEROBOT_TYPE = "ilflow_flow"
NORMALIZATION_KEYS = ("state_mean", "state_std")
REFERENCE_PREFIX = "reference."  # the research forms' reference flow in older artifacts: checked, never built
CONTRAST_PREFIX = "contrast."  # tensors of the optional flow of degenerate behaviour (form `contrast`)
MAX_STATE_DIM = 1 << 20


def _config_schema() -> dict:
    """The JSON Schema of ilflow's config (``ilflow_reward.json``; ``config.json`` in format 1):
    the fields loading and shaping read, with their types and ranges."""
    from ilflow_hub.flow.config import FLOW_CONFIG_SCHEMA
    from ilflow_hub.reward.shaping import SHAPING_SCHEMA

    side_flow = {"type": ["object", "null"], "required": ["flow"], "properties": {"flow": FLOW_CONFIG_SCHEMA}}
    numbers = {"type": "object", "additionalProperties": {"type": ["number", "null"]}}
    return {
        "type": "object",
        "required": ["env_id", "state_dim", "state_names", "h_max", "flow"],
        "properties": {
            "env_id": {"type": "string"},
            "state_dim": {"type": "integer", "minimum": 1, "maximum": MAX_STATE_DIM},
            "state_names": {"type": "array", "items": {"type": "string"}},
            "h_max": {"type": "number", "minimum": 0},
            "noise": {"type": "string"},
            "increment": {"type": "boolean"},
            "has_state_flow": {"type": "boolean"},
            "default_state_weight": {"type": "number"},
            "flow": FLOW_CONFIG_SCHEMA,
            "reference": side_flow,  # older artifacts only
            "contrast": side_flow,
            "normalization": {"type": "object", "properties": {
                k: {"type": "array", "items": {"type": "number"}} for k in NORMALIZATION_KEYS}},
            "dataset": {"type": "object"},
            "training": {"type": "object"},
            "calibration": {"type": "object", "properties": {
                "expert": numbers, "random": numbers, "zero_action": numbers, "figure": {"type": "object"}}},
            "shaping": {"type": "object", "additionalProperties": SHAPING_SCHEMA},
            "default_form": {"type": "string"},
            "audit": {"type": "object"},
        },
    }


CONFIG_SCHEMA = _config_schema()
# Records of how a reward was made: NaN may stand in them (a Spearman correlation of a
# constant sequence); everywhere else ilflow_reward.json holds finite numbers only. (The
# reference flow's records are those of older artifacts.)
DESCRIPTIVE = ("$.dataset", "$.training", "$.calibration.figure", "$.audit", "$.reference.training",
               "$.contrast.training", "$.reference.data", "$.contrast.data")


class FlowRewardModel:
    """IL-flOw's reward: ``log p̃(s'|s,h)``, with the state flow ``log p̃(s'|h)`` and the flow
    of degenerate behaviour ``log p̃_D(s'|h)`` that the default form ``contrast`` reads.

    Args:
        flow: the trained :class:`~ilflow_hub.flow.NoiseConditionedFlow`.
        env_id: the env whose states it models.
        state_names: names of the d state dimensions.
        dataset: where the training transitions came from (id, commit, episodes, returns).
        training: how it was fitted (epochs, seconds, log-likelihoods).
        calibration: the numbers policy training's shaping reads, and the figure's.
        contrast: the state flow of degenerate behaviour (form ``contrast``), or None.
        contrast_info: what it was fitted on, and how.
    """

    def __init__(self, flow, *, env_id: str, state_names: list[str], dataset: dict | None = None,
                 training: dict | None = None, calibration: dict | None = None, source: str | None = None,
                 contrast=None, contrast_info: dict | None = None):
        self.flow = flow.eval()
        self.flow.requires_grad_(False)
        self.contrast = contrast.eval().requires_grad_(False) if contrast is not None else None
        self.config = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "library": "ilflow-hub",
            "library_version": __version__,
            "env_id": env_id,
            "state_dim": int(flow.dim),
            "state_names": list(state_names),
            "h_max": float(flow.config.h_max),
            "noise": flow.config.noise,
            "increment": bool(flow.config.increment),
            "has_state_flow": bool(flow.has_state_flow),
            "default_state_weight": 0.0,
            "flow": flow.config.to_dict(),
            "dataset": dataset or {},
            "training": training or {},
            "calibration": calibration or {},
        }
        if contrast is not None:
            self.config["contrast"] = {"flow": contrast.config.to_dict(), **(contrast_info or {})}
        self.source = source

    @property
    def has_state_flow(self) -> bool:
        return bool(self.flow.has_state_flow)

    @property
    def h_max(self) -> float:
        return float(self.config["h_max"])

    def log_prob(self, s, s_next, h) -> Tensor:
        """``log p̃(s'|s,h)``, shape ``(N,)``, for states ``(N, d)`` and ``h`` scalar or ``(N,)``."""
        with torch.no_grad():
            return self.flow.log_prob(s, s_next, h)

    def state_log_prob(self, s_next, h) -> Tensor:
        """``log p̃(s'|h)``, shape ``(N,)``; needs the state flow."""
        with torch.no_grad():
            return self.flow.state_log_prob(s_next, h)

    @property
    def has_contrast(self) -> bool:
        return self.contrast is not None

    def contrast_log_prob(self, s_next, h) -> Tensor:
        """``log p̃_D(s'|h)``: the state density of degenerate behaviour (random, zero and
        small actions from the resets), shape ``(N,)``."""
        if self.contrast is None:
            raise IlflowError(f"reward {self.source or ''}: has no flow of degenerate behaviour (form `contrast`); "
                              "retrain it with `ilflow reward train`")
        with torch.no_grad():
            return self.contrast.state_log_prob(s_next, h)

    def reward(self, s, s_next, h, state_weight: float = 0.0, conditional_weight: float = 1.0,
               contrast_weight: float = 0.0) -> Tensor:
        """``c · log p̃(s'|s,h) + w · log p̃(s'|h) − k · log p̃_D(s'|h)``; ``(N,)``.

        ``c = 1, w = 0`` is the paper's reward (``w > 0`` adds its state-density term);
        ``c = 0, w = k = 1`` is the log density ratio of expert states to states of
        degenerate behaviour (form ``contrast``).
        """
        if contrast_weight:
            base = self.reward(s, s_next, h, state_weight, conditional_weight)
            return base - contrast_weight * self.contrast_log_prob(s_next, h)
        if not state_weight:  # the paper's reward: skip the state flow's half of the work
            return conditional_weight * self.log_prob(s, s_next, h)
        if not self.has_state_flow:
            raise IlflowError("this reward has no state-density flow; use state_weight=0 or retrain with --state-flow")
        with torch.no_grad():
            if not conditional_weight:
                return state_weight * self.flow.log_probs(s, s_next, h, slice(1, 2))[0]
            lp = self.flow.log_probs(s, s_next, h)
        return conditional_weight * lp[0] + state_weight * lp[1]

    # ── artifact ───────────────────────────────────────────────────────

    def lerobot_config(self) -> dict:
        """LeRobot's ``config.json``: what ``RewardModelConfig.from_pretrained`` decodes
        (the ``ilflow_flow`` type with this reward's default form and feature shapes)."""
        return {
            "type": LEROBOT_TYPE,
            "input_features": {"observation.state": {"type": "STATE", "shape": [int(self.config["state_dim"])]}},
            "output_features": {"reward": {"type": "REWARD", "shape": [1]}},
            "device": "cpu",
            "form": self.config.get("default_form"),  # the form compute_reward scores with, named
            "h": 0.0,
            "state_weight": None,
            "pad_reward": 0.0,
        }

    def save_pretrained(self, directory: str | Path) -> Path:
        """Write ``model.safetensors``, ``ilflow_reward.json`` and LeRobot's ``config.json``
        into ``directory`` (each atomically)."""
        from safetensors.torch import save

        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        tensors = {k: v.detach().contiguous().clone() for k, v in self.flow.state_dict().items()}
        if self.contrast is not None:
            tensors.update({CONTRAST_PREFIX + k: v.detach().contiguous().clone()
                            for k, v in self.contrast.state_dict().items()})
        # The standardization statistics live in the weights; config.json repeats them so a
        # reader can check compatibility without torch (from_pretrained checks they agree).
        self.config["normalization"] = {k: tensors[k].double().tolist() for k in NORMALIZATION_KEYS}
        self.config["format_version"] = FORMAT_VERSION  # a format-1 model is saved in today's format
        atomic_write_bytes(directory / MODEL_FILE, save(tensors, metadata={"format": FORMAT}))
        atomic_write_text(directory / CONFIG_FILE, json.dumps(self.config, indent=2, default=_json_default) + "\n")
        atomic_write_text(directory / LEROBOT_CONFIG_FILE, json.dumps(self.lerobot_config(), indent=2) + "\n")
        return directory

    @classmethod
    def from_pretrained(cls, directory: str | Path) -> FlowRewardModel:
        """Load and check an artifact directory; the model comes back in eval mode.

        The config is checked against :data:`CONFIG_SCHEMA`, and the tensor shapes it implies
        against the safetensors header, before any flow is built.
        """
        from ilflow_hub.flow import FlowConfig, NoiseConditionedFlow
        from ilflow_hub.safeload import check_tensors, load_tensors, open_artifact

        # format 1 kept ilflow's config in config.json; anything named ilflow_reward.json (even
        # a FIFO or a directory) is the one to read, and to name in errors
        name = CONFIG_FILE if os.path.lexists(Path(directory) / CONFIG_FILE) else LEROBOT_CONFIG_FILE
        directory, cfg, header = open_artifact(directory, what="reward model", fmt=FORMAT, version=FORMAT_VERSION,
                                               config_name=name, schema=CONFIG_SCHEMA, nonfinite_ok=DESCRIPTIVE)
        if name == LEROBOT_CONFIG_FILE and cfg.get("format_version") != 1:
            raise IlflowError(f"{directory}: missing {CONFIG_FILE} (format {cfg.get('format_version')} keeps "
                              f"ilflow's config there)")
        model_file, config_file = directory / MODEL_FILE, directory / name
        try:
            flow_config = FlowConfig.from_dict(cfg["flow"])
        except IlflowError as e:
            raise IlflowError(f"{config_file}: {e}") from e
        dim, names = cfg["state_dim"], list(cfg["state_names"])
        if len(names) != dim:
            raise IlflowError(f"{config_file}: {len(names)} state_names for state_dim {dim}")

        def side_config(key: str) -> FlowConfig | None:
            """The contrast (or an older artifact's reference) flow's config (None where it has none)."""
            if cfg.get(key) is None:
                return None
            try:
                return FlowConfig.from_dict(cfg[key]["flow"])
            except IlflowError as e:
                raise IlflowError(f"{config_file}: bad {key} flow config ({e})") from e

        reference_config, contrast_config = side_config("reference"), side_config("contrast")
        if not flow_config.transition_flow:
            raise IlflowError(f"{config_file}: the reward's flow has no transition flow (transition_flow false)")
        if contrast_config is not None and not contrast_config.state_flow:
            raise IlflowError(f"{config_file}: the contrast flow has no state-density flow")
        if bool(cfg.get("has_state_flow", flow_config.state_flow)) != flow_config.state_flow:
            raise IlflowError(f"{config_file}: has_state_flow disagrees with the flow config")
        for key in ("h_max", "noise"):  # what the consumers read, beside what the flow was trained with
            if key in cfg and cfg[key] != getattr(flow_config, key):
                raise IlflowError(f"{config_file}: {key} {cfg[key]!r} disagrees with the flow config's "
                                  f"{getattr(flow_config, key)!r}")
        # shapes from the configs alone, compared with the header before anything is allocated
        expected = NoiseConditionedFlow.tensor_shapes(flow_config, dim)
        for prefix, side in ((REFERENCE_PREFIX, reference_config), (CONTRAST_PREFIX, contrast_config)):
            if side is not None:
                expected.update({prefix + k: v for k, v in NoiseConditionedFlow.tensor_shapes(side, dim).items()})
        check_tensors(model_file, header, expected, config_name=name)
        tensors = load_tensors(model_file)
        # the flows divide by these and take their logs: a zero or negative one scores NaN, silently
        from ilflow_hub.flow.model import STAT_NAMES

        scales = sorted(k for k, v in tensors.items() if k.rsplit(".", 1)[-1] in STAT_NAMES
                        and k.endswith(("_std", "_var")) and not bool((v > 0).all()))
        if scales:
            raise IlflowError(f"{model_file}: {', '.join(scales[:3])} must be > 0 everywhere (a scale of the "
                              "states or targets); the file is corrupt or was edited")
        for key, values in (cfg.get("normalization") or {}).items():
            if key in tensors and (len(values) != dim or not np.allclose(
                    np.asarray(values, np.float64), tensors[key].double().numpy(), rtol=1e-6, atol=1e-9)):
                raise IlflowError(f"{config_file}: normalization {key} disagrees with {MODEL_FILE}")

        placeholder = {"state_mean": np.zeros(dim), "state_std": np.ones(dim), "target_mean": np.zeros(dim),
                       "target_var": np.ones(dim), "state_target_mean": np.zeros(dim), "state_target_var": np.ones(dim)}

        def built(config: FlowConfig | None, prefix: str) -> NoiseConditionedFlow | None:
            if config is None:
                return None
            flow = NoiseConditionedFlow(config, dim, placeholder)
            own = {k: v for k, v in tensors.items() if k.startswith(prefix)} if prefix else \
                {k: v for k, v in tensors.items() if not k.startswith((REFERENCE_PREFIX, CONTRAST_PREFIX))}
            flow.load_state_dict({k.removeprefix(prefix): v for k, v in own.items()})
            return flow.eval().requires_grad_(False)

        model = cls.__new__(cls)
        model.flow = built(flow_config, "")
        model.contrast = built(contrast_config, CONTRAST_PREFIX)
        # An older artifact's reference flow (read only by the research forms) is checked
        # above and left out here; so is its config, so that saving this model again names
        # only the tensors it writes.
        cfg.pop("reference", None)
        model.config = cfg
        model.source = str(directory)
        return model

    def check_env(self, env_id: str, state_dim: int) -> None:
        """Refuse an env whose id or state dimension is not this reward's."""
        if self.config.get("env_id") and self.config["env_id"] != env_id:
            raise IlflowError(f"{self.source}: reward was trained on {self.config['env_id']} demos, not {env_id}; "
                              f"pass --env {self.config['env_id']}")
        if int(self.config["state_dim"]) != int(state_dim):
            raise IlflowError(f"{self.source}: reward models {self.config['state_dim']}-dim states, "
                              f"{env_id} has {state_dim}")


def load_reward(ref: str):
    """Resolve ``ref`` (path or ``user/name[@rev]``) to a loaded reward model and its pin."""
    from ilflow_hub.hub import resolve
    from ilflow_hub.reward import FlowRewardModel

    pulled = resolve(ref, kind="model")
    model = FlowRewardModel.from_pretrained(pulled.path)
    pin = pulled.pin()
    if pulled.repo_id is None:  # a local folder has no commit: its weights' hash tells a later reader it is the same
        pin["sha256"] = weights_sha256(pulled.path)
    return model, pin


def weights_sha256(folder: str | os.PathLike) -> str:
    """The SHA-256 of a reward folder's ``model.safetensors``: a local reward's identity in a run's pin."""
    import hashlib

    digest = hashlib.sha256()
    with open(Path(folder) / MODEL_FILE, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _json_default(v):
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    raise TypeError(f"not JSON serializable: {type(v).__name__}")
