"""Chaos: ``kill -9`` at random moments, then resume or re-run, and compare with an uninterrupted run.

For each command (small Pendulum-v1 jobs through the CLI):

    demos collect   (re-run after a kill: outputs are published atomically, so none may be half-written)
    reward train    (re-run)
    policy train    (--resume from the checkpoint, or a plain re-run when none was written yet)
    expert train    (continued with --resume, like policy train)

N times: start the job, SIGKILL it after a random delay within its uninterrupted wall time, run a
command on the same output that must fail (a reward that does not exist, a conflicting option) and
check that it changed no byte there, finish the job, and compare the final artifact with the uninterrupted one (every array: demo states, flow weights,
policy weights; plus each evaluation's returns for the training runs). Prints kills survived,
failing commands that left the killed output as it was, and artifacts identical per command, and writes ``benchmarks/results/chaos.json``.

    python benchmarks/chaos.py [--kills 10] [--work runs/chaos]
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).parent / "results" / "chaos.json"
ILFLOW = [sys.executable, "-m", "ilflow_hub.cli.main"]
ENV = "Pendulum-v1"


def cli(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    proc = subprocess.run([*ILFLOW, *args], capture_output=True, text=True)
    if check and proc.returncode != 0:
        raise RuntimeError(f"ilflow {' '.join(args)} failed: {proc.stderr[-2000:]}")
    return proc


def killed_after(args: list[str], delay: float) -> bool:
    """Run ``ilflow args`` and SIGKILL it after ``delay`` s; True if it was killed (not finished first)."""
    proc = subprocess.Popen([*ILFLOW, *args], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        proc.wait(timeout=delay)
        return False
    except subprocess.TimeoutExpired:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        return True


def tree_digest(root: Path) -> dict[str, str]:
    """Every entry under ``root`` (links not followed) by content hash; ``.lock`` holds the holder's pid."""
    import hashlib

    if not root.exists():
        return {}
    if root.is_file():
        return {".": hashlib.sha256(root.read_bytes()).hexdigest()}
    return {str(p.relative_to(root)): "dir" if p.is_dir() else hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.name != ".lock"}


def tensors(path: Path) -> dict[str, np.ndarray]:
    from safetensors.numpy import load_file

    return load_file(str(path))


def same_tensors(a: Path, b: Path) -> bool:
    ta, tb = tensors(a), tensors(b)
    return ta.keys() == tb.keys() and all(np.array_equal(ta[k], tb[k]) for k in ta)


def eval_returns(run: Path) -> list:
    from ilflow_hub.runlog import read_metrics

    return [(e["step"], e["returns"]) for e in read_metrics(run / "metrics.jsonl") if e.get("kind") == "eval"]


JOBS = {
    "demos collect": {
        "args": lambda out: ["demos", "collect", "--env", ENV, "--episodes", "5", "--seed", "0", "--out", str(out)],
        "finish": lambda out, args: None if out.exists() else cli(*args),  # published whole, or not at all
        "failing": lambda out: ["demos", "collect", "--env", ENV, "--episodes", "5", "--expert", "no/such-expert",
                                "--out", str(out)],
        "same": lambda a, b: np.array_equal(_states(a), _states(b)),
    },
    "reward train": {
        "args": lambda out: ["reward", "train", "--dataset", "DEMOS", "--out", str(out), "--epochs", "60",
                             "--calibrate-expert", "none", "--seed", "0"],
        "finish": lambda out, args: None if out.exists() else cli(*args),
        "failing": lambda out: ["reward", "train", "--dataset", "no/such-dataset", "--out", str(out), "--overwrite"],
        "same": lambda a, b: same_tensors(a / "model.safetensors", b / "model.safetensors"),
    },
    "policy train": {
        "args": lambda out: ["policy", "train", "--reward", "REWARD", "--env", ENV, "--steps", "1500",
                             "--eval-every", "500", "--form", "paper", "--state-weight", "1", "--out", str(out)],
        "finish": lambda out, args: cli("policy", "train", "--out", str(out), "--steps", "1500", "--resume")
        if (out / "checkpoint").is_dir() else cli(*args),
        "failing": lambda out: ["policy", "train", "--reward", "no/such-reward", "--env", ENV, "--steps", "1500",
                                "--out", str(out)],
        "same": lambda a, b: same_tensors(a / "policy" / "model.safetensors", b / "policy" / "model.safetensors")
        and eval_returns(a) == eval_returns(b),
    },
    "expert train": {
        "args": lambda out: ["expert", "train", "--env", ENV, "--steps", "1500", "--eval-every", "500",
                             "--out", str(out)],
        "finish": lambda out, args: cli(*args, "--resume") if (out / "run.json").is_file() else cli(*args),
        "failing": lambda out: ["expert", "train", "--env", "Hopper-v5", "--steps", "1500", "--out", str(out),
                                "--resume"],
        "same": lambda a, b: same_tensors(a / "best" / "model.safetensors", b / "best" / "model.safetensors")
        and same_tensors(a / "policy" / "model.safetensors", b / "policy" / "model.safetensors"),
    },
}


