"""Locomotion from 10 demos: IL-flOw per reward form against SAC on the env reward, same budget.

The forms are the product's (``contrast``, the default, and ``paper``); the runs of the forms
ruled out on the way are kept in ``research/results/locomotion_forms.json``. Its check:
``.venv/bin/python -m pytest benchmarks`` (outside the product's test suite).

Per env, through the CLI (each step skipped when its output exists, resumed when interrupted):

    ilflow demos collect --env ENV --episodes 10 --expert builtin --seed 0 --out WORK/ENV/demos
    ilflow reward train  --dataset WORK/ENV/demos --out WORK/ENV/reward            (runs the trap audit)
    ilflow policy train  --reward WORK/ENV/reward --env ENV --form F --seed S --steps N --out WORK/ENV/il_F_sS
    ilflow expert train  --env ENV --steps N --seed S --out WORK/ENV/sac_env_sS    (the env-reward peer)

(the reward step copies ``benchmarks/rewards/ENV`` where it exists: the reward the shipped
results were measured with), and writes ``benchmarks/results/locomotion.json``::

    {"envs": {"Hopper-v5": {"ilflow": [{"seed", "steps", "design", "normalized_best", "normalized_last",
                                         "curve": [[step, normalized], …]}, …],
                            "sac_env_reward": [...], "trap_margin": {form: margin}}}, …}

``normalized_best`` is the evaluation that ``best/`` holds (selected by the learned return,
never the env's); the normalization is ``(agent − random) / (expert − random)`` with the
expert's return from the demos and random measured by the run. Runs of about 300k steps
take 65–75 min each on one core of the project's 2-core machines; run two at a time
(``--envs`` / ``--forms`` / ``--seeds`` pick a slice, ``--collect-only`` just rewrites the JSON
from whatever runs exist).

    python benchmarks/locomotion.py --envs Hopper-v5 --forms contrast --seeds 0,1 --steps 300000
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path

RESULTS = Path(__file__).parent / "results" / "locomotion.json"
# Rewards this benchmark was run with (`reward train --seed 0` on the demos below), so a run can
# start without refitting them: ilflow reward directories (safetensors + JSON), loaded like any.
SHIPPED = Path(__file__).parent / "rewards"
ILFLOW = [sys.executable, "-m", "ilflow_hub.cli.main"]
ENVS = ("Hopper-v5", "Walker2d-v5", "HalfCheetah-v5")
EVAL_EVERY = 15_000
PEER_DESIGN = "SAC on the env reward (cpu preset, gamma 0.99)"  # `expert train`'s classic mode


def run(*args: str) -> None:
    print("+ ilflow", " ".join(args), flush=True)
    subprocess.run([*ILFLOW, *args], check=True)


def evals(run_dir: Path) -> list[dict]:
    from ilflow_hub.runlog import read_metrics  # drops a last line cut by a kill

    return [e for e in read_metrics(run_dir / "metrics.jsonl") if e.get("kind") == "eval"]


def reward_config(reward_dir: Path) -> dict | None:
    """ilflow's config of a reward directory: ilflow_reward.json (format 2) or config.json (format 1)."""
    for name in ("ilflow_reward.json", "config.json"):
        path = Path(reward_dir) / name
        if path.is_file():
            cfg = json.loads(path.read_text())
            if cfg.get("format") == "ilflow-flow-reward":
                return cfg
    return None


# Set per run by policy train (discount, replay size, warm-up) or not a learning setting:
# the discount has its own part of the label.
_RUN_SET = {"gamma", "buffer_size", "learning_starts", "num_threads", "label_every"}


def sac_label(run_dir: Path, preset: str | None) -> str:
    """The SAC settings a run trained with, as label text: its preset unless cpu, then what
    differs from that preset (``custom``: from cpu), e.g. ", alpha 0.1 fixed"; read from the
    checkpoint, which records the full config."""
    from ilflow_hub.sac.config import PRESETS

    named = preset if preset in PRESETS else "cpu"
    head = "" if preset in (None, "cpu", "custom") else f", preset {preset}"
    state = run_dir / "checkpoint" / "state.json"
    if not state.is_file():
        return head
    used = json.loads(state.read_text()).get("config", {})
    base = PRESETS[named].to_dict()
    diff = {k: v for k, v in used.items() if k not in _RUN_SET and k in base and v != base[k]}
    # the temperature as one part: a learned one's alpha is only where it starts
    tuned, fixed_changed = diff.pop("autotune_alpha", None), diff.pop("alpha", None) is not None
    if used.get("autotune_alpha", True):
        parts = ["alpha learned"] if tuned is not None else []
    else:
        parts = [f"alpha {used['alpha']:g} fixed"] if tuned is not None or fixed_changed else []
    parts += [f"{k} {v}" for k, v in sorted(diff.items())]
    return head + "".join(f", {p}" for p in parts)


