"""The bench's report, built from the run directories alone: per trial, and aggregated with rliable.

Per trial: the curve (step, normalized true return, learned return), ``final`` (the mean of
the last :data:`FINAL_EVALS` evaluations: what the run ends with) beside ``best`` (the
evaluation of the run's ``best/`` policy, when it was picked: by learned return for IL-flOw,
what a user can pick without the env's reward; by env return for sac-env, scored on other seeds), the
learner (trainer, γ, horizon), the trainer's wall time (summed over resumes) and the data's pins.
Per (env, method, demos, steps, preset) and over envs: IQM and mean with 95% stratified
bootstrap CIs over seeds; the probability that ``contrast`` improves on every other method;
plots beside the report (:mod:`~ilflow_hub.bench.plots`). The statistics are rliable's
(:mod:`~ilflow_hub.bench.stats`).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ilflow_hub.atomic import atomic_write_text
from ilflow_hub.bench.config import BASELINE_METHODS, OURS, SAC_ENV
from ilflow_hub.bench.planner import Trial, inside
from ilflow_hub.bench.stats import BOOTSTRAP_REPS, BOOTSTRAP_SEED, MIN_RUNS, balanced, by_env, group_runs, \
    interval_estimates, probability_of_improvement, score_matrix
from ilflow_hub.errors import IlflowError
from ilflow_hub.hub.ref import published
from ilflow_hub.jsonfile import read_json
from ilflow_hub.runlog import read_metrics

FINAL_EVALS = 3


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


def _learner(trial: Trial, root: Path, run: dict) -> dict:
    """What trained the trial: the command, its discount and how it treats the horizon (from the run)."""
    if trial.method == SAC_ENV:
        config = read_json(root / "best" / "config.json")["training"]["config"]
        return {"trainer": "expert train", "reward": "env", "gamma": config["gamma"],
                "finite_horizon": config["finite_horizon"], "time_feature": False, "h_action": False}
    if trial.method == "bco":
        return {"trainer": "baseline train", "reward": None, "gamma": None, "finite_horizon": True,
                "time_feature": True, "h_action": False}
    if trial.method in BASELINE_METHODS:
        return {"trainer": "baseline train", "reward": f"learned while training, {trial.method}",
                "gamma": run.get("gamma"), "finite_horizon": True, "time_feature": True, "h_action": False}
    shaping = run["shaping"]
    return {"trainer": "policy train", "reward": f"learned, form {shaping.get('form')}", "gamma": run.get("gamma"),
            "finite_horizon": True, "time_feature": True, "h_action": bool(shaping.get("h_action"))}


def _reported_pin(pin: dict, root: Path, out: Path) -> dict:
    """A trial's reward or demos pin as the report holds it: a local source inside the bench
    directory relative to it (found through the pin's ``path``, relative to the run, so a moved
    bench still says where), one outside by its folder's name; a report names no paths of the
    machine it ran on."""
    if pin.get("repo_id") is not None:
        return pin
    where = inside(str((root / pin["path"]).resolve()) if pin.get("path") else pin["ref"], out)
    if Path(where).is_absolute():
        return published(pin)
    return {**{k: v for k, v in pin.items() if k != "path"}, "ref": where}


def trial_record(trial: Trial, out: Path) -> dict:
    """A finished trial as the report holds it (read from its run directory)."""
    root = trial.root(out)
    run = read_json(root / "run.json")
    norm = normalizer(trial.env, run)
    metrics = read_metrics(root / "metrics.jsonl")
    evals = [e for e in metrics if e.get("kind") == "eval" and e["step"] <= trial.steps]
    curve = [{"step": e["step"], "return": e["return_mean"], "normalized": _normalized(e["return_mean"], norm),
              "learned": e.get("learned_return_mean")} for e in evals]
    if not curve:  # a protocol's cadence divides its steps (load_protocol): only a run made otherwise
        raise IlflowError(f"{root}: finished without an evaluation at or below its {trial.steps} steps")
    last = curve[-FINAL_EVALS:]
    # best/ holds the first evaluation with the top score (a later tie does not replace it): max() picks that one
    if trial.method == "bco":  # it learns no reward to select by: best/ is its latest policy
        best = {**curve[-1], "by": "latest"}
    else:
        by = "env return" if trial.method == SAC_ENV else "learned return"
        def score(p):  # RunLoop's rule: a NaN (an empty evaluation's learned return) never beats anything
            value = p["return"] if trial.method == SAC_ENV else p["learned"]
            return -np.inf if value is None or value != value else value

        best = {**max(curve, key=score), "by": by}
    if trial.method == SAC_ENV:
        wall = read_json(root / "checkpoint" / "state.json")["timers"]["wall_s"]
        data = None
        # expert train re-evaluates best/ at the end on seeds it was not picked on
        final = next((e for e in reversed(metrics) if e.get("kind") == "final"), None)
        if final is not None:  # picked by env return on the evaluation's seeds, it is scored on others
            best["at_selection"] = {"return": best["return"], "normalized": best["normalized"]}
            best["held_out"] = {"return": final["return_mean"], "normalized": _normalized(final["return_mean"], norm),
                                "episodes": final.get("episodes")}
            best["return"], best["normalized"] = best["held_out"]["return"], best["held_out"]["normalized"]
    else:
        wall = read_json(root / "summary.json", nonfinite_ok=("$",))["wall_s"]
        cell = trial.data.root(out) / "cell.json"
        data = {"cell": trial.data.id, **(read_json(cell) if cell.is_file() else {})}
        pin = run["demos"] if trial.method in BASELINE_METHODS else run["reward"]
        data.update({"demos_pin" if trial.method in BASELINE_METHODS else "reward_pin": _reported_pin(pin, root, out)})
    final_norm = [p["normalized"] for p in last]
    record = {
        "id": trial.id, "env": trial.env, "method": trial.method, "demos": trial.demos, "seed": trial.seed,
        "steps": trial.steps, "preset": trial.preset, "run": str(root.relative_to(out)),
        "learner": _learner(trial, root, run),
        "curve": curve,
        "final": {"normalized": None if None in final_norm else float(np.mean(final_norm)),
                  "return": float(np.mean([p["return"] for p in last])), "evaluations": len(last)},
        "best": best,
        "wall_s": wall,
        "normalization": norm,
        "demos_return": run.get("expert_return"),  # the demos' mean return (runs that learn from demos)
        "data": data,
    }
    averaged = _averaged_actors(evals, norm)
    if averaged:
        record["averaged_actors"] = averaged
    return record


def _averaged_actors(evals: list[dict], norm: dict) -> list[dict]:
    """The averaged actors a policy-train run evaluated beside its trained one (its eval events'
    ``ema``; :data:`~ilflow_hub.imitation.config.ACTOR_EMA`): per rate the curve, ``final``, and
    the evaluation the learned return would select; [] for a run that tracked none."""
    if not evals or "ema" not in evals[0]:
        return []
    out = []
    for i, rate in enumerate(a["rate"] for a in evals[0]["ema"]):
        curve = [{"step": e["step"], "return": e["ema"][i]["return_mean"],
                  "normalized": _normalized(e["ema"][i]["return_mean"], norm),
                  "learned": e["ema"][i]["learned_return_mean"]} for e in evals]
        last = [p["normalized"] for p in curve[-FINAL_EVALS:]]
        out.append({"rate": rate, "curve": curve,
                    "final": {"normalized": None if None in last else float(np.mean(last)), "evaluations": len(last)},
                    "best": {**max(curve, key=lambda p: p["learned"]), "by": "learned return"}})
    return out


AVERAGED = " (ema-"  # what an averaged actor's row name adds to its method's


def averaged_method(method: str, rate: float) -> str:
    """The row name of ``method``'s runs acting with their actor averaged at Polyak rate ``rate``."""
    return f"{method}{AVERAGED}{rate:g})"


