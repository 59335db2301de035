"""Demo-set writing speed: ilflow's episode-at-a-time writer vs LeRobot's per-frame writer.

Both produce the same LeRobot v3.0 dataset through LeRobot's own ``DatasetWriter``; ours
hands whole episodes to ``save_episode`` and skips the per-row image-embedding map that
image-free datasets do not need. Prints frames/s for each and the ratio (median of
repeats) and writes ``benchmarks/results/dataset_write.json``.

    .venv/bin/python benchmarks/dataset_write.py [--episodes 10] [--frames 1001] [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

ENV = "Hopper-v5"


def lerobot_per_frame(root: Path, episodes: list[np.ndarray], fps: int, names: list[str]) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    d = episodes[0].shape[1]
    features = {
        "observation.state": {"dtype": "float32", "shape": (d,), "names": names},
        "next.reward": {"dtype": "float32", "shape": (1,), "names": None},
        "next.done": {"dtype": "bool", "shape": (1,), "names": None},
    }
    ds = LeRobotDataset.create("local/bench", fps=fps, features=features, root=root, use_videos=False,
                               video_backend="pyav")
    for states in episodes:
        n = len(states)
        for k in range(n):
            ds.add_frame({
                "observation.state": states[k],
                "next.reward": np.zeros(1, np.float32),
                "next.done": np.array([k >= n - 2]),
                "task": ENV,
            })
        ds.save_episode()
    ds.finalize()


def ilflow_writer(root: Path, episodes: list[np.ndarray], env) -> None:
    from ilflow_hub.demos.dataset import Episode, write_demos

    write_demos(root, ENV, [Episode(states=s) for s in episodes], {"method": "other"}, env=env)


def main() -> None:
    import torch

    torch.set_num_threads(1)
    from ilflow_hub.demos.envinfo import env_info

    parser = argparse.ArgumentParser()
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--frames", type=int, default=1001)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()

    env = env_info(ENV)
    rng = np.random.default_rng(0)
    episodes = [rng.standard_normal((args.frames, env.state_dim)).astype(np.float32) for _ in range(args.episodes)]
    frames = args.episodes * args.frames
    times = {"lerobot_per_frame": [], "ilflow": []}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.repeats):
            for name in times:  # interleaved, so machine noise hits both alike
                root = Path(tmp) / f"{name}-{r}"
                t0 = time.perf_counter()
                if name == "ilflow":
                    ilflow_writer(root, episodes, env)
                else:
                    lerobot_per_frame(root, episodes, env.fps, env.state_names)
                times[name].append(time.perf_counter() - t0)
                shutil.rmtree(root)
    med = {k: statistics.median(v) for k, v in times.items()}
    result = {
        "env": ENV,
        "episodes": args.episodes,
        "frames": frames,
        "repeats": args.repeats,
        "seconds_median": med,
        "frames_per_s": {k: frames / v for k, v in med.items()},
        "ratio_ilflow_over_lerobot": med["lerobot_per_frame"] / med["ilflow"],
        "seconds_all": times,
    }
    for k, v in med.items():
        print(f"{k:>18}: {v:7.2f} s  {frames / v:9.0f} frames/s")
    print(f"ratio (ilflow / LeRobot per-frame throughput): {result['ratio_ilflow_over_lerobot']:.1f}x")
    out = Path(__file__).parent / "results" / "dataset_write.json"
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
