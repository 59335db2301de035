"""Probe (issue 8): give an existing reward artifact the reference flow and recalibrate it.

    python research/probes/attach_reference.py REWARD_DIR OUT_DIR [EPOCHS]

Fits ``p_ref(s'|s)`` on uniform-random actions from the reward's training demo states and
from resets (``research_forms.reference_transitions``), recomputes the calibration numbers
(expert ratio, zero-action level) and the trap audit, and writes a new artifact, so a
density-ratio form can be tried without refitting the expert flows.
"""
import sys

import torch

from ilflow_hub.atomic import atomic_dir
from ilflow_hub.demos import load_demos
from ilflow_hub.flow import FlowConfig, train_flow
from ilflow_hub.reward.card import write_card
from research_forms import (FlowRewardModel, RewardShaping, reference_transitions, run_audit, shaping_numbers,
                            usable_forms)

torch.set_num_threads(1)
src, out = sys.argv[1], sys.argv[2]
epochs = int(sys.argv[3]) if len(sys.argv) > 3 else 1000
model = FlowRewardModel.from_pretrained(src)
ds = model.config["dataset"]
demos = load_demos(ds["source"])
s, s_next = demos.transitions(ds["train_episodes"])
s_ref, s_next_ref, info = reference_transitions(model.config["env_id"], s)
cfg = FlowConfig.from_dict(model.config["flow"]).__class__(**{**model.config["flow"], "state_flow": False,
                                                                "epochs": epochs, "hidden": tuple(model.config["flow"]["hidden"])})
ref, hist = train_flow(s_ref, s_next_ref, cfg, seed=1)
print(f"reference flow: {len(s_ref)} transitions, {hist['seconds']:.0f} s", flush=True)
model.reference = ref.eval().requires_grad_(False)
model.config["reference"] = {"flow": cfg.to_dict(), "data": {**info, "transitions": int(len(s_ref))},
                             "training": {"epochs_run": hist["epochs_run"], "seconds": hist["seconds"]}}
val = demos.transitions(ds["val_episodes"])
model.config["calibration"].update(shaping_numbers(model, val[0], val[1], model.config["env_id"]))
model.config["shaping"] = {n: RewardShaping.for_model(model, form=n).to_dict() for n in usable_forms(model)}
model.config["audit"] = run_audit(model, expert_episodes=[demos.episodes[i] for i in ds["val_episodes"]])
with atomic_dir(out, what="reward model") as tmp:
    model.save_pretrained(tmp)
    write_card(tmp, model)
from ilflow_hub.reward.audit import audit_table  # noqa: E402
print(audit_table(model.config["audit"]))
