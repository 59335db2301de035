"""A gymnasium wrapper that replaces an env's reward with a learned flow reward.

For any gymnasium RL library (Stable-Baselines3, CleanRL, TorchRL)::

    import gymnasium as gym
    from ilflow_hub.reward import FlowReward, FlowRewardModel

    model = FlowRewardModel.from_pretrained("rewards/pendulum")
    env = FlowReward(gym.make("Pendulum-v1"), model)            # the reward's default form
    obs, _ = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    info["env_reward"], info["log_prob"]  # the env's own reward; the unshaped log-probability

The reward is the one ``ilflow policy train`` labels its transitions with, of the same form
(:class:`~ilflow_hub.reward.shaping.LearnedReward`; ``form="paper"`` for the seed's):
``(max(ℓ, floor) − floor)/scale``, never negative, so ending an episode early (Hopper,
Walker2d fall over) can never raise the return, which raw log-probabilities, mostly
negative off the data, reward. ``raw=True``
gives ``ℓ`` itself (then add your own termination rule).

This computes the flow once per step (batch of one: simple, not fast); ilflow's own
policy training labels transitions in batches instead (``ilflow policy train``).

It leaves torch's thread count alone: the RL library that drives the env owns that
setting (ilflow's own training functions scope theirs to one thread, which is fastest for
these small networks on a shared CPU; ``torch.set_num_threads(1)`` usually is for SB3's
default MLPs as well).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch

from ilflow_hub.errors import IlflowError


class FlowReward(gym.Wrapper):
    """The learned reward of one form (:class:`~ilflow_hub.reward.shaping.LearnedReward`) in place of the env's.

    Args:
        env: an env whose observations are the states the reward models.
        model: a :class:`~ilflow_hub.reward.FlowRewardModel`.
        form: the reward form (:data:`~ilflow_hub.reward.shaping.FORMS`; None: the reward's
            default, what ``ilflow policy train`` uses).
        state_weight: w of the state-density term, a knob of the form ``paper`` only (refused
            with another form; None: the form's).
        h: the noise level, a number (0 unless the form has the h-action, as ``paper`` has),
            or ``"info"`` to read it from ``info["h"]`` (as set by
            :class:`~ilflow_hub.envs.NoiseLevelAction` when the agent chooses it).
        shaping: a full :class:`~ilflow_hub.reward.shaping.RewardShaping` instead of
            ``form`` and ``state_weight``.
        raw: return ``ℓ`` of the form unshaped (no termination rule).
    """

    def __init__(self, env: gym.Env, model, *, form: str | None = None, state_weight: float | None = None,
                 h: float | str = 0.0, shaping=None, raw: bool = False):
        from ilflow_hub.reward.shaping import LearnedReward

        super().__init__(env)
        shape = env.observation_space.shape
        if shape is None or len(shape) != 1 or shape[0] != int(model.config["state_dim"]):
            raise IlflowError(f"FlowReward: env observations {shape} do not match the reward's "
                              f"{model.config['state_dim']}-dim states ({model.config.get('env_id')})")
        if not (h == "info" or isinstance(h, int | float)):
            raise IlflowError(f"FlowReward: h must be a number or 'info', got {h!r}")
        if shaping is not None and (form is not None or state_weight is not None):
            raise IlflowError("FlowReward: give a shaping, or a form (and state_weight), not both")
        self.learned = (LearnedReward(model, shaping, shaping.form) if shaping is not None
                       else LearnedReward.of(model, form, state_weight=state_weight, option="FlowReward: state_weight"))
        if h != "info":
            self.learned.check_h(h, option="FlowReward: h")
        self.model, self.h, self.raw = model, h, bool(raw)
        self._last: np.ndarray | None = None

    @property
    def shaping(self):
        return self.learned.shaping

    @property
    def form(self) -> str:
        return self.learned.form

    @property
    def state_weight(self) -> float:
        return self.shaping.state_weight

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._last = np.asarray(obs, np.float32)
        return obs, info

    def step(self, action):
        obs, env_reward, terminated, truncated, info = self.env.step(action)
        h = info.get("h", 0.0) if self.h == "info" else self.h
        s = torch.from_numpy(self._last[None])
        s_next = torch.from_numpy(np.asarray(obs, np.float32)[None])
        log_prob = self.learned.log_prob(s, s_next, float(h))
        self._last = np.asarray(obs, np.float32)
        reward = float(log_prob[0] if self.raw else self.shaping(log_prob)[0])
        return obs, reward, terminated, truncated, dict(info, env_reward=env_reward, log_prob=float(log_prob[0]),
                                                        flow_h=float(h))
