"""Configuration of the noise-conditioned flow: the paper's "Neural Spline Flows" table plus our choices."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

from ilflow_hub.errors import IlflowError

NOISE_TYPES = ("normal", "cauchy")
ACTIVATIONS = ("sine", "relu", "tanh")
# Bounds on the sizes a config may ask for (the paper's flows use 3 layers, 8 bins, 8-wide
# networks): a config read from a file is checked against them before anything is built.
MAX_TRANSFORMS, MAX_BINS, MAX_WIDTH, MAX_LAYERS = 1024, 1024, 65536, 64
MAX_SCALE = 1e4  # omega0 and spline_bound: far beyond any trained value (2π, 5), short of float32's overflow


def _numbers(*names: str, **rule) -> dict:
    return {name: {"type": "number", **rule} for name in names}


# A flow config as an artifact's JSON holds it (types and the size bounds above); unknown
# keys are left to :meth:`FlowConfig.from_dict`, which names them and the known ones.
FLOW_CONFIG_SCHEMA = {
    "type": "object",
    "properties": {
        "transforms": {"type": "integer", "minimum": 1, "maximum": MAX_TRANSFORMS},
        "bins": {"type": "integer", "minimum": 2, "maximum": MAX_BINS},
        "hidden": {"type": "array", "minItems": 1, "maxItems": MAX_LAYERS,
                   "items": {"type": "integer", "minimum": 1, "maximum": MAX_WIDTH}},
        "activation": {"enum": list(ACTIVATIONS)},
        "noise": {"enum": list(NOISE_TYPES)},
        **{name: {"type": "boolean"} for name in ("spectral_norm", "increment", "scale_targets", "state_flow",
                                                  "transition_flow")},
        **_numbers("omega0", "spline_bound", exclusiveMinimum=0, maximum=MAX_SCALE),
        **_numbers("min_bin_size", "lr", exclusiveMinimum=0),
        **_numbers("h_max", "weight_decay", minimum=0),
        **{name: {"type": "integer", "minimum": 1} for name in ("epochs", "batch_size", "validate_every")},
        "patience": {"type": ["integer", "null"], "minimum": 1},
    },
}


@dataclass(frozen=True)
class FlowConfig:
    """How to build and train the noise-conditioned flow ``p(s'|s,h)`` (and the optional state flow ``p(s'|h)``).

    Defaults are the paper's (appendix, "Neural Spline Flows") where it fixes a value;
    the rest are ours, recorded in every artifact:

    - states are standardized with the dataset's statistics before noise is added, so
      ``h`` is in units of standard deviations;
    - ``increment``: model ``Δ = s' - s`` (exact: ``log p(s'|s) = log p(Δ|s)``);
    - ``scale_targets``: divide the flow's target by ``sqrt(var + k h²)`` (``k = 2`` for
      increments, 1 otherwise) so noisy targets stay inside the spline bound; the
      Jacobian is added back, so log-densities are of ``s'`` in the original units;
    - ``state_flow``: also fit the unconditional ``p(s'|h)`` for the reward's optional
      state-density term (weight 0, the paper's reward, unless asked);
    - ``transition_flow``: fit the conditional ``p(s'|s,h)``; off for a flow that only a
      state density is read from (the `contrast` form's flow of degenerate behaviour);
    - ``batch_size``: not in the paper; chosen for speed on CPU (see
      ``benchmarks/flow_speed.py``).

    Args:
        transforms: coupling layers.
        bins: spline bins.
        hidden: hidden widths of the conditioner and base networks.
        activation: hidden activation, one of ``ACTIVATIONS``.
        omega0: sine frequency.
        spectral_norm: spectrally normalize hidden layers.
        spline_bound: splines act on ``[-B, B]`` and are the identity outside.
        min_bin_size: smallest bin width/height (fraction of 2B) and knot derivative.
        h_max: noise levels are drawn from ``U[0, h_max]`` (standard deviations).
        noise: zero-mean noise family, one of ``NOISE_TYPES``.
        increment: model the increment ``s' - s`` instead of ``s'``.
        scale_targets: scale the target by ``sqrt(var + k h²)``.
        state_flow: also train the unconditional state flow ``p(s'|h)``.
        transition_flow: train the conditional flow ``p(s'|s,h)`` (at least one of the two).
        epochs: passes over the training transitions.
        batch_size: transitions per optimizer step.
        lr: AdamW learning rate.
        weight_decay: AdamW weight decay.
        validate_every: epochs between held-out evaluations (and the last epoch).
        patience: stop when validation log-likelihood has not improved for this many
            epochs and keep the best weights; ``None`` trains all epochs (the paper).
    """

    transforms: int = 3
    bins: int = 8
    hidden: tuple[int, ...] = (8, 8)
    activation: str = "sine"
    omega0: float = 2 * math.pi
    spectral_norm: bool = True
    spline_bound: float = 5.0
    min_bin_size: float = 1e-3
    h_max: float = 4.5
    noise: str = "normal"
    increment: bool = True
    scale_targets: bool = True
    state_flow: bool = True
    transition_flow: bool = True
    epochs: int = 1000
    batch_size: int = 1024
    lr: float = 5e-4
    weight_decay: float = 1e-4
    validate_every: int = 10
    patience: int | None = field(default=None)

    def __post_init__(self):
        try:
            hidden = tuple(int(h) for h in self.hidden)
        except (TypeError, ValueError, OverflowError):
            raise IlflowError(f"flow config: hidden must be a list of positive widths, got {self.hidden!r}") from None
        object.__setattr__(self, "hidden", hidden)
        self.validate()

    def validate(self) -> None:
        """Raise :class:`IlflowError` naming the first bad value."""
        positive_ints = ("transforms", "epochs", "batch_size", "validate_every")
        for name in positive_ints:
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise IlflowError(f"flow config: {name} must be a positive integer, got {value!r}")
        if self.transforms > MAX_TRANSFORMS:
            raise IlflowError(f"flow config: transforms must be <= {MAX_TRANSFORMS}, got {self.transforms!r}")
        if not isinstance(self.bins, int) or isinstance(self.bins, bool) or not 2 <= self.bins <= MAX_BINS:
            raise IlflowError(f"flow config: bins must be an integer in [2, {MAX_BINS}], got {self.bins!r}")
        if not 1 <= len(self.hidden) <= MAX_LAYERS or any(not 1 <= h <= MAX_WIDTH for h in self.hidden):
            raise IlflowError(f"flow config: hidden must be 1 to {MAX_LAYERS} widths in [1, {MAX_WIDTH}], "
                              f"got {list(self.hidden)[:8]}")
        if self.activation not in ACTIVATIONS:
            raise IlflowError(f"flow config: activation {self.activation!r} unknown; choose {', '.join(ACTIVATIONS)}")
        if self.noise not in NOISE_TYPES:
            raise IlflowError(f"flow config: noise {self.noise!r} unknown; choose {', '.join(NOISE_TYPES)}")
        for name in ("omega0", "spline_bound", "lr"):
            if not getattr(self, name) > 0:
                raise IlflowError(f"flow config: {name} must be > 0, got {getattr(self, name)!r}")
        for name in ("omega0", "spline_bound"):
            if not getattr(self, name) <= MAX_SCALE:
                raise IlflowError(f"flow config: {name} must be <= {MAX_SCALE:g}, got {getattr(self, name)!r}")
        if not 0 <= self.h_max < math.inf:
            raise IlflowError(f"flow config: h_max must be finite and >= 0, got {self.h_max!r}")
        if not 0 < self.min_bin_size * self.bins < 1:
            raise IlflowError(f"flow config: min_bin_size must be in (0, 1/bins), got {self.min_bin_size!r}")
        if self.weight_decay < 0:
            raise IlflowError(f"flow config: weight_decay must be >= 0, got {self.weight_decay!r}")
        if not (self.transition_flow or self.state_flow):
            raise IlflowError("flow config: transition_flow and state_flow are both off; nothing to fit")
        if self.patience is not None and (not isinstance(self.patience, int) or self.patience < 1):
            raise IlflowError(f"flow config: patience must be a positive integer or None, got {self.patience!r}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (``hidden`` as a list)."""
        d = dataclasses.asdict(self)
        d["hidden"] = list(self.hidden)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FlowConfig:
        """Inverse of :meth:`to_dict`; unknown keys are an error naming them and the known ones."""
        if not isinstance(d, dict):
            raise IlflowError(f"flow config: must be a JSON object, got {type(d).__name__}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise IlflowError(f"flow config: unknown keys {unknown}; known keys are {sorted(known)}")
        try:
            return cls(**d)
        except TypeError as e:
            raise IlflowError(f"flow config: {e}") from e
