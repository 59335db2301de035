"""The bench's plots, written beside ``bench.md`` (PNG, atomically), from the report's numbers.

``iqm.png``: per env (and over envs) each method's IQM of ``final`` and ``best`` with its 95%
CI. ``profile.png``: performance profiles, the fraction of runs scoring above each normalized
score τ, with CI bands. ``curves.png``: learning curves, the IQM over seeds at each evaluation
with a CI band. The statistics are rliable's (:mod:`~ilflow_hub.bench.stats`); the drawing is
plain matplotlib.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from ilflow_hub.atomic import atomic_write_bytes
from ilflow_hub.bench.stats import BOOTSTRAP_REPS, by_env, curve_estimates, performance_profile, runs_per_env, \
    score_matrix

PLOTS = {"IQM per env and method": "iqm.png", "performance profile": "profile.png",
         "learning curves": "curves.png"}
WHICH = ("final", "best")


def _labels(keys: list[tuple]) -> dict[tuple, str]:
    """A legend label per ``(method, demos, steps, preset)``: the method, and whatever else varies."""
    varies = [len({k[i] for k in keys if k[i] is not None}) > 1 for i in range(4)]
    labels = {}
    for method, demos, steps, preset in keys:
        label = method
        if varies[1] and demos is not None:
            label += f", {demos} demos"
        if varies[2]:
            label += f", {steps} steps"
        if varies[3]:
            label += f", {preset}"
        labels[(method, demos, steps, preset)] = label
    return labels


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> None:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, metadata={"Software": None})  # the same bytes from the same numbers
    _pyplot().close(fig)
    atomic_write_bytes(path, buf.getvalue())


def _iqm_plot(aggregates: dict, labels: dict[tuple, str], colors: dict[tuple, str], path: Path) -> None:
    plt = _pyplot()
    envs = sorted({g["env"] for g in aggregates["per_env"]})
    panels = [(env, [g for g in aggregates["per_env"] if g["env"] == env]) for env in envs]
    if aggregates["over_envs"]:
        panels.append(("all envs", aggregates["over_envs"]))
    order = list(labels)
    fig, axes = plt.subplots(1, len(panels), figsize=(3.6 * len(panels) + 1.6, 0.55 * len(order) + 1.6),
                             sharey=True, squeeze=False)
    for ax, (title, groups) in zip(axes[0], panels):
        for g in groups:
            key = (g["method"], g["demos"], g["steps"], g["preset"])
            y = order.index(key)
            for which, dy, face in (("final", 0.15, colors[key]), ("best", -0.15, "white")):
                stat = g[which]
                lo, hi = stat["iqm_ci"]
                ax.errorbar(stat["iqm"], y + dy, xerr=[[stat["iqm"] - lo], [hi - stat["iqm"]]], fmt="o",
                            color=colors[key], mfc=face, capsize=3)
        for level in (0.0, 1.0):
            ax.axvline(level, color="gray", ls=":", lw=1)
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("normalized score, IQM [95% CI]")
    axes[0][0].set_yticks(range(len(order)), [labels[k] for k in order])
    axes[0][0].set_ylim(-0.6, len(order) - 0.4)
    axes[0][-1].plot([], [], "o", color="black", label="final")
    axes[0][-1].plot([], [], "o", color="black", mfc="white", label="best")
    axes[0][-1].legend(loc="best", fontsize=8)
    fig.tight_layout()
    _save(fig, path)


def _profile_plot(groups: dict[tuple, list[dict]], labels, colors, path: Path, reps: int) -> bool:
    """Draw the performance profiles of the methods with as many runs on each of their envs (rliable
    resamples a ``(runs, envs)`` matrix); False, and nothing drawn, where no method has."""
    plt = _pyplot()
    scores = {key: {which: score_matrix(env_runs, sorted(env_runs), which) for which in WHICH}
              for key, env_runs in by_env(groups).items() if runs_per_env(env_runs, sorted(env_runs)) is not None}
    if not scores:
        return False
    every = np.concatenate([s[w].ravel() for s in scores.values() for w in WHICH])
    taus = np.linspace(min(0.0, every.min()), max(1.0, every.max()), 101)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for ax, which in zip(axes, WHICH):
        for key, by_which in scores.items():
            profile = performance_profile(by_which[which], taus, reps)
            ax.plot(taus, profile["fraction"], color=colors[key], label=labels[key])
            ax.fill_between(taus, profile["low"], profile["high"], color=colors[key], alpha=0.2)
        ax.set_title(f"{which}: every env's runs (methods with as many on each)", fontsize=10)
        ax.set_xlabel("normalized score τ")
        ax.set_ylim(-0.02, 1.02)
    axes[0].set_ylabel("fraction of runs with score > τ")
    axes[1].legend(loc="best", fontsize=8)
    fig.tight_layout()
    _save(fig, path)
    return True


def _curves_plot(groups: dict[tuple, list[dict]], labels, colors, path: Path, reps: int) -> None:
    plt = _pyplot()
    envs = sorted({key[0] for key in groups})
    fig, axes = plt.subplots(1, len(envs), figsize=(5 * len(envs), 3.8), squeeze=False)
    for ax, env in zip(axes[0], envs):
        for (group_env, *key), rs in groups.items():
            if group_env != env:
                continue
            steps = sorted(set.intersection(*({p["step"] for p in r["curve"]} for r in rs)))  # every seed's
            if not steps:
                continue
            at = [{p["step"]: p["normalized"] for p in r["curve"]} for r in rs]
            band = curve_estimates(np.array([[[a[s] for s in steps]] for a in at]), reps)
            key = tuple(key)
            ax.plot(steps, band["iqm"], color=colors[key], label=f"{labels[key]} ({len(rs)} seeds)")
            ax.fill_between(steps, band["low"], band["high"], color=colors[key], alpha=0.2)
        for level in (0.0, 1.0):
            ax.axhline(level, color="gray", ls=":", lw=1)
        ax.set_title(env, fontsize=10)
        ax.set_xlabel("env steps")
        ax.legend(loc="best", fontsize=8)
    axes[0][0].set_ylabel("normalized return, IQM over seeds [95% CI]")
    fig.tight_layout()
    _save(fig, path)


def write_plots(aggregates: dict, groups: dict[tuple, list[dict]], out: str | Path,
                reps: int = BOOTSTRAP_REPS) -> dict[str, str]:
    """Draw :data:`PLOTS` into ``out`` from the report's aggregates and its finished runs grouped
    by ``(env, method, demos, steps, preset)``; return ``{what: file name}`` of those drawn (none without runs)."""
    if not groups:
        return {}
    out = Path(out)
    keys = sorted({key[1:] for key in groups}, key=str)
    labels = _labels(keys)
    palette = _pyplot().get_cmap("tab10").colors
    colors = {key: palette[i % len(palette)] for i, key in enumerate(keys)}
    _iqm_plot(aggregates, labels, colors, out / PLOTS["IQM per env and method"])
    drawn = dict(PLOTS)
    if not _profile_plot(groups, labels, colors, out / PLOTS["performance profile"], reps):
        (out / PLOTS["performance profile"]).unlink(missing_ok=True)  # an older report's: it would be stale
        del drawn["performance profile"]
    _curves_plot(groups, labels, colors, out / PLOTS["learning curves"], reps)
    return drawn
