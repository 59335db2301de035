"""Probe: the learned return of a policy RL found (e.g. one that stands) beside the bundled
expert's, under each given reward's default form, on the same fixed-seed episodes.

    .venv/bin/python research/probes/standing_audit.py POLICY_DIR REWARD [REWARD ...]

POLICY_DIR: a policy folder of an IL-flOw run (acts in the run's env: time feature, no h-action).
The expert acts in the plain env; both are scored on raw states with the reward's shaping (full
horizon, 0 per step after a fall, as in training). A reward is safe against the policy when the
expert's learned return beats it.
"""

import sys

import numpy as np
import torch

from ilflow_hub.demos.collect import resolve_expert
from ilflow_hub.envs.imitation import env_from_specs
from ilflow_hub.envs.registry import make_env
from ilflow_hub.envs.rollout import rollout
from ilflow_hub.envs.time_to_horizon import TimeToHorizon
from ilflow_hub.imitation.evaluate import learned_log_probs
from ilflow_hub.policy import load_policy
from ilflow_hub.reward.model import load_reward
from ilflow_hub.reward.shaping import RewardShaping

torch.set_num_threads(1)
EPISODES, SEED = 5, 20_000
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
for name, episodes in runs.items():
    print(f"{name}: env return {np.mean([e.env_return for e in episodes]):.0f}, "
          f"length {np.mean([e.transitions for e in episodes]):.0f}")
for ref in sys.argv[2:]:
    model, _ = load_reward(ref)
    shaping = RewardShaping.for_model(model, None)
    cells = []
    for name, episodes in runs.items():
        learned = [shaping.episode_return(learned_log_probs(model, e, shaping), horizon=0) for e in episodes]
        cells.append(f"{name} {np.mean(learned):.0f}")
    print(f"{ref} (form {shaping.form}): learned return " + ", ".join(cells))
