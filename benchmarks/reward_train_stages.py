"""`reward train`'s wall time against its own main flow fit, and the card numbers it writes.

The issue-18 target: the whole of ``reward train`` (all flows, shaping numbers, trap audit,
calibration figure) within 1.5x of the main flow's fit, on 10 Hopper-v5 demos with the
defaults, with the same card numbers (trap margins, calibration) as before. The peer is the
main flow's fit in the same run, so the ratio holds on a loaded machine; seconds do not.

    python benchmarks/reward_train_stages.py --dataset hopper-demos --out /tmp/hopper-reward [--label new]
    # (collect the demos first: ilflow demos collect --env Hopper-v5 --episodes 10 --out hopper-demos)

Appends a row to benchmarks/results/reward_train_stages.json (rows of earlier runs are kept).
"""

from __future__ import annotations

import argparse
import json
import subprocess
from pathlib import Path

import torch

RESULTS = Path(__file__).parent / "results" / "reward_train_stages.json"


def card_numbers(reward_dir: Path) -> dict:
    """The trap margins and the calibration numbers of a written reward."""
    config = json.loads((reward_dir / "ilflow_reward.json").read_text())
    figure = (config.get("calibration") or {}).get("figure") or {}
    calibration = {key: {"orders_expert_noisy_random": value.get("orders_expert_noisy_random"),
                         "spearman": value.get("noisy_spearman")}
                   for key, value in figure.items() if isinstance(value, dict)}
    return {"trap_margin": {name: form["trap_margin"] for name, form in config["audit"]["forms"].items()},
            "calibration": calibration,
            "contrast_medians": {"expert": config["calibration"]["expert"].get("contrast_h0"),
                                 "random": config["calibration"]["random"].get("contrast_h0")}}


def row_of(summary: dict, reward_dir: Path, label: str, commit: str) -> dict:
    stages = summary["stage_seconds"]
    # the stages the target was set over (loading the demos and writing the folder are timed since, apart)
    total = sum(v for k, v in stages.items() if k not in ("load demos", "write"))
    return {"label": label, "commit": commit, "stage_seconds": stages, "total_s": round(total, 1),
            "ratio_total_over_main_flow": round(total / stages["main flow"], 3), **card_numbers(reward_dir)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", required=True)
    parser.add_argument("--out", required=True, type=Path)
    parser.add_argument("--label", default="current")
    args = parser.parse_args()
    torch.set_num_threads(1)
    from ilflow_hub.reward.fit import train_reward

    from ilflow_hub.cli.progress import stage_progress

    with stage_progress() as progress:
        summary = train_reward(args.dataset, args.out, progress=progress)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                            cwd=Path(__file__).parent).stdout.strip()
    row = row_of(summary, args.out, args.label, commit)
    rows = json.loads(RESULTS.read_text())["runs"] if RESULTS.exists() else []
    RESULTS.write_text(json.dumps({"env": "Hopper-v5 (or the dataset's)", "runs": rows + [row]}, indent=2) + "\n")
    print(f"{args.label}: total {row['total_s']:.0f} s = {row['ratio_total_over_main_flow']:.2f} x the main flow's "
          f"fit ({row['stage_seconds']['main flow']:.0f} s)")


if __name__ == "__main__":
    main()
