"""Probe: where does a trained policy sit relative to the expert's states, per dimension?

Rolls out a run's policy (2 evaluation episodes), and prints per state dimension the
agent's mean and the expert's mean/std (z-score of the agent's mean), plus the reward's
state and conditional log-probs of the agent's states/transitions against the expert's.

    python research/probes/agent_states.py RUN_DIR DEMOS_DIR
"""

import json
import sys
from pathlib import Path

import numpy as np
import torch

from ilflow_hub.demos import load_demos
from ilflow_hub.envs.rollout import EVAL_SEED
from ilflow_hub.imitation.evaluate import rollout
from research_forms import RunFiles, load_run

torch.set_num_threads(1)
setup = load_run(RunFiles(Path(sys.argv[1])))
policy = setup.load_policy()
demos = load_demos(sys.argv[2])
E = np.concatenate([ep.states for ep in demos.episodes]).astype(np.float32)
env = setup.make_env()
eps = [rollout(env, policy.act, EVAL_SEED + i) for i in range(2)]
A = np.concatenate([ep.states[50:] for ep in eps])  # past the start-up
m, sd = E.mean(0), E.std(0)
rows = {n: {"agent": round(float(a), 3), "expert": round(float(e), 3), "expert_std": round(float(s), 3),
            "z": round(float((a - e) / s), 2)} for n, a, e, s in zip(demos.state_names, A.mean(0), m, sd)}
model = setup.model
h = lambda n: torch.zeros(n)
with torch.no_grad():
    def cond(S):
        return float(np.median(model.log_prob(torch.from_numpy(S[:-1]), torch.from_numpy(S[1:]), h(len(S) - 1))))
    summary = {
        "lengths": [ep.transitions for ep in eps], "returns": [round(ep.env_return, 1) for ep in eps],
        "state_logp_median": {"agent": float(np.median(model.state_log_prob(torch.from_numpy(A), h(len(A))))),
                              "expert": float(np.median(model.state_log_prob(torch.from_numpy(E), h(len(E)))))}
        if model.has_state_flow else None,
        "conditional_median": {"agent": cond(eps[0].states[50:]), "expert": cond(demos.episodes[0].states)},
    }
    if model.has_reference:
        def ratio(S):
            s, s2 = torch.from_numpy(S[:-1]), torch.from_numpy(S[1:])
            return float(np.median(model.reward(s, s2, h(len(s)), reference_weight=1.0)))
        summary["ratio_median"] = {"agent": ratio(eps[0].states[50:]), "expert": ratio(demos.episodes[0].states)}
print(json.dumps({"per_dim": rows, **summary}, indent=1))
