"""Per trial of a bench directory: the trained actor's and the averaged actors' evaluations side
by side, with the learner's state at each evaluation (α, entropy, mean Q, critic loss).

    .venv/bin/python research/probes/steadiness_curves.py benchmarks/results/table1-cpu [ENV/METHOD]

For research/steadiness.md: does an averaged actor fall back less late in a run, and do the falls
of the trained actor line up with anything the learner logs?
"""

import json
import sys
from pathlib import Path

out = Path(sys.argv[1])
only = sys.argv[2] if len(sys.argv) > 2 else ""
for metrics in sorted(out.glob("trials/**/metrics.jsonl")):
    trial = str(metrics.parent.relative_to(out / "trials"))
    if only not in trial:
        continue
    events = [json.loads(line) for line in metrics.read_text().splitlines() if line.strip()]
    evals = [e for e in events if e.get("kind") == "eval"]
    if not evals or "normalized_return" not in evals[0]:
        continue
    train = [e for e in events if e.get("kind") == "train" and "alpha" in e]
    rates = [a["rate"] for a in evals[0].get("ema", [])]
    print(f"\n{trial}")
    print("step    trained (learned, falls)" + "".join(f" | EMA {r:g} (learned, falls)" for r in rates)
          + " | alpha  entropy  Q      qf_loss")
    for e in evals:
        near = min(train, key=lambda t: abs(t["step"] - e["step"])) if train else {}
        cells = [f"{e['normalized_return']:.2f} ({e['learned_return_mean']:.0f}, {e['terminated']})"]
        cells += [f"{a['normalized_return']:.2f} ({a['learned_return_mean']:.0f}, {a['terminated']})"
                  for a in e.get("ema", [])]
        print(f"{e['step']:>6}  " + " | ".join(f"{c:<22}" for c in cells)
              + f" | {near.get('alpha', float('nan')):.3f}  {near.get('entropy', float('nan')):6.2f}  "
                f"{near.get('qf1_value', float('nan')):6.1f}  {near.get('qf_loss', float('nan')):.3f}")
    last = evals[-3:]
    summary = [f"trained final {sum(e['normalized_return'] for e in last) / len(last):.2f}"]
    for i, r in enumerate(rates):
        summary.append(f"EMA {r:g} final {sum(e['ema'][i]['normalized_return'] for e in last) / len(last):.2f}")
    best = max(evals, key=lambda e: e["learned_return_mean"])
    summary.append(f"best (by learned return) {best['normalized_return']:.2f} at {best['step']}")
    print("  " + ", ".join(summary))
