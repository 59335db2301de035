"""Does the contrast flow's step count decide whether a reward pays standing more than the expert?
Refit only p_D of a trained reward at each --epochs, re-derive the contrast form's medians (its
cap and scale), and score a policy RL found beside the bundled expert (standing_audit.py's episodes).

    .venv/bin/python research/probes/contrast_steps_standing.py REWARD_DIR DEMOS_DIR POLICY_DIR --epochs 1000
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from ilflow_hub.demos import load_demos
from ilflow_hub.demos.collect import resolve_expert
from ilflow_hub.envs.imitation import env_from_specs
from ilflow_hub.envs.registry import make_env
from ilflow_hub.envs.rollout import rollout
from ilflow_hub.envs.time_to_horizon import TimeToHorizon
from ilflow_hub.flow import FlowConfig, train_flow
from ilflow_hub.imitation.evaluate import learned_log_probs
from ilflow_hub.policy import load_policy
from ilflow_hub.reward import FlowRewardModel
from ilflow_hub.reward.degenerate import degenerate_states
from ilflow_hub.reward.fit import _contrast_median, shaping_numbers, validation_split
from ilflow_hub.reward.shaping import RewardShaping

parser = argparse.ArgumentParser()
parser.add_argument("reward")
parser.add_argument("demos")
parser.add_argument("policy")
parser.add_argument("--epochs", type=int, nargs="+", default=[1000])
args = parser.parse_args()
torch.set_num_threads(1)
model = FlowRewardModel.from_pretrained(args.reward)
demos = load_demos(args.demos)
train_idx, val_idx = validation_split(len(demos.episodes))
s_val, s_next_val = demos.transitions(val_idx)
env_id = model.config["env_id"]
policy = load_policy(args.policy)
agent_env, plain = env_from_specs(env_id, policy.config.get("wrappers") or []), make_env(env_id)
expert = resolve_expert("builtin", env_id, plain)
runs = {"policy": [rollout(agent_env, policy.act, 20_000 + i, state_of=lambda o: TimeToHorizon.split(o)[0])
                   for i in range(5)],
        "expert": [rollout(plain, lambda o: expert.act(o, None), 20_000 + i) for i in range(5)]}


def score() -> dict:
    shaping = RewardShaping.for_model(model, form="contrast")
    return {name: round(float(np.mean([shaping.episode_return(learned_log_probs(model, e, shaping), horizon=0)
                                       for e in episodes])), 1) for name, episodes in runs.items()}


print(json.dumps({"epochs": model.config["contrast"]["flow"]["epochs"], "as_fitted": True, **score()}), flush=True)
s_deg, s_next_deg, _ = degenerate_states(env_id)
base = model.config["contrast"]["flow"]
for epochs in args.epochs:
    config = FlowConfig(**{**base, "epochs": epochs})
    t = time.perf_counter()
    flow, _ = train_flow(s_deg, s_next_deg, config, seed=model.config["training"]["seed"] + 2)
    model.contrast = flow
    cal = model.config["calibration"]
    cal["expert"]["contrast_h0"] = _contrast_median(model, s_next_val)
    cal["random"]["contrast_h0"] = shaping_numbers(model, s_val, s_next_val, env_id)["random"]["contrast_h0"]
    print(json.dumps({"epochs": epochs, "fit_s": round(time.perf_counter() - t, 1), **score()}), flush=True)
