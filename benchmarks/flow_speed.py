"""Flow training and reward-inference speed: ilflow_hub.flow against zuko's stock NSF, same run.

Both sides get the paper's sizes (3 coupling transforms, 8 bins, hidden [8, 8]) on
synthetic Hopper-sized data: 10 episodes x 1000 steps of an 11-dimensional stable linear
system (10k transitions). Ours is ``train_flow`` with the default config (sine, spectral
norm, increments, noise conditioning), once with the transition flow alone (the paper)
once with the optional state flow too, and once with the state flow alone (the
`contrast` form's flow of degenerate behaviour, format 3; format 2 fitted it with a
transition flow nothing read); zuko is ``zuko.flows.NSF(11, 12, passes=2,
transforms=3, bins=8, hidden_features=[8, 8])`` trained with AdamW and the same noise
augmentation in a plain loop, at batch 256 (zuko's usual) and at our batch size.
Epoch times are medians over the timed epochs; inference is ``log p(s'|s,h)`` under
``torch.inference_mode`` at batch 1, 256 and 4096 (median of repeats). One torch thread.

    python benchmarks/flow_speed.py [--epochs 8] [--repeats 5]

Writes benchmarks/results/flow_speed.json.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from pathlib import Path

import numpy as np
import torch
import zuko

from ilflow_hub.flow import FlowConfig, train_flow

RESULTS = Path(__file__).parent / "results" / "flow_speed.json"
DIM, EPISODES, STEPS = 11, 10, 1000
PAPER_EPOCHS = 1000


def synthetic_demos(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Transitions (10k, 11) of a noisy stable linear system, episode by episode."""
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.normal(size=(DIM, DIM)))
    a = 0.97 * q
    s, s_next = [], []
    for _ in range(EPISODES):
        x = rng.normal(size=DIM)
        for _ in range(STEPS):
            x_next = a @ x + 0.1 * rng.normal(size=DIM)
            s.append(x)
            s_next.append(x_next)
            x = x_next
    return np.asarray(s, np.float32), np.asarray(s_next, np.float32)


def ours_epoch_times(s, s_next, epochs: int, state_flow: bool, transition_flow: bool = True) -> list[float]:
    stamps = [time.perf_counter()]
    config = FlowConfig(epochs=epochs, state_flow=state_flow, transition_flow=transition_flow, validate_every=epochs)
    train_flow(s, s_next, config, seed=0, progress=lambda *_: stamps.append(time.perf_counter()))
    return list(np.diff(stamps)[1:])  # the first epoch includes setup


def zuko_flow() -> zuko.flows.NSF:
    return zuko.flows.NSF(DIM, DIM + 1, passes=2, transforms=3, bins=8, hidden_features=[8, 8])


def zuko_epoch_times(s, s_next, epochs: int, batch_size: int, h_max: float = 4.5) -> list[float]:
    """zuko trained the plain way: per-epoch noise, shuffled batches, flow(c).log_prob(x)."""
    torch.manual_seed(0)
    flow = zuko_flow()
    optimizer = torch.optim.AdamW(flow.parameters(), lr=5e-4, weight_decay=1e-4)
    mean, std = s.mean(0), s.std(0)
    z, z_next = torch.from_numpy((s - mean) / std), torch.from_numpy((s_next - mean) / std)
    n = len(z)
    times = []
    for _ in range(epochs + 1):
        start = time.perf_counter()
        h = torch.rand(n, 1) * h_max
        noisy, noisy_next = z + h * torch.randn_like(z), z_next + h * torch.randn_like(z)
        context = torch.cat((noisy, h), 1)
        target = (noisy_next - noisy) / (1 + 2 * h**2).sqrt()
        perm = torch.randperm(n)
        for i in range(0, n, batch_size):
            idx = perm[i : i + batch_size]
            loss = -flow(context[idx]).log_prob(target[idx]).mean()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
        times.append(time.perf_counter() - start)
    return times[1:]


