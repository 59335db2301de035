"""Paper reward vs reward with the state-density term, on Pendulum-v1 (swing-up).

Collects 10 bundled-expert demos, fits one flow reward (with its state flow), then trains
IL-flOw policies with state weight w = 0 (the paper's reward) and w = 1 for several
seeds, each evaluated on 10 fixed-seed episodes with the true env reward. Prints the
table of normalized returns and writes ``benchmarks/results/pendulum_state_weight.json``.

    .venv/bin/python benchmarks/pendulum_state_weight.py [--seeds 3] [--steps 20000] [--work DIR]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

from ilflow_hub.quickstart import QuickstartConfig


def main() -> None:
    import torch

    torch.set_num_threads(1)
    from ilflow_hub.demos.collect import collect
    from ilflow_hub.imitation import train_policy
    from ilflow_hub.reward.fit import train_reward

    q = QuickstartConfig()
    parser = argparse.ArgumentParser()
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--steps", type=int, default=q.policy_steps)
    parser.add_argument("--weights", default="0,1")
    parser.add_argument("--work", type=Path, default=Path("/tmp/ilflow-pendulum-w"))
    args = parser.parse_args()
    work = args.work
    demos, reward = work / "demos", work / "reward"
    if not demos.exists():
        collect(q.env_id, q.demos, demos, seed=q.seed)
    if not reward.exists():
        train_reward(str(demos), reward, epochs=q.reward_epochs, state_flow=True, seed=q.seed)
    results = []
    out = Path(__file__).parent / "results" / "pendulum_state_weight.json"
    for seed in range(args.seeds):
        for w in (float(x) for x in args.weights.split(",")):
            run = work / f"run_w{w:g}_s{seed}"
            t0 = time.perf_counter()
            s = train_policy(str(reward), q.env_id, args.steps, run, seed=seed, form="paper", state_weight=w,
                             config=q.sac_config(), resume=(run / "checkpoint").is_dir())
            results.append({"seed": seed, "state_weight": w, "normalized_return": s["normalized_return"],
                            "return_mean": s["return_mean"], "return_std": s["return_std"],
                            "h_mean": s["h_mean"], "seconds": time.perf_counter() - t0})
            print(json.dumps(results[-1]), flush=True)
            out.write_text(json.dumps({"env": q.env_id, "steps": args.steps, "demos": q.demos,
                                       "reward_epochs": q.reward_epochs, "eval_episodes": 10,
                                       "random_return": s["random_return"], "expert_return": s["expert_return"],
                                       "runs": results}, indent=2) + "\n")
    print("\nstate weight | normalized return per seed | median")
    for w in sorted({r["state_weight"] for r in results}):
        vals = [r["normalized_return"] for r in results if r["state_weight"] == w]
        print(f"{w:12g} | {', '.join(f'{v:.2f}' for v in vals)} | {statistics.median(vals):.2f}")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
