"""A gymnasium wrapper that replaces an env's reward with a learned flow reward.

For any gymnasium RL library (Stable-Baselines3, CleanRL, TorchRL)::

    import gymnasium as gym
    from ilflow_hub.reward import FlowReward, FlowRewardModel

    model = FlowRewardModel.from_pretrained("rewards/pendulum")
    env = FlowReward(gym.make("Pendulum-v1"), model, h=0.0)
    obs, _ = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    info["env_reward"]  # the env's own reward, kept for evaluation

This computes the flow once per step (batch of one: simple, not fast); ilflow's own
policy training labels transitions in batches instead (``ilflow policy train``).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch

from ilflow_hub.errors import IlflowError


class FlowReward(gym.Wrapper):
    """Reward ``log p̃(s'|s,h) + w · log p̃(s'|h)`` in place of the env's.

    Args:
        env: an env whose observations are the states the reward models.
        model: a :class:`~ilflow_hub.reward.FlowRewardModel`.
        h: the noise level, a number, or ``"info"`` to read it from ``info["h"]`` (as set
            by :class:`~ilflow_hub.envs.NoiseLevelAction` when the agent chooses it).
        state_weight: w of the state-density term (0: the paper's reward).
    """

    def __init__(self, env: gym.Env, model, *, h: float | str = 0.0, state_weight: float = 0.0):
        super().__init__(env)
        shape = env.observation_space.shape
        if shape is None or len(shape) != 1 or shape[0] != int(model.config["state_dim"]):
            raise IlflowError(f"FlowReward: env observations {shape} do not match the reward's "
                              f"{model.config['state_dim']}-dim states ({model.config.get('env_id')})")
        if not (h == "info" or isinstance(h, int | float)):
            raise IlflowError(f"FlowReward: h must be a number or 'info', got {h!r}")
        self.model, self.h, self.state_weight = model, h, float(state_weight)
        self._last: np.ndarray | None = None

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._last = np.asarray(obs, np.float32)
        return obs, info

    def step(self, action):
        obs, env_reward, terminated, truncated, info = self.env.step(action)
        h = info.get("h", 0.0) if self.h == "info" else self.h
        s = torch.from_numpy(self._last[None])
        s_next = torch.from_numpy(np.asarray(obs, np.float32)[None])
        reward = float(self.model.reward(s, s_next, float(h), state_weight=self.state_weight)[0])
        self._last = np.asarray(obs, np.float32)
        return obs, reward, terminated, truncated, dict(info, env_reward=env_reward, flow_h=float(h))
