"""The research forms and the reference flow, kept for the probes beside this file.

ilflow-hub's product has two reward forms, ``contrast`` (the default) and ``paper``
(:mod:`ilflow_hub.reward.shaping`). The five measured on the way there left the package:
``state`` (the state density alone), ``fixed`` (state, no early termination), ``ratio``
(log p(s'|s) − log p_ref(s'|s) against a reference flow of uniform-random actions),
``strict`` (both densities, zero level at doing nothing) and ``guarded`` (ratio with a
state-density hinge); their numbers are in ``research/locomotion.md``. The probes that
measured them import what they need from here instead of the product: this module is a
copy of the product code as it was when they ran (ilflow-hub commit a4532ba), trimmed to
what the probes read, with the product's names so that only their imports changed:

- :class:`FlowRewardModel`: the product's reward artifact plus the reference flow
  (``reference.`` tensors), loaded and saved again;
- :class:`RewardShaping`, :data:`FORMS`, :func:`usable_forms`, :func:`shapings`: all seven forms;
- :func:`reference_transitions`: the reference flow's data;
- :func:`shaping_numbers`: the product's calibration plus the ratio and zero-action medians;
- :func:`trap_audit`, :func:`run_audit`: the trap audit under every form;
- :func:`load_run` (and :class:`RunFiles`): a run of any form, with its reward's reference flow.

Run the probes from the repository root, e.g. ``python research/probes/attach_reference.py``
(Python puts this folder on the path, so ``import research_forms`` finds this file).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import torch

from ilflow_hub.errors import IlflowError
from ilflow_hub.imitation.run import RunFiles, RunSetup
from ilflow_hub.reward import model as product
from ilflow_hub.reward.audit import AUDIT_SEED, H_GRID, _margin, audit_behaviours
from ilflow_hub.reward.fit import _medians, _transitions
from ilflow_hub.reward.fit import shaping_numbers as product_shaping_numbers

__all__ = ["FORMS", "FlowRewardModel", "RewardShaping", "RunFiles", "load_run", "reference_transitions",
           "run_audit", "shaping_numbers", "shapings", "trap_audit", "usable_forms"]

ZERO_LEVELS = ("random-hmax", "zero-action", "reference", "random-contrast")

FORMS: dict[str, dict] = {
    # IL-flOw as published: log p(s'|s,h), the agent chooses h, an alive-bonus floor.
    "paper": {"conditional_weight": 1.0, "state_weight": 0.0, "zero_level": "random-hmax", "h_action": True},
    # The state density alone, scored at h = 0; the paper's floor (a graded reward down to
    # random behaviour, still an alive bonus, but standing still scores 0.12 of an expert).
    "state": {"conditional_weight": 0.0, "state_weight": 1.0, "zero_level": "random-hmax", "h_action": False},
    # The state density at h = 0 over a fixed horizon: no early termination in training, so
    # no step is paid for surviving; a fallen body scores what the density says.
    "fixed": {"conditional_weight": 0.0, "state_weight": 1.0, "zero_level": "random-hmax", "h_action": False,
              "fixed_horizon": True},
    # The log density ratio of expert to reference transitions, log p(s'|s) − log p_ref(s'|s),
    # at h = 0: what the dynamics allow from s cancels, what the expert does remains. Zero
    # level 0 (as likely under non-expert behaviour), capped at the expert's median.
    "ratio": {"conditional_weight": 1.0, "state_weight": 0.0, "reference_weight": 1.0, "zero_level": "reference",
              "h_action": False},
    # Both densities at h = 0, zero level at doing nothing: only expert-like steps pay.
    "strict": {"conditional_weight": 1.0, "state_weight": 1.0, "zero_level": "zero-action", "h_action": False},
    # The ratio, guarded by the state density: ℓ = ratio + w · min(log p(s') − T, 0), with T the
    # held-out expert's median log p(s') minus HINGE_MARGIN nats. Inside the expert's states
    # it is the ratio; off them (where two extrapolating densities can fool the ratio: the
    # standing and lunging gaits RL found) it falls to the zero level, nat for nat.
    "guarded": {"conditional_weight": 1.0, "state_weight": 1.0, "reference_weight": 1.0, "zero_level": "reference",
                "h_action": False, "hinge_margin": 10.0},
    # The log density ratio of expert states to states of degenerate behaviour (uniform
    # random, zero and small actions from the resets), log p(s') − log p_D(s'), at h = 0.
    # Doing little scores below the expert by construction, and near-expert states stay
    # graded (a noisy hop above a stance). Zero level: uniform random's median; capped at
    # the expert's median.
    "contrast": {"conditional_weight": 0.0, "state_weight": 1.0, "contrast_weight": 1.0,
                 "zero_level": "random-contrast", "h_action": False},
}
DEFAULT_FORM = "contrast"
FALLBACK_FORM = "paper"  # the default for rewards without the contrast flow (or its calibration)
# The discount ``policy train`` uses with a form when none is given: the paper's objective is
# undiscounted (1.0); `contrast` was measured with 0.99 inside the horizon (the time feature
# kept, no bootstrap past T), the design that hops on Hopper-v5 (research/locomotion.md, section 18).
FORM_GAMMA = {"contrast": 0.99}


def default_gamma(form: str) -> float:
    """The discount of the measured design of ``form`` (1.0: the paper's, where none was measured)."""
    return FORM_GAMMA.get(form, 1.0)


def usable_forms(model) -> list[str]:
    """The names of :data:`FORMS` that ``model`` has the flows for."""
    return [name for name, spec in FORMS.items()
            if (not spec["state_weight"] or model.has_state_flow)
            and (not spec.get("reference_weight") or model.has_reference)
            and (not spec.get("contrast_weight") or getattr(model, "has_contrast", False))]


def shapings(model) -> dict[str, RewardShaping]:
    """The shaping of every form ``model`` can be trained with: its flows are there and its
    calibration is usable (a reward fitted for a few epochs may rank the expert below
    random under a ratio form, which is then left out)."""
    from ilflow_hub.errors import IlflowError

    out = {}
    for name in usable_forms(model):
        try:
            out[name] = RewardShaping.for_model(model, form=name)
        except IlflowError:
            continue
    return out


def default_form(model) -> str:
    """The form ``policy train`` and the wrapper use when none is named: ``contrast`` where
    the reward supports it (the only form measured to teach Hopper-v5 to hop,
    ``research/locomotion.md`` section 18), else the paper's."""
    return DEFAULT_FORM if DEFAULT_FORM in shapings(model) else FALLBACK_FORM


def _hinge(state, hinge):
    """``min(state − hinge, 0)`` for numpy arrays or torch tensors."""
    d = state - hinge
    return d.clamp(max=0.0) if hasattr(d, "clamp") else np.minimum(d, 0.0)


# A shaping as run.json and ilflow_reward.json hold it (RewardShaping.to_dict)
SHAPING_SCHEMA = {
    "type": "object",
    "required": ["floor", "scale"],
    "properties": {
        **{k: {"type": "number"} for k in ("floor", "scale", "state_weight", "conditional_weight", "reference_weight",
                                           "contrast_weight")},
        "cap": {"type": ["number", "null"]},
        "state_hinge": {"type": ["number", "null"]},
        "zero_level": {"type": "string"},
        "form": {"type": "string"},
        "h_action": {"type": "boolean"},
        "fixed_horizon": {"type": "boolean"},
    },
}


@dataclass(frozen=True)
class RewardShaping:
    """How a flow reward is turned into the training reward: weights, zero level, h-action.

    Args:
        floor: the zero level in log-prob units (an absorbing step is worth this).
        scale: positive divisor: an expert step is worth about 1.
        state_weight: w, the weight of ``log p̃(s'|h)``.
        conditional_weight: c, the weight of ``log p̃(s'|s,h)``.
        reference_weight: r, the weight of ``−log p̃_ref(s'|s,h)`` (the reference flow).
        contrast_weight: k, the weight of ``−log p̃_D(s'|h)`` (the flow of degenerate behaviour).
        cap: ``ℓ`` is clipped above at this value (None: not at all).
        zero_level: which calibration number set ``floor`` (one of :data:`ZERO_LEVELS`).
        h_action: whether the agent chooses h (otherwise h = 0).
        fixed_horizon: train without the env's early termination (Hopper, Walker2d): every
            step of the horizon is scored by the reward, so the zero level cannot act as
            an alive bonus (it only bounds the reward below). Evaluation keeps the env's rule.
        form: the name of the form in :data:`FORMS`, or ``custom``.
        state_hinge: if set, the state term is ``w · min(log p̃(s'|h) − state_hinge, 0)``
            (a penalty below this log-prob, nothing above) instead of ``w · log p̃(s'|h)``.
    """

    floor: float
    scale: float
    state_weight: float = 0.0
    conditional_weight: float = 1.0
    reference_weight: float = 0.0
    cap: float | None = None
    zero_level: str = "random-hmax"
    h_action: bool = True
    fixed_horizon: bool = False
    form: str = "custom"
    state_hinge: float | None = None
    contrast_weight: float = 0.0

    def __post_init__(self) -> None:
        from ilflow_hub.errors import IlflowError

        for name in ("floor", "scale", "state_weight", "conditional_weight", "reference_weight", "contrast_weight"):
            if not math.isfinite(getattr(self, name)):
                raise IlflowError(f"reward shaping: {name} must be a finite number, got {getattr(self, name)}")
        if self.scale <= 0:
            raise IlflowError(f"reward shaping: scale must be positive, got {self.scale}")
        if self.cap is not None and not (math.isfinite(self.cap) and self.cap > self.floor):
            raise IlflowError(f"reward shaping: cap must be a finite number above the floor, got {self.cap}")
        if min(self.state_weight, self.conditional_weight, self.reference_weight, self.contrast_weight) < 0:
            raise IlflowError(f"reward shaping: weights must be >= 0, got c={self.conditional_weight}, "
                              f"w={self.state_weight}")
        if self.state_hinge is not None and not math.isfinite(self.state_hinge):
            raise IlflowError(f"reward shaping: state_hinge must be a finite number, got {self.state_hinge}")
        if self.zero_level not in ZERO_LEVELS:
            raise IlflowError(f"reward shaping: zero level {self.zero_level!r} is not one of {', '.join(ZERO_LEVELS)}")

    def log_prob(self, model, s, s_next, h):
        """``ℓ`` (:meth:`combine`) of ``model`` for transitions (N, d); (N,)."""
        if self.state_hinge is None:
            return model.reward(s, s_next, h, state_weight=self.state_weight,
                                conditional_weight=self.conditional_weight, reference_weight=self.reference_weight,
                                contrast_weight=self.contrast_weight)
        base = model.reward(s, s_next, h, conditional_weight=self.conditional_weight,
                            reference_weight=self.reference_weight)
        return base + self.state_weight * _hinge(model.state_log_prob(s_next, h), self.state_hinge)

    def reward(self, model, s, s_next, h):
        """The training reward of ``model`` for transitions (N, d): :meth:`__call__` of
        :meth:`log_prob` (cap, zero level and scale applied); ``(N,)``. Policy training,
        evaluation, scoring and the gymnasium wrapper all go through this."""
        return self(self.log_prob(model, s, s_next, h))

    def combine(self, conditional, state, reference, contrast=0.0):
        """``ℓ = c · conditional + w · state' − r · reference − k · contrast`` from the four
        log-probs (any array type), with ``state' = min(state − state_hinge, 0)`` when the
        hinge is set."""
        state_term = state if self.state_hinge is None else _hinge(state, self.state_hinge)
        return (self.conditional_weight * conditional + self.state_weight * state_term
                - self.reference_weight * reference - self.contrast_weight * contrast)

    def __call__(self, log_prob):
        """``(max(ℓ, floor) − floor) / scale`` for numpy arrays or torch tensors."""
        from ilflow_hub.envs.absorbing import absorbing_reward

        if self.cap is not None:
            log_prob = log_prob.clamp(max=self.cap) if hasattr(log_prob, "clamp") else np.minimum(log_prob, self.cap)
        return absorbing_reward(log_prob, self.floor, self.scale)

    def episode_return(self, log_probs: np.ndarray, horizon: int) -> float:
        """Learned return of one episode over the full horizon (absorbing after the end).

        A shorter-than-horizon episode earns 0 per missing step in shaped units, which is
        ``floor`` per missing step in log-prob units.
        """
        del horizon  # the absorbing steps contribute exactly 0 after the shift
        return float(np.sum(self(np.asarray(log_probs, dtype=np.float64))))

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> RewardShaping:
        """Inverse of :meth:`to_dict`; runs written before a field existed get its old default."""
        from ilflow_hub.errors import IlflowError

        names = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise IlflowError(f"reward shaping: unknown fields {unknown}; written by a newer ilflow-hub?")
        return cls(**d)

    @classmethod
    def for_model(cls, model, state_weight: float | None = None, *, form: str | None = None,
                  conditional_weight: float | None = None, zero_level: str | None = None,
                  h_action: bool | None = None) -> RewardShaping:
        """The shaping of ``model`` for a named ``form``, with overrides.

        Without a form: :func:`default_form` (``contrast`` where the reward supports it),
        except that a ``state_weight`` alone selects the paper's form with that weight (the
        knob of ``ℓ = log p(s'|s,h) + w · log p(s'|h)``).

        ``calibration`` in the model's config holds medians per component: ``expert``
        (held-out expert transitions at h = 0: ``conditional_h0``, ``state_h0``), ``random``
        (uniform-random rollouts at h = h_max: ``conditional_hmax``, ``state_hmax``) and
        ``zero_action`` (zero-action rollouts at h = 0: ``conditional_h0``, ``state_h0``).
        The floor is ``c · conditional + w · state`` of the zero level's set, the expert
        level the same of the expert set, and the scale their difference.
        """
        from ilflow_hub.checks import state_weight as check_state_weight
        from ilflow_hub.errors import IlflowError

        name = form or (FALLBACK_FORM if state_weight is not None or conditional_weight is not None
                        else default_form(model))
        if name not in FORMS:
            raise IlflowError(f"reward form {name!r}: unknown; choose one of {', '.join(FORMS)}")
        spec = dict(FORMS[name])
        spec.setdefault("fixed_horizon", False)
        spec.setdefault("reference_weight", 0.0)
        spec.setdefault("contrast_weight", 0.0)
        margin = spec.pop("hinge_margin", None)
        overrides = {"state_weight": state_weight, "conditional_weight": conditional_weight,
                     "zero_level": zero_level, "h_action": h_action}
        changed = {k: v for k, v in overrides.items() if v is not None and v != spec[k]}
        spec.update(changed)
        c, w, r = float(spec["conditional_weight"]), float(spec["state_weight"]), float(spec["reference_weight"])
        check_state_weight("--state-weight", w)  # bounded, so the floor and scale below stay finite
        if r and not model.has_reference:
            raise IlflowError(f"reward {model.source or ''}: form {name!r} needs a reference flow, which this reward "
                              "lacks; give it one with research/probes/attach_reference.py")
        hinge = None
        if margin is not None and w:
            if not model.has_state_flow:
                raise IlflowError(f"reward {model.source or ''}: form {name!r} needs a state-density flow")
            try:
                hinge = float((model.config.get("calibration") or {})["expert"]["state_h0"]) - float(margin)
            except (KeyError, TypeError) as e:
                raise IlflowError(f"reward {model.source or ''}: ilflow_reward.json lacks the expert's state-density "
                                  "calibration; retrain it with `ilflow reward train`") from e
        if spec["zero_level"] == "random-contrast" or spec["contrast_weight"]:
            return cls._contrast(model, spec, name, changed)
        if spec["zero_level"] == "reference":
            if not (r and c == r and (w == 0 or hinge is not None)):
                raise IlflowError("reward form: the 'reference' zero level is for the log density ratio (c = r, and "
                                  "w = 0 unless the state term is a hinge)")
            try:
                level = c * float((model.config.get("calibration") or {})["expert"]["ratio_h0"])
            except (KeyError, TypeError) as e:
                raise IlflowError(f"reward {model.source or ''}: ilflow_reward.json lacks the expert's density-ratio "
                                  "calibration; give it one with research/probes/attach_reference.py") from e
            if not level > 0:
                raise IlflowError(f"reward {model.source or ''}: held-out expert transitions are not more likely "
                                  f"under the expert flow than the reference (median log ratio {level:.2f})")
            return cls(floor=0.0, scale=level, state_weight=w, conditional_weight=c, reference_weight=r, cap=level,
                       zero_level="reference", h_action=bool(spec["h_action"]),
                       fixed_horizon=bool(spec["fixed_horizon"]), form=name if not changed else "custom",
                       state_hinge=hinge)
        for label, v in (("--state-weight", w), ("conditional weight", c)):
            if not (math.isfinite(v) and v >= 0):
                raise IlflowError(f"{label} must be a finite number >= 0, got {v}")
        if c == 0 and w == 0:
            raise IlflowError("reward form: both weights are 0; the reward would be constant")
        if w and not model.has_state_flow:
            raise IlflowError(f"reward {model.source or ''}: has no state-density flow; a state weight needs one "
                              "(train it with --state-flow)")
        cal = model.config.get("calibration") or {}
        zero_key = {"random-hmax": ("random", "conditional_hmax", "state_hmax"),
                    "zero-action": ("zero_action", "conditional_h0", "state_h0")}[spec["zero_level"]]
        try:
            expert, zero = cal["expert"], cal[zero_key[0]]
            floor = c * float(zero[zero_key[1]]) + (w * float(zero[zero_key[2]]) if w else 0.0)
            level = c * float(expert["conditional_h0"]) + (w * float(expert["state_h0"]) if w else 0.0)
        except (KeyError, TypeError) as e:
            raise IlflowError(
                f"reward {model.config.get('source', '') or model.source or ''}: ilflow_reward.json lacks the calibration "
                f"numbers of zero level {spec['zero_level']!r} ({e}); retrain it with `ilflow reward train`"
            ) from e
        scale = max(level - floor, 1e-3)
        return cls(floor=floor, scale=scale, state_weight=w, conditional_weight=c, zero_level=spec["zero_level"],
                   h_action=bool(spec["h_action"]), fixed_horizon=bool(spec["fixed_horizon"]),
                   form=name if not changed else "custom")

    @classmethod
    def _contrast(cls, model, spec: dict, name: str, changed: dict) -> RewardShaping:
        """The `contrast` form: ``ℓ = log p̃(s') − log p̃_D(s')`` at h = 0, floor at uniform
        random's median, capped (and scaled) at the held-out expert's median."""
        from ilflow_hub.errors import IlflowError

        if not (spec["zero_level"] == "random-contrast" and spec["contrast_weight"] == spec["state_weight"] == 1.0
                and not spec["conditional_weight"] and not spec.get("reference_weight") and not spec["h_action"]):
            raise IlflowError("reward form 'contrast': it is log p(s') − log p_D(s') at h = 0 with its own zero "
                              "level; --state-weight and the other overrides do not apply")
        if not getattr(model, "has_contrast", False) or not model.has_state_flow:
            raise IlflowError(f"reward {model.source or ''}: form 'contrast' needs the state flow and the flow of "
                              "degenerate behaviour, which this reward lacks; retrain it with `ilflow reward train`")
        cal = model.config.get("calibration") or {}
        try:
            level = float(cal["expert"]["contrast_h0"])
            floor = float(cal["random"]["contrast_h0"])
        except (KeyError, TypeError, ValueError) as e:
            raise IlflowError(f"reward {model.source or ''}: ilflow_reward.json lacks the contrast calibration; "
                              "retrain it with `ilflow reward train`") from e
        if not level > floor:
            raise IlflowError(f"reward {model.source or ''}: held-out expert states are not more expert-like than "
                              f"uniform random ones under the contrast (medians {level:.2f} vs {floor:.2f})")
        return cls(floor=floor, scale=level - floor, state_weight=1.0, conditional_weight=0.0, contrast_weight=1.0,
                   cap=level, zero_level="random-contrast", h_action=False,
                   fixed_horizon=bool(spec["fixed_horizon"]), form=name if not changed else "custom")




# ── the reference flow in the reward artifact ──────────────────────────


class FlowRewardModel(product.FlowRewardModel):
    """The product's reward artifact with the research forms' reference flow ``p̃_ref(s'|s,h)``.

    The product loads an artifact's ``reference.`` tensors only to check them; this class
    builds them (:attr:`reference`, None where the artifact has none) and saves them again.
    """

    reference = None

    @classmethod
    def from_pretrained(cls, directory) -> FlowRewardModel:
        from safetensors.torch import load_file

        from ilflow_hub.flow import FlowConfig, NoiseConditionedFlow

        model = super().from_pretrained(directory)  # every check of the product's loader
        source = Path(model.source)
        config_file = source / (product.CONFIG_FILE if (source / product.CONFIG_FILE).exists()
                                else product.LEROBOT_CONFIG_FILE)
        side = json.loads(config_file.read_text()).get("reference")
        if side is not None:
            dim = int(model.config["state_dim"])
            placeholder = {k: np.zeros(dim) for k in ("state_mean", "target_mean", "state_target_mean")}
            placeholder.update({k: np.ones(dim) for k in ("state_std", "target_var", "state_target_var")})
            flow = NoiseConditionedFlow(FlowConfig.from_dict(side["flow"]), dim, placeholder)
            tensors = load_file(str(source / product.MODEL_FILE))
            flow.load_state_dict({k.removeprefix(product.REFERENCE_PREFIX): v for k, v in tensors.items()
                                  if k.startswith(product.REFERENCE_PREFIX)})
            model.reference = flow.eval().requires_grad_(False)
            model.config["reference"] = side
        return model

    def save_pretrained(self, directory):
        from safetensors.torch import load_file, save_file

        directory = super().save_pretrained(directory)
        if self.reference is not None:
            tensors = load_file(str(directory / product.MODEL_FILE))
            tensors.update({product.REFERENCE_PREFIX + k: v.detach().contiguous().clone()
                            for k, v in self.reference.state_dict().items()})
            save_file(tensors, str(directory / product.MODEL_FILE), metadata={"format": product.FORMAT})
        return directory

    @property
    def has_reference(self) -> bool:
        return self.reference is not None

    def reference_log_prob(self, s, s_next, h):
        """``log p̃_ref(s'|s,h)`` of the reference flow (non-expert behaviour), shape ``(N,)``."""
        if self.reference is None:
            raise IlflowError(f"reward {self.source or ''}: has no reference flow; give it one with "
                              "research/probes/attach_reference.py")
        with torch.no_grad():
            return self.reference.log_prob(s, s_next, h)

    def reward(self, s, s_next, h, state_weight: float = 0.0, conditional_weight: float = 1.0,
               reference_weight: float = 0.0, contrast_weight: float = 0.0):
        """``c · log p̃(s'|s,h) + w · log p̃(s'|h) − r · log p̃_ref(s'|s,h) − k · log p̃_D(s'|h)``; ``(N,)``."""
        base = super().reward(s, s_next, h, state_weight, conditional_weight, contrast_weight) \
            if (state_weight or conditional_weight or contrast_weight) else 0.0
        return base - reference_weight * self.reference_log_prob(s, s_next, h) if reference_weight else base


def load_run(files: RunFiles) -> RunSetup:
    """A run's setup whatever its form: its reward with the reference flow, its shaping of any form."""
    from ilflow_hub.hub import resolve

    run = files.read()
    model = FlowRewardModel.from_pretrained(resolve(run["reward"]["ref"], kind="model").path)
    # RunSetup reads env_id, h_max and shaping off its run; a research form's run.json is not a PolicyRun
    typed = SimpleNamespace(env_id=run["env_id"], h_max=run.get("h_max"), shaping=RewardShaping.from_dict(run["shaping"]))
    return RunSetup(files, typed, model)


# ── the reference flow's data ──────────────────────────────────────────

REFERENCE_SEED = 92_000  # action draws and reset seeds of the reference behaviour
RESET_EPISODES = 50


def planar_state_setter(env) -> Callable[[np.ndarray], np.ndarray] | None:
    """``put(obs) -> obs`` placing a planar MuJoCo walker in the state ``obs`` observes; None elsewhere.

    Returns the observation the env then reports (equal to ``obs`` up to float32 rounding).
    """
    base = env.unwrapped
    model = getattr(base, "model", None)
    if model is None or not hasattr(model, "nq") or not hasattr(base, "set_state"):
        return None
    nq, nv = int(model.nq), int(model.nv)
    if env.observation_space.shape != (nq - 1 + nv,) or not getattr(base, "_exclude_current_positions_from_observation",
                                                                    False):
        return None

    def put(obs: np.ndarray) -> np.ndarray:
        qpos = np.concatenate([[0.0], obs[: nq - 1]]).astype(np.float64)
        base.set_state(qpos, np.asarray(obs[nq - 1:], np.float64))
        return np.asarray(base._get_obs(), np.float32)

    return put


def reference_transitions(env_id: str, demo_states: np.ndarray, *, seed: int = REFERENCE_SEED,
                          reset_episodes: int = RESET_EPISODES) -> tuple[np.ndarray, np.ndarray, dict]:
    """Transitions ``(s, s')`` of uniform-random actions from the demo states and from resets.

    Args:
        env_id: the gymnasium env.
        demo_states: ``(N, d)`` states of the demos (one random action from each, where the
            env can be put in them).
        seed: seeds the action draws and the reset rollouts.
        reset_episodes: uniform-random rollouts from the env's resets.

    Returns:
        ``s, s_next`` (float32, ``(M, d)``) and a description for the reward's config.
    """
    from ilflow_hub.demos.collect import ResolvedPolicy, collect_episodes
    from ilflow_hub.envs.registry import make_env

    env = make_env(env_id)
    rng = np.random.default_rng(seed)
    s, s_next = [], []
    try:
        put = planar_state_setter(env)
        from_demos = 0
        if put is not None:
            low, high = env.action_space.low, env.action_space.high
            env.reset(seed=seed)
            for state in np.asarray(demo_states, np.float32):
                start = put(state)
                obs = env.unwrapped.step(rng.uniform(low, high).astype(np.float32))[0]
                s.append(start)
                s_next.append(np.asarray(obs, np.float32))
            from_demos = len(s)
        episodes = collect_episodes(env_id, reset_episodes, ResolvedPolicy(None, "random"), seed=seed + 1, env=env)
    finally:
        env.close()
    s_r = np.concatenate([ep.states[:-1] for ep in episodes])
    s_next_r = np.concatenate([ep.states[1:] for ep in episodes])
    s_all = np.concatenate([np.asarray(s, np.float32).reshape(-1, s_r.shape[1]), s_r])
    s_next_all = np.concatenate([np.asarray(s_next, np.float32).reshape(-1, s_r.shape[1]), s_next_r])
    keep = np.isfinite(s_all).all(1) & np.isfinite(s_next_all).all(1)
    info = {"behaviour": "uniform-random actions", "from_demo_states": int(from_demos),
            "from_resets": int(len(s_r)), "reset_episodes": reset_episodes, "seed": seed}
    return s_all[keep], s_next_all[keep], info



# ── calibration and trap audit under every form ────────────────────────

ZERO_ACTION_SEED = 91_000  # reset seeds of the zero-action rollouts (the "zero-action" zero level)
ZERO_ACTION_EPISODES = 10


def shaping_numbers(model, s_expert: np.ndarray, s_next_expert: np.ndarray, env_id: str) -> dict:
    """The product's calibration numbers, plus what the research forms read: the expert's
    median log density ratio (``ratio_h0``, with the reference flow) and the zero-action set."""
    from ilflow_hub.demos.collect import collect_episodes
    from ilflow_hub.envs.registry import make_env
    from ilflow_hub.reward.audit import zero_policy

    numbers = product_shaping_numbers(model, s_expert, s_next_expert, env_id)
    if model.has_reference:
        with torch.no_grad():
            ratio = (model.flow.log_prob(torch.from_numpy(s_expert), torch.from_numpy(s_next_expert), 0.0)
                     - model.reference_log_prob(torch.from_numpy(s_expert), torch.from_numpy(s_next_expert), 0.0))
        numbers["expert"]["ratio_h0"] = float(np.median(ratio.double().numpy()))
    env = make_env(env_id)
    try:
        zero_eps = collect_episodes(env_id, ZERO_ACTION_EPISODES, zero_policy(int(np.prod(env.action_space.shape))),
                                    seed=ZERO_ACTION_SEED, env=env)
    finally:
        env.close()
    zero = _medians(model, *_transitions(zero_eps), 0.0)
    numbers["zero_action"] = {"conditional_h0": zero["conditional"], "state_h0": zero.get("state"),
                              "episodes": ZERO_ACTION_EPISODES, "seed": ZERO_ACTION_SEED}
    return numbers


def _log_prob_grid(model, episodes, hs) -> list[np.ndarray]:
    """Per episode ``(H, 4, T)``: conditional, state, reference and contrast log-probs at every h (0 where absent)."""
    out = []
    for ep in episodes:
        s = torch.from_numpy(np.ascontiguousarray(ep.states[:-1], np.float32))
        s_next = torch.from_numpy(np.ascontiguousarray(ep.states[1:], np.float32))
        rows = []
        with torch.no_grad():
            for h in hs:
                lp = model.flow.log_probs(s, s_next, float(h)).double().numpy()
                state = lp[1] if len(lp) > 1 else np.zeros_like(lp[0])
                ref = model.reference_log_prob(s, s_next, float(h)).double().numpy() if model.has_reference \
                    else np.zeros_like(lp[0])
                deg = model.contrast_log_prob(s_next, float(h)).double().numpy() \
                    if getattr(model, "has_contrast", False) else np.zeros_like(lp[0])
                rows.append(np.stack([lp[0], state, ref, deg]))
        out.append(np.stack(rows))
    return out


def trap_audit(model, forms: dict, sets: dict, *, h_grid=H_GRID) -> dict:
    """Score each behaviour of ``sets`` under each reward form of ``forms`` (name → RewardShaping).

    Returns a JSON-ready dict: the h grid, per behaviour its episode count, mean length
    and env return, and per form the shaping, the median shaped per-step reward at each
    h, the mean best-h per-step reward, the full-horizon learned return (at the best h
    per step when the form has the h-action, else at h = 0) and the trap margin.
    """
    hs = [float(h) for h in h_grid if h <= model.h_max + 1e-9]
    grids = {name: _log_prob_grid(model, eps, hs) for name, eps in sets.items()}
    behaviours = {name: {"episodes": len(eps), "length_mean": float(np.mean([len(ep.states) - 1 for ep in eps])),
                         "env_return_mean": float(np.mean([ep.env_return for ep in eps]))}
                  for name, eps in sets.items()}
    result = {"h_grid": hs, "behaviours": behaviours, "forms": {}}
    for form_name, shaping in forms.items():
        per_h, best_h, learned = {}, {}, {}
        for name, grid in grids.items():
            shaped = [shaping(shaping.combine(g[:, 0], g[:, 1], g[:, 2], g[:, 3])) for g in grid]  # (H, T) each
            pooled = np.concatenate(shaped, axis=1)
            per_h[name] = [float(np.median(row)) for row in pooled]
            best_h[name] = float(pooled.max(0).mean())
            learned[name] = float(np.mean([(x.max(0) if shaping.h_action else x[0]).sum() for x in shaped]))
        result["forms"][form_name] = {"shaping": shaping.to_dict(), "per_step_median_by_h": per_h,
                                      "per_step_best_h_mean": best_h, "learned_return": learned,
                                      **_margin(learned)}
    return result



def standard_forms(model) -> dict:
    """Every form the reward can be trained with, and the paper's with the state term."""
    forms = {"paper": RewardShaping.for_model(model, form="paper")}
    if model.has_state_flow:
        forms["paper, w=1"] = RewardShaping.for_model(model, 1.0, form="paper")
    forms.update({name: shaping for name, shaping in shapings(model).items() if name != "paper"})
    return forms


def run_audit(model, *, expert_episodes=None, expert: str | None = "builtin") -> dict:
    """The product's trap audit (its behaviours, its margin) scored under :func:`standard_forms`."""
    from ilflow_hub.demos.collect import resolve_expert
    from ilflow_hub.envs.registry import make_env

    env_id = model.config["env_id"]
    policy = None
    if expert and expert != "none":
        env = make_env(env_id)
        try:
            policy = resolve_expert(expert, env_id, env)
        finally:
            env.close()
    audit = trap_audit(model, standard_forms(model), audit_behaviours(env_id, expert_episodes=expert_episodes,
                                                                      expert=policy))
    audit["expert"] = expert if policy is not None else None
    audit["seed"] = AUDIT_SEED
    return audit
