"""Gymnasium wrappers for finite-horizon imitation, and env construction by id.

``TimeToHorizon`` (time left in the state), ``NoiseLevelAction`` (the agent picks the
reward's noise level h), ``AbsorbingTermination`` / ``absorbing_reward`` (falling early
never pays), ``make_env`` / ``make_imitation_env`` and ``imitation_reward_fn`` (the
batched reward on the agent's view). Importing this package imports no gymnasium.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "make_env": "registry",
    "horizon_of": "registry",
    "TimeToHorizon": "time_to_horizon",
    "NoiseLevelAction": "noise_level",
    "H_MAX": "noise_level",
    "AbsorbingTermination": "absorbing",
    "absorbing_reward": "absorbing",
    "make_imitation_env": "imitation",
    "imitation_reward_fn": "imitation",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
