"""The env-step budgets this project measured its policies with (no gymnasium import).

One table read by the quickstart (its default budget) and by the reward card (the
``--steps`` it suggests), so the two cannot disagree.
"""

from __future__ import annotations

# Pendulum-v1: the quickstart's budget; with the default form (contrast) every seed of 3 was
# >= 0.95 normalized from 8k steps on (research/quickstart.md).
# The MuJoCo locomotion envs: benchmarks/locomotion.py's default budget, within which the
# contrast form reached >= 0.8 normalized (README, "Locomotion").
POLICY_STEPS: dict[str, int] = {
    "Pendulum-v1": 10_000,
    **dict.fromkeys(("Hopper-v5", "Walker2d-v5", "HalfCheetah-v5"), 300_000),
}
