"""``curves.png``: a run's learning curves as a plain image beside ``summary.json``.

The true env return of every evaluation (mean ± std over its fixed-seed episodes) and,
for IL-flOw runs, the learned return on a second axis, read from ``metrics.jsonl``; for a
reward (:func:`write_fit_curves`), the log-likelihood of each flow per epoch of its fits.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from ilflow_hub.atomic import atomic_write_bytes
from ilflow_hub.runlog import read_metrics


def write_curves(metrics: str | Path, out: str | Path, *, title: str = "", random: float | None = None,
                 expert: float | None = None) -> Path | None:
    """Draw the evaluations of ``metrics`` (a metrics.jsonl) into ``out`` (PNG, atomic); None if none yet."""
    evals = [e for e in read_metrics(Path(metrics)) if e.get("kind") == "eval"]
    if not evals:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = np.array([e["step"] for e in evals])
    mean = np.array([e["return_mean"] for e in evals])
    std = np.array([e.get("return_std", 0.0) for e in evals])
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(steps, mean, color="tab:blue", marker="o", ms=3, label="true return (env reward)")
    ax.fill_between(steps, mean - std, mean + std, color="tab:blue", alpha=0.2)
    for level, label, style in ((expert, "expert", "--"), (random, "random", ":")):
        if level is not None:
            ax.axhline(level, color="gray", ls=style, lw=1, label=label)
    ax.set_xlabel("env steps")
    ax.set_ylabel("true return")
    if all("learned_return_mean" in e for e in evals):
        twin = ax.twinx()
        twin.plot(steps, [e["learned_return_mean"] for e in evals], color="tab:orange", marker="s", ms=3,
                  label="learned return")
        twin.set_ylabel("learned return", color="tab:orange")
        lines = ax.get_legend_handles_labels()
        lines2 = twin.get_legend_handles_labels()
        ax.legend(lines[0] + lines2[0], lines[1] + lines2[1], loc="best", fontsize=8)
    else:
        ax.legend(loc="best", fontsize=8)
    ax.set_title(title)
    fig.tight_layout()
    return _save_png(fig, out)


def write_fit_curves(metrics: str | Path, out: str | Path, *, title: str = "") -> Path | None:
    """Draw the flow fits of a ``reward train`` log (its ``kind="epoch"`` events) into ``out`` (PNG, atomic).

    One panel per fit (``main flow``, ``contrast flow``): log-likelihood per epoch on the noisy
    training data (mixed h) as a line and on the held-out transitions (h = 0) as markers, for
    each flow the fit trains (the transition flow, and the state flow beside it). None if the
    log holds no epoch.
    """
    epochs = [e for e in read_metrics(Path(metrics)) if e.get("kind") == "epoch"]
    if not epochs:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    stages = list(dict.fromkeys(e["stage"] for e in epochs))
    fig, axes = plt.subplots(1, len(stages), figsize=(6 * len(stages), 4), squeeze=False)
    for ax, stage in zip(axes[0], stages):
        rows = [e for e in epochs if e["stage"] == stage]
        two = any("state_train_ll" in e for e in rows)  # a transition flow with the state flow beside it
        series = (("train_ll", "val_ll", "tab:blue", "transition flow: " if two else ""),
                  ("state_train_ll", "state_val_ll", "tab:orange", "state flow: "))
        for train_key, val_key, color, name in series:
            if not any(train_key in e for e in rows):
                continue
            ax.plot([e["epoch"] for e in rows], [e[train_key] for e in rows], color=color, lw=1.2,
                    label=f"{name}training data (noisy, mixed h)")
            held = [e for e in rows if e.get(val_key) is not None]
            if held:
                ax.plot([e["epoch"] for e in held], [e[val_key] for e in held], color=color, ls="none", marker="o",
                        ms=4, label=f"{name}held out (h = 0)")
        ax.set_xlabel("epoch")
        ax.set_ylabel("log-likelihood per transition (nats)")
        ax.set_title(stage)
        ax.legend(loc="best", fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    return _save_png(fig, out)


def _save_png(fig, out: str | Path) -> Path:
    """Write ``fig`` to ``out`` as a PNG, atomically, and close it."""
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    atomic_write_bytes(Path(out), buf.getvalue())
    return Path(out)