def ilflow_row(run_dir: Path, expert: float) -> dict | None:
    ev = evals(run_dir)
    if not ev:
        return None
    meta = json.loads((run_dir / "run.json").read_text())
    random = meta["random"]["return_mean"]

    def norm(r):
        return (r - random) / (expert - random)

    best = max(ev, key=lambda e: e["learned_return_mean"])
    shaping = meta["shaping"]
    reward = reward_config(Path(meta["reward"]["ref"])) if Path(meta["reward"]["ref"]).is_dir() else None
    form = shaping.get("form")
    margin = (reward or {}).get("audit", {}).get("forms", {}).get(form, {}).get("trap_margin")
    return {"seed": meta["seed"], "steps": ev[-1]["step"], "planned_steps": meta["steps"],
            "reward": meta["reward"]["ref"], "trap_margin": margin,
            # the paper form at state weight 1 (recorded as "custom" by runs before forms were typed)
            "design": ("paper, w=1" if shaping.get("form") in ("custom", "paper") and shaping.get("state_weight") == 1
                       else shaping.get("form", "custom")) + (f", gamma {meta['gamma']:g}" if meta.get("gamma", 1.0) != 1.0 else "")
            + sac_label(run_dir, meta.get("preset")),
            "shaping": shaping, "gamma": meta.get("gamma", 1.0),
            "normalized_best": norm(best["return_mean"]), "best_step": best["step"],
            "normalized_last": norm(ev[-1]["return_mean"]), "return_best": best["return_mean"],
            "return_last": ev[-1]["return_mean"], "random_return": random, "expert_return": expert,
            "curve": [[e["step"], round(norm(e["return_mean"]), 4), round(e["learned_return_mean"], 2)] for e in ev],
            "complete": (run_dir / "summary.json").is_file()}


def sac_row(run_dir: Path, expert: float, random: float | None, seed: int) -> dict | None:
    ev = evals(run_dir)
    if not ev or random is None:
        return None

    def norm(r):
        return (r - random) / (expert - random)

    return {"seed": seed, "steps": ev[-1]["step"], "design": PEER_DESIGN,
            "normalized_last": norm(ev[-1]["return_mean"]),
            "normalized_max": norm(max(e["return_mean"] for e in ev)),  # selected with the env reward: a peer only
            "curve": [[e["step"], round(norm(e["return_mean"]), 4)] for e in ev]}


def bundled_peer(env: str, expert: float, random: float | None) -> dict | None:
    """The env-reward SAC peer from the bundled expert's own training run (same cpu preset):
    where no ``sac_env_sS`` run exists, its manifest has the step and return it was selected at."""
    from ilflow_hub.experts.bundled import manifest

    info = manifest()["experts"].get(env)
    if info is None or random is None or info.get("preset") != "cpu":
        return None
    return {"seed": info["seed"], "steps": info["steps_budget"], "design": PEER_DESIGN,
            "normalized_max": (info["selection_return_mean"] - random) / (expert - random), "max_step": info["steps"],
            "source": "the bundled expert's training run (ilflow_hub/experts/bundled/manifest.json): its best "
                      "periodic evaluation, selected by the env return; no curve recorded"}


def product_margins(reward_cfg: dict) -> dict[str, float]:
    """The trap margins of the product's forms (``paper``, ``paper, w=1``, ``contrast``) in a reward's
    audit; rewards of format 2 also audited forms that are no longer offered."""
    from ilflow_hub.reward.shaping import FORMS

    forms = reward_cfg.get("audit", {}).get("forms", {})
    return {k: f["trap_margin"] for k, f in forms.items() if k.split(",")[0] in FORMS}


def run_name(form: str, gamma: float, seed: int) -> str:
    return f"il_{form}_s{seed}" if gamma == 1.0 else f"il_{form}_g{round(gamma * 100)}_s{seed}"


