"""Gymnasium and Stable-Baselines3 wrappers that replace an env's reward with a learned flow reward.

For any gymnasium RL library (Stable-Baselines3, CleanRL, TorchRL)::

    import gymnasium as gym
    from ilflow_hub.reward import FlowReward, FlowRewardModel

    model = FlowRewardModel.from_pretrained("rewards/pendulum")
    env = FlowReward(gym.make("Pendulum-v1"), model)            # the reward's default form
    obs, _ = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    info["env_reward"], info["log_prob"]  # the env's own reward; the unshaped log-probability

With several envs, score every env's transition of a step in one flow call (the flow's cost
per call hardly grows with the batch): :class:`FlowRewardVector` around a
``gymnasium.vector`` env, or :class:`FlowRewardVecEnv` around a Stable-Baselines3 ``VecEnv``
(Stable-Baselines3 is imported only when that name is used)::

    from stable_baselines3 import SAC
    from stable_baselines3.common.env_util import make_vec_env
    from ilflow_hub.reward.wrapper import FlowRewardVecEnv

    venv = FlowRewardVecEnv(make_vec_env("Pendulum-v1", n_envs=4), model)
    SAC("MlpPolicy", venv, gradient_steps=4).learn(20_000)  # one update per env step, as with one env

The reward is the one ``ilflow policy train`` labels its transitions with, of the same form
(:class:`~ilflow_hub.reward.shaping.LearnedReward`; ``form="paper"`` for the seed's):
``(max(ℓ, floor) − floor)/scale``, never negative, so ending an episode early (Hopper,
Walker2d fall over) can never raise the return, which raw log-probabilities, mostly
negative off the data, reward. ``raw=True`` gives ``ℓ`` itself (then add your own
termination rule). Wrap the env as it comes, before any observation normalization: the
reward models the env's own states.

What the wrappers do **not** add that ``ilflow policy train`` does:

- the time-to-horizon feature (:class:`~ilflow_hub.envs.TimeToHorizon`): policy training
  appends the steps left to the observation and ends every bootstrap at the horizon, where
  Stable-Baselines3 treats a time limit as infinite-horizon and bootstraps through it;
- the discount: policy training uses the form's (0.99 for ``contrast``, 1.0, the paper's
  undiscounted objective, for ``paper``); your library uses its own (SB3's is 0.99);
- the h-action of ``paper``: policy training lets the agent choose the noise level h as an
  extra action coordinate (:class:`~ilflow_hub.envs.NoiseLevelAction`); here h is fixed
  (``h=``), or read from ``info["h"]`` when you add that wrapper yourself (``h="info"``);
- its SAC settings (``--preset``), its learned-return model selection and its batched
  labelling of the replay buffer (the reward per call here, batched over envs at most).

Threads: each wrapper scores on ``num_threads`` torch threads (default 1, what ``policy
train`` trains on) for its own call only and restores the caller's setting after, so it
never changes what the RL library around it runs on. One thread is fastest for these small
networks on a shared CPU; set ``torch.set_num_threads(1)`` for the library's own networks too
(``benchmarks/wrapper_speed.py`` measures both).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch

from ilflow_hub.errors import IlflowError
from ilflow_hub.threads import torch_threads


class _Scorer:
    """One form's reward of a batch of transitions ``(N, d)``, on its own torch threads.

    The checks and the knobs every wrapper shares (see :class:`FlowReward` for the arguments);
    ``who`` names the wrapper in errors.
    """

    def __init__(self, who: str, observation_space, model, *, form, state_weight, h, shaping, raw, num_threads):
        from ilflow_hub.reward.shaping import LearnedReward

        shape = getattr(observation_space, "shape", None)
        if shape is None or len(shape) != 1 or shape[0] != int(model.config["state_dim"]):
            raise IlflowError(f"{who}: env observations {shape} do not match the reward's "
                              f"{model.config['state_dim']}-dim states ({model.config.get('env_id')})")
        if not (h == "info" or (isinstance(h, int | float) and not isinstance(h, bool))):
            raise IlflowError(f"{who}: h must be a number or 'info', got {h!r}")
        if shaping is not None and (form is not None or state_weight is not None):
            raise IlflowError(f"{who}: give a shaping, or a form (and state_weight), not both")
        if num_threads is not None and (isinstance(num_threads, bool) or not isinstance(num_threads, int)
                                        or num_threads < 1):
            raise IlflowError(f"{who}: num_threads must be a positive integer or None, got {num_threads!r}")
        self.learned = (LearnedReward(model, shaping, shaping.form) if shaping is not None
                        else LearnedReward.of(model, form, state_weight=state_weight, option=f"{who}: state_weight"))
        if h == "info" and not self.learned.shaping.h_action:  # training scores such a form at h = 0
            raise IlflowError(f"{who}: h='info' reads the h-action's noise level, and the form {self.learned.form} "
                              "has none (it is scored at h = 0); leave h at 0, or choose the form paper")
        if h != "info":
            self.learned.check_h(h, option=f"{who}: h")
        self.h, self.raw, self.num_threads = h, bool(raw), num_threads

    def __call__(self, s: np.ndarray, s_next: np.ndarray, h) -> tuple[np.ndarray, np.ndarray]:
        """The rewards and ``ℓ`` ``(N,)`` (float32) of transitions ``s → s_next`` ``(N, d)`` at ``h``
        (a number, or ``(N,)``)."""
        h = float(h) if np.ndim(h) == 0 else torch.from_numpy(np.asarray(h, np.float32))
        # inference mode, not only the model's no_grad: a call of one transition is ~200 small ops,
        # and each skips autograd's dispatch (benchmarks/wrapper_speed.py, "flow call alone")
        with torch_threads(self.num_threads), torch.inference_mode():
            log_prob = self.learned.log_prob(torch.from_numpy(s), torch.from_numpy(s_next), h)
            reward = log_prob if self.raw else self.learned.shaping(log_prob)
        return reward.numpy(), log_prob.numpy()


def _states(obs) -> np.ndarray:
    """Observations as a float32 array of its own (the env may reuse its buffer)."""
    return np.array(obs, dtype=np.float32)


class _Knobs:
    """The properties every wrapper shows of its reward."""

    scorer: _Scorer

    @property
    def learned(self):
        """The :class:`~ilflow_hub.reward.shaping.LearnedReward` the wrapper pays."""
        return self.scorer.learned

    @property
    def shaping(self):
        return self.scorer.learned.shaping

    @property
    def form(self) -> str:
        return self.scorer.learned.form

    @property
    def state_weight(self) -> float:
        return self.shaping.state_weight

    @property
    def h(self):
        return self.scorer.h

    @property
    def raw(self) -> bool:
        return self.scorer.raw

    @property
    def num_threads(self) -> int | None:
        return self.scorer.num_threads


class FlowReward(_Knobs, gym.Wrapper):
    """The learned reward of one form (:class:`~ilflow_hub.reward.shaping.LearnedReward`) in place of the env's.

    Args:
        env: an env whose observations are the states the reward models, ``(d,)``.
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
        num_threads: torch threads for the wrapper's own flow call, the caller's setting
            restored after (None: score on whatever the caller set).

    Each step adds ``info["env_reward"]`` (the env's reward), ``info["log_prob"]`` (``ℓ``) and
    ``info["flow_h"]`` (the h it was scored at).
    """

    def __init__(self, env: gym.Env, model, *, form: str | None = None, state_weight: float | None = None,
                 h: float | str = 0.0, shaping=None, raw: bool = False, num_threads: int | None = 1):
        super().__init__(env)
        self.scorer = _Scorer("FlowReward", env.observation_space, model, form=form, state_weight=state_weight,
                              h=h, shaping=shaping, raw=raw, num_threads=num_threads)
        self.model = model
        self._last: np.ndarray | None = None

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._last = _states(obs)
        return obs, info

    def step(self, action):
        if self._last is None:
            raise IlflowError("FlowReward: step() before reset()")
        obs, env_reward, terminated, truncated, info = self.env.step(action)
        h = float(info.get("h", 0.0)) if self.h == "info" else float(self.h)
        s_next = _states(obs)
        reward, log_prob = self.scorer(self._last[None], s_next[None], h)
        self._last = s_next
        return obs, float(reward[0]), terminated, truncated, dict(info, env_reward=env_reward,
                                                                  log_prob=float(log_prob[0]), flow_h=h)


class FlowRewardVector(_Knobs, gym.vector.VectorWrapper):
    """:class:`FlowReward` for a ``gymnasium.vector`` env: every env's transition of a step in one flow call.

    Args:
        env: a vector env whose single observations are the reward's states ``(d,)``, with
            any of gymnasium's autoreset modes (its ``metadata["autoreset_mode"]``).
        model, form, state_weight, h, shaping, raw, num_threads: as :class:`FlowReward`
            (``h="info"`` reads ``info["h"]``, an ``(n,)`` array).

    The rewards are ``(n,)``, one per env. A step that only resets an env (the autoreset
    mode ``NEXT_STEP``'s step after an episode's end) has no transition to score: it pays 0,
    as gymnasium's own reward there is, with ``ℓ`` NaN; with ``SAME_STEP`` the finished
    episode's last transition is scored to ``info["final_obs"]``. ``info`` gains
    ``env_reward``, ``log_prob`` and ``flow_h`` arrays ``(n,)``.
    """

    def __init__(self, env: gym.vector.VectorEnv, model, *, form: str | None = None,
                 state_weight: float | None = None, h: float | str = 0.0, shaping=None, raw: bool = False,
                 num_threads: int | None = 1):
        super().__init__(env)
        self.scorer = _Scorer("FlowRewardVector", env.single_observation_space, model, form=form,
                              state_weight=state_weight, h=h, shaping=shaping, raw=raw, num_threads=num_threads)
        self.model = model
        self.autoreset_mode = env.metadata.get("autoreset_mode", gym.vector.AutoresetMode.NEXT_STEP)
        self._last: np.ndarray | None = None
        self._resets = np.zeros(env.num_envs, dtype=bool)  # envs whose next step only resets them (NEXT_STEP)

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        mask = (options or {}).get("reset_mask")
        if self._last is None or mask is None:
            self._last, self._resets[:] = _states(obs), False
        else:
            mask = np.asarray(mask, dtype=bool)
            self._last[mask] = _states(obs)[mask]
            self._resets[mask] = False
        return obs, info

    def step(self, actions):
        if self._last is None:
            raise IlflowError("FlowRewardVector: step() before reset()")
        obs, env_reward, terminated, truncated, info = self.env.step(actions)
        n = self.num_envs
        s_next = _states(obs)
        if self.autoreset_mode == gym.vector.AutoresetMode.SAME_STEP:
            for j in np.flatnonzero(np.asarray(info.get("_final_obs", np.zeros(n, bool)))):
                s_next[j] = info["final_obs"][j]
        if self.h == "info":
            h = np.asarray(info.get("h", np.zeros(n)), dtype=np.float32).reshape(n)
        else:
            h = np.full(n, float(self.h), dtype=np.float32)
        live = ~self._resets
        reward, log_prob = np.zeros(n, np.float32), np.full(n, np.nan, np.float32)
        if live.all():
            reward, log_prob = self.scorer(self._last, s_next, h if self.h == "info" else float(self.h))
        elif live.any():
            reward[live], log_prob[live] = self.scorer(self._last[live], s_next[live], h[live])
        self._last = _states(obs)
        if self.autoreset_mode == gym.vector.AutoresetMode.NEXT_STEP:
            self._resets = np.asarray(terminated) | np.asarray(truncated)
        everywhere = np.ones(n, dtype=bool)
        info = dict(info, env_reward=np.asarray(env_reward), _env_reward=everywhere, log_prob=log_prob,
                    _log_prob=everywhere, flow_h=h, _flow_h=everywhere)
        return obs, reward.astype(np.float64), terminated, truncated, info


def _flow_reward_vec_env() -> type:
    """:class:`FlowRewardVecEnv`, built on Stable-Baselines3's ``VecEnvWrapper`` when first asked for."""
    try:
        from stable_baselines3.common.vec_env import VecEnvWrapper
    except ImportError as e:
        raise IlflowError("FlowRewardVecEnv wraps a Stable-Baselines3 VecEnv: pip install stable-baselines3 "
                          "(or use FlowRewardVector with a gymnasium.vector env)") from e

    class FlowRewardVecEnv(_Knobs, VecEnvWrapper):
        """:class:`FlowReward` for a Stable-Baselines3 ``VecEnv``: every env's transition of a step in one flow call.

        Args:
            venv: a ``VecEnv`` whose observations are the reward's states (``(n, d)``), not yet
                normalized (wrap it before ``VecNormalize``).
            model, form, state_weight, h, shaping, raw, num_threads: as :class:`FlowReward`
                (``h="info"`` reads each env's ``info["h"]``).

        An episode's last transition is scored to SB3's ``info["terminal_observation"]`` (the
        observation returned is already the next episode's first). Each env's ``info`` gains
        ``env_reward``, ``log_prob`` and ``flow_h``.
        """

        def __init__(self, venv, model, *, form: str | None = None, state_weight: float | None = None,
                     h: float | str = 0.0, shaping=None, raw: bool = False, num_threads: int | None = 1):
            super().__init__(venv)
            self.scorer = _Scorer("FlowRewardVecEnv", venv.observation_space, model, form=form,
                                  state_weight=state_weight, h=h, shaping=shaping, raw=raw, num_threads=num_threads)
            self.model = model
            self._last: np.ndarray | None = None

        def reset(self):
            obs = self.venv.reset()
            self._last = _states(obs)
            return obs

        def step_wait(self):
            if self._last is None:
                raise IlflowError("FlowRewardVecEnv: step() before reset()")
            obs, env_reward, dones, infos = self.venv.step_wait()
            s_next = _states(obs)
            for j in np.flatnonzero(dones):
                s_next[j] = infos[j]["terminal_observation"]
            h = (np.array([float(info.get("h", 0.0)) for info in infos], dtype=np.float32) if self.h == "info"
                 else float(self.h))
            reward, log_prob = self.scorer(self._last, s_next, h)
            self._last = _states(obs)
            for j, info in enumerate(infos):
                info.update(env_reward=float(env_reward[j]), log_prob=float(log_prob[j]),
                            flow_h=float(h if np.ndim(h) == 0 else h[j]))
            return obs, reward, dones, infos

    FlowRewardVecEnv.__module__ = __name__
    return FlowRewardVecEnv


def __getattr__(name: str):
    if name == "FlowRewardVecEnv":  # SB3 is an optional dependency: imported on first use only
        cls = _flow_reward_vec_env()
        globals()[name] = cls
        return cls
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