def acting_with_averages(records: list[dict]) -> list[dict]:
    """Per trial that evaluated averaged actors (policy train's, :func:`_averaged_actors`), one
    record per rate as if it had acted with that average (``policy train --act-with ema-RATE``:
    training is the same, only what is evaluated and saved differs), so the report aggregates
    them beside the trained actor at no extra run: method ``averaged_method(method, rate)``."""
    return [{**r, "id": f"{r['id']}@ema-{a['rate']:g}", "method": averaged_method(r["method"], a["rate"]),
             "curve": a["curve"], "final": a["final"], "best": a["best"], "averaged_from": r["id"]}
            for r in records for a in r.get("averaged_actors", [])]


def aggregate(records: list[dict], reps: int = BOOTSTRAP_REPS) -> dict:
    """Per group ``(env, method, demos, steps, preset)`` over seeds, and per ``(method, demos,
    steps, preset)`` over envs, IQM and mean of the ``final`` and ``best`` normalized returns;
    and ``contrast``'s probability of improvement over every other method (:func:`improvements`)."""
    groups = group_runs(records)
    per_env = [{"env": env, "method": method, "demos": demos, "steps": steps, "preset": preset,
                "seeds": [r["seed"] for r in rs],
                **{which: interval_estimates(np.array([[r[which]["normalized"]] for r in rs]), reps)
                   for which in ("final", "best")}}
               for (env, method, demos, steps, preset), rs in groups.items()]
    over_envs, pending = [], []
    for (method, demos, steps, preset), envs_runs in by_env(groups).items():
        if len(envs_runs) < 2:
            continue
        envs = sorted(envs_runs)
        entry = {"method": method, "demos": demos, "steps": steps, "preset": preset, "envs": envs}
        runs = balanced(envs_runs, envs)
        if runs is None:
            pending.append({**entry, "runs": {e: len(envs_runs[e]) for e in envs}})
            continue
        over_envs.append({**entry, "runs_per_env": runs,
                          **{which: interval_estimates(score_matrix(envs_runs, envs, which), reps)
                             for which in ("final", "best")}})
    compared, waiting = improvements(groups, reps)
    return {"per_env": per_env, "over_envs": over_envs, "over_envs_pending": pending,
            "improvement": compared, "improvement_pending": waiting}


