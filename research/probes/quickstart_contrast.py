"""The quickstart's chain with the default form (contrast) on Pendulum-v1: normalized return per evaluation.

    python research/probes/quickstart_contrast.py SEED STEPS OUT

Collects the quickstart's 10 bundled-expert demos, fits its reward (300 epochs, the flows the
default form reads) and trains its SAC ([64, 64]) for STEPS env steps with the default form;
prints the stage times and the best evaluation as JSON (every evaluation is in OUT/policy/metrics.jsonl).
research/quickstart.md has the results.
"""
import json, sys, time
from pathlib import Path
import torch
torch.set_num_threads(1)
from ilflow_hub.quickstart import QuickstartConfig
from ilflow_hub.demos.collect import collect
from ilflow_hub.reward.fit import train_reward
from ilflow_hub.imitation import train_policy

seed = int(sys.argv[1]); steps = int(sys.argv[2]); out = Path(sys.argv[3])
cfg = QuickstartConfig(seed=seed)
t = {}
t0 = time.perf_counter(); collect(cfg.env_id, cfg.demos, out / "demos", seed=seed); t["demos"] = time.perf_counter() - t0
t0 = time.perf_counter(); train_reward(str(out / "demos"), out / "reward", epochs=cfg.reward_epochs, state_flow=True, seed=seed); t["reward"] = time.perf_counter() - t0
t0 = time.perf_counter()
s = train_policy(str(out / "reward"), cfg.env_id, steps, out / "policy", seed=seed, config=cfg.sac_config())
t["policy"] = time.perf_counter() - t0
print(json.dumps({"seed": seed, "steps": steps, "times": t, "summary": {k: v for k, v in s.items() if k in ("best", "final", "normalized", "form", "evaluations", "last")}}, default=str))
