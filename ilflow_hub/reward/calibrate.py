"""The paper's Figure 2: learned vs env reward for expert, noisy-expert and random behaviour.

``calibrate`` collects (or takes) three sets of episodes — held-out expert, noisy expert
(per-episode Gaussian action noise L ~ U(0, 1.5), coloured by L) and uniform random —
scores them (:mod:`ilflow_hub.reward.score`) and draws the trajectory-wise and the
step-wise relation between the two rewards. The numbers go in the model card.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from ilflow_hub.atomic import atomic_write_bytes
from ilflow_hub.reward.score import episode_log_probs, score_episodes

NOISE_RANGE = (0.0, 1.5)  # the paper's noisy-expert set
FIRST_SEED = 50_000  # far from the seeds demos and evaluations use, so the data is held out


def collect_sets(env_id: str, *, expert: str = "builtin", episodes: tuple[int, int, int] = (10, 40, 20),
                 seed: int = FIRST_SEED) -> dict:
    """Fresh expert / noisy-expert / random episodes for ``env_id`` from held-out seeds."""
    from ilflow_hub.demos.collect import ResolvedPolicy, collect_episodes, collect_episodes_batched, resolve_expert
    from ilflow_hub.envs.registry import make_env

    env = make_env(env_id)
    try:
        policy = resolve_expert(expert, env_id, env)
        n_expert, n_noisy, n_random = episodes
        # The expert's episodes run batched (one policy call per step for all of them); the
        # random ones are cheap and keep collect_episodes' single random stream.
        return {
            "expert": collect_episodes_batched(env_id, n_expert, policy, seed=seed, width=n_expert),
            "noisy": collect_episodes_batched(env_id, n_noisy, policy, seed=seed + 1_000, noise_range=NOISE_RANGE,
                                              width=n_noisy),
            "random": collect_episodes(env_id, n_random, ResolvedPolicy(None, "random"), seed=seed + 2_000, env=env),
        }
    finally:
        env.close()


def calibration_numbers(model, sets: dict, *, state_weight: float = 0.0) -> dict:
    """Per set: mean env and learned returns; on the noisy set: Spearman correlations."""
    out = {"state_weight": state_weight, "sets": {}}
    for name, eps in sets.items():
        s = score_episodes(model, eps, state_weight=state_weight)
        out["sets"][name] = {
            "episodes": len(eps),
            "env_return_mean": float(np.mean([r["env_return"] for r in s["episodes"]])),
            "learned_return_mean": float(np.mean([r["learned_return"] for r in s["episodes"]])),
            "logp_per_step_mean": s["per_step"]["mean"],
        }
        if name == "noisy":
            out["noisy_spearman"] = s["spearman"]
    sets_ = out["sets"]
    if {"expert", "noisy", "random"} <= set(sets_):
        e, n, r = (sets_[k]["learned_return_mean"] for k in ("expert", "noisy", "random"))
        out["orders_expert_noisy_random"] = bool(e > n > r)
    return out


def check_figure(path: str | Path) -> Path:
    """Refuse, before any rollout, a figure path that cannot become a file: a directory, or
    one whose nearest existing ancestor is not a writable directory."""
    from ilflow_hub.atomic import check_writable
    from ilflow_hub.errors import IlflowError

    path = Path(path)
    if path.is_dir():
        raise IlflowError(f"--figure {path} is a directory; give a file path such as {path / 'calibration.png'}")
    check_writable(path, what="--figure")
    return path


def draw(model, sets: dict, out: str | Path, *, state_weight: float = 0.0, title: str = "") -> Path:
    """Write the two-panel calibration figure (PNG) to ``out`` atomically."""
    check_figure(out)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ilflow_hub.reward.shaping import RewardShaping

    shaping = RewardShaping.for_model(model, state_weight, form="paper")  # the paper's log p(s'|s,h) + w log p(s'|h)
    fig, (ax_traj, ax_step) = plt.subplots(1, 2, figsize=(11, 4.4))
    cmap = plt.get_cmap("plasma_r")
    styles = {"expert": ("black", "expert (held out)"), "random": ("tab:green", "random")}
    noisy = sets.get("noisy", [])
    levels = np.array([ep.action_noise or 0.0 for ep in noisy])
    norm = matplotlib.colors.Normalize(vmin=NOISE_RANGE[0], vmax=NOISE_RANGE[1])
    for name in ("random", "noisy", "expert"):
        for ep in sets.get(name, []):
            lp = episode_log_probs(model, ep.states, 0.0, state_weight)
            learned = shaping(lp)
            color = cmap(norm(ep.action_noise or 0.0)) if name == "noisy" else styles[name][0]
            ax_traj.scatter(ep.env_return, learned.sum(), color=color, s=18, alpha=0.85, edgecolors="none")
            idx = np.linspace(0, len(lp) - 1, min(len(lp), 60)).astype(int)  # thin the step cloud
            ax_step.scatter(np.asarray(ep.rewards)[idx], lp[idx], color=color, s=4, alpha=0.35, edgecolors="none")
    for name, (color, label) in styles.items():
        if sets.get(name):
            ax_traj.scatter([], [], color=color, label=label)
    if len(levels):
        sm = matplotlib.cm.ScalarMappable(norm=norm, cmap=cmap)
        fig.colorbar(sm, ax=ax_step, label="noisy expert: action noise L")
        ax_traj.scatter([], [], color=cmap(0.6), label="noisy expert")
    ax_traj.set_xlabel("env return")
    ax_traj.set_ylabel("learned return (full horizon, termination rule)")
    ax_traj.set_title("trajectory-wise")
    ax_traj.legend(loc="best", fontsize=8)
    ax_step.set_xlabel("env reward per step")
    ax_step.set_ylabel("log p(s'|s, h=0)" + (f" + {state_weight}·log p(s')" if state_weight else ""))
    ax_step.set_title("step-wise")
    fig.suptitle(title or f"{model.config.get('env_id', '')} reward calibration")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    out = Path(out)
    atomic_write_bytes(out, buf.getvalue())
    return out
