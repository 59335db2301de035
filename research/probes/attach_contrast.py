"""Probe (issue 8): give an existing reward artifact the flow of degenerate behaviour (form `contrast`).

    python research/probes/attach_contrast.py REWARD_DIR OUT_DIR [EPOCHS]

Fits ``p_D(s')`` on the states of uniform-random, zero and small actions from the resets
(:func:`ilflow_hub.reward.degenerate.degenerate_states`, as ``reward train`` does), recomputes
the calibration numbers and the trap audit, and writes a new artifact, so the `contrast`
form can be tried on the same expert flows as earlier runs.
"""
import sys

import torch

from ilflow_hub.atomic import atomic_dir
from ilflow_hub.demos import load_demos
from ilflow_hub.flow import FlowConfig, train_flow
from ilflow_hub.reward.audit import audit_table
from ilflow_hub.reward.card import write_card
from ilflow_hub.reward.degenerate import degenerate_states
from research_forms import FlowRewardModel, RewardShaping, run_audit, shaping_numbers, usable_forms

torch.set_num_threads(1)
src, out = sys.argv[1], sys.argv[2]
epochs = int(sys.argv[3]) if len(sys.argv) > 3 else 1000
model = FlowRewardModel.from_pretrained(src)
ds = model.config["dataset"]
demos = load_demos(ds["source"])
s_deg, s_next_deg, info = degenerate_states(model.config["env_id"])
# the state flow alone, as `reward train` fits it since format 3 (before: beside an unread transition flow)
cfg = FlowConfig(**{**model.config["flow"], "state_flow": True, "transition_flow": False, "epochs": epochs,
                    "hidden": tuple(model.config["flow"]["hidden"])})
flow, hist = train_flow(s_deg, s_next_deg, cfg, seed=2)
print(f"contrast flow: {len(s_deg)} states, {hist['seconds']:.0f} s", flush=True)
model.contrast = flow.eval().requires_grad_(False)
model.config["contrast"] = {"flow": cfg.to_dict(), "data": info,
                            "training": {"epochs_run": hist["epochs_run"], "seconds": hist["seconds"],
                                         "final_train_ll": hist["train_ll"][-1]}}
val = demos.transitions(ds["val_episodes"])
model.config["calibration"].update(shaping_numbers(model, val[0], val[1], model.config["env_id"]))
model.config["shaping"] = {n: RewardShaping.for_model(model, form=n).to_dict() for n in usable_forms(model)}
model.config["audit"] = run_audit(model, expert_episodes=[demos.episodes[i] for i in ds["val_episodes"]])
with atomic_dir(out, what="reward model") as tmp:
    model.save_pretrained(tmp)
    write_card(tmp, model)
print(audit_table(model.config["audit"]))
print(model.config["calibration"]["expert"], model.config["calibration"]["random"])