def improvements(groups: dict[tuple, list[dict]], reps: int = BOOTSTRAP_REPS) -> tuple[list[dict], list[dict]]:
    """P(contrast > Y) for every other method Y of the grid, at the same steps and preset (and
    demo count, where Y has one): over the envs both ran, for ``final`` and ``best``. Returns the
    comparisons made, and those that wait for runs (fewer than :data:`MIN_RUNS` or unequal runs
    per env on a side: a probability from one run a side reads as certainty).

    rliable's ``probability_of_improvement``: per env the Mann-Whitney U statistic over every
    pair of runs, ``P(X > Y) + P(X = Y) / 2``, averaged over envs; its CI resamples each method's
    runs within each env independently.
    """
    by_method = by_env(groups)
    out, waiting = [], []
    for (method, demos, steps, preset), ours in by_method.items():
        if method != OURS:
            continue
        for (other, other_demos, other_steps, other_preset), theirs in by_method.items():
            if other == OURS or (other_steps, other_preset) != (steps, preset) or other_demos not in (demos, None):
                continue
            envs = sorted(set(ours) & set(theirs))
            if not envs:
                continue
            entry = {"x": method, "x_demos": demos, "y": other, "y_demos": other_demos, "steps": steps,
                     "preset": preset, "envs": envs}
            runs = [balanced(ours, envs), balanced(theirs, envs)]
            if None in runs:
                waiting.append({**entry, "runs": [{e: len(ours[e]) for e in envs}, {e: len(theirs[e]) for e in envs}]})
                continue
            entry["runs"] = runs
            for which in ("final", "best"):
                entry[which] = probability_of_improvement(score_matrix(ours, envs, which), score_matrix(theirs, envs, which),
                                                          reps)
            out.append(entry)
    return out, waiting


def _ratios(per_env: list[dict]) -> dict[tuple, float | None]:
    """Each group's final IQM over sac-env's at the same env, steps and preset; None where
    sac-env's is no better than random (0), where the ratio would say nothing."""
    ceiling = {(g["env"], g["steps"], g["preset"]): g["final"]["iqm"] for g in per_env if g["method"] == SAC_ENV}
    out = {}
    for g in per_env:
        c = ceiling.get((g["env"], g["steps"], g["preset"]))
        out[(g["env"], g["method"], g["demos"], g["steps"], g["preset"])] = \
            None if c is None or g["method"] == SAC_ENV or c <= 0 else g["final"]["iqm"] / c
    return out


def _cell(stat: dict, runs: int) -> str:
    """IQM and its CI; one run has no interval to give (its bootstrap is that run)."""
    if runs == 1:
        return f"{stat['iqm']:.2f} (1 seed)"
    lo, hi = stat["iqm_ci"]
    return f"{stat['iqm']:.2f} [{lo:.2f}, {hi:.2f}]"


