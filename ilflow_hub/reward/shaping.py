"""From log-probabilities to the training reward: the reward's form and its termination rule.

A policy is trained on

    r = (max(ℓ, floor) − floor) / scale,   ℓ = c · log p̃(s'|s,h) + w · log p̃(s'|h)

and 0 after a termination (the absorbing state of :mod:`ilflow_hub.envs.absorbing`).
Summed over the horizon this is the absorbing-state return (``floor`` per step left
after a fall) up to a positive affine map, so falling never beats surviving.

What is chosen here, and recorded in every run (``run.json``'s ``shaping``):

- the weights ``c`` (conditional flow) and ``w`` (state flow); the paper is c = 1, w = 0;
- the **zero level** (``floor``): the log-prob that is worth exactly as much as being
  dead. ``random-hmax`` (the first release's rule) puts it at uniformly random behaviour
  scored at ``h_max``, far below anything an agent does while alive, so every surviving
  step pays like an alive bonus: on Hopper-v5 standing still then earns 60–100% of an
  expert step. ``zero-action`` puts it at what doing nothing (zero actions) scores at
  h = 0, so doing nothing is worth no more than falling and only expert-like steps pay;
- whether the agent picks the noise level h as an extra action (the paper) or the
  reward is scored at h = 0.

``floor`` and ``scale`` come from the reward model's own calibration numbers, recorded in
its config at training time (``calibration`` in ilflow_reward.json), so every run of a reward
is scored on the same scale. :data:`FORMS` names the forms this project measured
(``research/locomotion.md`` has the numbers).

:class:`LearnedReward` (a reward model under one form) is the one reward every consumer
computes: policy training's labels, evaluations, ``reward score`` and ``calibrate``, the
gymnasium wrapper and the LeRobot plugin.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import numpy as np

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
                              "lacks; retrain it with `ilflow reward train --reference`")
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
                                  "calibration; retrain it with `ilflow reward train --reference`") from e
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


def _spelled(option: str) -> str:
    """How the caller that spelled a knob ``option`` chooses the paper's form (a CLI option or a keyword)."""
    return " (--form paper)" if option.startswith("--") else " (form='paper')"


@dataclass(frozen=True)
class LearnedReward:
    """A reward artifact under one form: the per-transition training reward, for every consumer.

    Policy training labels its replay buffer with exactly this (:meth:`RewardShaping.reward`
    of the run's shaping), evaluations, ``ilflow reward score`` and ``reward calibrate`` sum
    it over episodes, and :class:`~ilflow_hub.reward.FlowReward` and the LeRobot plugin's
    ``compute_reward`` return it per transition, so a reward pays the same wherever it is
    pulled (``tests/test_consumers.py`` holds them to it).

    Args:
        model: a :class:`~ilflow_hub.reward.FlowRewardModel`.
        shaping: the form's :class:`RewardShaping` (weights, floor, scale, cap, h-action).
        form: the form's name as chosen (the paper's form with a state weight stays ``paper``;
            its shaping says ``custom``).

    Example::

        reward = LearnedReward.of(model)            # the reward's default form (contrast)
        r = reward(s, s_next)                       # (N,) for states s, s_next (N, d)
        paper = LearnedReward.of(model, "paper")    # the seed's log p(s'|s,h), h-action
        r = paper(s, s_next, h)                     # h: the noise level the agent chose, (N,)
    """

    model: object
    shaping: RewardShaping
    form: str

    @classmethod
    def of(cls, model, form: str | None = None, *, state_weight: float | None = None,
           option: str = "state_weight") -> LearnedReward:
        """``model``'s reward under ``form`` (None: :func:`default_form`, what ``policy train`` uses).

        ``state_weight`` is the knob of the paper's form (w in ``ℓ = log p(s'|s,h) + w · log
        p(s'|h)``); with another form it is refused, naming it as ``option``: a weight never
        chooses the form.
        """
        from ilflow_hub.errors import IlflowError

        name = form or default_form(model)
        if state_weight is not None and name != FALLBACK_FORM:
            whose = "" if form else " (this reward's default)"
            raise IlflowError(f"{option} {state_weight:g}: the state weight is a knob of the form {FALLBACK_FORM} "
                              f"(log p(s'|s,h) + w·log p(s'|h)), and the form here is {name}{whose}; choose the "
                              f"form {FALLBACK_FORM}{_spelled(option)}, or leave the state weight out")
        return cls(model, RewardShaping.for_model(model, state_weight, form=name), name)

    def check_h(self, h: float, option: str = "h") -> float:
        """``h`` as a fixed noise level to score at: refused unless 0 for a form without the
        h-action (it is scored at h = 0, as policy training scores it)."""
        from ilflow_hub.errors import IlflowError

        if h and not self.shaping.h_action:
            raise IlflowError(f"{option} {h:g}: the form {self.form} is scored at h = 0 (only a form with the "
                              f"h-action, such as {FALLBACK_FORM}, reads h); choose the form "
                              f"{FALLBACK_FORM}{_spelled(option)}, or leave h at 0")
        return h

    def log_prob(self, s, s_next, h=0.0):
        """``ℓ`` of the form (before zero level, cap and scale) for transitions ``(N, d)``; ``(N,)``."""
        return self.shaping.log_prob(self.model, s, s_next, h)

    def __call__(self, s, s_next, h=0.0):
        """The training reward of transitions ``(N, d)``: ``(max(min(ℓ, cap), floor) − floor) / scale``, ``(N,)``.

        ``h`` (a number or ``(N,)``) is the noise level the agent chose, for a form with the
        h-action; the other forms are scored at h = 0.
        """
        return self.shaping.reward(self.model, s, s_next, h)

    def episode(self, states: np.ndarray, h: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """``ℓ`` and the training reward of each transition of one episode's states ``(T+1, d)``:
        two ``(T,)`` float64 arrays (computed in float32, as policy training computes them)."""
        import torch

        s = torch.from_numpy(np.ascontiguousarray(states[:-1], dtype=np.float32))
        s_next = torch.from_numpy(np.ascontiguousarray(states[1:], dtype=np.float32))
        with torch.no_grad():
            log_prob = self.log_prob(s, s_next, torch.full((len(s),), float(h)))
            return log_prob.double().numpy(), self.shaping(log_prob).double().numpy()

    def formula(self, h: str = "h") -> str:
        """``ℓ`` in symbols for labels and titles, e.g. ``log p(s'|h=0) − log p_D(s'|h=0)`` with ``h="h=0"``."""
        sh = self.shaping
        state = f"log p(s'|{h})" if sh.state_hinge is None else f"min(log p(s'|{h}) − {sh.state_hinge:.1f}, 0)"
        terms = [(sh.conditional_weight, f"log p(s'|s,{h})", "+"), (sh.state_weight, state, "+"),
                 (sh.reference_weight, f"log p_ref(s'|s,{h})", "−"), (sh.contrast_weight, f"log p_D(s'|{h})", "−")]
        text = ""
        for weight, term, sign in terms:
            if not weight:
                continue
            term = term if weight == 1 else f"{weight:g}·{term}"
            text = (f"{text} {sign} {term}" if text else (term if sign == "+" else f"−{term}"))
        return text
