"""Probe: the `contrast` form with a smoothed denominator, log p(s') − log(p_D(s') + e^τ).

Under `contrast` (log p(s') − log p_D(s')) a state that neither the expert nor degenerate
behaviour visits is scored by the difference of two extrapolations; on Walker2d-v5 a policy
that stands off both supports scored above the cap (research/steadiness.md §3). Smoothing the
denominator by e^τ makes such states worth their expert density alone (ℓ ≈ log p − τ) while
states that doing little reaches are still scored against p_D. τ is a quantile of log p_D on
p_D's own data (the degenerate states `reward train` fits it on).

    .venv/bin/python research/probes/smoothed_contrast.py REWARD [POLICY_DIR ...]

Scores (full-horizon learned return, 0 per step after a fall, the form's floor and cap
recomputed for each τ: floor = uniform random's median ℓ, cap = the median ℓ of 5 fresh expert
episodes at seeds 30000+) the audit's behaviours (seed 60000+), 5 fresh expert episodes (seeds
20000+) and 3 episodes of each RL policy (seeds 20000+).
"""

import sys

import numpy as np
import torch

from ilflow_hub.demos.collect import collect_episodes, resolve_expert
from ilflow_hub.envs.imitation import env_from_specs
from ilflow_hub.envs.registry import make_env
from ilflow_hub.envs.rollout import rollout
from ilflow_hub.envs.time_to_horizon import TimeToHorizon
from ilflow_hub.policy import load_policy
from ilflow_hub.reward.audit import audit_behaviours, random_policy
from ilflow_hub.reward.degenerate import degenerate_states
from ilflow_hub.reward.model import load_reward

torch.set_num_threads(1)
QUANTILES = (0.001, 0.01, 0.05, 0.25)
model, _ = load_reward(sys.argv[1])
env_id = model.config["env_id"]
plain = make_env(env_id)
expert = resolve_expert("builtin", env_id, plain)
sets = audit_behaviours(env_id, expert=expert)
sets["expert (fresh)"] = collect_episodes(env_id, 5, expert, seed=20_000, env=plain)
calib = {"expert": collect_episodes(env_id, 5, expert, seed=30_000, env=plain),
         "random": collect_episodes(env_id, 20, random_policy(), seed=91_000, env=plain)}
for path in sys.argv[2:]:
    policy = load_policy(path)
    env = env_from_specs(env_id, policy.config.get("wrappers") or [])
    sets[f"RL {path.rstrip('/').split('/')[-2]}"] = [
        rollout(env, policy.act, 20_000 + i, state_of=lambda o: TimeToHorizon.split(o)[0]) for i in range(3)]


def terms(episodes):
    """Per episode (log p(s'), log p_D(s')) at h = 0."""
    out = []
    for ep in episodes:
        x = torch.from_numpy(np.ascontiguousarray(ep.states[1:], np.float32))
        h = torch.zeros(len(x))
        out.append((model.state_log_prob(x, h).double().numpy(), model.contrast_log_prob(x, h).double().numpy()))
    return out


_, deg_next, _ = degenerate_states(env_id)
lpd_deg = model.contrast_log_prob(torch.from_numpy(deg_next), torch.zeros(len(deg_next))).double().numpy()
taus = {"contrast (τ = −∞)": -np.inf, **{f"τ = q{q:g} of log p_D on D ({np.quantile(lpd_deg, q):.1f})":
                                          float(np.quantile(lpd_deg, q)) for q in QUANTILES}}
scored = {k: terms(v) for k, v in sets.items()}
cal = {k: terms(v) for k, v in calib.items()}
names = list(sets)
print(f"{sys.argv[1]}: log p_D on its own data, median {np.median(lpd_deg):.1f}")
print("| behaviour | length | " + " | ".join(taus) + " |")
print("|---|---|" + "---|" * len(taus))
table = {}
for tname, tau in taus.items():
    ell = lambda t: t[0] - np.logaddexp(t[1], tau)  # noqa: E731
    floor = np.median(np.concatenate([ell(t) for t in cal["random"]]))
    cap = np.median(np.concatenate([ell(t) for t in cal["expert"]]))
    table[tname] = {k: float(np.mean([np.sum((np.clip(ell(t), floor, cap) - floor) / (cap - floor)) for t in v]))
                    for k, v in scored.items()}
for k in names:
    print(f"| {k} | {np.mean([len(e.states) - 1 for e in sets[k]]):.0f} | "
          + " | ".join(f"{table[t][k]:.0f}" for t in taus) + " |")
