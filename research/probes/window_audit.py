"""Probe (issue 8): rewards over windows of k transitions, scored on what RL found.

A k-step conditional flow models the expert's stride: log p_E(s_{t+k} | s_t) (increment
Δ = s_{t+k} − s_t given s_t). For k = 1 the density is dominated by what the dynamics
allow (holding still scores like the expert); for larger k the expert's choice should
dominate, and a static pose (Δ = 0 over k steps) should score low.

Behaviours: fresh expert episodes, noisy expert (L = 0.25, 0.5, 1.0), uniform random, zero
actions, and the final policies of the given runs (the standers / creepers RL found).
Per k: the median and mean of log p_E over each behaviour's windows, and a shaped
return: clip((lp − floor) / (expert median − floor), 0, 1) summed over an episode, with
floor = the zero-action median (a fall earns 0 afterwards, as in training).

    K=1,8,25 EPOCHS=300 python research/probes/window_audit.py DEMOS RUN [RUN ...]
"""

import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

from ilflow_hub.demos import load_demos
from ilflow_hub.demos.collect import ResolvedPolicy, collect_episodes, resolve_expert
from ilflow_hub.envs.registry import make_env
from ilflow_hub.envs.rollout import EVAL_SEED
from ilflow_hub.flow import FlowConfig, train_flow
from ilflow_hub.imitation.evaluate import rollout
from research_forms import RunFiles, load_run
from ilflow_hub.reward.audit import zero_policy

torch.set_num_threads(1)
KS = tuple(int(k) for k in os.environ.get("K", "1,8,25").split(","))
EPOCHS = int(os.environ.get("EPOCHS", "300"))
demos = load_demos(sys.argv[1])
env_id = demos.env_id
env = make_env(env_id)
expert = resolve_expert("builtin", env_id, env)
sets = {
    "expert (fresh seeds)": collect_episodes(env_id, 5, expert, seed=77_000, env=env),
    "noisy L=0.25": collect_episodes(env_id, 4, expert, seed=77_300, action_noise=0.25, env=env),
    "noisy L=0.5": collect_episodes(env_id, 4, expert, seed=77_400, action_noise=0.5, env=env),
    "noisy L=1.0": collect_episodes(env_id, 4, expert, seed=77_500, action_noise=1.0, env=env),
    "random": collect_episodes(env_id, 5, ResolvedPolicy(None, "random"), seed=77_100, env=env),
    "zero action": collect_episodes(env_id, 3, zero_policy(env.action_space.shape[0]), seed=77_200, env=env),
}
for run in sys.argv[2:]:
    setup = load_run(RunFiles(Path(run)))
    policy = setup.load_policy()
    ienv = setup.make_env()
    sets[Path(run).name] = [rollout(ienv, policy.act, EVAL_SEED + i) for i in range(2)]
    ienv.close()


def pairs(episodes, k):
    s = [ep.states[:-k] for ep in episodes if len(ep.states) > k]
    t = [ep.states[k:] for ep in episodes if len(ep.states) > k]
    return (np.concatenate(s), np.concatenate(t)) if s else (np.zeros((0, demos.episodes[0].states.shape[1])),) * 2


table = {name: {"length": float(np.mean([ep.transitions for ep in eps])),
                "env_return": float(np.mean([ep.env_return for ep in eps]))} for name, eps in sets.items()}
for k in KS:
    train_eps = demos.episodes[:-1]
    s, t = pairs(train_eps, k)
    started = time.perf_counter()
    flow, hist = train_flow(s.astype(np.float32), t.astype(np.float32),
                            FlowConfig(epochs=EPOCHS, state_flow=False), seed=0)
    print(f"k={k}: {len(s)} pairs, fit {time.perf_counter() - started:.0f}s, train ll {hist['train_ll'][-1]:.2f}",
          file=sys.stderr, flush=True)
    flow.eval()

    def lp(episode):
        if len(episode.states) <= k:
            return np.zeros(0)
        a, b = pairs([episode], k)
        with torch.no_grad():
            return flow.log_prob(torch.from_numpy(a).float(), torch.from_numpy(b).float(), 0.0).double().numpy()

    scores = {name: [lp(ep) for ep in eps] for name, eps in sets.items()}
    held = np.concatenate([lp(ep) for ep in demos.episodes[-1:]])
    top = float(np.median(np.concatenate(scores["expert (fresh seeds)"])))
    floor = float(np.median(np.concatenate(scores["zero action"])))
    for name, per in scores.items():
        flat = np.concatenate(per) if any(len(p) for p in per) else np.zeros(1)
        shaped = [np.clip((p - floor) / (top - floor), 0, 1).sum() for p in per]
        table[name][f"k={k}"] = {"median": round(float(np.median(flat)), 2), "mean": round(float(np.mean(flat)), 2),
                                 "return": round(float(np.mean(shaped)), 1)}
    table["held-out demo"] = table.get("held-out demo", {})
    table["held-out demo"][f"k={k}"] = {"median": round(float(np.median(held)), 2)}
print(json.dumps(table, indent=1))
names = [f"k={k}" for k in KS]
print("\n| behaviour | length | env return | " + " | ".join(f"{n} median / shaped return" for n in names) + " |")
print("|---" * (3 + len(names)) + "|")
for name, row in table.items():
    if "length" not in row:
        continue
    print(f"| {name} | {row['length']:.0f} | {row['env_return']:.0f} | "
          + " | ".join(f"{row[n]['median']:.1f} / {row[n]['return']:.0f}" for n in names) + " |")
