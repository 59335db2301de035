"""The paper's Figure 2: learned vs env reward for expert, noisy-expert and random behaviour.

``calibrate`` collects (or takes) three sets of episodes — held-out expert, noisy expert
(per-episode Gaussian action noise L ~ U(0, 1.5), coloured by L) and uniform random —
scores them with one form of the reward (:mod:`ilflow_hub.reward.score`; the reward's
default form unless another is chosen) and draws the trajectory-wise and the step-wise
relation between the two rewards. The numbers go in the model card: the default form's
first, the paper's beside them (:func:`calibrate_forms`).
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from ilflow_hub.atomic import atomic_write_bytes
from ilflow_hub.reward.score import score_episodes

NOISE_RANGE = (0.0, 1.5)  # the paper's noisy-expert set
FIRST_SEED = 50_000  # far from the seeds demos and evaluations use, so the data is held out
SET_EPISODES = (10, 40, 20)  # expert, noisy-expert and random episodes


def collect_sets(env_id: str, *, expert: str = "builtin", episodes: tuple[int, int, int] = SET_EPISODES,
                 seed: int = FIRST_SEED, progress=None) -> dict:
    """Fresh expert / noisy-expert / random episodes for ``env_id`` from held-out seeds.

    ``progress`` is a stage's ``advance(done, total, **fields)``
    (:mod:`~ilflow_hub.reward.trainlog`), told as each episode ends.
    """
    from ilflow_hub.reward.trainlog import tally_episodes

    from ilflow_hub.demos.collect import ResolvedPolicy, collect_episodes, collect_episodes_batched, resolve_expert
    from ilflow_hub.envs.registry import make_env

    env = make_env(env_id)
    try:
        policy = resolve_expert(expert, env_id, env)
        n_expert, n_noisy, n_random = episodes
        tally = tally_episodes(progress, sum(episodes))
        # The expert's episodes run batched (one policy call per step for all of them); the
        # random ones are cheap and keep collect_episodes' single random stream.
        return {
            "expert": collect_episodes_batched(env_id, n_expert, policy, seed=seed, width=n_expert, progress=tally),
            "noisy": collect_episodes_batched(env_id, n_noisy, policy, seed=seed + 1_000, noise_range=NOISE_RANGE,
                                              width=n_noisy, progress=tally),
            "random": collect_episodes(env_id, n_random, ResolvedPolicy(None, "random"), seed=seed + 2_000, env=env,
                                       progress=tally),
        }
    finally:
        env.close()


def calibration_numbers(reward, sets: dict) -> dict:
    """Per set: mean env and learned returns; on the noisy set: Spearman correlations.

    ``reward`` is a :class:`~ilflow_hub.reward.shaping.LearnedReward`, scored at h = 0.
    """
    out = {"form": reward.form, "formula": reward.formula(), "state_weight": reward.shaping.state_weight,
           "sets": {}}
    for name, eps in sets.items():
        s = score_episodes(reward, eps)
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


# Where ``calibration.figure`` in ilflow_reward.json keeps each form's numbers: the paper's
# two under the keys every artifact has used for them since format 1, any other under its name.
FIGURE_KEYS = {"paper": "conditional", "paper, w=1": "with_state_term"}
FIGURE_FILES = {"paper": "calibration_paper.png", "paper, w=1": "calibration_state_w1.png"}


def calibrate_forms(model, sets: dict, directory: str | Path) -> dict:
    """The calibration of ``model``'s default form (figure ``calibration.png``) and, beside it,
    of the paper's form (w = 0, and w = 1 with the state flow), each figure in ``directory``.

    Returns ``calibration.figure`` of ilflow_reward.json: ``default_form``, and per form
    (under :data:`FIGURE_KEYS`) its :func:`calibration_numbers` with the figure's file name.
    """
    from ilflow_hub.reward.shaping import PAPER, LearnedReward

    default = LearnedReward.of(model)
    rewards = {default.form: default}
    rewards.setdefault(PAPER, LearnedReward.of(model, PAPER))
    if model.has_state_flow:
        rewards["paper, w=1"] = LearnedReward.of(model, PAPER, state_weight=1.0)
    env_id = model.config.get("env_id", "")
    out = {"default_form": default.form}
    for label, reward in rewards.items():
        png = "calibration.png" if reward is default else FIGURE_FILES[label]
        numbers = calibration_numbers(reward, sets)
        draw(reward, sets, Path(directory) / png,
             title=f"{env_id} reward calibration, form {label}" + (" (the default)" if reward is default else ""))
        out[FIGURE_KEYS.get(label, label)] = {**numbers, "label": label, "figure": png}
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


def draw(reward, sets: dict, out: str | Path, *, title: str = "") -> Path:
    """Write the two-panel calibration figure (PNG) of ``reward`` (a
    :class:`~ilflow_hub.reward.shaping.LearnedReward`, scored at h = 0) to ``out`` atomically."""
    check_figure(out)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_traj, ax_step) = plt.subplots(1, 2, figsize=(11, 4.4))
    cmap = plt.get_cmap("plasma_r")
    styles = {"expert": ("black", f"expert ({len(sets.get('expert', []))} fresh episodes)"),
              "random": ("tab:green", "random")}
    noisy = sets.get("noisy", [])
    levels = np.array([ep.action_noise or 0.0 for ep in noisy])
    norm = matplotlib.colors.Normalize(vmin=NOISE_RANGE[0], vmax=NOISE_RANGE[1])
    for name in ("random", "noisy", "expert"):
        for ep in sets.get(name, []):
            lp, learned = reward.episode(ep.states)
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
    ax_step.set_ylabel(reward.formula("h=0"))
    ax_step.set_title("step-wise")
    env_id = reward.model.config.get("env_id", "")
    fig.suptitle(title or f"{env_id} reward calibration, form {reward.form}")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    out = Path(out)
    atomic_write_bytes(out, buf.getvalue())
    return out
