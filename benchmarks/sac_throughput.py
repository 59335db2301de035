"""SAC env-steps/s: ilflow_hub.sac against Stable-Baselines3's SAC, measured in the same run.

Equal settings on both sides: MLPs [256, 256] ReLU for actor and critics, batch 256, one
gradient step per env step, learned α (initial 0.1), τ = 0.005, γ = 0.99, one torch thread, the same env.
Each repeat builds a fresh agent, warms up with random actions, then times a window of
env steps with updates; repeats alternate between the two so machine noise hits both.
Also measures the machine's single-core matmul FLOP/s and the share of it that our update
reaches (matmul FLOPs of one update counted from the layer shapes), and the update time at
1 and 2 torch threads, beside the same update with autograd's gradients (``SAC.update_autograd``).

    python benchmarks/sac_throughput.py [--env Hopper-v5] [--steps 1000] [--repeats 3]

Writes benchmarks/results/sac_throughput.json.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from pathlib import Path

import gymnasium as gym
import torch

from ilflow_hub.sac import CPU, Trainer

WARMUP = 256
HIDDEN = (256, 256)
RESULTS = Path(__file__).parent / "results" / "sac_throughput.json"


def ours(env_id: str, steps: int, seed: int, autograd: bool = False) -> float:
    """Env steps/s of our trainer; ``autograd``: with the update's autograd oracle (the code path
    before the hand-written backward), the peer that isolates what the backward gained."""
    config = CPU.classic().replace(actor_hidden=HIDDEN, critic_hidden=HIDDEN, learning_starts=WARMUP,
                                   buffer_size=WARMUP + steps)
    trainer = Trainer(lambda: gym.make(env_id), config, seed=seed)
    if autograd:
        trainer.agent.update = trainer.agent.update_autograd
    trainer.train(WARMUP)
    t = time.perf_counter()
    trainer.train(WARMUP + steps)
    return steps / (time.perf_counter() - t)


def sb3(env_id: str, steps: int, seed: int) -> float:
    from stable_baselines3 import SAC

    model = SAC("MlpPolicy", gym.make(env_id), learning_starts=WARMUP, batch_size=256, train_freq=1, gradient_steps=1,
                buffer_size=WARMUP + steps, policy_kwargs={"net_arch": list(HIDDEN)}, ent_coef="auto_0.1", device="cpu", seed=seed, verbose=0)
    model.learn(WARMUP)
    t = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    return steps / (time.perf_counter() - t)


def matmul_peak(seconds: float = 2.0) -> float:
    """Best single-thread fp32 matmul FLOP/s over a few square sizes."""
    best = 0.0
    for n in (256, 512, 1024):
        a, b = torch.randn(n, n), torch.randn(n, n)
        a @ b
        reps, t = 0, time.perf_counter()
        while time.perf_counter() - t < seconds / 3:
            torch.mm(a, b)
            reps += 1
        best = max(best, 2 * n**3 * reps / (time.perf_counter() - t))
    return best


def update_flops(obs_dim: int, act_dim: int, batch: int) -> float:
    """Matmul FLOPs of one SAC update as ilflow_hub.sac computes it (forward + the backward it needs)."""
    def macs(sizes):
        return [i * o for i, o in zip(sizes[:-1], sizes[1:])]

    actor = macs([obs_dim, *HIDDEN, 2 * act_dim])
    critic = [2 * m for m in macs([obs_dim + act_dim, *HIDDEN, 1])]  # twin
    fwd_a, fwd_c = sum(actor), sum(critic)
    target = fwd_a + fwd_c
    critic_step = fwd_c + fwd_c + (fwd_c - critic[0])  # forward, weight grads, input grads past layer 1
    actor_step = fwd_a + fwd_c + fwd_c + fwd_a + (fwd_a - actor[0])  # critic: input grads only
    return 2.0 * batch * (target + critic_step + actor_step)


def update_time(env_id: str, threads: int, reps: int = 100, rounds: int = 5) -> dict[str, float]:
    """Median seconds of one update: ours (the networks' own backward) and its autograd oracle
    (``SAC.update_autograd``), alternated on the same batch so machine noise hits both."""
    torch.set_num_threads(threads)
    config = CPU.classic().replace(actor_hidden=HIDDEN, critic_hidden=HIDDEN, learning_starts=WARMUP,
                                   num_threads=threads)
    trainer = Trainer(lambda: gym.make(env_id), config, seed=0)
    trainer.train(WARMUP + 10)
    batch = trainer.buffer.sample(256, trainer.generator)
    times = {"update": [], "update_autograd": []}
    for _ in range(rounds):
        for name in times:
            step = getattr(trainer.agent, name)
            t = time.perf_counter()
            for _ in range(reps):
                step(batch)
            times[name].append((time.perf_counter() - t) / reps)
    torch.set_num_threads(1)
    return {k: statistics.median(v) for k, v in times.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="Hopper-v5")
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    torch.set_num_threads(1)

    rates = {"ilflow_hub": [], "stable_baselines3": [], "ilflow_hub_autograd_update": []}
    for r in range(args.repeats):
        rates["ilflow_hub"].append(ours(args.env, args.steps, seed=r))
        rates["stable_baselines3"].append(sb3(args.env, args.steps, seed=r))
        rates["ilflow_hub_autograd_update"].append(ours(args.env, args.steps, seed=r, autograd=True))
        print(f"repeat {r}: ours {rates['ilflow_hub'][-1]:.1f} steps/s, SB3 {rates['stable_baselines3'][-1]:.1f} "
              f"steps/s, ours with the autograd update {rates['ilflow_hub_autograd_update'][-1]:.1f} steps/s")
    median = {k: statistics.median(v) for k, v in rates.items()}
    ratio = median["ilflow_hub"] / median["stable_baselines3"]

    env = gym.make(args.env)
    obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
    peak = matmul_peak()
    times1 = update_time(args.env, 1)
    t1, t1_autograd = times1["update"], times1["update_autograd"]
    t2 = update_time(args.env, 2)["update"]
    flops = update_flops(obs_dim, act_dim, 256)
    share = flops / t1 / peak

    result = {
        "env": args.env,
        "settings": {"hidden": list(HIDDEN), "batch_size": 256, "updates_per_step": 1, "alpha": "auto",
                     "torch_threads": 1, "steps_timed": args.steps, "warmup": WARMUP, "repeats": args.repeats},
        "env_steps_per_s": {k: {"median": median[k], "all": v} for k, v in rates.items()},
        "ratio_ours_over_sb3": ratio,
        "ratio_autograd_update_over_sb3": median["ilflow_hub_autograd_update"] / median["stable_baselines3"],
        "update": {"matmul_flops": flops, "seconds_1_thread": t1, "seconds_2_threads": t2,
                   "seconds_1_thread_autograd": t1_autograd, "speedup_over_autograd": t1_autograd / t1,
                   "flops_per_s": flops / t1, "matmul_peak_flops_per_s_1_core": peak, "share_of_peak": share},
        "machine": {"cpu": platform.processor() or platform.machine(), "torch": torch.__version__,
                    "note": "2 vCPUs shared with other jobs; numbers are noisy, the ratio is measured in one run"},
    }
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(result, indent=2) + "\n")
    print(f"{args.env}: ours {median['ilflow_hub']:.1f} env-steps/s, SB3 {median['stable_baselines3']:.1f} env-steps/s, "
          f"ratio {ratio:.2f}x; with the autograd update {median['ilflow_hub_autograd_update']:.1f} env-steps/s, "
          f"{median['ilflow_hub_autograd_update'] / median['stable_baselines3']:.2f}x SB3")
    print(f"update: {flops / 1e6:.0f} MFLOP in {t1 * 1e3:.1f} ms (1 thread; {t2 * 1e3:.1f} ms with 2) = "
          f"{flops / t1 / 1e9:.1f} GFLOP/s, {share:.0%} of the measured single-core matmul peak {peak / 1e9:.1f} GFLOP/s")
    print(f"update with autograd's gradients (the test oracle): {t1_autograd * 1e3:.1f} ms, "
          f"{t1_autograd / t1:.2f}x ours")
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
