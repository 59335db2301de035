"""The env-step budgets this project measured its policies with (no gymnasium import).

One table read by the quickstart (its default budget) and by the reward card (the
``--steps`` it suggests), so the two cannot disagree.
"""

from __future__ import annotations

# Pendulum-v1: the quickstart's budget (1.02 normalized, paper form, w = 1).
# The MuJoCo locomotion envs: benchmarks/locomotion.py's default budget, within which the
# contrast form reached >= 0.8 normalized (README, "Locomotion").
POLICY_STEPS: dict[str, int] = {
    "Pendulum-v1": 20_000,
    **dict.fromkeys(("Hopper-v5", "Walker2d-v5", "HalfCheetah-v5"), 300_000),
}
