"""Deterministic evaluation of an imitation policy: true return, learned return, chosen h.

Every evaluation runs the same episodes (reset seeds ``EVAL_SEED + i``), scores them with
the env's reward and with the learned one (over the full horizon, with the termination
rule of :mod:`ilflow_hub.reward.shaping`), and records the mean h the agent chose.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from ilflow_hub.envs.rollout import EVAL_SEED, Episode, random_returns
from ilflow_hub.envs.rollout import rollout as run_episode
from ilflow_hub.envs.time_to_horizon import TimeToHorizon

__all__ = ["EVAL_SEED", "evaluate", "learned_log_probs", "normalized", "random_returns", "rollout"]

Act = Callable[[np.ndarray], np.ndarray]


def learned_log_probs(model, episode: Episode, shaping) -> np.ndarray:
    """``ℓ`` of ``shaping`` (:meth:`RewardShaping.log_prob`) for each transition of ``episode``; ``(T,)``."""
    s = torch.from_numpy(episode.states[:-1]).float()
    s_next = torch.from_numpy(episode.states[1:]).float()
    h = torch.from_numpy(_h(episode)).float()
    with torch.no_grad():
        return shaping.log_prob(model, s, s_next, h).double().numpy()


def _h(episode: Episode) -> np.ndarray:
    """The h the agent chose per step; 0 where the env has no h-action."""
    return episode.h if episode.h is not None else np.zeros(episode.transitions)


def rollout(env, act: Act, seed: int, *, recorder=None, name: str | None = None, model=None, shaping=None) -> Episode:
    """One deterministic episode of ``env`` (an imitation env) from reset ``seed``; raw states
    (without the time feature).

    With a ``recorder``, each step is logged (learned reward computed per step, which
    only recording does).
    """
    state_of = lambda o: TimeToHorizon.split(o)[0]  # noqa: E731
    if recorder is None:
        return run_episode(env, act, seed, state_of=state_of)

    def on_step(t, obs, _action, r, next_obs, info):
        h = float(info.get("h", 0.0))
        learned = None
        if model is not None:
            s, s_next = (torch.from_numpy(state_of(o)[None]).float() for o in (obs, next_obs))
            with torch.no_grad():
                lp = shaping.log_prob(model, s, s_next, torch.tensor([h]))
            learned = float(shaping(lp.double().numpy())[0])
        recorder.log_step(t, env, env_reward=r, learned_reward=learned, h=h)

    return run_episode(env, act, seed, state_of=state_of, on_reset=lambda _obs: recorder.begin_episode(env, name),
                       on_step=on_step)


def evaluate(make_env, act: Act, model, shaping, *, episodes: int = 10, seed: int = EVAL_SEED) -> dict:
    """Deterministic episodes from seeds ``seed + i``: true and learned returns, mean h."""
    env = make_env()
    try:
        runs = [rollout(env, act, seed + i) for i in range(episodes)]
    finally:
        env.close()
    true = np.array([ep.env_return for ep in runs])
    log_probs = [learned_log_probs(model, ep, shaping) for ep in runs]
    learned = np.array([shaping.episode_return(lp, horizon=0) for lp in log_probs])
    return {
        "episodes": episodes,
        "seeds": [seed + i for i in range(episodes)],
        "return_mean": float(true.mean()),
        "return_std": float(true.std()),
        "returns": true.tolist(),
        "learned_return_mean": float(learned.mean()),
        "learned_returns": learned.tolist(),
        "logp_per_step_mean": float(np.mean(np.concatenate(log_probs))),
        "h_mean": float(np.mean(np.concatenate([_h(ep) for ep in runs]))),
        "lengths": [ep.transitions for ep in runs],
        "terminated": sum(ep.terminated for ep in runs),
    }


def normalized(agent: float, random: float, expert: float | None) -> float | None:
    """``(agent − random) / (expert − random)``; None without an expert return."""
    if expert is None or expert == random:
        return None
    return float((agent - random) / (expert - random))
