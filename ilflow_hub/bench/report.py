"""The bench's report, built from the run directories alone: per trial, and aggregated with rliable.

Per trial: the curve (step, normalized true return, learned return), ``final`` (the mean of
the last :data:`FINAL_EVALS` evaluations: what the run ends with) beside ``best`` (the
evaluation a user could pick without the env's reward: by learned return for IL-flOw, as
``best/`` is; by env return for sac-env, the ceiling), the trainer's wall time (summed over
resumes) and the data's pins.
Per (env, method, demos, steps, preset) and over envs: IQM and mean with 95% stratified
bootstrap CIs over seeds (rliable's ``get_interval_estimates``; Agarwal et al. 2021,
"Deep Reinforcement Learning at the Edge of the Statistical Precipice", arXiv:2108.13264).
"""

from __future__ import annotations

import json
import warnings
from collections import defaultdict
from pathlib import Path

import numpy as np

from ilflow_hub.atomic import atomic_write_text
from ilflow_hub.bench.config import SAC_ENV
from ilflow_hub.bench.planner import Trial
from ilflow_hub.jsonfile import read_json
from ilflow_hub.runlog import read_metrics

FINAL_EVALS = 3
BOOTSTRAP_REPS = 2_000  # rliable's examples use 50k; arch resamples in a Python loop (~1 s per 1k here)
BOOTSTRAP_SEED = 0  # a rebuilt report draws the same resamples


def normalizer(env_id: str, run: dict | None = None) -> dict:
    """Random and expert returns for ``(return − random) / (expert − random)``.

    The bundled experts' manifest (deterministic evaluations, the same for every method of a
    bench); for an env without a bundled expert, what the IL-flOw run recorded (its random
    rollouts and its demos' mean return).
    """
    from ilflow_hub.experts.bundled import manifest

    known = manifest()["experts"].get(env_id)
    if known is not None and known.get("random_return_mean") is not None:
        return {"random": known["random_return_mean"], "expert": known["return_mean"], "source": "bundled manifest"}
    if run is not None and run.get("random") and run.get("expert_return") is not None:
        return {"random": run["random"]["return_mean"], "expert": run["expert_return"], "source": "run.json"}
    return {"random": None, "expert": None, "source": None}


def _normalized(value: float, norm: dict) -> float | None:
    from ilflow_hub.imitation.evaluate import normalized

    return None if norm["random"] is None else normalized(value, norm["random"], norm["expert"])


def is_finished(trial: Trial, out: Path) -> bool:
    """Whether the trial's run directory says it ran to its steps (then it is never trained again)."""
    root = trial.root(out)
    if trial.method == SAC_ENV:  # an expert run logs "final" once its best policy is re-evaluated at the end
        return any(e.get("kind") == "final" and e.get("step", 0) >= trial.steps for e in read_metrics(root / "metrics.jsonl"))
    summary = root / "summary.json"
    return summary.is_file() and read_json(summary, nonfinite_ok=("$",)).get("steps", 0) >= trial.steps


def trial_record(trial: Trial, out: Path) -> dict:
    """A finished trial as the report holds it (read from its run directory)."""
    root = trial.root(out)
    run = read_json(root / "run.json")
    norm = normalizer(trial.env, run)
    evals = [e for e in read_metrics(root / "metrics.jsonl") if e.get("kind") == "eval" and e["step"] <= trial.steps]
    curve = [{"step": e["step"], "return": e["return_mean"], "normalized": _normalized(e["return_mean"], norm),
              "learned": e.get("learned_return_mean")} for e in evals]
    last = curve[-FINAL_EVALS:]
    by = "env return" if trial.method == SAC_ENV else "learned return"
    best = max(curve, key=lambda p: p["return"] if trial.method == SAC_ENV else p["learned"])
    if trial.method == SAC_ENV:
        wall = read_json(root / "checkpoint" / "state.json")["timers"]["wall_s"]
        data = None
    else:
        wall = read_json(root / "summary.json", nonfinite_ok=("$",))["wall_s"]
        cell = trial.data.root(out) / "cell.json"
        data = {"cell": trial.data.id, **(read_json(cell) if cell.is_file() else {}), "reward_pin": run["reward"]}
    final_norm = [p["normalized"] for p in last]
    return {
        "id": trial.id, "env": trial.env, "method": trial.method, "demos": trial.demos, "seed": trial.seed,
        "steps": trial.steps, "preset": trial.preset, "run": str(root.relative_to(out)),
        "curve": curve,
        "final": {"normalized": None if None in final_norm else float(np.mean(final_norm)),
                  "return": float(np.mean([p["return"] for p in last])), "evaluations": len(last)},
        "best": {**best, "by": by},
        "wall_s": wall,
        "normalization": norm,
        "data": data,
    }


def interval_estimates(scores: np.ndarray) -> dict:
    """IQM and mean of ``scores`` ``(runs, tasks)`` with 95% stratified bootstrap CIs (rliable)."""
    from rliable import library as rly
    from rliable import metrics

    def aggregates(x):
        return np.array([metrics.aggregate_iqm(x), metrics.aggregate_mean(x)])

    # rliable 1.2's StratifiedBootstrap draws its resamples from numpy's global generator (its
    # random_state only reaches arch, which does not draw them): seed that one, and put it back.
    state = np.random.get_state()
    np.random.seed(BOOTSTRAP_SEED)
    try:
        with warnings.catch_warnings():  # rliable hands arch a RandomState, which arch has deprecated
            warnings.simplefilter("ignore", FutureWarning)
            point, interval = rly.get_interval_estimates({"s": np.asarray(scores, dtype=np.float64)}, aggregates,
                                                         reps=BOOTSTRAP_REPS,
                                                         random_state=np.random.RandomState(BOOTSTRAP_SEED))
    finally:
        np.random.set_state(state)
    (iqm, mean), ci = point["s"], interval["s"]
    return {"iqm": float(iqm), "iqm_ci": [float(ci[0, 0]), float(ci[1, 0])],
            "mean": float(mean), "mean_ci": [float(ci[0, 1]), float(ci[1, 1])]}


