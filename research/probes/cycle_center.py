"""Probe: does the state density of a periodic gait peak off the gait (at its centre)?

A smooth density fit to the states of a limit cycle (hopping, running) can put its mode
near the cycle's centre: the average pose with the average velocity, a state no expert
visits but a policy can hold by standing still. This probe scores, under a reward's
flows, held-out-like expert states against (a) the mean expert state, (b) the mean pose
with zero velocities (standing), and the transitions s -> s for both (holding still).

    python research/probes/cycle_center.py REWARD_DIR DEMOS_DIR
"""

import json
import sys

import numpy as np
import torch

from ilflow_hub.demos import load_demos
from ilflow_hub.reward import FlowRewardModel

torch.set_num_threads(1)
model = FlowRewardModel.from_pretrained(sys.argv[1])
demos = load_demos(sys.argv[2])
S = np.concatenate([ep.states for ep in demos.episodes]).astype(np.float32)
names = demos.state_names
vel = np.array(["vel" in n or "ang" in n and "vel" in n for n in names])
mean = S.mean(0)
stand = mean.copy()
stand[vel] = 0.0
probes = {"expert states (all)": S, "mean state": mean[None], "mean pose, zero velocity": stand[None]}
h0 = lambda n: torch.zeros(n)
out = {}
with torch.no_grad():
    for name, x in probes.items():
        t = torch.from_numpy(x)
        row = {}
        if model.has_state_flow:
            lp = model.state_log_prob(t, h0(len(t))).numpy()
            row["state_logp_median"] = float(np.median(lp))
        lp = model.log_prob(t, t, h0(len(t))).numpy()  # holding still: s' = s
        row["conditional_hold_median"] = float(np.median(lp))
        out[name] = row
    s, s2 = torch.from_numpy(S[:-1]), torch.from_numpy(S[1:])
    ok = np.ones(len(S) - 1, bool)
    out["expert transitions"] = {"conditional_median": float(np.median(model.log_prob(s, s2, h0(len(s))).numpy()[ok]))}
print("velocity dims:", [n for n, v in zip(names, vel) if v])
print(json.dumps(out, indent=2))