def merge(recorded: list[dict], found: list[dict], key) -> list[dict]:
    """Rows from runs on disk replace the recorded ones; recorded rows whose runs are gone
    (another machine, an earlier session) stay, so a partial rerun never drops a result."""
    fresh = {key(r) for r in found}
    return [r for r in recorded if key(r) not in fresh] + found


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, default=Path("runs/locomotion"))
    parser.add_argument("--envs", default=",".join(ENVS))
    parser.add_argument("--forms", default="contrast")
    parser.add_argument("--seeds", default="0")
    parser.add_argument("--steps", type=int, default=300_000)
    parser.add_argument("--gamma", type=float, default=0.99,
                        help="policy train's discount (runs are named il_FORM_gGG_sS when it is not 1)")
    parser.add_argument("--peer", action="store_true", help="also train SAC on the env reward (same steps, seeds)")
    parser.add_argument("--collect-only", action="store_true", help="only rewrite the results from existing runs")
    args = parser.parse_args()
    envs, forms = args.envs.split(","), args.forms.split(",")
    seeds = [int(s) for s in args.seeds.split(",")]

    if not args.collect_only:
        for env in envs:
            w = args.work / env
            w.mkdir(parents=True, exist_ok=True)
            if not (w / "demos").is_dir():
                run("demos", "collect", "--env", env, "--episodes", "10", "--expert", "builtin", "--seed", "0",
                    "--out", str(w / "demos"))
            if not (w / "reward").is_dir() and (SHIPPED / env).is_dir():
                # the reward the results were measured with (25 min of `reward train` on HalfCheetah)
                shutil.copytree(SHIPPED / env, w / "reward")
            if not (w / "reward").is_dir():
                run("reward", "train", "--dataset", str(w / "demos"), "--out", str(w / "reward"), "--seed", "0")
            for form in forms:
                for seed in seeds:
                    out = w / run_name(form, args.gamma, seed)
                    if (out / "summary.json").is_file():
                        continue
                    if (out / "checkpoint").is_dir():
                        run("policy", "train", "--out", str(out), "--steps", str(args.steps), "--resume")
                    else:
                        run("policy", "train", "--reward", str(w / "reward"), "--env", env, "--form", form,
                            "--seed", str(seed), "--steps", str(args.steps), "--eval-every", str(EVAL_EVERY),
                            "--gamma", f"{args.gamma:g}", "--out", str(out))
            if args.peer:
                for seed in seeds:
                    run("expert", "train", "--env", env, "--steps", str(args.steps), "--seed", str(seed),
                        "--eval-every", str(EVAL_EVERY), "--out", str(w / f"sac_env_s{seed}"))

    results = json.loads(RESULTS.read_text()) if RESULTS.is_file() else {"envs": {}}
    for env in ENVS:
        w = args.work / env
        reward_cfg = reward_config(w / "reward")
        if reward_cfg is None:
            continue
        expert = reward_cfg["dataset"]["return_mean"]
        entry = results["envs"].setdefault(env, {})
        entry["trap_margin"] = product_margins(reward_cfg)
        rows = [r for d in sorted(w.glob("il_*")) if (r := ilflow_row(d, expert)) is not None]
        random = rows[0]["random_return"] if rows else None
        peers = [r for d in sorted(w.glob("sac_env_s*"))
                 if (r := sac_row(d, expert, random, int(d.name.removeprefix("sac_env_s")))) is not None]
        entry["ilflow"] = merge(entry.get("ilflow", []), rows, key=lambda r: (r["design"], r["seed"]))
        if not peers and not entry.get("sac_env_reward") and (peer := bundled_peer(env, expert, random)):
            peers = [peer]
        entry["sac_env_reward"] = merge(entry.get("sac_env_reward", []), peers, key=lambda r: r["seed"])
        for r in rows:
            print(f"{env:15s} {r['design']:8s} seed {r['seed']}  {r['steps']:>7} steps  "
                  f"best {r['normalized_best']:5.2f} (step {r['best_step']})  last {r['normalized_last']:5.2f}")
        for r in peers:
            last = f"last {r['normalized_last']:5.2f}" if "normalized_last" in r else f"max {r['normalized_max']:5.2f}"
            print(f"{env:15s} SAC env   seed {r['seed']}  {r['steps']:>7} steps  {last}")
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(results, indent=1) + "\n")
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
