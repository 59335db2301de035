"""A baseline on Pendulum-v1 from the quickstart's demos and SAC; prints its curve as one JSON line.

Usage: baselines_pendulum.py METHOD SEED STEPS DEMOS OUT [FIRL_OVERRIDES_JSON]
(DEMOS: e.g. `ilflow demos collect --env Pendulum-v1 --episodes 10 --seed 0`'s output;
FIRL_OVERRIDES_JSON: FIRLConfig fields for firl-fkl, e.g. '{"iteration_episodes": 1}').
"""

import json
import sys
import time

from ilflow_hub.baselines import firl, train_baseline
from ilflow_hub.quickstart import QuickstartConfig

method, seed, steps, demos, out = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4], sys.argv[5]
overrides = json.loads(sys.argv[6]) if len(sys.argv) > 6 else {}
started = time.time()
summary = train_baseline(method, demos, "Pendulum-v1", steps, out, seed=seed, sac=QuickstartConfig().sac_config(),
                         learner=firl.FIRLConfig(**overrides) if overrides else None, device="cpu", tensorboard=False)
evals = [e for e in map(json.loads, open(f"{out}/metrics.jsonl")) if e.get("kind") == "eval"]
print(json.dumps({"out": out, "overrides": overrides, "wall_s": time.time() - started,
                  "final": summary["normalized_return"], "best": summary["best"],
                  "curve": [(e["step"], round(e["normalized_return"], 3)) for e in evals]}))
