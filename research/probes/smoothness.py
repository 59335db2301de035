"""Probe (issue 8): is the learned reward jagged between nearby transitions?

    python research/probes/smoothness.py REWARD_DIR [PAIRS] [POINTS]

The flows use sine activations with omega0 = 2 pi, which could make log p oscillate at a
scale finer than the data. Along straight lines from a uniform-random transition to a
held-out expert transition, (s, s') = (1 - t)(s_r, s'_r) + t (s_e, s'_e), t in [0, 1], it
evaluates at h = 0 the paper's conditional log p(s'|s), the state term log p(s'), and the
`contrast` log ratio log p(s') - log p_D(s') (unshaped: the clip would hide roughness), and
reports per path (medians over PAIRS paths):

- tv_ratio: total variation along the path / |end - start| (1 = monotone);
- turns: direction changes of the curve larger than 1% of its range;
- fine_over_coarse: total variation on POINTS points / on every 10th of them (1 = no
  structure finer than a tenth of the coarse grid's spacing; it grows with jaggedness).

Writes nothing; prints a table (the numbers go into research/locomotion.md).
"""

import sys

import numpy as np
import torch

from ilflow_hub.demos import load_demos
from ilflow_hub.demos.collect import collect_episodes
from ilflow_hub.reward import FlowRewardModel
from ilflow_hub.reward.audit import random_policy

torch.set_num_threads(1)
model = FlowRewardModel.from_pretrained(sys.argv[1])
pairs = int(sys.argv[2]) if len(sys.argv) > 2 else 40
points = int(sys.argv[3]) if len(sys.argv) > 3 else 1001
env_id = model.config["env_id"]
ds = model.config["dataset"]
demos = load_demos(ds["source"])
s_e, s_next_e = demos.transitions(ds["val_episodes"] or ds["train_episodes"])
random_eps = collect_episodes(env_id, 20, random_policy(), seed=77_000)
s_r = np.concatenate([ep.states[:-1] for ep in random_eps]).astype(np.float32)
s_next_r = np.concatenate([ep.states[1:] for ep in random_eps]).astype(np.float32)
rng = np.random.default_rng(0)
ie, ir = rng.choice(len(s_e), pairs, replace=False), rng.choice(len(s_r), pairs, replace=False)


def curves(t: np.ndarray) -> dict[str, np.ndarray]:
    """Each quantity along every path at the fractions ``t``: (pairs, len(t))."""
    tt = t[None, :, None]
    s = ((1 - tt) * s_r[ir, None] + tt * s_e[ie, None]).reshape(-1, s_e.shape[1]).astype(np.float32)
    s_next = ((1 - tt) * s_next_r[ir, None] + tt * s_next_e[ie, None]).reshape(-1, s_e.shape[1]).astype(np.float32)
    with torch.no_grad():
        h = torch.zeros(len(s))
        out = {"paper: log p(s'|s)": model.log_prob(s, s_next, h), "state: log p(s')": model.state_log_prob(s_next, h)}
        if model.has_contrast:
            out["contrast: log p(s') - log p_D(s')"] = out["state: log p(s')"] - model.contrast_log_prob(s_next, h)
    return {k: v.double().numpy().reshape(pairs, len(t)) for k, v in out.items()}


def tv(y: np.ndarray) -> np.ndarray:
    return np.abs(np.diff(y, axis=1)).sum(1)


def turns(y: np.ndarray) -> np.ndarray:
    """Direction changes bigger than 1% of each curve's range (a running extremum test)."""
    counts = []
    for row in y:
        tol = 0.01 * (row.max() - row.min() + 1e-12)
        direction, anchor, n = 0, row[0], 0
        for v in row[1:]:
            if direction >= 0 and v < anchor - tol:
                n, direction, anchor = n + (direction > 0), -1, v
            elif direction <= 0 and v > anchor + tol:
                n, direction, anchor = n + (direction < 0), 1, v
            elif (direction > 0 and v > anchor) or (direction < 0 and v < anchor):
                anchor = v
        counts.append(n)
    return np.asarray(counts)


if (points - 1) % 10:
    sys.exit(f"POINTS {points}: must be 10 k + 1, so the coarse grid is every 10th point")
fine = curves(np.linspace(0, 1, points))
coarse = {name: y[:, ::10] for name, y in fine.items()}  # the same curves on (POINTS - 1) // 10 + 1 points
print(f"{env_id}: {pairs} paths random -> expert (h = 0), {points} points each")
print(f"| quantity | tv_ratio (median, 90%) | turns (median, max) | fine_over_coarse (median, 90%) | end - start (median) |")
print("|---|---|---|---|---|")
for name, y in fine.items():
    ratio = tv(y) / np.abs(y[:, -1] - y[:, 0])
    t = turns(y)
    fc = tv(y) / tv(coarse[name])
    print(f"| {name} | {np.median(ratio):.2f}, {np.quantile(ratio, 0.9):.2f} | {np.median(t):.0f}, {t.max()} | "
          f"{np.median(fc):.3f}, {np.quantile(fc, 0.9):.3f} | {np.median(y[:, -1] - y[:, 0]):.1f} |")
