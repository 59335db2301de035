"""Probe (issue 8): fit a reference flow on non-expert behaviour (random, zero, small random) of ENV.

    python research/probes/reference_flow.py ENV OUT EPOCHS

Saved as a reward artifact so that its log-probs can be subtracted from a reward's (density ratio).
"""
import sys, numpy as np, torch
torch.set_num_threads(1)
from ilflow_hub.demos.collect import collect_episodes, ResolvedPolicy
from ilflow_hub.envs.registry import make_env
from ilflow_hub.flow import FlowConfig, train_flow
from ilflow_hub.reward import FlowRewardModel
env_id, out, epochs = sys.argv[1], sys.argv[2], int(sys.argv[3])
env = make_env(env_id); nj = env.action_space.shape[0]
eps = collect_episodes(env_id, 100, ResolvedPolicy(None, "random"), seed=50000, env=env)
eps += collect_episodes(env_id, 10, ResolvedPolicy(lambda o, r: np.zeros(nj, np.float32), "zero"), seed=51000, env=env)
for L in (0.1, 0.3):
    eps += collect_episodes(env_id, 10, ResolvedPolicy(lambda o, r, L=L: r.uniform(-L, L, nj).astype(np.float32), "small"), seed=52000, env=env)
s = np.concatenate([e.states[:-1] for e in eps]); sn = np.concatenate([e.states[1:] for e in eps])
print("reference transitions", len(s), flush=True)
flow, hist = train_flow(s, sn, FlowConfig(epochs=epochs), seed=0)
FlowRewardModel(flow, env_id=env_id, state_names=[f"s{i}" for i in range(s.shape[1])]).save_pretrained(out)
print("done", hist["seconds"])
