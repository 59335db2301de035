"""Make gymnasium envs by id, with one-line errors for ids that do not exist."""

from __future__ import annotations

import warnings

import gymnasium as gym

from ilflow_hub.errors import IlflowError


# MuJoCo warnings that gymnasium's own model files trigger on every env creation and that
# no user can act on (HalfCheetah-v5's XML uses the deprecated `settotalmass`).
_KNOWN_MUJOCO_NOISE = ("compiler attribute 'settotalmass' is deprecated",)
_mujoco_hooked = False


def route_mujoco_warnings() -> None:
    """Send MuJoCo's C-level warnings through Python's ``warnings`` (shown once each).

    By default MuJoCo prints each warning to stderr and appends it to ``MUJOCO_LOG.TXT``
    in the working directory, every time a model is compiled (each evaluation makes an
    env). Known noise from gymnasium's model files is dropped; anything else still shows.
    """
    global _mujoco_hooked
    if _mujoco_hooked:
        return
    try:
        import mujoco
    except ImportError:
        return

    def on_warning(message: str) -> None:
        if not any(noise in message for noise in _KNOWN_MUJOCO_NOISE):
            warnings.warn(f"MuJoCo: {message}", RuntimeWarning, stacklevel=2)

    mujoco.set_mju_user_warning(on_warning)
    _mujoco_hooked = True


def make_env(env_id: str, **kwargs) -> gym.Env:
    """``gymnasium.make(env_id)`` (with its TimeLimit), or an IlflowError naming the id."""
    route_mujoco_warnings()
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
