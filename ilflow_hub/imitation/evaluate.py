"""Deterministic evaluation of an imitation policy: true return, learned return, chosen h.

Every evaluation runs the same episodes (reset seeds ``EVAL_SEED + i``), scores them with
the env's reward and with the learned one (over the full horizon, with the termination
rule of :mod:`ilflow_hub.reward.shaping`), and records the mean h the agent chose.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from ilflow_hub.envs.time_to_horizon import TimeToHorizon

EVAL_SEED = 10_000
Act = Callable[[np.ndarray], np.ndarray]


@dataclass
class Trace:
    """One evaluation episode, raw env states (without the time feature)."""

    states: np.ndarray  # (T+1, d)
    h: np.ndarray  # (T,)
    env_rewards: np.ndarray  # (T,)
    terminated: bool


def learned_log_probs(model, trace: Trace, shaping) -> np.ndarray:
    """``ℓ`` of ``shaping`` (:meth:`RewardShaping.log_prob`) for each transition of ``trace``; ``(T,)``."""
    s = torch.from_numpy(trace.states[:-1]).float()
    s_next = torch.from_numpy(trace.states[1:]).float()
    h = torch.from_numpy(trace.h).float()
    with torch.no_grad():
        return shaping.log_prob(model, s, s_next, h).double().numpy()


def rollout(env, act: Act, seed: int, *, recorder=None, name: str | None = None, model=None, shaping=None) -> Trace:
    """Run one deterministic episode of ``env`` (an imitation env) from reset ``seed``.

    With a ``recorder``, each step is logged (learned reward computed per step, which
    only recording does).
    """
    obs, _ = env.reset(seed=seed)
    if recorder is not None:
        recorder.begin_episode(env, name)
    states, hs, rewards = [TimeToHorizon.split(obs)[0]], [], []
    terminated = truncated = False
    t = 0
    while not (terminated or truncated):
        obs, r, terminated, truncated, info = env.step(act(obs))
        t += 1
        state = TimeToHorizon.split(obs)[0]
        h = float(info.get("h", 0.0))
        if recorder is not None:
            learned = None
            if model is not None:
                with torch.no_grad():
                    lp = shaping.log_prob(model, torch.from_numpy(states[-1][None]).float(),
                                          torch.from_numpy(state[None]).float(), torch.tensor([h]))
                learned = float(shaping(lp.double().numpy())[0])
            recorder.log_step(t, env, env_reward=float(r), learned_reward=learned, h=h)
        states.append(state)
        hs.append(h)
        rewards.append(float(r))
    return Trace(np.asarray(states, np.float32), np.asarray(hs), np.asarray(rewards), bool(terminated))


def evaluate(make_env, act: Act, model, shaping, *, episodes: int = 10, seed: int = EVAL_SEED) -> dict:
    """Deterministic episodes from seeds ``seed + i``: true and learned returns, mean h."""
    env = make_env()
    try:
        traces = [rollout(env, act, seed + i) for i in range(episodes)]
    finally:
        env.close()
    true = np.array([tr.env_rewards.sum() for tr in traces])
    log_probs = [learned_log_probs(model, tr, shaping) for tr in traces]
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
        "h_mean": float(np.mean(np.concatenate([tr.h for tr in traces]))),
        "lengths": [len(tr.h) for tr in traces],
        "terminated": sum(tr.terminated for tr in traces),
    }


def random_return(make_env, *, episodes: int = 10, seed: int = EVAL_SEED) -> dict:
    """Uniform-random policy's true return on the same seeds as :func:`evaluate`."""
    env = make_env()
    rng = np.random.default_rng(seed)
    low, high = env.action_space.low, env.action_space.high
    returns = []
    try:
        for i in range(episodes):
            env.reset(seed=seed + i)
            total, done = 0.0, False
            while not done:
                _, r, terminated, truncated, _ = env.step(rng.uniform(low, high).astype(np.float32))
                total += float(r)
                done = terminated or truncated
            returns.append(total)
    finally:
        env.close()
    return {"episodes": episodes, "return_mean": float(np.mean(returns)), "return_std": float(np.std(returns)),
            "returns": returns}


def normalized(agent: float, random: float, expert: float | None) -> float | None:
    """``(agent − random) / (expert − random)``; None without an expert return."""
    if expert is None or expert == random:
        return None
    return float((agent - random) / (expert - random))
