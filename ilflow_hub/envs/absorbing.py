"""The termination rule: falling early must never pay with log-probability rewards.

Log-probability rewards are mostly negative away from the data, so an agent that can end
the episode (Hopper, Walker2d and InvertedPendulum fall over) learns to end it at once:
measured, without a rule, within 2–3 steps every time on InvertedPendulum.

The rule is an absorbing state: after a termination at step k < T, the episode is
charged ``floor`` for each of the ``T - k`` remaining steps, and every real step's reward
is clipped at ``floor`` from below. Surviving then earns at least ``floor`` per step, so
no terminated episode can beat any surviving one.

Implemented as an equivalent shift that needs no knowledge of t or T at reward time::

    r' = (max(r, floor) - floor) / scale      and 0 after a termination.

For every episode, ``Σ_t r'_t = (Σ_{t<k} max(r_t, floor) + floor · (T - k) - floor · T) / scale``:
the absorbing-state return minus a constant (``floor · T``) divided by a positive
constant, so both rank all policies identically. This is the "clip at a floor and shift"
rule measured in ``research/locomotion.md`` (§1, §2). Note that a very low floor is also an
alive bonus: validate imitation on an env where survival is not the task.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np


def absorbing_reward(r, floor: float, scale: float = 1.0):
    """``(max(r, floor) - floor) / scale`` for numpy arrays, torch tensors or floats."""
    if hasattr(r, "clamp"):
        clipped = r.clamp(min=floor)
    elif isinstance(r, float | int):
        clipped = max(float(r), floor)
    else:
        clipped = np.maximum(r, floor)
    return (clipped - floor) / scale


class AbsorbingTermination(gym.Wrapper):
    """Apply :func:`absorbing_reward` to the step reward; the raw one is ``info["raw_reward"]``.

    Use it around an env whose step reward is the (learned) training reward. When the
    reward is computed in batches from the replay buffer instead, apply the same rule in
    the batched reward function (``imitation_reward_fn(..., floor=...)``).

    Args:
        env: the env whose reward is a log-probability (or any reward bounded below by
            the floor where it matters).
        floor: the value of one absorbing step.
        scale: positive divisor of the shifted reward.
    """

    def __init__(self, env: gym.Env, floor: float, scale: float = 1.0):
        super().__init__(env)
        if not scale > 0:
            raise ValueError(f"AbsorbingTermination: scale must be positive, got {scale}")
        self.floor, self.scale = float(floor), float(scale)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info = dict(info, raw_reward=reward)
        return obs, absorbing_reward(float(reward), self.floor, self.scale), terminated, truncated, info
