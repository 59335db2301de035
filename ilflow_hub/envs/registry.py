"""Make gymnasium envs by id, with one-line errors for ids that do not exist."""

from __future__ import annotations

import gymnasium as gym

from ilflow_hub.errors import IlflowError


def make_env(env_id: str, **kwargs) -> gym.Env:
    """``gymnasium.make(env_id)`` (with its TimeLimit), or an IlflowError naming the id."""
    try:
        return gym.make(env_id, **kwargs)
    except gym.error.Error as e:
        raise IlflowError(f"env {env_id!r}: {e} (gymnasium ids look like Hopper-v5)") from e
    except ImportError as e:
        raise IlflowError(f"env {env_id!r}: its simulator is not installed ({e})") from e


def horizon_of(env: gym.Env) -> int:
    """The env's time limit T (``spec.max_episode_steps``), or an IlflowError if it has none."""
    steps = env.spec.max_episode_steps if env.spec is not None else None
    if not steps:
        name = env.spec.id if env.spec else type(env.unwrapped).__name__
        raise IlflowError(f"env {name}: no time limit; finite-horizon training needs one (pass horizon=T)")
    return int(steps)
