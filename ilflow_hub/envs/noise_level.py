"""Let the agent choose the reward's noise level h with one extra action dimension."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

H_MAX = 4.5  # the paper's h_max


class NoiseLevelAction(gym.Wrapper):
    """Action ``[a, u]`` with ``u ∈ [-1, 1]`` mapped to ``h = (u + 1)/2 · h_max``; the env gets ``a``.

    IL-flOw's reward ``log p(s'|s, h)`` is conditioned on a noise level that the agent
    picks per step (paper, section 3.3): large h early, when the agent is far from the
    data, small h once it imitates well. The chosen h is in ``info["h"]``; a batched
    reward computes it from the stored action with :meth:`h_of`.

    Args:
        env: an env with a flat Box action space.
        h_max: the largest noise level the reward model was trained with.
    """

    def __init__(self, env: gym.Env, h_max: float = H_MAX):
        super().__init__(env)
        self.h_max = float(h_max)
        box = env.action_space
        self.action_space = gym.spaces.Box(
            low=np.append(box.low, -1.0).astype(box.dtype),
            high=np.append(box.high, 1.0).astype(box.dtype),
            dtype=box.dtype,
        )

    def step(self, action):
        action = np.asarray(action)
        h = float(self.h_of(action[-1], self.h_max))
        obs, reward, terminated, truncated, info = self.env.step(action[:-1])
        info = dict(info, h=h)
        return obs, reward, terminated, truncated, info

    @staticmethod
    def h_of(u, h_max: float):
        """Noise level from the extra action coordinate ``u ∈ [-1, 1]`` (numpy or torch, any shape)."""
        return ((u + 1.0) * 0.5 * h_max).clip(0.0, h_max)
