"""The flow-reward wrappers' cost: Stable-Baselines3 SAC on the raw env, with FlowReward, and batched over envs.

Two parts, each a set of peers measured in the same run, repeats alternating between them so
machine noise hits all, medians reported:

1. **SB3 SAC env-steps/s** (one torch thread, SB3's default MlpPolicy [256, 256], batch 256,
   learned α, one gradient step per env step: ``gradient_steps`` = the number of envs):
   the raw env; ``FlowReward`` (one flow call per transition); the raw env ×N in a
   ``DummyVecEnv``; ×N ``FlowReward`` envs (N calls of one transition per step); and
   ``FlowRewardVecEnv`` around the raw ×N (one call of N transitions per step).
2. **The wrapper's own cost per env step** (random actions, no learning), where the thread
   setting shows: ``FlowReward`` under torch's default thread count leaving it alone
   (``num_threads=None``), scoping its call to one thread (``num_threads=1``, the default),
   and under a global ``torch.set_num_threads(1)``; and ×N in a ``gymnasium.vector``
   ``SyncVectorEnv`` raw, with ``FlowReward`` per env and with ``FlowRewardVector``.
3. **The flow call alone** (one thread), ms per call of the reward's default form: one
   transition under the model's own ``no_grad``, one under ``torch.inference_mode`` (what the
   wrappers use), and N transitions under inference mode.

    python benchmarks/wrapper_speed.py [--env Hopper-v5] [--reward benchmarks/rewards/Hopper-v5] \\
        [--envs 4] [--steps 300] [--repeats 3]

Writes benchmarks/results/wrapper_speed.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import torch

DEFAULT_THREADS = torch.get_num_threads()  # torch's own default here, before anything sets it
WARMUP = 256
RESULTS = Path(__file__).parent / "results" / "wrapper_speed.json"
REPO = Path(__file__).resolve().parents[1]


def sb3_rate(make_venv: Callable[[], object], n_envs: int, steps: int, seed: int) -> float:
    """Env steps/s of SB3's SAC on the VecEnv ``make_venv()`` builds, over ``steps`` env steps after the warm-up."""
    from stable_baselines3 import SAC

    venv = make_venv()
    model = SAC("MlpPolicy", venv, learning_starts=WARMUP, batch_size=256, train_freq=1, gradient_steps=n_envs,
                buffer_size=WARMUP + steps + n_envs, ent_coef="auto_0.1", device="cpu", seed=seed, verbose=0)
    model.learn(WARMUP)
    t = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    rate = steps / (time.perf_counter() - t)
    venv.close()
    return rate


