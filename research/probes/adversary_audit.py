"""Probe: score candidate reward forms on what RL actually found (a stronger trap audit).

Behaviours: fresh expert episodes (reset seeds the demos did not use), uniform random,
zero actions, and the final policy of each given run (2 evaluation episodes each: the
standing and lunging gaits the optimizer found). Per candidate: the mean shaped per-step
reward and the full-horizon learned return (0 per step after a fall, as in training).
A reward is safe against these adversaries when the expert's return beats every one.

Candidates (all at h = 0, floor 0 after the shift):
  ratio         clip(log p(s'|s) − log p_ref(s'|s), 0, cap) / cap           (form `ratio`)
  ratio+hinge T ratio + w · min(log p(s') − T, 0), T = the expert's state median − M nats
  state         the `state` form (zero level random at h_max)

    MARGINS=5,10 python research/probes/adversary_audit.py REWARD DEMOS RUN [RUN ...]
"""

import json
import os
import sys
from pathlib import Path

import numpy as np
import torch

from ilflow_hub.demos.collect import ResolvedPolicy, collect_episodes, resolve_expert
from ilflow_hub.envs.registry import make_env
from ilflow_hub.envs.rollout import EVAL_SEED
from ilflow_hub.imitation.evaluate import rollout
from ilflow_hub.reward.audit import zero_policy
from research_forms import FlowRewardModel, RewardShaping, RunFiles, load_run

torch.set_num_threads(1)
MARGINS = tuple(float(m) for m in os.environ.get("MARGINS", "5,10").split(","))
model = FlowRewardModel.from_pretrained(sys.argv[1])
env_id = model.config["env_id"]
env = make_env(env_id)
sets = {
    "expert (fresh seeds)": collect_episodes(env_id, 5, resolve_expert("builtin", env_id, env), seed=77_000, env=env),
    "random": collect_episodes(env_id, 5, ResolvedPolicy(None, "random"), seed=77_100, env=env),
    "zero action": collect_episodes(env_id, 3, zero_policy(env.action_space.shape[0]), seed=77_200, env=env),
}
for run in sys.argv[3:]:
    setup = load_run(RunFiles(Path(run)))
    policy = setup.load_policy()
    ienv = setup.make_env()
    sets[Path(run).name] = [rollout(ienv, policy.act, EVAL_SEED + i) for i in range(2)]
    ienv.close()

cal = model.config["calibration"]["expert"]
cap = float(cal["ratio_h0"])
state_shaping = RewardShaping.for_model(model, form="state")


def parts(ep):
    s, s2 = torch.from_numpy(ep.states[:-1]), torch.from_numpy(ep.states[1:])
    h0 = torch.zeros(len(s))
    with torch.no_grad():
        ratio = model.reward(s, s2, h0, reference_weight=1.0).double().numpy()
        state0 = model.state_log_prob(s2, h0).double().numpy()
        state1 = model.state_log_prob(s2, h0 + 1.0).double().numpy()
    return ratio, state0, state1


def candidates(ratio, state0, state1):
    out = {"ratio": np.clip(ratio, 0, cap) / cap,
           "state": np.asarray(state_shaping(state0))}
    for m in MARGINS:
        t = float(cal["state_h0"]) - m
        out[f"ratio+hinge M={m:g}"] = np.clip(ratio + np.minimum(state0 - t, 0), 0, cap) / cap
    return out


table = {}
for name, eps in sets.items():
    rows = [candidates(*parts(ep)) for ep in eps]
    table[name] = {"length": float(np.mean([ep.transitions for ep in eps])),
                   "env_return": float(np.mean([ep.env_return for ep in eps]))}
    for c in rows[0]:
        table[name][c] = {"per_step": round(float(np.mean(np.concatenate([r[c] for r in rows]))), 3),
                          "return": round(float(np.mean([r[c].sum() for r in rows])), 1)}
print(json.dumps(table, indent=1))
names = [c for c in table[next(iter(table))] if c not in ("length", "env_return")]
print("\n| behaviour | length | env return | " + " | ".join(names) + " |")
print("|---" * (3 + len(names)) + "|")
for name, row in table.items():
    print(f"| {name} | {row['length']:.0f} | {row['env_return']:.0f} | "
          + " | ".join(f"{row[c]['return']:.0f} ({row[c]['per_step']:.2f})" for c in names) + " |")