def aggregate(records: list[dict]) -> dict:
    """Per group ``(env, method, demos, steps, preset)`` over seeds, and per ``(method, demos,
    steps, preset)`` over envs (stratified: each env keeps its own seeds; as many per env as the
    env with fewest has), for ``final`` and ``best`` normalized returns."""
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for r in records:
        if r["final"]["normalized"] is not None:
            groups[(r["env"], r["method"], r["demos"], r["steps"], r["preset"])].append(r)
    per_env = []
    for (env, method, demos, steps, preset), rs in sorted(groups.items(), key=lambda kv: str(kv[0])):
        rs = sorted(rs, key=lambda r: r["seed"])
        per_env.append({"env": env, "method": method, "demos": demos, "steps": steps, "preset": preset,
                        "seeds": [r["seed"] for r in rs],
                        **{which: interval_estimates(np.array([[r[which]["normalized"]] for r in rs]))
                           for which in ("final", "best")}})
    over: dict[tuple, dict[str, list[dict]]] = defaultdict(dict)
    for (env, method, demos, steps, preset), rs in groups.items():
        over[(method, demos, steps, preset)][env] = sorted(rs, key=lambda r: r["seed"])
    over_envs = []
    for (method, demos, steps, preset), by_env in sorted(over.items(), key=lambda kv: str(kv[0])):
        if len(by_env) < 2:
            continue
        runs = min(len(rs) for rs in by_env.values())
        envs = sorted(by_env)
        over_envs.append({"method": method, "demos": demos, "steps": steps, "preset": preset, "envs": envs,
                          "runs_per_env": runs,
                          **{which: interval_estimates(np.array([[by_env[e][i][which]["normalized"] for e in envs]
                                                                 for i in range(runs)]))
                             for which in ("final", "best")}})
    return {"per_env": per_env, "over_envs": over_envs}


def _ratios(per_env: list[dict]) -> dict[tuple, float | None]:
    """Each group's final IQM over sac-env's at the same env, steps and preset."""
    ceiling = {(g["env"], g["steps"], g["preset"]): g["final"]["iqm"] for g in per_env if g["method"] == SAC_ENV}
    out = {}
    for g in per_env:
        c = ceiling.get((g["env"], g["steps"], g["preset"]))
        out[(g["env"], g["method"], g["demos"], g["steps"], g["preset"])] = \
            None if c is None or g["method"] == SAC_ENV or abs(c) < 1e-12 else g["final"]["iqm"] / c
    return out


def _cell(stat: dict) -> str:
    lo, hi = stat["iqm_ci"]
    return f"{stat['iqm']:.2f} [{lo:.2f}, {hi:.2f}]"


def markdown(name: str, report: dict) -> str:
    """``bench.md``: one row per group, final beside best, and the ratio to sac-env's final."""
    agg = report["aggregates"]
    ratios = _ratios(agg["per_env"])
    lines = [f"# Bench `{name}`", "",
             "Normalized true return, (agent − random) / (expert − random); IQM over seeds with 95% stratified "
             f"bootstrap CIs (rliable, {BOOTSTRAP_REPS} resamples). `final`: mean of the last {FINAL_EVALS} "
             "evaluations; `best`: the evaluation picked by learned return (IL-flOw) or env return (sac-env).", "",
             "| env | method | demos | steps | preset | seeds | final IQM [95% CI] | best IQM [95% CI] | final / sac-env |",
             "|---|---|---|---|---|---|---|---|---|"]
    for g in agg["per_env"]:
        ratio = ratios[(g["env"], g["method"], g["demos"], g["steps"], g["preset"])]
        lines.append(f"| {g['env']} | {g['method']} | {'—' if g['demos'] is None else g['demos']} | {g['steps']} | "
                     f"{g['preset']} | {len(g['seeds'])} | {_cell(g['final'])} | {_cell(g['best'])} | "
                     f"{'—' if ratio is None else f'{ratio:.2f}'} |")
    for g in agg["over_envs"]:
        lines.append(f"| all ({', '.join(g['envs'])}) | {g['method']} | {'—' if g['demos'] is None else g['demos']} | "
                     f"{g['steps']} | {g['preset']} | {g['runs_per_env']} per env | {_cell(g['final'])} | "
                     f"{_cell(g['best'])} | |")
    if report["failed"]:
        lines += ["", "## Failed trials", ""]
        lines += [f"- `{f['id']}`: {f['error']}" for f in report["failed"]]
    if report["unfinished"]:
        lines += ["", f"Unfinished trials (not in the table): {len(report['unfinished'])}."]
    return "\n".join(lines) + "\n"


def write_report(name: str, trials: list[Trial], out: str | Path, failed: list[dict] | None = None) -> dict:
    """Build ``bench.json`` and ``bench.md`` in ``out`` from the trials' run directories; return the report."""
    out = Path(out)
    failed = failed or []
    failed_ids = {f["id"] for f in failed}
    records, unfinished = [], []
    for trial in trials:
        if is_finished(trial, out):
            records.append(trial_record(trial, out))
        elif trial.id not in failed_ids:
            unfinished.append(trial.id)
    report = {"format": "ilflow-bench-report", "format_version": 1, "name": name,
              "trials": records, "failed": failed, "unfinished": unfinished,
              "aggregates": aggregate(records)}
    atomic_write_text(out / "bench.json", json.dumps(report, indent=2) + "\n")
    atomic_write_text(out / "bench.md", markdown(name, report))
    return report
