"""How many epochs does the contrast flow need? Refit only p_D of a trained reward with fewer
epochs and re-score the `contrast` form's calibration medians and trap margin (issue 18, item 4).

    python research/probes/contrast_epochs.py REWARD_DIR DEMOS_DIR --epochs 1000 500 250
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from ilflow_hub.demos import load_demos
from ilflow_hub.flow import FlowConfig, train_flow
from ilflow_hub.reward import FlowRewardModel
from ilflow_hub.reward.audit import audit_behaviours, trap_audit
from ilflow_hub.reward.fit import _contrast_median, _transitions, shaping_numbers, validation_split
from ilflow_hub.reward.degenerate import degenerate_states
from ilflow_hub.reward.shaping import RewardShaping

parser = argparse.ArgumentParser()
parser.add_argument("reward")
parser.add_argument("demos")
parser.add_argument("--epochs", type=int, nargs="+", default=[1000, 500, 250])
parser.add_argument("--out", default=None)
args = parser.parse_args()
torch.set_num_threads(1)
model = FlowRewardModel.from_pretrained(args.reward)
demos = load_demos(args.demos)
train_idx, val_idx = validation_split(len(demos.episodes))
s_val, s_next_val = demos.transitions(val_idx)
env_id = model.config["env_id"]
s_deg, s_next_deg, _ = degenerate_states(env_id)
sets = audit_behaviours(env_id, expert_episodes=[demos.episodes[i] for i in val_idx])
base = model.config["contrast"]["flow"]
rows = []
for epochs in args.epochs:
    config = FlowConfig.from_dict({**base, "epochs": epochs}) if hasattr(FlowConfig, "from_dict") else \
        FlowConfig(**{**base, "epochs": epochs})
    t = time.perf_counter()
    flow, _ = train_flow(s_deg, s_next_deg, config, seed=model.config["training"]["seed"] + 2)
    seconds = time.perf_counter() - t
    model.contrast = flow
    cal = model.config["calibration"]
    cal["expert"]["contrast_h0"] = _contrast_median(model, s_next_val)
    cal["random"]["contrast_h0"] = shaping_numbers(model, s_val, s_next_val, env_id)["random"]["contrast_h0"]
    audit = trap_audit(model, {"contrast": RewardShaping.for_model(model, form="contrast")}, sets)
    row = {"epochs": epochs, "fit_s": round(seconds, 1), "expert_contrast_h0": round(cal["expert"]["contrast_h0"], 3),
           "random_contrast_h0": round(cal["random"]["contrast_h0"], 3),
           "trap_margin": round(audit["forms"]["contrast"]["trap_margin"], 4),
           "worst_do_little": audit["forms"]["contrast"]["worst_do_little"]}
    rows.append(row)
    print(json.dumps(row), flush=True)
if args.out:
    with open(args.out, "w") as f:
        json.dump({"reward": args.reward, "demos": args.demos, "rows": rows}, f, indent=2)
