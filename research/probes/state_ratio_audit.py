"""Probe (issue 8): a state-density ratio against a reference of degenerate behaviour.

    r(s') = log p_E(s') − log p_ref(s')

p_E: the reward's state flow (h = 0). p_ref: a state flow fitted here on non-expert states:
uniform random, zero actions, 0.1 × random, and the states of the FIT runs' final policies
(standers/creepers RL found). Scored on fresh expert, noisy expert, and the TEST runs'
policies (held out from the reference: does the ratio generalize to adversaries it never saw?).
Shaped: clip(r, 0, cap) / cap with cap = the expert's median ratio; return = sum over an episode.

    FIT=run1,run2 TEST=run3,run4 EPOCHS=300 python research/probes/state_ratio_audit.py REWARD OUT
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
from ilflow_hub.flow import FlowConfig, train_flow
from ilflow_hub.imitation.evaluate import rollout
from research_forms import RunFiles, load_run
from ilflow_hub.reward import FlowRewardModel
from ilflow_hub.reward.audit import zero_policy

torch.set_num_threads(1)
EPOCHS = int(os.environ.get("EPOCHS", "300"))
FIT = [r for r in os.environ.get("FIT", "").split(",") if r]
TEST = [r for r in os.environ.get("TEST", "").split(",") if r]
model = FlowRewardModel.from_pretrained(sys.argv[1])
out = Path(sys.argv[2])
env_id = model.config["env_id"]
env = make_env(env_id)
nj = env.action_space.shape[0]
expert = resolve_expert("builtin", env_id, env)


def run_episodes(run, n=3, seed=EVAL_SEED):
    setup = load_run(RunFiles(Path(run)))
    policy, ienv = setup.load_policy(), setup.make_env()
    eps = [rollout(ienv, policy.act, seed + i) for i in range(n)]
    ienv.close()
    return eps


ref_eps = collect_episodes(env_id, 60, ResolvedPolicy(None, "random"), seed=60_000, env=env)
ref_eps += collect_episodes(env_id, 10, zero_policy(nj), seed=61_000, env=env)
ref_eps += collect_episodes(env_id, 20, ResolvedPolicy(lambda o, r: r.uniform(-0.1, 0.1, nj).astype(np.float32),
                                                       "0.1 random"), seed=62_000, env=env)
for run in FIT:
    ref_eps += run_episodes(run, 3, seed=EVAL_SEED + 100)  # other reset seeds than the scored ones
states = np.concatenate([ep.states[1:] for ep in ref_eps]).astype(np.float32)
print(f"reference: {len(states)} states from {len(ref_eps)} episodes", file=sys.stderr, flush=True)
# train_flow fits (s, s'); the state flow half models s' alone, which is what we use
ref, hist = train_flow(np.concatenate([ep.states[:-1] for ep in ref_eps]).astype(np.float32), states,
                       FlowConfig(epochs=EPOCHS, state_flow=True), seed=3)
ref.eval()
print(f"reference fit {hist['seconds']:.0f}s", file=sys.stderr, flush=True)

sets = {
    "expert (fresh seeds)": collect_episodes(env_id, 5, expert, seed=77_000, env=env),
    "noisy L=0.25": collect_episodes(env_id, 4, expert, seed=77_300, action_noise=0.25, env=env),
    "noisy L=0.5": collect_episodes(env_id, 4, expert, seed=77_400, action_noise=0.5, env=env),
    "noisy L=1.0": collect_episodes(env_id, 4, expert, seed=77_500, action_noise=1.0, env=env),
    "random": collect_episodes(env_id, 5, ResolvedPolicy(None, "random"), seed=77_100, env=env),
    "zero action": collect_episodes(env_id, 3, zero_policy(nj), seed=77_200, env=env),
}
for run in FIT:
    sets[Path(run).name + " (in reference)"] = run_episodes(run, 2)
for run in TEST:
    sets[Path(run).name + " (held out)"] = run_episodes(run, 2)


def ratio(ep):
    s2 = torch.from_numpy(ep.states[1:]).float()
    with torch.no_grad():
        e = model.state_log_prob(s2, torch.zeros(len(s2))).double().numpy()
        r = ref.state_log_prob(s2, torch.zeros(len(s2))).double().numpy()
    return e, e - r


scored = {name: [ratio(ep) for ep in eps] for name, eps in sets.items()}
cap = float(np.median(np.concatenate([r for _, r in scored["expert (fresh seeds)"]])))
table = {}
for name, rows in scored.items():
    e = np.concatenate([a for a, _ in rows]); r = np.concatenate([b for _, b in rows])
    table[name] = {"length": float(np.mean([ep.transitions for ep in sets[name]])),
                   "env_return": float(np.mean([ep.env_return for ep in sets[name]])),
                   "state_median": round(float(np.median(e)), 1), "ratio_median": round(float(np.median(r)), 1),
                   "shaped_return": round(float(np.mean([np.clip(b, 0, cap).sum() / cap for _, b in rows])), 1),
                   "positive_share": round(float(np.mean(r > 0)), 3)}
print(json.dumps({"cap": cap, "table": table}, indent=1))
print(f"\ncap (expert median ratio) = {cap:.1f}\n")
print("| behaviour | length | env return | log p_E(s') median | ratio median | share > 0 | shaped return |")
print("|---|---|---|---|---|---|---|")
for name, row in table.items():
    print(f"| {name} | {row['length']:.0f} | {row['env_return']:.0f} | {row['state_median']} | {row['ratio_median']} "
          f"| {row['positive_share']:.2f} | {row['shaped_return']:.0f} |")
out.mkdir(parents=True, exist_ok=True)
(out / "state_ratio_audit.json").write_text(json.dumps({"cap": cap, "fit": FIT, "test": TEST, "table": table}, indent=1))
