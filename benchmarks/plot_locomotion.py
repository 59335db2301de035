"""Learning curves from ``benchmarks/results/locomotion.json``: normalized true return per design.

    python benchmarks/plot_locomotion.py [ENV ...]    # writes docs/locomotion_<env>.png

One line per IL-flOw run (colour: design, line style: seed), dash-dotted: SAC on the env reward (the peer). The
normalization is the results file's: (agent − random) / (expert − random).
"""

import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
results = json.loads((ROOT / "benchmarks" / "results" / "locomotion.json").read_text())
envs = sys.argv[1:] or list(results["envs"])
for env in envs:
    entry = results["envs"].get(env) or {}
    rows = [r for r in entry.get("ilflow", []) if len(r["curve"]) >= 3]
    if not rows:
        continue
    fig, ax = plt.subplots(figsize=(12, 5))
    designs = sorted({r["design"] for r in rows})
    colors = {d: plt.get_cmap("tab10")(i % 10) for i, d in enumerate(designs)}
    for r in rows:
        steps = [c[0] / 1000 for c in r["curve"]]
        norm = [c[1] for c in r["curve"]]
        bold = r["design"].startswith("contrast")
        ax.plot(steps, norm, color=colors[r["design"]], lw=2.4 if bold else 1.0, alpha=1.0 if bold else 0.7,
                ls=("-", "--", ":")[r["seed"] % 3], label=f"{r['design']} (seed {r['seed']})")
    for r in entry.get("sac_env_reward", []):
        if "curve" in r:
            ax.plot([c[0] / 1000 for c in r["curve"]], [c[1] for c in r["curve"]], "k-.", lw=1,
                    label=f"SAC on the env reward (seed {r['seed']})")
        else:  # the bundled expert's run: only its selected evaluation is recorded
            ax.plot([r["max_step"] / 1000], [r["normalized_max"]], "k*", ms=9,
                    label=f"SAC on the env reward, best evaluation by env return (seed {r['seed']})")
    ax.axhline(1.0, color="grey", lw=0.5)
    ax.set_xlabel("env steps (thousands)")
    ax.set_ylabel("normalized true return")
    ax.set_title(f"{env}: IL-flOw from 10 state-only demos, per reward form (cpu preset)")
    ax.set_ylim(-0.1, 1.1)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    out = ROOT / "docs" / f"locomotion_{env.split('-')[0].lower()}.png"
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    print(f"wrote {out}")
