"""Gymnasium wrappers for finite-horizon imitation, and env construction by id.

``TimeToHorizon`` (time left in the state), ``NoiseLevelAction`` (the agent picks the
reward's noise level h), ``AbsorbingTermination`` / ``absorbing_reward`` (falling early
never pays), ``make_env`` / ``make_imitation_env`` and ``imitation_reward_fn`` (the
batched reward on the agent's view), ``POLICY_STEPS`` (the env-step budgets the project
measured). Importing this package imports no gymnasium.
"""

from __future__ import annotations

from ilflow_hub.lazy import lazy_exports

_EXPORTS = {
    "make_env": "registry",
    "horizon_of": "registry",
    "TimeToHorizon": "time_to_horizon",
    "NoiseLevelAction": "noise_level",
    "H_MAX": "noise_level",
    "POLICY_STEPS": "budgets",
    "AbsorbingTermination": "absorbing",
    "absorbing_reward": "absorbing",
    "make_imitation_env": "imitation",
    "imitation_reward_fn": "imitation",
}

__getattr__, __all__ = lazy_exports(__name__, _EXPORTS)