def _states(root: Path) -> np.ndarray:
    from ilflow_hub.demos.dataset import read_local

    return np.concatenate([ep.states for ep in read_local(root).episodes])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kills", type=int, default=10)
    parser.add_argument("--work", type=Path, default=Path("runs/chaos"))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--only", choices=list(JOBS), action="append",
                        help="run only these commands (repeatable); the other rows of the results file are kept")
    args = parser.parse_args()
    rng = random.Random(args.seed)
    work = args.work
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ["HF_HUB_OFFLINE"] = "1"  # the failing commands name Hub ids that do not exist: never ask the Hub
    os.environ["HF_HOME"] = str((work / "hf_home").resolve())
    demos, reward = work / "demos", work / "reward"
    cli("demos", "collect", "--env", ENV, "--episodes", "5", "--seed", "0", "--out", str(demos))
    cli("reward", "train", "--dataset", str(demos), "--out", str(reward), "--epochs", "60",
        "--calibrate-expert", "none", "--seed", "0")

    def resolve(a: list[str]) -> list[str]:
        return [str(demos) if x == "DEMOS" else str(reward) if x == "REWARD" else x for x in a]

    results = {}
    for name, job in JOBS.items():
        if args.only and name not in args.only:
            continue
        ref = work / f"{name.replace(' ', '_')}_reference"
        started = time.perf_counter()
        cli(*resolve(job["args"](ref)))
        wall = time.perf_counter() - started
        killed = identical = kept = 0
        for k in range(args.kills):
            out = work / f"{name.replace(' ', '_')}_{k}"
            a = resolve(job["args"](out))
            # a random moment of the run (start-up included), a second kill sometimes in the resumed run
            # (before 85% of the uninterrupted wall time). A run that finished before its kill (a fast
            # moment of a noisy machine) is started again with an earlier kill, up to 3 times, so
            # that every run is killed at least once.
            delay = rng.uniform(0.3, 0.85 * wall)
            for _attempt in range(4):
                was_killed = killed_after(a, delay)
                if was_killed:
                    break
                shutil.rmtree(out, ignore_errors=True)
                delay = max(0.3, delay / 2)
            if was_killed and rng.random() < 0.5 and name in ("policy train", "expert train"):
                if name == "policy train":
                    resume = (["policy", "train", "--out", str(out), "--steps", "1500", "--resume"]
                              if (out / "checkpoint").is_dir() else a)
                else:
                    resume = a + ["--resume"] if (out / "run.json").is_file() else a
                killed_after(resume, rng.uniform(0.3, 0.85 * wall))
            before = tree_digest(out)
            failed = cli(*resolve(job["failing"](out)), check=False).returncode != 0
            kept_ok = failed and tree_digest(out) == before
            kept += kept_ok
            job["finish"](out, a)
            killed += was_killed
            leftovers = [p.name for p in out.parent.glob(f".{out.name}.*.tmp")]
            ok = bool(job["same"](out, ref)) and not leftovers
            identical += ok
            print(f"{name:14s} run {k}: {'killed' if was_killed else 'finished before the kill'}, failing command "
                  f"{'changed nothing' if kept_ok else 'CHANGED THE OUTPUT (or did not fail)'}, "
                  f"{'identical' if ok else 'DIFFERENT'}", flush=True)
        results[name] = {"runs": args.kills, "killed": killed, "failing_command_kept_output": kept,
                         "identical": identical, "uninterrupted_wall_s": wall}
    print()
    for name, r in results.items():
        print(f"{name:14s} kills survived {r['killed']}/{r['runs']}  failing command kept the output "
              f"{r.get('failing_command_kept_output')}/{r['runs']}  artifacts identical {r['identical']}/{r['runs']}")
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    if args.only and RESULTS.is_file():
        results = {**json.loads(RESULTS.read_text()), **results}
    RESULTS.write_text(json.dumps(results, indent=1) + "\n")
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
