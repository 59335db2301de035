"""From log-probabilities to the training reward: the reward's form and its termination rule.

A policy is trained on

    r = (max(min(ℓ, cap), floor) − floor) / scale,
    ℓ = min(c · log p̃(s'|s,h) + w · log p̃(s'|h) − k · log p̃_D(s'|h), cap)
        + λ · min(log p̃(s'|h) − T, 0)

and 0 after a termination (the absorbing state of :mod:`ilflow_hub.envs.absorbing`).
Summed over the horizon this is the absorbing-state return (``floor`` per step left
after a fall) up to a positive affine map, so falling never beats surviving.

A **form** (:class:`Form`; the two of the product are :data:`FORMS`) fixes the weights,
the **zero level** ``floor`` (the log-prob worth exactly as much as being dead), whether
ℓ is capped at the expert's level, and whether the agent chooses the noise level h as an
extra action:

- ``contrast``, the default: ``log p̃(s') − log p̃_D(s')`` at h = 0, with ``p̃_D`` the state
  flow of degenerate behaviour (uniform-random, zero and small actions from the resets)
  that ``reward train`` fits beside the expert's. Doing little scores below the expert by
  construction; the zero level is uniform random's median and ℓ is capped at the
  held-out expert's median. The **support veto** subtracts λ per nat that ``log p̃(s')``
  falls below T, the :data:`SUPPORT_QUANTILE` of the held-out expert's ``log p̃(s')``
  (λ = (cap − floor) / :data:`SUPPORT_NATS`: a whole step's worth per that many nats), after
  the cap: off the expert's states the ratio is two flows' extrapolations, which paid a
  Walker2d-v5 policy standing off both above the cap (``research/steadiness.md`` §3–§4).
  Rewards fitted before it have no T (``None``: the ratio alone, as they paid).
- ``paper``, IL-flOw as published: ``log p̃(s'|s,h)``, the agent chooses h, the zero level
  at uniform-random behaviour scored at h_max (far below anything an agent does while
  alive, so on terminating envs every surviving step also pays like an alive bonus). Its
  one knob is ``w`` of an added state-density term ``w · log p̃(s'|h)`` (0: the paper).

``floor`` and ``scale`` come from the reward model's calibration medians, measured by
``reward train`` and recorded in its config (``calibration`` in ilflow_reward.json), so
every run of a reward is scored on the same scale; every run records its
:class:`RewardShaping` (``run.json``'s ``shaping``). The five research forms measured on
the way there (:data:`RESEARCH_FORMS`; ``research/`` keeps their numbers) are not part of
the product: a run or a config that names one is refused (:func:`form_named`).

:class:`LearnedReward` (a reward model under one form) is the one reward every consumer
computes: policy training's labels, evaluations, ``reward score`` and ``calibrate``, the
gymnasium wrapper and the LeRobot plugin.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import numpy as np

from ilflow_hub.errors import IlflowError

# Where each zero level reads its floor: (calibration set, suffix of the medians in it).
ZERO_LEVELS = {
    "random-hmax": ("random", "hmax"),  # uniform-random rollouts scored at h = h_max (the paper's)
    "random-contrast": ("random", "h0"),  # uniform-random rollouts' contrast at h = 0
}
PAPER = "paper"
DEFAULT_FORM = "contrast"
# Measured on the way to `contrast` (research/ keeps their numbers and the probes' own copy);
# not part of the product since: named in a run.json or a LeRobot config, they are refused.
RESEARCH_FORMS = ("state", "fixed", "ratio", "strict", "guarded")
# The support veto of `contrast`: T is this quantile of log p̃(s') at h = 0 over the held-out
# expert transitions, and λ takes (cap − floor), a whole step, per SUPPORT_NATS nats below it.
# Measured on table1-cpu's Walker2d-v5 reward (research/steadiness.md §4): a policy standing
# off both flows' data scored 949 without it and 1 with it (expert 796 and 791), a walking
# policy 672 and 598, slow gaits ~230 either way; at 10 nats the walker keeps 550. Smoothing
# the denominator instead (log(p̃_D + e^τ), §3) removed the stand too, but made the reward the
# expert's state density off p̃_D's data, whose mode is a slow gait: both RL seeds settled
# there (normalized 0.36–0.45 at 90k–180k).
SUPPORT_QUANTILE = 0.01
SUPPORT_NATS = 30.0


@dataclass(frozen=True)
class Form:
    """One reward form: the weights of ℓ, where its zero level sits, what the agent controls.

    Args:
        name: how ``--form``, ``run.json`` and the LeRobot config name it.
        conditional_weight: c, the weight of ``log p̃(s'|s,h)``.
        state_weight: w, the weight of ``log p̃(s'|h)`` (for ``paper``, the default of its knob).
        contrast_weight: k, the weight of ``−log p̃_D(s'|h)``.
        medians: the floor and the expert level are ``Σ weight · median`` over these
            ``(median, weight field)`` pairs: ``f"{median}_h0"`` of the calibration's
            ``expert`` set, and of the zero level's set with its suffix (:data:`ZERO_LEVELS`).
        zero_level: which calibration set is worth exactly as much as being dead.
        capped: ℓ is clipped above at the expert level (and must lie above the floor).
        h_action: the agent chooses h; otherwise the reward is scored at h = 0.
        gamma: the discount of the form's measured design inside the horizon.
    """

    name: str
    conditional_weight: float
    state_weight: float
    contrast_weight: float
    medians: tuple[tuple[str, str], ...]
    zero_level: str
    capped: bool
    h_action: bool
    gamma: float

    def shaping(self, model, state_weight: float | None = None, *, option: str = "state_weight") -> RewardShaping:
        """This form's :class:`RewardShaping` of ``model``: its weights (``state_weight``, the
        paper's knob, refused with another form), then floor, scale and cap from the reward's
        calibration medians."""
        from ilflow_hub.checks import state_weight as check_state_weight

        check_paper_knob(state_weight, self.name, option)
        w = self.state_weight if state_weight is None else check_state_weight("--state-weight", state_weight)
        weights = {"conditional_weight": self.conditional_weight, "state_weight": w,
                   "contrast_weight": self.contrast_weight}
        source = model.source or model.config.get("source") or ""
        missing = [flow for flow, needed, has in (("state-density flow", w, model.has_state_flow),
                                                  ("flow of degenerate behaviour", self.contrast_weight,
                                                   model.has_contrast)) if needed and not has]
        if missing:
            raise IlflowError(f"reward {source}: has no {' and no '.join(missing)}, which the form {self.name} "
                              "reads; retrain it with `ilflow reward train`")
        cal = model.config.get("calibration") or {}
        zero_set, suffix = ZERO_LEVELS[self.zero_level]

        def median_sum(where: str, at: str) -> float:
            return sum(weights[field] * float(cal[where][f"{median}_{at}"]) for median, field in self.medians
                       if weights[field])

        try:
            floor, level = median_sum(zero_set, suffix), median_sum("expert", "h0")
        except (KeyError, TypeError, ValueError) as e:
            raise IlflowError(f"reward {source}: ilflow_reward.json lacks the calibration of the form {self.name} "
                              f"({e}); retrain it with `ilflow reward train`") from e
        if self.capped and not level > floor:
            raise IlflowError(f"reward {source}: under the form {self.name} held-out expert transitions score no "
                              f"higher than its zero level (medians {level:.2f} vs {floor:.2f})")
        support = cal["expert"].get("state_q01_h0") if self.contrast_weight else None
        return RewardShaping(floor=floor, scale=level - floor if self.capped else max(level - floor, 1e-3),
                             cap=level if self.capped else None, zero_level=self.zero_level, h_action=self.h_action,
                             form=self.name, support_level=None if support is None else float(support),
                             support_slope=None if support is None else (level - floor) / SUPPORT_NATS, **weights)


FORMS: dict[str, Form] = {
    # The log density ratio of expert states to states of degenerate behaviour at h = 0; its
    # calibration medians are of that ratio itself. Measured with γ = 0.99 inside the horizon
    # (the time feature kept, no bootstrap past T): the design that hops on Hopper-v5
    # (research/locomotion.md, section 18).
    "contrast": Form("contrast", conditional_weight=0.0, state_weight=1.0, contrast_weight=1.0,
                     medians=(("contrast", "contrast_weight"),), zero_level="random-contrast", capped=True,
                     h_action=False, gamma=0.99),
    # IL-flOw as published (undiscounted), with the optional state-density term w · log p(s'|h).
    "paper": Form("paper", conditional_weight=1.0, state_weight=0.0, contrast_weight=0.0,
                  medians=(("conditional", "conditional_weight"), ("state", "state_weight")),
                  zero_level="random-hmax", capped=False, h_action=True, gamma=1.0),
}


def form_named(name: str) -> Form:
    """The :class:`Form` called ``name``; a research form or an unknown name is one line naming the forms.

    >>> form_named("paper").h_action, form_named("contrast").gamma
    (True, 0.99)
    >>> form_named("ratio")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    ilflow_hub.errors.IlflowError: reward form 'ratio': a research form, ...; choose one of contrast, paper
    """
    if name in FORMS:
        return FORMS[name]
    choose = f"choose one of {', '.join(FORMS)}"
    if name in RESEARCH_FORMS:
        raise IlflowError(f"reward form {name!r}: a research form, no longer part of ilflow-hub (research/ keeps "
                          f"its numbers); {choose}")
    raise IlflowError(f"reward form {name!r}: unknown; {choose}")


def default_gamma(form: str) -> float:
    """The discount of the measured design of ``form`` (1.0, the paper's, for a custom shaping)."""
    return FORMS[form].gamma if form in FORMS else 1.0


def shapings(model) -> dict[str, RewardShaping]:
    """The shaping of every form ``model`` can be trained with: its flows are there and its
    calibration is usable (a reward fitted for a few epochs may rank the expert below
    random under `contrast`, which is then left out)."""
    out = {}
    for name, form in FORMS.items():
        try:
            out[name] = form.shaping(model)
        except IlflowError:
            continue
    return out


def default_form(model) -> str:
    """The form ``policy train`` and every consumer use when none is named: ``contrast`` where
    the reward supports it (the only form measured to teach Hopper-v5 to hop,
    ``research/locomotion.md`` section 18), else the paper's."""
    return DEFAULT_FORM if DEFAULT_FORM in shapings(model) else PAPER


def _spelled(option: str) -> str:
    """How the caller that spelled a knob ``option`` chooses the paper's form (a CLI option or a keyword)."""
    return " (--form paper)" if option.startswith("--") else " (form='paper')"


def check_paper_knob(state_weight: float | None, form: str | None, option: str = "state_weight") -> None:
    """Refuse a state weight unless the form is ``paper``, chosen by name: a weight never chooses the form.

    ``option`` is how the caller spells the weight, for the message.
    """
    if state_weight is None or form == PAPER:
        return
    here = f"the form here is {form}" if form else "no form is chosen (the reward's default is used)"
    raise IlflowError(f"{option} {state_weight:g}: the state weight is a knob of the form {PAPER} (log p(s'|s,h) + "
                      f"w·log p(s'|h)) and {here}; choose the form {PAPER}{_spelled(option)} with it, or leave the "
                      "state weight out")


# A shaping as run.json and ilflow_reward.json hold it (RewardShaping.to_dict). Records
# written before the research forms left also hold reference_weight, state_hinge and
# fixed_horizon (RewardShaping.from_dict reads them); contrast_smoothing was measured and
# ruled out (research/steadiness.md §3).
SHAPING_SCHEMA = {
    "type": "object",
    "required": ["floor", "scale"],
    "properties": {
        **{k: {"type": "number"} for k in ("floor", "scale", "state_weight", "conditional_weight", "contrast_weight")},
        "cap": {"type": ["number", "null"]},
        "support_level": {"type": ["number", "null"]},
        "support_slope": {"type": ["number", "null"]},
        "zero_level": {"type": "string"},
        "form": {"type": "string"},
        "h_action": {"type": "boolean"},
    },
}
# The research forms' fields, at the values every product shaping had while they existed.
RETIRED_FIELDS = {"reference_weight": 0.0, "state_hinge": None, "fixed_horizon": False, "contrast_smoothing": None}


@dataclass(frozen=True)
class RewardShaping:
    """How a flow reward is turned into the training reward: weights, zero level, cap, h-action.

    Args:
        floor: the zero level in log-prob units (an absorbing step is worth this).
        scale: positive divisor: an expert step is worth about 1.
        state_weight: w, the weight of ``log p̃(s'|h)``.
        conditional_weight: c, the weight of ``log p̃(s'|s,h)``.
        contrast_weight: k, the weight of ``−log p̃_D(s'|h)`` (the flow of degenerate behaviour).
        cap: ``ℓ`` is clipped above at this value (None: not at all).
        zero_level: which calibration set gave ``floor`` (one of :data:`ZERO_LEVELS`).
        h_action: whether the agent chooses h (otherwise h = 0).
        form: the name of the form in :data:`FORMS`, or ``custom`` for one made by hand.
        support_level: T of the support veto, in log-prob units: ``λ · min(log p̃(s'|h) − T, 0)``
            is added after the cap; None: no veto (rewards and runs from before it).
        support_slope: λ, the veto's cost per nat below T (with ``support_level``).
    """

    floor: float
    scale: float
    state_weight: float = 0.0
    conditional_weight: float = 1.0
    contrast_weight: float = 0.0
    cap: float | None = None
    zero_level: str = "random-hmax"
    h_action: bool = True
    form: str = "custom"
    support_level: float | None = None
    support_slope: float | None = None

    def __post_init__(self) -> None:
        for name in ("floor", "scale", "state_weight", "conditional_weight", "contrast_weight"):
            if not math.isfinite(getattr(self, name)):
                raise IlflowError(f"reward shaping: {name} must be a finite number, got {getattr(self, name)}")
        if self.scale <= 0:
            raise IlflowError(f"reward shaping: scale must be positive, got {self.scale}")
        if (self.support_level is None) != (self.support_slope is None) or self.support_level is not None and not (
                math.isfinite(self.support_level) and math.isfinite(self.support_slope) and self.support_slope > 0):
            raise IlflowError(f"reward shaping: support_level and support_slope must both be finite numbers (the "
                              f"slope positive) or both null, got {self.support_level} and {self.support_slope}")
        if self.cap is not None and not (math.isfinite(self.cap) and self.cap > self.floor):
            raise IlflowError(f"reward shaping: cap must be a finite number above the floor, got {self.cap}")
        if self.support_level is not None and self.cap is None:  # the veto is added after the cap
            raise IlflowError("reward shaping: a support veto (support_level) needs a cap")
        if min(self.state_weight, self.conditional_weight, self.contrast_weight) < 0:
            raise IlflowError(f"reward shaping: weights must be >= 0, got c={self.conditional_weight}, "
                              f"w={self.state_weight}, k={self.contrast_weight}")
        if self.zero_level not in ZERO_LEVELS:
            raise IlflowError(f"reward shaping: zero level {self.zero_level!r} is not one of {', '.join(ZERO_LEVELS)}")
        if self.form != "custom":
            form_named(self.form)

    def log_prob(self, model, s, s_next, h):
        """``ℓ`` (:meth:`combine`: capped, with the veto where there is one) of ``model`` for
        transitions (N, d); (N,)."""
        if self.support_level is None:
            return self._capped(model.reward(s, s_next, h, state_weight=self.state_weight,
                                             conditional_weight=self.conditional_weight,
                                             contrast_weight=self.contrast_weight))
        import torch

        # the veto reads log p(s') on its own: the terms are computed once each and combined here
        state = model.state_log_prob(s_next, h)
        conditional = model.log_prob(s, s_next, h) if self.conditional_weight else torch.zeros_like(state)
        contrast = model.contrast_log_prob(s_next, h) if self.contrast_weight else torch.zeros_like(state)
        return self.combine(conditional, state, contrast)

    def reward(self, model, s, s_next, h):
        """The training reward of ``model`` for transitions (N, d): :meth:`__call__` of
        :meth:`log_prob` (cap, zero level and scale applied); ``(N,)``. Policy training,
        evaluation, scoring and the gymnasium wrapper all go through this."""
        return self(self.log_prob(model, s, s_next, h))

    def combine(self, conditional, state, contrast):
        """``ℓ = min(c · conditional + w · state − k · contrast, cap)`` from the three log-probs (any
        array type), plus the support veto where the shaping has one (it comes after the cap, so
        ℓ is capped in either case: what ``raw`` consumers, ``reward score`` and
        :class:`~ilflow_hub.envs.absorbing.AbsorbingTermination` read)."""
        ell = self._capped(self.conditional_weight * conditional + self.state_weight * state
                           - self.contrast_weight * contrast)
        if self.support_level is None:
            return ell
        below = state - self.support_level
        if hasattr(ell, "clamp"):
            return ell + self.support_slope * below.clamp(max=0.0)
        return ell + self.support_slope * np.minimum(below, 0.0)

    def _capped(self, ell):
        if self.cap is None:
            return ell
        return ell.clamp(max=self.cap) if hasattr(ell, "clamp") else np.minimum(ell, self.cap)

    def __call__(self, log_prob):
        """``(max(min(ℓ, cap), floor) − floor) / scale`` for numpy arrays or torch tensors; a NaN ℓ
        (a NaN state, or −inf − (−inf) between two flows) pays 0, what being dead pays, rather than
        reach the replay buffer and the critic."""
        from ilflow_hub.envs.absorbing import absorbing_reward

        if hasattr(log_prob, "clamp"):
            log_prob = log_prob.nan_to_num(nan=self.floor, posinf=float("inf"), neginf=float("-inf"))
        elif not isinstance(log_prob, float | int):
            log_prob = np.where(np.isnan(log_prob), self.floor, log_prob)
        elif log_prob != log_prob:
            log_prob = self.floor
        return absorbing_reward(self._capped(log_prob), self.floor, self.scale)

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
        """Inverse of :meth:`to_dict`. A record of a research form, or one that uses a field
        only the research forms had (:data:`RETIRED_FIELDS`), is refused in one line."""
        d = dict(d)
        if d.get("form", "custom") != "custom":
            form_named(d["form"])
        retired = sorted(k for k, neutral in RETIRED_FIELDS.items() if d.pop(k, neutral) != neutral)
        if retired:
            raise IlflowError(f"reward shaping: {', '.join(retired)} belong to the research forms (reference flow, "
                              f"state hinge, fixed horizon, smoothed contrast), no longer part of ilflow-hub; the "
                              f"reward forms are {', '.join(FORMS)}")
        unknown = sorted(set(d) - {f.name for f in fields(cls)})
        if unknown:
            raise IlflowError(f"reward shaping: unknown fields {unknown}; written by a newer ilflow-hub?")
        return cls(**d)

    @classmethod
    def for_model(cls, model, state_weight: float | None = None, *, form: str | None = None,
                  option: str = "state_weight") -> RewardShaping:
        """The shaping of ``model`` under ``form`` (None: :func:`default_form`, ``contrast`` where
        the reward supports it).

        ``state_weight`` is w of the paper's ``ℓ = log p̃(s'|s,h) + w · log p̃(s'|h)``: taken
        with ``form="paper"`` only, refused otherwise (``option`` names it in the message),
        so that a weight never chooses the form.
        """
        check_paper_knob(state_weight, form, option)
        return form_named(form or default_form(model)).shaping(model, state_weight, option=option)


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
        form: the form's name (``shaping.form``).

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

        ``state_weight`` is the knob of the paper's form, taken with ``form="paper"`` only
        (:meth:`RewardShaping.for_model`; ``option`` names it in the message).
        """
        shaping = RewardShaping.for_model(model, state_weight, form=form, option=option)
        return cls(model, shaping, shaping.form)

    def check_h(self, h: float, option: str = "h") -> float:
        """``h`` as a fixed noise level to score at: refused outside [0, h_max] (the levels the flow
        was trained on), and unless 0 for a form without the h-action (it is scored at h = 0, as
        policy training scores it)."""
        if not 0.0 <= h <= self.model.h_max:
            raise IlflowError(f"{option} = {h:g} is outside [0, {self.model.h_max:g}], the noise levels the flow "
                              "was trained on")
        if h and not self.shaping.h_action:
            raise IlflowError(f"{option} {h:g}: the form {self.form} is scored at h = 0 (only a form with the "
                              f"h-action, such as {PAPER}, reads h); choose the form {PAPER}{_spelled(option)}, or "
                              "leave h at 0")
        return h

    def log_prob(self, s, s_next, h=0.0):
        """``ℓ`` of the form (capped, with its veto; before zero level and scale) for transitions
        ``(N, d)``; ``(N,)``."""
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
        terms = [(sh.conditional_weight, f"log p(s'|s,{h})", "+"), (sh.state_weight, f"log p(s'|{h})", "+"),
                 (sh.contrast_weight, f"log p_D(s'|{h})", "−")]
        text = ""
        for weight, term, sign in terms:
            if not weight:
                continue
            term = term if weight == 1 else f"{weight:g}·{term}"
            text = (f"{text} {sign} {term}" if text else (term if sign == "+" else f"−{term}"))
        if sh.support_level is not None:
            text = (f"min({text}, {sh.cap:.1f}) − {sh.support_slope:.2f}·max({sh.support_level:.1f} − "
                    f"log p(s'|{h}), 0)")
        return text
