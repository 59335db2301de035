"""From log-probabilities to the training reward: the floor, the scale, the state term.

The policy is trained on

    r = (max(ℓ, floor) − floor) / scale,   ℓ = log p̃(s'|s,h) + w · log p̃(s'|h)

and 0 after a termination (the absorbing state of :mod:`ilflow_hub.envs.absorbing`).
Summed over the horizon this is the absorbing-state return (``floor`` per step left
after a fall) up to a positive affine map, so falling never beats surviving.

``floor`` and ``scale`` come from the reward model's own calibration numbers, recorded
in its config at training time (``calibration`` in config.json): the floor is the
log-prob the model gives uniformly random behaviour at ``h_max`` (what an agent gets for
flailing while choosing the widest reward), and the scale makes an expert step worth
about 1. Both are properties of the reward, not of the run, so every run of a reward
is scored on the same scale.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class RewardShaping:
    """The affine map and clip from log-probabilities to training rewards."""

    floor: float
    scale: float
    state_weight: float = 0.0

    def __call__(self, log_prob):
        """``(max(ℓ, floor) − floor) / scale`` for numpy arrays or torch tensors."""
        from ilflow_hub.envs.absorbing import absorbing_reward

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
    def for_model(cls, model, state_weight: float = 0.0) -> RewardShaping:
        """The shaping for ``model`` (its config's ``calibration``) and state-term weight ``w``.

        ``calibration`` holds medians per component: ``expert.conditional_h0`` and
        ``expert.state_h0`` (held-out expert transitions at h = 0), ``random.conditional_hmax``
        and ``random.state_hmax`` (uniform-random rollouts at h = h_max). With weight w the
        floor is ``random.conditional_hmax + w · random.state_hmax`` and the expert level
        ``expert.conditional_h0 + w · expert.state_h0``.
        """
        from ilflow_hub.errors import IlflowError

        cal = model.config.get("calibration") or {}
        try:
            expert, random = cal["expert"], cal["random"]
            floor = float(random["conditional_hmax"])
            level = float(expert["conditional_h0"])
            if state_weight:
                floor += state_weight * float(random["state_hmax"])
                level += state_weight * float(expert["state_h0"])
        except (KeyError, TypeError) as e:
            raise IlflowError(
                f"reward {model.config.get('source', '')}: config.json lacks calibration numbers ({e}); "
                "retrain it with `ilflow reward train`"
            ) from e
        scale = max(level - floor, 1e-3)
        return cls(floor=floor, scale=scale, state_weight=float(state_weight))
