"""Append the normalized time to the horizon to the observation (finite-horizon MDPs)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from ilflow_hub.envs.registry import horizon_of


class TimeToHorizon(gym.Wrapper):
    """Observation ``[s, (T - t) / T]`` and an episode that ends (truncated) at t = T.

    With a finite horizon the optimal value depends on the steps left, so the policy and
    critics must see it; ``(T - t)/T`` is 1 at reset and 0 in the state reached at the
    horizon. Ending the episode here at T (whatever inner limit exists) makes "truncated"
    mean "horizon reached", which is what finite-horizon SAC treats as terminal.

    Args:
        env: an env with a flat Box observation space.
        horizon: T; defaults to the env's time limit.
    """

    def __init__(self, env: gym.Env, horizon: int | None = None):
        super().__init__(env)
        self.horizon = int(horizon) if horizon is not None else horizon_of(env)
        box = env.observation_space
        self.observation_space = gym.spaces.Box(
            low=np.append(box.low, 0.0).astype(box.dtype),
            high=np.append(box.high, 1.0).astype(box.dtype),
            dtype=box.dtype,
        )
        self.t = 0

    def _augment(self, obs: np.ndarray) -> np.ndarray:
        return np.append(obs, (self.horizon - self.t) / self.horizon).astype(self.observation_space.dtype)

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.t = 0
        return self._augment(obs), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.t += 1
        truncated = bool(truncated or self.t >= self.horizon)
        return self._augment(obs), reward, terminated, truncated, info

    @staticmethod
    def split(obs):
        """``(state, time_left_fraction)`` from augmented observations ``(*, d+1)``."""
        return obs[..., :-1], obs[..., -1]
