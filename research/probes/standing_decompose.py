"""Probe: why a reward pays standing. For the states of a policy RL found (e.g. one that stands)
and the bundled expert's, on the same fixed-seed episodes, each reward's two terms of the
`contrast` form at h = 0 (log p(s') of the expert state flow, log p_D(s') of the degenerate
flow), their difference, the share of steps at the cap, and which state dimensions of the
policy's states lie furthest outside the demos (z-scores under the reward's normalization).

    .venv/bin/python research/probes/standing_decompose.py POLICY_DIR REWARD [REWARD ...]
"""

import sys

import numpy as np
import torch

from ilflow_hub.demos.collect import resolve_expert
from ilflow_hub.envs.imitation import env_from_specs
from ilflow_hub.envs.registry import make_env
from ilflow_hub.envs.rollout import rollout
from ilflow_hub.envs.time_to_horizon import TimeToHorizon
from ilflow_hub.policy import load_policy
from ilflow_hub.reward.model import load_reward
from ilflow_hub.reward.shaping import RewardShaping

torch.set_num_threads(1)
EPISODES, SEED = 3, 20_000
policy = load_policy(sys.argv[1])
env_id = policy.env_id
agent_env = env_from_specs(env_id, policy.config.get("wrappers") or [])
plain = make_env(env_id)
expert = resolve_expert("builtin", env_id, plain)
runs = {
    "policy": [rollout(agent_env, policy.act, SEED + i, state_of=lambda o: TimeToHorizon.split(o)[0])
               for i in range(EPISODES)],
    "expert": [rollout(plain, lambda o: expert.act(o, None), SEED + i) for i in range(EPISODES)],
}
states = {k: np.concatenate([e.states[1:] for e in v]) for k, v in runs.items()}
names = None
for ref in sys.argv[1 + 1:]:
    model, _ = load_reward(ref)
    names = model.config["state_names"]
    shaping = RewardShaping.for_model(model, None)
    print(f"\n{ref}: floor {shaping.floor:.1f} cap {shaping.cap:.1f}")
    mean = np.asarray(model.config["normalization"]["state_mean"])
    std = np.asarray(model.config["normalization"]["state_std"])
    for k, s in states.items():
        x = torch.from_numpy(s).float()
        h = torch.zeros(len(x))
        with torch.no_grad():
            lp = model.state_log_prob(x, h).double().numpy()
            lpd = model.contrast_log_prob(x, h).double().numpy()
        c = lp - lpd
        q = lambda a: " ".join(f"{v:7.1f}" for v in np.percentile(a, [10, 50, 90]))  # noqa: E731
        print(f"  {k:7s} log p [10/50/90] {q(lp)} | log p_D {q(lpd)} | contrast {q(c)} | "
              f"at cap {np.mean(c >= shaping.cap):.2f}")
    z = (states["policy"] - mean) / std
    zmed = np.median(z, axis=0)
    order = np.argsort(-np.abs(zmed))[:6]
    print("  policy's median z by dim: " + ", ".join(f"{names[i]} {zmed[i]:+.1f}" for i in order))
    ze = np.median((states["expert"] - mean) / std, axis=0)
    print("  expert's median z same dims: " + ", ".join(f"{names[i]} {ze[i]:+.1f}" for i in order))