def throughput(fn, batch: int, repeats: int) -> float:
    """Median transitions/s of ``fn()`` evaluating ``batch`` transitions."""
    calls = max(1, 2000 // batch)
    rates = []
    with torch.inference_mode():
        fn()
        for _ in range(repeats):
            start = time.perf_counter()
            for _ in range(calls):
                fn()
            rates.append(batch * calls / (time.perf_counter() - start))
    return statistics.median(rates)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--epochs", type=int, default=8, help="timed epochs per side")
    parser.add_argument("--repeats", type=int, default=5, help="inference repeats")
    args = parser.parse_args()
    torch.set_num_threads(1)
    s, s_next = synthetic_demos()
    batch = FlowConfig().batch_size

    train = {
        "ours_transition_flow": ours_epoch_times(s, s_next, args.epochs, state_flow=False),
        "ours_with_state_flow": ours_epoch_times(s, s_next, args.epochs, state_flow=True),
        "ours_state_flow_only": ours_epoch_times(s, s_next, args.epochs, state_flow=True, transition_flow=False),
        "zuko_nsf_batch_256": zuko_epoch_times(s, s_next, args.epochs, 256),
        f"zuko_nsf_batch_{batch}": zuko_epoch_times(s, s_next, args.epochs, batch),
    }
    medians = {name: statistics.median(t) for name, t in train.items()}

    model, _ = train_flow(s[:2000], s_next[:2000], FlowConfig(epochs=1), seed=0)
    flow = zuko_flow().eval()
    inference = {}
    for b in (1, 256, 4096):
        si, sni = torch.from_numpy(s[:b]), torch.from_numpy(s_next[:b])
        context = torch.cat((si, torch.full((b, 1), 0.5)), 1)
        inference[str(b)] = {
            "ours_transition": throughput(lambda si=si, sni=sni: model.log_prob(si, sni, 0.5), b, args.repeats),
            "ours_both_flows": throughput(lambda si=si, sni=sni: model.log_probs(si, sni, 0.5), b, args.repeats),
            "zuko_nsf": throughput(lambda c=context, x=sni: flow(c).log_prob(x), b, args.repeats),
        }

    ours = medians["ours_transition_flow"]
    result = {
        "machine": {"cpu": platform.processor() or platform.machine(), "torch": torch.__version__,
                    "zuko": zuko.__version__, "threads": torch.get_num_threads()},
        "data": {"transitions": len(s), "dim": DIM, "batch_size": batch},
        "epoch_seconds_median": medians,
        "epoch_seconds_all": train,
        "projected_seconds_for_1000_epochs": {name: m * PAPER_EPOCHS for name, m in medians.items()},
        "train_speedup_vs_zuko": {
            "batch_256": medians["zuko_nsf_batch_256"] / ours,
            f"batch_{batch}": medians[f"zuko_nsf_batch_{batch}"] / ours,
            "with_state_flow_vs_zuko_batch_256": medians["zuko_nsf_batch_256"] / medians["ours_with_state_flow"],
        },
        "state_flow_only_speedup_vs_with_state_flow": medians["ours_with_state_flow"] / medians["ours_state_flow_only"],
        "inference_transitions_per_second": inference,
        "inference_speedup_vs_zuko": {b: v["ours_transition"] / v["zuko_nsf"] for b, v in inference.items()},
    }
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(result, indent=2) + "\n")

    print(f"training, median epoch on {len(s)} transitions (d={DIM}), projected {PAPER_EPOCHS} epochs:")
    for name, m in medians.items():
        print(f"  {name:24s} {m * 1e3:8.1f} ms   {m * PAPER_EPOCHS / 60:6.2f} min")
    for name, r in result["train_speedup_vs_zuko"].items():
        print(f"  speedup {name}: {r:.1f}x")
    print(f"  contrast flow fit, state flow alone vs beside a transition flow: "
          f"{result['state_flow_only_speedup_vs_with_state_flow']:.2f}x faster")
    print("inference, transitions/s (ours transition flow | ours both flows | zuko NSF | ratio):")
    for b, v in inference.items():
        print(f"  batch {b:>4}: {v['ours_transition']:10.0f} | {v['ours_both_flows']:10.0f} | {v['zuko_nsf']:10.0f}"
              f" | {v['ours_transition'] / v['zuko_nsf']:.1f}x")
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
