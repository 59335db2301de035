"""Score episodes with a learned reward, beside the env's return: ``ilflow reward score``.

Episodes are scored with one form of the reward (:class:`~ilflow_hub.reward.shaping.LearnedReward`:
the reward's default form unless another is chosen), the reward policy training is given.
The learned return of an episode is defined over the full horizon with the termination
rule that policy training uses (:mod:`ilflow_hub.reward.shaping`): each transition earns
``(max(ℓ, floor) − floor)/scale`` and the steps after a termination earn 0 — the floor in
log-prob units. A plain sum of ``ℓ`` instead favours episodes that end early (short
episodes pile up less negative mass); it is reported too, with the per-step mean.
"""

from __future__ import annotations

import numpy as np


def spearman(x, y) -> float | None:
    """Spearman rank correlation, None when undefined (fewer than 3 points or constant input)."""
    from scipy.stats import spearmanr

    x, y = np.asarray(x, float), np.asarray(y, float)
    keep = np.isfinite(x) & np.isfinite(y)
    if keep.sum() < 3 or np.ptp(x[keep]) == 0 or np.ptp(y[keep]) == 0:
        return None
    return float(spearmanr(x[keep], y[keep]).statistic)


def score_dataset(reward, demos, *, h: float = 0.0) -> dict:
    """:func:`score_episodes` on a :class:`~ilflow_hub.demos.DemoSet`, refused when the set is of another env.

    A reward scores states of the env it was trained on; a dataset of another env (or one
    whose states have another dimension) is one line naming both, before anything is scored.
    """
    from ilflow_hub.errors import IlflowError

    model = reward.model
    trained_on, dim = model.config.get("env_id"), int(model.config["state_dim"])
    if (trained_on and demos.env_id != trained_on) or demos.state_dim != dim:
        raise IlflowError(f"dataset {demos.source or ''} holds {demos.env_id} states ({demos.state_dim} dims); reward "
                          f"{model.source or ''} was trained on {trained_on} ({dim} dims): score it with a "
                          f"{demos.env_id} reward")
    return score_episodes(reward, demos.episodes, h=h)


def score_episodes(reward, episodes, *, h: float = 0.0) -> dict:
    """Per-episode learned returns (three definitions) and their rank agreement with env returns.

    Args:
        reward: a :class:`~ilflow_hub.reward.shaping.LearnedReward` (a model under one form).
        episodes: :class:`~ilflow_hub.demos.Episode` objects.
        h: the noise level to score at, for a form with the h-action (0: the sharpest fit);
            the other forms are scored at h = 0 and refuse another.
    """
    from ilflow_hub.checks import finite

    finite("--h", h, 0.0, reward.model.h_max)
    reward.check_h(h, option="--h")
    rows = []
    all_lp = []
    for i, ep in enumerate(episodes):
        lp, learned = reward.episode(ep.states, h)
        all_lp.append(lp)
        rows.append({
            "episode": i,
            "transitions": int(len(lp)),
            "terminated": ep.terminated,
            "action_noise": ep.action_noise,
            "env_return": ep.env_return,
            "learned_return": float(learned.sum()),
            "logp_sum": float(lp.sum()),
            "logp_mean": float(lp.mean()),
        })
    env = [r["env_return"] if r["env_return"] is not None else np.nan for r in rows]
    lp = np.concatenate(all_lp)
    return {
        "form": reward.form,
        "formula": reward.formula(),
        "h": h,
        "state_weight": reward.shaping.state_weight,
        "shaping": reward.shaping.to_dict(),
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