def _counts(runs: dict[str, int]) -> str:
    return ", ".join(f"{env} {n}" for env, n in runs.items())


def _probability(stat: dict) -> str:
    lo, hi = stat["ci"]
    return f"{stat['probability']:.2f} [{lo:.2f}, {hi:.2f}]"


def _gammas(records: list[dict], method: str) -> str:
    values = sorted({r["learner"]["gamma"] for r in records if r["method"] == method and r["learner"]["gamma"]})
    return " and ".join(f"{g:g}" for g in values) or "unknown"


def _methods(records: list[dict]) -> list[str]:
    """What each method of the report is, read from its runs: so a reader knows what sac-env is."""
    lines = []
    for method in sorted({r["method"] for r in records}):
        gamma = _gammas(records, method)
        if method == SAC_ENV:
            lines.append(
                f"- `{SAC_ENV}`: `ilflow expert train`, the same SAC (networks, optimizers and preset) in its classic "
                f"mode on the env's own reward, γ = {gamma}: discounted and infinite-horizon, so a time-limit "
                "truncation bootstraps from the next state (only a termination stops the bootstrap), with no "
                "time-to-horizon feature and no h-action. It is not the finite-horizon learner the IL-flOw rows "
                "use: it is a standard SAC on the true reward at the same budget, warm-up and evaluation seeds, not "
                "that learner's on the true reward, and not a ceiling: at 300k steps a standard SAC is still far from "
                "the expert, and its seeds spread wide (research/baselines.md). Its `best` is picked by env return "
                "(an oracle's choice) and scored on evaluation seeds it was not picked on (bench.json: `best.held_out`; its score when picked: "
                "`best.at_selection`).")
        elif method == "bco":
            lines.append(
                "- `bco`: `ilflow baseline train --method bco`, BCO(α): the same actor, preset, warm-up (its "
                "random steps fit the inverse dynamics model), env view and evaluation as the IL-flOw rows, trained "
                "by cloning the demos with actions inferred by that model, refitted on the agent's own steps as it "
                "goes (no reward, no critic; docs/method.md, Baselines); it learns no reward to select by, so its "
                "`best` is its latest policy.")
        elif method in BASELINE_METHODS:
            lines.append(
                f"- `{method}`: `ilflow baseline train --method {method}`, the same finite-horizon SAC, preset, "
                "warm-up and evaluation as the IL-flOw rows (time-to-horizon in the state, no h-action, "
                f"γ = {gamma}), on a reward learned from the same demos while the agent trains (docs/method.md, Baselines); its "
                "`best` is picked by the learned return under the reward of that evaluation.")
        else:
            h = {r["learner"]["h_action"] for r in records if r["method"] == method}
            lines.append(
                f"- `{method}`: `ilflow policy train --form {method}`, finite-horizon SAC on the learned reward: "
                f"time-to-horizon in the state and no bootstrap past the horizon T, γ = {gamma} inside it"
                + (", the agent also picks the noise level h" if h == {True} else "") + "; its `best` is picked by "
                "learned return, which a user can do without the env's reward.")
    rates = sorted({a["rate"] for r in records for a in r.get("averaged_actors", [])}, reverse=True)
    if rates:
        lines.append(
            f"- `METHOD (ema-R)`, R in {', '.join(f'{r:g}' for r in rates)}: the same runs, acting with the actor's weights "
            "averaged at Polyak rate R per update, evaluated beside the trained actor on the same seeds at every "
            "evaluation (what `policy train --act-with ema-R` would evaluate and save; training is the same run). "
            "Its `best` is picked by its own learned return.")
    return lines


