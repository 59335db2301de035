"""The IL-flOw paper's Table 1, shipped as data: what ``bench.md`` sets our numbers beside.

Source: Chang et al., "IL-flOw: Imitation Learning from Observation using Normalizing Flows",
Table 1 ("Final performance of different ILfO algorithms, using 10, 20, 40 expert demonstration
trajectories, after 1M timesteps. All results are averaged across 3 seeds, with 10 evaluation
rollouts per seed."). The paper gives returns and its experts' returns, no random return, so
beside ours it is shown as the fraction of its own expert's return (the paper's experts are
not ours: Hopper 3420, Walker2d 4370, HalfCheetah 11340).
"""

from __future__ import annotations

SOURCE = ("Chang et al. (2022), IL-flOw: Imitation Learning from Observation using Normalizing Flows, Table 1: "
          "1M steps, 3 seeds, 10 evaluation rollouts each")
STEPS = 1_000_000
EXPERT = {"Hopper": 3420.40, "Walker2d": 4370.09, "HalfCheetah": 11340.38}
DEMOS = (10, 20, 40)
# method -> env -> the returns at 10, 20 and 40 demos
RETURNS = {
    "IL-flOw": {"Hopper": (3307.32, 3139.89, 3312.64), "Walker2d": (4066.02, 4254.20, 4202.62),
                "HalfCheetah": (8043.43, 11552.30, 11710.86)},
    "f-IRL FKL": {"Hopper": (3107.84, 2772.57, 3091.51), "Walker2d": (1811.41, 2063.37, 1663.67),
                  "HalfCheetah": (8053.23, 8432.35, 7603.88)},
    "f-IRL RKL": {"Hopper": (3187.05, 3012.27, 3086.18), "Walker2d": (1858.60, 1519.23, 1369.33),
                  "HalfCheetah": (8039.80, 8293.91, 7843.24)},
    "f-IRL JS": {"Hopper": (2459.27, 3081.98, 3161.76), "Walker2d": (1854.65, 1844.41, 1561.83),
                 "HalfCheetah": (8123.40, 8163.25, 7931.70)},
    "MaxEnt IRL": {"Hopper": (3171.23, 3115.95, 2376.16), "Walker2d": (1655.11, 1787.43, 1828.38),
                   "HalfCheetah": (7853.19, 8023.26, 8197.89)},
}
# our bench methods and the paper's rows they correspond to
OURS_TO_PAPER = {"contrast": "IL-flOw", "paper": "IL-flOw", "firl-fkl": "f-IRL FKL"}


def paper_env(env_id: str) -> str | None:
    """The paper's name of a gymnasium env id (``Hopper-v5`` → ``Hopper``); None if it is not in Table 1."""
    name = env_id.split("-v")[0]
    return name if name in EXPERT else None


def fraction_of_expert(method: str, env_id: str, demos: int) -> float | None:
    """The paper's return of ``method`` on ``env_id`` with ``demos`` demos over its expert's; None if absent.

    Example:
        >>> round(fraction_of_expert("IL-flOw", "Hopper-v5", 10), 3)
        0.967
    """
    env = paper_env(env_id)
    if env is None or demos not in DEMOS or method not in RETURNS:
        return None
    return RETURNS[method][env][DEMOS.index(demos)] / EXPERT[env]
