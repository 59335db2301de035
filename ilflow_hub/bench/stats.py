"""The bench's statistics, all from rliable: interval estimates, probability of improvement,
performance profiles and learning-curve bands, each with 95% stratified-bootstrap CIs.

Agarwal et al. 2021, "Deep Reinforcement Learning at the Edge of the Statistical Precipice",
arXiv:2108.13264. Scores are normalized returns arranged ``(runs, tasks)`` (a task is an env;
:func:`score_matrix` arranges them); the bootstrap resamples runs within each task. Every function draws the same resamples on
every call (:data:`BOOTSTRAP_SEED`), so a rebuilt report is the same file.
"""

from __future__ import annotations

import contextlib
import warnings
from collections import defaultdict
from collections.abc import Iterator

import numpy as np

BOOTSTRAP_REPS = 2_000  # rliable's examples use 50k; arch resamples in a Python loop (~1 s per 1k here)
BOOTSTRAP_SEED = 0  # a rebuilt report draws the same resamples


def group_runs(records: list[dict]) -> dict[tuple, list[dict]]:
    """Records by ``(env, method, demos, steps, preset)``, each sorted by seed (normalized ones only)."""
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for r in records:
        if r["final"]["normalized"] is not None:
            groups[(r["env"], r["method"], r["demos"], r["steps"], r["preset"])].append(r)
    return {key: sorted(rs, key=lambda r: r["seed"])
            for key, rs in sorted(groups.items(), key=lambda kv: tuple(map(str, kv[0])))}  # a method before its averages


def by_env(groups: dict[tuple, list[dict]]) -> dict[tuple, dict[str, list[dict]]]:
    """``(method, demos, steps, preset)`` → env → that env's records."""
    over: dict[tuple, dict[str, list[dict]]] = defaultdict(dict)
    for (env, method, demos, steps, preset), rs in groups.items():
        over[(method, demos, steps, preset)][env] = rs
    return dict(over)


MIN_RUNS = 2  # an aggregate over envs, or a probability of improvement, needs this many runs per env and side


def runs_per_env(env_runs: dict[str, list[dict]], envs: list[str]) -> int | None:
    """How many runs each env of ``envs`` has in ``env_runs`` (env → records), if every one has as
    many; None otherwise (rliable's matrices take one count per task, and cutting an env's runs to
    another's would drop seeds from the estimate)."""
    counts = {len(env_runs[e]) for e in envs}
    return counts.pop() if len(counts) == 1 else None


def balanced(env_runs: dict[str, list[dict]], envs: list[str]) -> int | None:
    """:func:`runs_per_env` where it is at least :data:`MIN_RUNS`, else None."""
    runs = runs_per_env(env_runs, envs)
    return runs if runs is not None and runs >= MIN_RUNS else None


def score_matrix(env_runs: dict[str, list[dict]], envs: list[str], which: str) -> np.ndarray:
    """``(runs, envs)`` normalized ``which`` (``final`` or ``best``) scores of ``env_runs`` (env →
    records); every env must have as many runs (:func:`runs_per_env`)."""
    if runs_per_env(env_runs, envs) is None:
        raise ValueError(f"unequal runs per env: {({e: len(env_runs[e]) for e in envs})}")
    return np.array([[r[which]["normalized"] for r in rs] for rs in (env_runs[e] for e in envs)]).T


@contextlib.contextmanager
def _seeded() -> Iterator[np.random.RandomState]:
    """A seeded generator for rliable, with numpy's global one seeded alike and put back after.

    rliable 1.2's bootstraps draw their resamples from numpy's global generator (their
    ``random_state`` only reaches arch, which does not draw them), so that one is seeded too.
    """
    state = np.random.get_state()
    np.random.seed(BOOTSTRAP_SEED)
    try:
        with warnings.catch_warnings():  # rliable hands arch a RandomState, which arch has deprecated
            warnings.simplefilter("ignore", FutureWarning)
            yield np.random.RandomState(BOOTSTRAP_SEED)
    finally:
        np.random.set_state(state)


def interval_estimates(scores: np.ndarray, reps: int = BOOTSTRAP_REPS) -> dict:
    """IQM and mean of ``scores`` ``(runs, tasks)`` with 95% stratified bootstrap CIs (``reps`` resamples)."""
    from rliable import library as rly
    from rliable import metrics

    def aggregates(x):
        return np.array([metrics.aggregate_iqm(x), metrics.aggregate_mean(x)])

    with _seeded() as random_state:
        point, interval = rly.get_interval_estimates({"s": np.asarray(scores, dtype=np.float64)}, aggregates,
                                                     reps=reps, random_state=random_state)
    (iqm, mean), ci = point["s"], interval["s"]
    return {"iqm": float(iqm), "iqm_ci": [float(ci[0, 0]), float(ci[1, 0])],
            "mean": float(mean), "mean_ci": [float(ci[0, 1]), float(ci[1, 1])]}


def probability_of_improvement(x: np.ndarray, y: np.ndarray, reps: int = BOOTSTRAP_REPS) -> dict:
    """P(X > Y): the chance that a run of X beats a run of Y on the same task, averaged over
    tasks (Mann-Whitney U per task), with a 95% CI from resampling each method's runs
    independently within each task. ``x`` ``(runs_x, tasks)``, ``y`` ``(runs_y, tasks)``."""
    from rliable import library as rly
    from rliable import metrics

    pair = [np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)]
    with _seeded() as random_state:
        point, interval = rly.get_interval_estimates({"xy": pair}, metrics.probability_of_improvement,
                                                     reps=reps, random_state=random_state)
    lo, hi = np.ravel(interval["xy"])
    return {"probability": float(point["xy"]), "ci": [float(lo), float(hi)]}


def performance_profile(scores: np.ndarray, taus: np.ndarray, reps: int = BOOTSTRAP_REPS) -> dict:
    """The fraction of runs (over every task) scoring above each τ of ``taus`` ``(T,)``, with its CI."""
    from rliable import library as rly

    with _seeded():  # create_performance_profile takes no random_state: it draws from the global one
        profile, ci = rly.create_performance_profile({"s": np.asarray(scores, dtype=np.float64)}, taus,
                                                     reps=reps)
    return {"fraction": profile["s"], "low": ci["s"][0], "high": ci["s"][1]}


def curve_estimates(scores: np.ndarray, reps: int = BOOTSTRAP_REPS) -> dict:
    """IQM over runs at each evaluation of ``scores`` ``(runs, tasks, T)``, with its CI band ``(T,)``."""
    from rliable import library as rly
    from scipy.stats import trim_mean

    def iqm_per_step(x):  # rliable's aggregate_iqm (trim_mean, 25% cut, over runs × tasks) at every step at once
        return trim_mean(x.reshape(-1, x.shape[-1]), proportiontocut=0.25, axis=0)

    with _seeded() as random_state:
        point, interval = rly.get_interval_estimates({"s": np.asarray(scores, dtype=np.float64)}, iqm_per_step,
                                                     reps=reps, random_state=random_state)
    return {"iqm": point["s"], "low": interval["s"][0], "high": interval["s"][1]}
