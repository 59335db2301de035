"""Does ilflow_hub.sac learn as well as Stable-Baselines3's SAC at equal steps and settings?

Both: [256, 256] ReLU, batch 256, one update per env step, learned α (initial 0.1), τ = 0.005,
γ = 0.99, Adam 3e-4, ``--warmup`` uniform-random steps, one torch thread. After
``--steps`` env steps each agent is scored by deterministic returns over 10 episodes from
the same fixed seeds; several seeds per library, run alternately.

    python benchmarks/sac_learning.py [--env Pendulum-v1] [--steps 6000] [--seeds 3]

Writes benchmarks/results/sac_learning.json.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

from ilflow_hub.sac import CPU, Trainer

HIDDEN = (256, 256)
EVAL_SEEDS = range(50_000, 50_010)
RESULTS = Path(__file__).parent / "results" / "sac_learning.json"


def evaluate(act, env_id: str) -> float:
    env = gym.make(env_id)
    returns = []
    for seed in EVAL_SEEDS:
        obs, _ = env.reset(seed=seed)
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(act(obs))
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    return float(np.mean(returns))


def ours(env_id: str, steps: int, warmup: int, seed: int) -> float:
    config = CPU.classic().replace(actor_hidden=HIDDEN, critic_hidden=HIDDEN, learning_starts=warmup, buffer_size=steps)
    trainer = Trainer(lambda: gym.make(env_id), config, seed=seed)
    trainer.train(steps)

    def act(obs):
        action = trainer.agent.act(torch.as_tensor(obs, dtype=torch.float32)[None], deterministic=True)
        return trainer.to_env_action(action.numpy())[0]

    return evaluate(act, env_id)


def sb3(env_id: str, steps: int, warmup: int, seed: int) -> float:
    from stable_baselines3 import SAC

    model = SAC("MlpPolicy", gym.make(env_id), learning_starts=warmup, batch_size=256, train_freq=1, gradient_steps=1,
                buffer_size=steps, policy_kwargs={"net_arch": list(HIDDEN)}, ent_coef="auto_0.1", device="cpu", seed=seed, verbose=0)
    model.learn(steps)
    return evaluate(lambda obs: model.predict(obs, deterministic=True)[0], env_id)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="Pendulum-v1")
    parser.add_argument("--steps", type=int, default=6000)
    parser.add_argument("--warmup", type=int, default=1000)
    parser.add_argument("--seeds", type=int, default=3)
    args = parser.parse_args()
    torch.set_num_threads(1)

    runs = {"ilflow_hub": [], "stable_baselines3": []}
    for seed in range(args.seeds):
        for name, fn in (("ilflow_hub", ours), ("stable_baselines3", sb3)):
            t = time.perf_counter()
            ret = fn(args.env, args.steps, args.warmup, seed)
            runs[name].append({"seed": seed, "return": ret, "wall_s": time.perf_counter() - t})
            print(f"{name} seed {seed}: return {ret:.1f} after {args.steps} steps ({runs[name][-1]['wall_s']:.0f} s)", flush=True)
    summary = {}
    for name, rs in runs.items():
        values = [r["return"] for r in rs]
        summary[name] = {"mean": statistics.mean(values), "std": statistics.pstdev(values), "returns": values}
    result = {"env": args.env, "steps": args.steps, "warmup": args.warmup, "eval_episodes": len(EVAL_SEEDS),
              "settings": {"hidden": list(HIDDEN), "batch_size": 256, "alpha": "auto", "tau": 0.005, "gamma": 0.99},
              "summary": summary, "runs": runs}
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(result, indent=2) + "\n")
    for name, s in summary.items():
        print(f"{name}: {s['mean']:.1f} ± {s['std']:.1f} over {args.seeds} seeds")
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
