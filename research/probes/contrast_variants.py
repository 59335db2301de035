"""Probe: variants of the `contrast` form against the policies RL found, on one reward's flows.

    .venv/bin/python research/probes/contrast_variants.py REWARD [NAME=POLICY_DIR ...]

Variants of ℓ from log p = log p(s') and log p_D = log p_D(s') at h = 0 (the reward's flows):
- `unsmoothed`: log p − log p_D (the form before the smoothing);
- `smoothed q1%`: log p − log(p_D + e^τ), τ the 1% quantile of log p_D on its own data (the product's);
- `masked qX%`: the unsmoothed ratio where log p ≥ T and the floor below it, T the X% quantile of
  log p over 5 fresh expert episodes (seeds 30000+): the expert's density vetoes states it does
  not support, the ratio grades the rest;
- `hinged M`: the unsmoothed ratio capped, plus (cap − floor)/M · min(log p − T1, 0), T1 the 1%
  quantile: a soft veto, one full step's worth per M nats below it.
Floor and cap per variant: uniform random's median ℓ (20 episodes, seeds 91000+) and the 5 fresh
expert episodes' median. Learned return (full horizon, 0 per step after a fall) of the audit's
behaviours (seeds 60000+), 5 fresh expert episodes (20000+), 3 episodes of each policy (20000+).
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
model, _ = load_reward(sys.argv[1])
env_id = model.config["env_id"]
plain = make_env(env_id)
expert = resolve_expert("builtin", env_id, plain)
sets = {k: v for k, v in audit_behaviours(env_id, expert=expert).items() if "L=1" not in k}
sets["expert (fresh)"] = collect_episodes(env_id, 5, expert, seed=20_000, env=plain)
calib = {"expert": collect_episodes(env_id, 5, expert, seed=30_000, env=plain),
         "random": collect_episodes(env_id, 20, random_policy(), seed=91_000, env=plain)}
for arg in sys.argv[2:]:
    name, path = arg.split("=", 1)
    policy = load_policy(path)
    env = env_from_specs(env_id, policy.config.get("wrappers") or [])
    sets[name] = [rollout(env, policy.act, 20_000 + i, state_of=lambda o: TimeToHorizon.split(o)[0]) for i in range(3)]


def terms(episodes):
    out = []
    for ep in episodes:
        x = torch.from_numpy(np.ascontiguousarray(ep.states[1:], np.float32))
        h = torch.zeros(len(x))
        out.append((model.state_log_prob(x, h).double().numpy(), model.contrast_log_prob(x, h).double().numpy()))
    return out


scored = {k: terms(v) for k, v in sets.items()}
cal = {k: terms(v) for k, v in calib.items()}
_, deg_next, _ = degenerate_states(env_id)
tau = float(np.quantile(model.contrast_log_prob(torch.from_numpy(deg_next), torch.zeros(len(deg_next))).numpy(), 0.01))
expert_log_p = np.concatenate([t[0] for t in cal["expert"]])
T = {q: float(np.quantile(expert_log_p, q)) for q in (0.01, 0.05)}
def ratio(lp, lpd):
    return lp - lpd


def masked(q):
    """The unsmoothed ratio, and the floor where the expert's density is below T (vetoed)."""
    return lambda lp, lpd, floor: np.where(lp >= T[q], lp - lpd, floor)


def hinged(m):
    """The unsmoothed ratio, capped first, minus (cap − floor)/M per nat of log p below T1 (so a
    ratio far above the cap cannot absorb the veto)."""
    return lambda lp, lpd, floor, cap: np.minimum(lp - lpd, cap) + (cap - floor) / m * np.minimum(lp - T[0.01], 0)


def pooled(ell, which):
    return np.concatenate([ell(*t) for t in cal[which]])


# Floor and cap are the calibration medians of each variant's own ℓ, except the vetoes (masked,
# hinged), which keep the unsmoothed ratio's: what they change is which states earn it.
ratio_floor, ratio_cap = np.median(pooled(ratio, "random")), np.median(pooled(ratio, "expert"))
smoothed = lambda lp, lpd: lp - np.logaddexp(lpd, tau)  # noqa: E731
variants = {"unsmoothed": (ratio, ratio_floor, ratio_cap),
            "smoothed q1%": (smoothed, np.median(pooled(smoothed, "random")), np.median(pooled(smoothed, "expert")))}
for q in (0.01, 0.05):
    variants[f"masked q{q:.0%}"] = (lambda lp, lpd, q=q: masked(q)(lp, lpd, ratio_floor), ratio_floor, ratio_cap)
for m in (10, 30):
    variants[f"hinged {m}"] = (lambda lp, lpd, m=m: hinged(m)(lp, lpd, ratio_floor, ratio_cap), ratio_floor, ratio_cap)
table = {vname: {k: float(np.mean([np.sum((np.clip(ell(*t), floor, cap) - floor) / (cap - floor)) for t in v]))
                 for k, v in scored.items()} for vname, (ell, floor, cap) in variants.items()}
print(f"{sys.argv[1]}: τ {tau:.1f}, expert log p quantiles 1% {T[0.01]:.1f}, 5% {T[0.05]:.1f}")
print("| behaviour | length | " + " | ".join(variants) + " |")
print("|---|---|" + "---|" * len(variants))
for k in sets:
    print(f"| {k} | {np.mean([len(e.states) - 1 for e in sets[k]]):.0f} | "
          + " | ".join(f"{table[v][k]:.0f}" for v in variants) + " |")