def headline(report: dict) -> list[str]:
    """A results table for a README: per env and method the seeds finished, final and best IQM
    with 95% CIs, final over sac-env's final, and the paper's Table 1 for the same method and
    demo count (its return over its expert's, at its 1M steps)."""
    from ilflow_hub.bench import paper

    ratios = _ratios(report["aggregates"]["per_env"])
    lines = ["| env | method | demos | steps | seeds | final IQM [95% CI] | best IQM [95% CI] | final / sac-env | "
             "paper, Table 1 (1M steps) |", "|---|---|---|---|---|---|---|---|---|"]
    for g in report["aggregates"]["per_env"]:
        if AVERAGED in g["method"]:
            continue  # the averaged actors' rows stay in bench.md
        ratio = ratios[(g["env"], g["method"], g["demos"], g["steps"], g["preset"])]
        row = paper.OURS_TO_PAPER.get(g["method"])
        theirs = paper.fraction_of_expert(row, g["env"], g["demos"]) if row and g["demos"] else None
        lines.append(f"| {g['env']} | {g['method']} | {'—' if g['demos'] is None else g['demos']} | {g['steps']} | "
                     f"{len(g['seeds'])} | {_cell(g['final'], len(g['seeds']))} | {_cell(g['best'], len(g['seeds']))} | "
                     f"{'—' if ratio is None else f'{ratio:.2f}'} | {'—' if theirs is None else f'{theirs:.2f}'} |")
    return lines


def _beside_the_paper(per_env: list[dict]) -> list[str]:
    """Our groups whose env and demo count the paper's Table 1 has, beside its row for the same
    method (:mod:`ilflow_hub.bench.paper`); [] when none is."""
    from ilflow_hub.bench import paper

    rows = []
    for g in per_env:
        row = paper.OURS_TO_PAPER.get(g["method"])
        theirs = paper.fraction_of_expert(row, g["env"], g["demos"]) if row and g["demos"] else None
        if theirs is None:
            continue
        env = paper.paper_env(g["env"])
        rows.append(f"| {g['env']} | {g['demos']} | {g['method']} | {g['steps']} | {len(g['seeds'])} | "
                    f"{_cell(g['final'], len(g['seeds']))} | {row} | {paper.STEPS} | {theirs:.2f} "
                    f"({paper.RETURNS[row][env][paper.DEMOS.index(g['demos'])]:.0f} of {paper.EXPERT[env]:.0f}) |")
    if not rows:
        return []
    return [f"Ours: the final IQM, normalized by our random and expert returns. The paper's: its return over its "
            f"own expert's (it gives no random return; its experts are not ours). Source: {paper.SOURCE}.", "",
            "| env | demos | ours | steps | seeds | final IQM [95% CI] | paper's row | steps | return / expert |",
            "|---|---|---|---|---|---|---|---|---|", *rows]


def _per_trial(records: list[dict]) -> list[str]:
    """One row per trial: ``final`` beside ``best`` and their gap (does the run end as well as its
    best?), and the averaged actors' ``final`` where policy train evaluated them."""
    rates = sorted({a["rate"] for r in records for a in r.get("averaged_actors", [])}, reverse=True)
    fmt = lambda v: "—" if v is None else f"{v:.2f}"  # noqa: E731
    lines = ["Normalized. `final − best`: what the run ends with against the policy it selected; "
             + (f"`EMA r`: the final of the actor's weights averaged at Polyak rate r per update, "
                "evaluated beside the trained actor, never trained or selected (research/steadiness.md)."
                if rates else ""), "",
             "| env | method | demos | seed | final | best (step) | final − best |"
             + "".join(f" EMA {r:g} final |" for r in rates),
             "|---|---|---|---|---|---|---|" + "---|" * len(rates)]
    for r in sorted(records, key=lambda r: (r["env"], r["method"], r["demos"] or 0, r["seed"])):
        final, best = r["final"]["normalized"], r["best"]["normalized"]
        gap = None if final is None or best is None else final - best
        averaged = {a["rate"]: a["final"]["normalized"] for a in r.get("averaged_actors", [])}
        lines.append(f"| {r['env']} | {r['method']} | {'—' if r['demos'] is None else r['demos']} | {r['seed']} | "
                     f"{fmt(final)} | {fmt(best)} ({r['best']['step']}) | {'—' if gap is None else f'{gap:+.2f}'} |"
                     + "".join(f" {fmt(averaged.get(rate))} |" for rate in rates))
    return lines


