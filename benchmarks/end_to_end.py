"""End to end: one IL-flOw `policy train` run, today's code against an older commit, in one sitting.

Both runs train the same reward on the same env with the same seed and the cpu preset, at
the same time (one per core, each with one torch thread), so the machine's load is shared
by both and the ratio of their wall times is the speed-up of the whole run: env stepping,
the SAC updates, the reward's labelling, the evaluations and the final recording.

    python benchmarks/end_to_end.py --reward runs/hopper-reward --env Hopper-v5 --steps 300000 \\
        --base 56e7a97 [--head HEAD] [--work runs/e2e]

Each commit is checked out as a git worktree under WORK and run through its own CLI with
this interpreter (its ``ilflow_hub/`` and ``cli/`` ahead of the installed package), so an
edit of the working tree during the run cannot reach it. The reward must load in both.
Writes benchmarks/results/end_to_end.json: per side the commit, wall seconds, env-steps/s
over the whole run, the summary's time shares, and the final and best returns.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "benchmarks" / "results" / "end_to_end.json"

# Runs a checkout's CLI with this interpreter: the editable install maps ilflow_hub.cli to this
# repository's cli/, so the checkout's packages are bound by hand before the CLI is imported.
LAUNCH = """
import importlib.util, runpy, sys
root = sys.argv.pop(1)
sys.path.insert(0, root)
import ilflow_hub
for name, folder in (("ilflow_hub.cli", "cli"), ("ilflow_hub.datasets_spec", "datasets_spec")):
    spec = importlib.util.spec_from_file_location(name, f"{root}/{folder}/__init__.py",
                                                  submodule_search_locations=[f"{root}/{folder}"])
    mod = importlib.util.module_from_spec(spec); sys.modules[name] = mod; spec.loader.exec_module(mod)
assert ilflow_hub.__file__.startswith(root), ilflow_hub.__file__
runpy.run_module("ilflow_hub.cli.main", run_name="__main__")
"""


def git(*args: str) -> str:
    return subprocess.run(["git", "-C", str(REPO), *args], check=True, capture_output=True, text=True).stdout.strip()


def worktree(work: Path, rev: str) -> tuple[str, Path]:
    commit = git("rev-parse", rev)
    path = work / f"tree_{commit[:10]}"
    if not path.is_dir():
        git("worktree", "add", "--detach", "-f", str(path), commit)
    return commit, path


def start(tree: Path, launch: Path, out: Path, args) -> subprocess.Popen:
    cmd = [sys.executable, str(launch), str(tree), "policy", "train", "--reward", str(args.reward), "--env",
           args.env, "--steps", str(args.steps), "--seed", str(args.seed), "--out", str(out)]
    env = {"HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"}
    log = open(out.with_suffix(".log"), "w")  # noqa: SIM115 (closed with the process)
    return subprocess.Popen(cmd, cwd=tree, env=env, stdout=log, stderr=subprocess.STDOUT)


def side(commit: str, out: Path, wall: float, steps: int) -> dict:
    summary = json.loads((out / "summary.json").read_text())
    evals = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines() if '"eval"' in line]
    evals = [e for e in evals if e.get("kind") == "eval"]
    return {"commit": commit, "wall_s": wall, "env_steps_per_s": steps / wall,
            "time_shares": summary.get("time_shares"), "final_return": summary["return_mean"],
            "final_normalized": summary["normalized_return"], "best": summary["best"],
            "last3_normalized": [e["normalized_return"] for e in evals[-3:]]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reward", type=Path, required=True)
    parser.add_argument("--env", default="Hopper-v5")
    parser.add_argument("--steps", type=int, default=300_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--base", required=True, help="the older commit")
    parser.add_argument("--head", default="HEAD")
    parser.add_argument("--work", type=Path, default=Path("runs/e2e"))
    args = parser.parse_args()
    args.reward = args.reward.resolve()
    work = args.work.resolve()
    work.mkdir(parents=True, exist_ok=True)
    launch = work / "launch.py"
    launch.write_text(LAUNCH)
    sides = {"base": worktree(work, args.base), "head": worktree(work, args.head)}
    procs, t0 = {}, {}
    for name, (_, tree) in sides.items():
        out = work / name
        t0[name] = time.perf_counter()
        procs[name] = start(tree, launch, out, args)
    walls = {}
    while len(walls) < len(procs):
        for name, p in procs.items():
            if name not in walls and p.poll() is not None:
                if p.returncode:
                    sys.exit(f"{name}: policy train exited {p.returncode}; see {work / name}.log")
                walls[name] = time.perf_counter() - t0[name]
        time.sleep(1.0)
    result = {"env_id": args.env, "steps": args.steps, "seed": args.seed, "reward": str(args.reward),
              **{name: side(sides[name][0], work / name, walls[name], args.steps) for name in sides}}
    result["speedup_head_over_base"] = walls["base"] / walls["head"]
    RESULTS.write_text(json.dumps(result, indent=1) + "\n")
    print(f"base {walls['base']:.0f} s, head {walls['head']:.0f} s: head is {result['speedup_head_over_base']:.2f}x")


if __name__ == "__main__":
    main()
