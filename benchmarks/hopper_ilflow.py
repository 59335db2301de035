"""Hopper-v5: IL-flOw from 10 bundled-expert demos against SAC on the env reward, same budget.

Runs (or, where its output directory already exists, reuses) the chain through the CLI:

    ilflow expert train  --env Hopper-v5 --steps 200000 --out WORK/sac_env        (the env-reward peer)
    ilflow demos collect --env Hopper-v5 --episodes 10 --expert builtin --out WORK/demos
    ilflow reward train  --dataset WORK/demos --out WORK/reward
    ilflow policy train  --reward WORK/reward --env Hopper-v5 --steps 100000 --form paper --state-weight W --out WORK/il_wW

and prints, per evaluation step, the true env return (10 fixed seeds) of each run and its
normalized return (agent - random) / (expert - random), with the expert's return taken from
the demos' metadata and random from the IL-flOw run's own measurement. About 40 min for
the SAC run and 16 min per IL-flOw run on one free core of the project's machines.

    python benchmarks/hopper_ilflow.py [--work runs/hopper] [--weights 0,1,3]

Writes benchmarks/results/hopper_ilflow.json.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

RESULTS = Path(__file__).parent / "results" / "hopper_ilflow.json"
ILFLOW = [sys.executable, "-m", "ilflow_hub.cli.main"]


def run(*args: str) -> None:
    print("+ ilflow", " ".join(args), flush=True)
    subprocess.run([*ILFLOW, *args], check=True)


def evals(run_dir: Path) -> dict[int, dict]:
    lines = (run_dir / "metrics.jsonl").read_text().splitlines()
    return {e["step"]: e for e in map(json.loads, lines) if e.get("kind") == "eval"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, default=Path("runs/hopper"))
    parser.add_argument("--weights", default="0,1", help="state weights W of the IL-flOw runs")
    parser.add_argument("--il-steps", type=int, default=100_000)
    parser.add_argument("--sac-steps", type=int, default=200_000)
    args = parser.parse_args()
    w = args.work
    w.mkdir(parents=True, exist_ok=True)
    if not (w / "sac_env" / "policy").is_dir():
        run("expert", "train", "--env", "Hopper-v5", "--steps", str(args.sac_steps), "--eval-every", "5000",
            "--out", str(w / "sac_env"))
    if not (w / "demos").is_dir():
        run("demos", "collect", "--env", "Hopper-v5", "--episodes", "10", "--expert", "builtin", "--seed", "0",
            "--out", str(w / "demos"))
    if not (w / "reward").is_dir():
        run("reward", "train", "--dataset", str(w / "demos"), "--out", str(w / "reward"), "--seed", "0")
    weights = [float(x) for x in args.weights.split(",")]
    names = {wt: f"il_w{wt:g}" for wt in weights}
    for wt, name in names.items():
        if (w / name / "summary.json").is_file():
            continue
        if (w / name / "checkpoint").is_dir():  # an interrupted run: continue it
            run("policy", "train", "--out", str(w / name), "--steps", str(args.il_steps), "--eval-every", "5000",
                "--resume")
        else:
            run("policy", "train", "--reward", str(w / "reward"), "--env", "Hopper-v5", "--steps", str(args.il_steps),
                "--form", "paper", "--state-weight", f"{wt:g}", "--eval-every", "5000", "--out", str(w / name))

    runs = {"sac_env_reward": evals(w / "sac_env"), **{f"ilflow_w{wt:g}": evals(w / n) for wt, n in names.items()}}
    meta = json.loads((w / names[weights[0]] / "run.json").read_text())
    random, expert = meta["random"]["return_mean"], meta["expert_return"]
    steps = sorted(set().union(*(set(r) for r in runs.values())))
    table = {name: {s: {"return": r[s]["return_mean"], "normalized": (r[s]["return_mean"] - random) / (expert - random)}
                    for s in steps if s in r} for name, r in runs.items()}
    print(f"random {random:.1f}  expert (demos) {expert:.1f}")
    print("step    " + "".join(f"{n:>22}" for n in runs))
    for s in steps:
        cells = [f"{table[n][s]['return']:8.0f} ({table[n][s]['normalized']:5.2f})" if s in table[n] else "–"
                 for n in runs]
        print(f"{s:>7} " + "".join(f"{c:>22}" for c in cells))
    shares = {n: r[max(r)].get("reward_share") for n, r in runs.items() if n != "sac_env_reward"}
    print("reward share of step time:", {n: f"{100 * v:.2f}%" for n, v in shares.items()})
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps({"random_return": random, "expert_return": expert, "runs": table,
                                   "reward_share": shares, "work": str(w)}, indent=1) + "\n")
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