def _normalization(records: list[dict]) -> list[str]:
    """Per env the returns a score is normalized by, beside the demos' own mean return: what a
    policy that matched the demos exactly would score (the expert's evaluation is deterministic,
    the demos were not)."""
    rows = []
    for env in sorted({r["env"] for r in records}):
        rs = [r for r in records if r["env"] == env and r.get("normalization")]
        if not rs or rs[0]["normalization"]["random"] is None:
            continue
        norm = rs[0]["normalization"]
        demos = sorted({round(r["demos_return"], 2) for r in rs if r.get("demos_return") is not None})
        fmt = lambda v: f"{v:.1f}"  # noqa: E731
        rows.append(f"| {env} | {fmt(norm['random'])} | {fmt(norm['expert'])} ({norm['source']}) | "
                    + (" / ".join(fmt(d) for d in demos) if demos else "—") + " | "
                    + (" / ".join(f"{_normalized(d, norm):.2f}" for d in demos) if demos else "—") + " |")
    if not rows:
        return []
    return ["(return − random) / (expert − random), with the returns below. The demos' mean return, normalized "
            "alike, is what a policy that matched the demos exactly would score: the targets (0.9) and the "
            "paper's fraction of its expert compare to the expert's 1.", "",
            "| env | random | expert | the demos' mean return | the demos, normalized |", "|---|---|---|---|---|",
            *rows]


def markdown(name: str, report: dict) -> str:
    """``bench.md``: one row per group, final beside best, the ratio to sac-env's final, the
    probability of improvement, what each method is and the plots."""
    agg = report["aggregates"]
    ratios = _ratios(agg["per_env"])
    reps = report["bootstrap"]["reps"]
    lines = [f"# Bench `{name}`", "",
             "Normalized true return, (agent − random) / (expert − random); IQM over seeds with 95% stratified "
             f"bootstrap CIs (rliable, {reps} resamples). `final`: the mean of the last {FINAL_EVALS} "
             "evaluations, what the run ends with. `best`: the evaluation of the run's `best/` policy when it was "
             "picked, by learned return (IL-flOw and the baselines that learn a reward); sac-env's is picked by env "
             "return and scored on other seeds; BCO's is its latest policy. "
             "`final / sac-env`: the ratio of final IQMs at the same env, steps and preset, where sac-env's is "
             "above random. The IQM trims a quarter of the runs on each side: with 3 seeds an env's IQM is their "
             "mean and its CI spans about their range; over 3 envs × 3 seeds it trims 2 of the 9 on each side.", "",
             "| env | method | demos | steps | preset | seeds | final IQM [95% CI] | best IQM [95% CI] | final / sac-env |",
             "|---|---|---|---|---|---|---|---|---|"]
    for g in agg["per_env"]:
        ratio = ratios[(g["env"], g["method"], g["demos"], g["steps"], g["preset"])]
        lines.append(f"| {g['env']} | {g['method']} | {'—' if g['demos'] is None else g['demos']} | {g['steps']} | "
                     f"{g['preset']} | {len(g['seeds'])} | {_cell(g['final'], len(g['seeds']))} | "
                     f"{_cell(g['best'], len(g['seeds']))} | {'—' if ratio is None else f'{ratio:.2f}'} |")
    for g in agg["over_envs"]:
        lines.append(f"| all ({', '.join(g['envs'])}) | {g['method']} | {'—' if g['demos'] is None else g['demos']} | "
                     f"{g['steps']} | {g['preset']} | {g['runs_per_env']} per env | {_cell(g['final'], 2)} | "
                     f"{_cell(g['best'], 2)} | |")
    for g in agg.get("over_envs_pending", []):
        lines.append(f"| all ({', '.join(g['envs'])}) | {g['method']} | {'—' if g['demos'] is None else g['demos']} | "
                     f"{g['steps']} | {g['preset']} | {_counts(g['runs'])} | waits for as many seeds on every env "
                     f"(≥ {MIN_RUNS}) | | |")
    if agg["improvement"]:
        lines += ["", "## Probability of improvement", "",
                  "P(X > Y): the chance that a run of X scores above a run of Y on the same env (ties count "
                  "half), averaged over the envs both ran; 95% CIs from resampling each method's runs "
                  "(rliable). Above 0.5: X tends to do better.", "",
                  "| X | Y | envs | steps | preset | runs (X, Y) | P(X > Y), final [95% CI] | P(X > Y), best [95% CI] |",
                  "|---|---|---|---|---|---|---|---|"]
        for p in agg["improvement"]:
            x = p["x"] + ("" if p["x_demos"] is None else f" ({p['x_demos']} demos)")
            y = p["y"] + ("" if p["y_demos"] is None else f" ({p['y_demos']} demos)")
            lines.append(f"| {x} | {y} | {', '.join(p['envs'])} | {p['steps']} | {p['preset']} | "
                         f"{p['runs'][0]}, {p['runs'][1]} | {_probability(p['final'])} | {_probability(p['best'])} |")
    waiting = agg.get("improvement_pending", [])
    if waiting:
        lines += ([] if agg["improvement"] else ["", "## Probability of improvement"]) + [""]
        lines.append(f"Not yet compared (each side needs as many runs on every env both ran, at least {MIN_RUNS}; "
                     "from one run a side the probability reads as certainty): "
                     + "; ".join(f"{p['x']} against {p['y']} ({_counts(p['runs'][0])} against {_counts(p['runs'][1])})"
                                 for p in waiting) + ".")
    beside = _beside_the_paper(agg["per_env"])
    if beside:
        lines += ["", "## Beside the paper's Table 1", "", *beside]
    if report["trials"]:
        lines += ["", "## Per trial", "", *_per_trial(report["trials"])]
        lines += ["", "## Methods", "", *_methods(report["trials"])]
        normalization = _normalization(report["trials"])
        if normalization:
            lines += ["", "## Normalization", "", *normalization]
    if report["plots"]:
        lines += ["", "## Plots", ""]
        lines += [f"![{what}]({path})" for what, path in report["plots"].items()]
    if report["failed"]:
        lines += ["", "## Failed trials", ""]
        lines += [f"- `{f['id']}`: {f['error']}" for f in report["failed"]]
    raw = [t["id"] for t in report["trials"] if t["final"]["normalized"] is None]
    if raw:  # e.g. sac-env on an env without a bundled expert: no expert return to normalize by
        lines += ["", f"Finished but not normalized, so in no aggregate (no bundled expert's random and expert "
                      f"returns, none in the run): {', '.join(f'`{i}`' for i in raw)}; their returns are in "
                      "bench.json."]
    if report["unfinished"]:
        lines += ["", f"Unfinished trials (not in the table): {len(report['unfinished'])}."]
        progress = report.get("in_progress", {})
        if progress:
            lines += ["", "In progress (the same command resumes each from its checkpoint):", ""]
            lines += [f"- `{tid}`: " + (f"checkpoint at step {p['step']}" if p["resumable"] else
                                        f"checkpoint at step {p['step']} lacks its replay buffer "
                                        f"(state.safetensors): it cannot resume; remove `trials/{tid}` to rerun it")
                      for tid, p in progress.items()]
    return "\n".join(lines) + "\n"


