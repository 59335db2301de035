"""Score episodes with a learned reward, beside the env's return: ``ilflow reward score``.

The learned return of an episode is defined over the full horizon with the same
termination rule that policy training uses (:mod:`ilflow_hub.reward.shaping`): each
transition earns ``(max(ℓ, floor) − floor)/scale`` and the steps after a termination
earn 0 — the floor in log-prob units. A plain sum of log-probs instead favours episodes
that end early (short episodes pile up less negative mass); it is reported too, with the
per-step mean.
"""

from __future__ import annotations

import numpy as np
import torch


def episode_log_probs(model, states: np.ndarray, h: float, state_weight: float) -> np.ndarray:
    """``log p̃(s'|s,h) + w·log p̃(s'|h)`` for each transition of one episode ``(T+1, d)`` → ``(T,)``."""
    s = torch.from_numpy(np.ascontiguousarray(states[:-1], dtype=np.float32))
    s_next = torch.from_numpy(np.ascontiguousarray(states[1:], dtype=np.float32))
    with torch.no_grad():
        return model.reward(s, s_next, torch.full((len(s),), float(h)), state_weight=state_weight).double().numpy()


def spearman(x, y) -> float | None:
    """Spearman rank correlation, None when undefined (fewer than 3 points or constant input)."""
    from scipy.stats import spearmanr

    x, y = np.asarray(x, float), np.asarray(y, float)
    keep = np.isfinite(x) & np.isfinite(y)
    if keep.sum() < 3 or np.ptp(x[keep]) == 0 or np.ptp(y[keep]) == 0:
        return None
    return float(spearmanr(x[keep], y[keep]).statistic)


def score_dataset(model, demos, *, h: float = 0.0, state_weight: float = 0.0) -> dict:
    """:func:`score_episodes` on a :class:`~ilflow_hub.demos.DemoSet`, refused when the set is of another env.

    A reward scores states of the env it was trained on; a dataset of another env (or one
    whose states have another dimension) is one line naming both, before anything is scored.
    """
    from ilflow_hub.errors import IlflowError

    trained_on, dim = model.config.get("env_id"), int(model.config["state_dim"])
    if (trained_on and demos.env_id != trained_on) or demos.state_dim != dim:
        raise IlflowError(f"dataset {demos.source or ''} holds {demos.env_id} states ({demos.state_dim} dims); reward "
                          f"{model.source or ''} was trained on {trained_on} ({dim} dims): score it with a "
                          f"{demos.env_id} reward")
    return score_episodes(model, demos.episodes, h=h, state_weight=state_weight)


def score_episodes(model, episodes, *, h: float = 0.0, state_weight: float = 0.0) -> dict:
    """Per-episode learned returns (three definitions) and their rank agreement with env returns.

    Args:
        model: a loaded reward model.
        episodes: :class:`~ilflow_hub.demos.Episode` objects.
        h: the noise level to score at (0: the sharpest fit).
        state_weight: w of the state-density term.
    """
    from ilflow_hub.checks import finite
    from ilflow_hub.checks import state_weight as check_state_weight
    from ilflow_hub.reward.shaping import RewardShaping

    finite("--h", h, 0.0, model.h_max)
    check_state_weight("--state-weight", state_weight)
    shaping = RewardShaping.for_model(model, state_weight, form="paper")  # the paper's log p(s'|s,h) + w log p(s'|h)
    rows = []
    all_lp = []
    for i, ep in enumerate(episodes):
        lp = episode_log_probs(model, ep.states, h, state_weight)
        all_lp.append(lp)
        rows.append({
            "episode": i,
            "transitions": int(len(lp)),
            "terminated": ep.terminated,
            "action_noise": ep.action_noise,
            "env_return": ep.env_return,
            "learned_return": shaping.episode_return(lp, horizon=0),
            "logp_sum": float(lp.sum()),
            "logp_mean": float(lp.mean()),
        })
    env = [r["env_return"] if r["env_return"] is not None else np.nan for r in rows]
    lp = np.concatenate(all_lp)
    return {
        "h": h,
        "state_weight": state_weight,
        "shaping": shaping.to_dict(),
        "episodes": rows,
        "spearman": {
            "learned_return": spearman(env, [r["learned_return"] for r in rows]),
            "logp_mean": spearman(env, [r["logp_mean"] for r in rows]),
            "logp_sum": spearman(env, [r["logp_sum"] for r in rows]),
        },
        "per_step": {
            "mean": float(lp.mean()), "std": float(lp.std()), "min": float(lp.min()),
            "median": float(np.median(lp)), "max": float(lp.max()), "count": int(lp.size),
        },
    }
