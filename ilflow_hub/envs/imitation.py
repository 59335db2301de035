"""The env and the batched reward of finite-horizon imitation, built from the wrappers.

``make_imitation_env`` stacks the wrappers IL-flOw needs; ``imitation_reward_fn`` turns a
reward on raw states and noise level, ``state_reward(s, h, s') -> r``, into the trainer's
``reward_fn(obs, action, next_obs)`` on the agent's view: it strips the time feature,
reads h from the extra action coordinate and applies the termination rule.
"""

from __future__ import annotations

from collections.abc import Callable

import gymnasium as gym
import torch
from torch import Tensor

from ilflow_hub.envs.absorbing import absorbing_reward
from ilflow_hub.envs.noise_level import H_MAX, NoiseLevelAction
from ilflow_hub.envs.registry import make_env
from ilflow_hub.envs.time_to_horizon import TimeToHorizon

StateReward = Callable[[Tensor, Tensor, Tensor], Tensor]
"""``state_reward(s (N, d), h (N,), s_next (N, d)) -> r (N,)`` on raw env states."""


def make_imitation_env(env_id: str, *, h_max: float | None = H_MAX, horizon: int | None = None) -> gym.Env:
    """``TimeToHorizon(NoiseLevelAction(make_env(env_id)))``; ``h_max=None`` leaves out the h-action."""
    env = make_env(env_id)
    if h_max is not None:
        env = NoiseLevelAction(env, h_max)
    return TimeToHorizon(env, horizon)


def wrapper_specs(env: gym.Env) -> list[dict]:
    """The imitation wrappers around ``env``'s inner env, innermost first, as a policy's
    ``config.json`` records them: ``[{"name": "NoiseLevelAction", "h_max": ...}, {"name":
    "TimeToHorizon", "horizon": ...}]`` (without the h-action, the time feature only)."""
    specs = []
    while isinstance(env, gym.Wrapper):
        if isinstance(env, TimeToHorizon):
            specs.append({"name": "TimeToHorizon", "horizon": int(env.horizon)})
        elif isinstance(env, NoiseLevelAction):
            specs.append({"name": "NoiseLevelAction", "h_max": float(env.h_max)})
        env = env.env
    return specs[::-1]


def env_from_specs(env_id: str, specs: list[dict]) -> gym.Env:
    """The env a policy acts in, from its ``config.json``'s ``wrappers`` (:func:`wrapper_specs`):
    the registry's env alone for ``[]`` (an expert), else the imitation wrappers as recorded."""
    from ilflow_hub.errors import IlflowError

    known = {"NoiseLevelAction": "h_max", "TimeToHorizon": "horizon"}
    given = {}
    for spec in specs:
        name = spec.get("name") if isinstance(spec, dict) else None
        if name not in known or known[name] not in spec or name in given:
            raise IlflowError(f"wrappers: {spec!r} is not one of {', '.join(known)} (with its {', '.join(known.values())})")
        given[name] = spec[known[name]]
    if not given:
        return make_env(env_id)
    if "TimeToHorizon" not in given:
        raise IlflowError("wrappers: an imitation policy's env ends in TimeToHorizon; the config has none")
    return make_imitation_env(env_id, h_max=given.get("NoiseLevelAction"), horizon=int(given["TimeToHorizon"]))


def _find(env: gym.Env, kind: type) -> gym.Wrapper | None:
    while isinstance(env, gym.Wrapper):
        if isinstance(env, kind):
            return env
        env = env.env
    return None


def imitation_reward_fn(
    env: gym.Env,
    state_reward: StateReward,
    *,
    floor: float | None = None,
    scale: float = 1.0,
) -> Callable[[Tensor, Tensor, Tensor], Tensor]:
    """The trainer's batched reward for ``env`` (an instance built like ``make_imitation_env``).

    Args:
        env: tells the layout: a TimeToHorizon wrapper appends one observation feature, a
            NoiseLevelAction wrapper one action coordinate (both last).
        state_reward: reward on raw states and the chosen noise level h (zeros without
            the h-action).
        floor: apply the termination rule (:mod:`ilflow_hub.envs.absorbing`) with this
            floor; ``None`` uses the raw reward.
        scale: divisor of the shifted reward under the rule.
    """
    has_time = _find(env, TimeToHorizon) is not None
    noise = _find(env, NoiseLevelAction)

    @torch.no_grad()
    def reward_fn(obs: Tensor, action: Tensor, next_obs: Tensor) -> Tensor:
        s, s_next = (obs[:, :-1], next_obs[:, :-1]) if has_time else (obs, next_obs)
        if noise is not None:
            h = NoiseLevelAction.h_of(action[:, -1], noise.h_max)
        else:
            h = torch.zeros(len(obs), dtype=obs.dtype)
        r = state_reward(s, h, s_next)
        return r if floor is None else absorbing_reward(r, floor, scale)

    return reward_fn