def _checkpointed(trial: Trial, out: Path) -> dict | None:
    """An unfinished trial's checkpoint: its step, and whether it can resume (its replay buffer,
    ``state.safetensors``, is there; a copy that kept only tracked files lacks it). None: none yet."""
    checkpoint = trial.root(out) / "checkpoint"
    try:
        state = read_json(checkpoint / "state.json")
    except IlflowError:  # none yet, or one being written
        return None
    return {"step": state.get("env_steps"), "resumable": (checkpoint / "state.safetensors").is_file()}


def write_report(name: str, trials: list[Trial], out: str | Path, failed: list[dict] | None = None, *,
                 reps: int = BOOTSTRAP_REPS) -> dict:
    """Build ``bench.json``, ``bench.md`` and the plots in ``out`` from the trials' run directories;
    return the report. ``reps``: bootstrap resamples of every CI."""
    from ilflow_hub.bench.plots import write_plots

    out = Path(out)
    failed = failed or []
    failed_ids = {f["id"] for f in failed}
    records, unfinished, in_progress = [], [], {}
    for trial in trials:
        if is_finished(trial, out):
            records.append(trial_record(trial, out))
        elif trial.id not in failed_ids:
            unfinished.append(trial.id)
            if (checkpoint := _checkpointed(trial, out)) is not None:
                in_progress[trial.id] = checkpoint
    report = {"format": "ilflow-bench-report", "format_version": 1, "name": name,
              "bootstrap": {"reps": reps, "seed": BOOTSTRAP_SEED, "confidence": 0.95},
              "trials": records, "failed": failed, "unfinished": unfinished, "in_progress": in_progress,
              "aggregates": aggregate(scored := records + acting_with_averages(records), reps)}
    report["plots"] = write_plots(report["aggregates"], group_runs(scored), out, reps)
    atomic_write_text(out / "bench.json", json.dumps(report, indent=2) + "\n")
    atomic_write_text(out / "bench.md", markdown(name, report))
    return report
