"""``curves.png``: a run's learning curves as a plain image beside ``summary.json``.

The true env return of every evaluation (mean ± std over its fixed-seed episodes) and,
for IL-flOw runs, the learned return on a second axis, read from ``metrics.jsonl``.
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
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    atomic_write_bytes(Path(out), buf.getvalue())
    return Path(out)