def gym_rate(env, steps: int, seed: int) -> float:
    """Env steps/s of stepping ``env`` (one env or a ``gymnasium.vector`` env) with random actions."""
    n = getattr(env, "num_envs", 1)
    env.reset(seed=seed)
    env.action_space.seed(seed)
    for _ in range(10):  # warm the flow's first calls
        out = env.step(env.action_space.sample())
        if n == 1 and (out[2] or out[3]):
            env.reset()
    t = time.perf_counter()
    for _ in range(steps // n):
        out = env.step(env.action_space.sample())
        if n == 1 and (out[2] or out[3]):
            env.reset()
    rate = (steps // n) * n / (time.perf_counter() - t)
    env.close()
    return rate


def with_threads(threads: int, measure: Callable[[], float]) -> float:
    """``measure()`` with torch's global thread count at ``threads`` (restored after)."""
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        return measure()
    finally:
        torch.set_num_threads(before)


def call_ms(learned, batch: int, inference: bool, calls: int = 40, seed: int = 0) -> float:
    """Milliseconds per ``learned.log_prob`` call on ``batch`` random transitions of the reward's width."""
    g = torch.Generator().manual_seed(seed)
    d = int(learned.model.config["state_dim"])
    s, s_next = torch.randn(batch, d, generator=g), torch.randn(batch, d, generator=g)
    with torch.inference_mode(inference):
        learned.log_prob(s, s_next, 0.0)
        t = time.perf_counter()
        for _ in range(calls):
            learned.log_prob(s, s_next, 0.0)
    return 1e3 * (time.perf_counter() - t) / calls


def alternate(peers: dict[str, Callable[[int], float]], repeats: int) -> dict[str, dict]:
    """Each peer ``repeats`` times, alternating; ``{name: {median, all}}``."""
    rates: dict[str, list[float]] = {name: [] for name in peers}
    for r in range(repeats):
        for name, measure in peers.items():
            rates[name].append(measure(r))
        print(f"repeat {r}: " + ", ".join(f"{name} {rates[name][-1]:.1f}" for name in peers), flush=True)
    return {name: {"median": statistics.median(v), "all": v} for name, v in rates.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="Hopper-v5")
    parser.add_argument("--reward", default=str(REPO / "benchmarks" / "rewards" / "Hopper-v5"))
    parser.add_argument("--envs", type=int, default=4)
    parser.add_argument("--steps", type=int, default=300, help="env steps timed per SAC measurement")
    parser.add_argument("--reward-steps", type=int, default=800, help="env steps timed per wrapper-only measurement")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()

    from stable_baselines3.common.vec_env import DummyVecEnv

    from ilflow_hub.reward import FlowRewardModel
    from ilflow_hub.reward.wrapper import FlowReward, FlowRewardVecEnv, FlowRewardVector

    model = FlowRewardModel.from_pretrained(args.reward)
    n, env_id = args.envs, args.env
    raw = lambda: gym.make(env_id)  # noqa: E731
    wrapped = lambda: FlowReward(gym.make(env_id), model)  # noqa: E731
    form = FlowReward(gym.make(env_id), model).form

    torch.set_num_threads(1)
    sac = alternate({
        "raw": lambda r: sb3_rate(lambda: DummyVecEnv([raw]), 1, args.steps, r),
        "FlowReward": lambda r: sb3_rate(lambda: DummyVecEnv([wrapped]), 1, args.steps, r),
        f"raw x{n}": lambda r: sb3_rate(lambda: DummyVecEnv([raw] * n), n, args.steps, r),
        f"FlowReward x{n}": lambda r: sb3_rate(lambda: DummyVecEnv([wrapped] * n), n, args.steps, r),
        f"FlowRewardVecEnv x{n}": lambda r: sb3_rate(lambda: FlowRewardVecEnv(DummyVecEnv([raw] * n), model), n,
                                                     args.steps, r),
    }, args.repeats)

    steps = args.reward_steps
    alone = alternate({
        "raw, 1 thread": lambda r: with_threads(1, lambda: gym_rate(raw(), steps, r)),
        f"FlowReward leaving torch's default {DEFAULT_THREADS} threads": lambda r: with_threads(
            DEFAULT_THREADS, lambda: gym_rate(FlowReward(raw(), model, num_threads=None), steps, r)),
        f"FlowReward scoped to 1 thread under the default {DEFAULT_THREADS}": lambda r: with_threads(
            DEFAULT_THREADS, lambda: gym_rate(FlowReward(raw(), model, num_threads=1), steps, r)),
        "FlowReward under a global 1 thread": lambda r: with_threads(
            1, lambda: gym_rate(FlowReward(raw(), model, num_threads=None), steps, r)),
        f"raw x{n}, 1 thread": lambda r: with_threads(
            1, lambda: gym_rate(gym.vector.SyncVectorEnv([raw] * n), steps, r)),
        f"FlowReward x{n}": lambda r: with_threads(
            1, lambda: gym_rate(gym.vector.SyncVectorEnv([wrapped] * n), steps, r)),
        f"FlowRewardVector x{n}": lambda r: with_threads(
            1, lambda: gym_rate(FlowRewardVector(gym.vector.SyncVectorEnv([raw] * n), model), steps, r)),
    }, args.repeats)

    learned = FlowReward(gym.make(env_id), model).learned
    calls = alternate({
        "1 transition, no_grad": lambda r: with_threads(1, lambda: call_ms(learned, 1, False, seed=r)),
        "1 transition, inference_mode": lambda r: with_threads(1, lambda: call_ms(learned, 1, True, seed=r)),
        f"{n} transitions, inference_mode": lambda r: with_threads(1, lambda: call_ms(learned, n, True, seed=r)),
    }, args.repeats)

    med = {k: v["median"] for k, v in sac.items()}
    med_calls = {k: v["median"] for k, v in calls.items()}
    med_alone = {k: v["median"] for k, v in alone.items()}

    def cost_ms(name: str, peer: str) -> float:
        """The reward's added milliseconds per env step: 1/rate − 1/rate of the raw peer."""
        return 1e3 * (1 / med_alone[name] - 1 / med_alone[peer])

    keys = list(med_alone)
    ratios = {
        "sac_flow_reward_over_raw": med["FlowReward"] / med["raw"],
        f"sac_flow_reward_x{n}_over_raw_x{n}": med[f"FlowReward x{n}"] / med[f"raw x{n}"],
        f"sac_flow_reward_vec_env_x{n}_over_raw_x{n}": med[f"FlowRewardVecEnv x{n}"] / med[f"raw x{n}"],
        f"sac_flow_reward_vec_env_x{n}_over_flow_reward_x{n}": med[f"FlowRewardVecEnv x{n}"] / med[f"FlowReward x{n}"],
        "reward_scoped_1_thread_over_default_threads": med_alone[keys[2]] / med_alone[keys[1]],
        "reward_scoped_1_thread_over_global_1_thread": med_alone[keys[2]] / med_alone[keys[3]],
        f"reward_vector_x{n}_over_flow_reward_x{n}": med_alone[keys[6]] / med_alone[keys[5]],
        "flow_call_no_grad_over_inference_mode": med_calls["1 transition, no_grad"]
        / med_calls["1 transition, inference_mode"],
        f"flow_call_{n}_transitions_over_1": med_calls[f"{n} transitions, inference_mode"]
        / med_calls["1 transition, inference_mode"],
    }
    reward_ms = {
        f"FlowReward, default {DEFAULT_THREADS} threads left alone": cost_ms(keys[1], keys[0]),
        "FlowReward, scoped to 1 thread": cost_ms(keys[2], keys[0]),
        "FlowReward, global 1 thread": cost_ms(keys[3], keys[0]),
        f"FlowReward x{n} (per env step)": cost_ms(keys[5], keys[4]),
        f"FlowRewardVector x{n} (per env step)": cost_ms(keys[6], keys[4]),
    }
    result = {
        "env": env_id, "reward": os.path.relpath(args.reward, REPO), "form": form,
        "settings": {"sb3": {"policy": "MlpPolicy [256, 256]", "batch_size": 256, "learning_starts": WARMUP,
                             "ent_coef": "auto_0.1", "gradient_steps": "number of envs (1 update per env step)",
                             "torch_threads": 1},
                     "envs": n, "sac_steps_timed": args.steps, "reward_steps_timed": steps, "repeats": args.repeats,
                     "torch_default_threads": DEFAULT_THREADS, "cpus": os.cpu_count(),
                     "load_average_at_end": list(os.getloadavg())},
        "sac_env_steps_per_s": sac,
        "wrapper_alone_env_steps_per_s": alone,
        "reward_ms_per_env_step": reward_ms,
        "flow_call_ms": calls,
        "ratios": ratios,
        "machine": {"python": platform.python_version(), "torch": torch.__version__, "platform": platform.platform()},
        "date": time.strftime("%Y-%m-%d"),
    }
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(result, indent=2) + "\n")
    print(f"\nSB3 SAC on {env_id}, env steps/s (median of {args.repeats}):")
    for name, value in med.items():
        print(f"  {name:<28} {value:7.1f}")
    print(f"wrapper alone, env steps/s with random actions; reward ms per env step ({form} form):")
    for name, value in med_alone.items():
        print(f"  {name:<52} {value:8.1f}")
    for name, value in reward_ms.items():
        print(f"  {name:<52} {value:8.2f} ms")
    print("the flow call alone, ms per call:")
    for name, value in med_calls.items():
        print(f"  {name:<52} {value:8.2f} ms")
    print("ratios:")
    for name, value in ratios.items():
        print(f"  {name:<52} {value:6.2f}x")
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
