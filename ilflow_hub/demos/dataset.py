"""State-only demo sets as LeRobot v3.0 datasets: the in-memory form, the writer, the reader.

One frame per state: an episode of T transitions is T+1 frames. Frame k carries
``observation.state`` = s_k, and for k < T the reward of the transition s_k → s_{k+1}
in ``next.reward``; the final frame (k = T) has no transition, so it carries
``next.reward`` = 0, and ``next.done`` is true on frames T−1 and T. Rewards, dones and
actions are kept for evaluation only: IL-flOw never trains on them.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import hashlib
import json
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ilflow_hub import __version__
from ilflow_hub.atomic import atomic_dir
from ilflow_hub.demos import spec
from ilflow_hub.envs.rollout import Episode  # the one episode type (re-exported here)
from ilflow_hub.errors import IlflowError
from ilflow_hub.jsonfile import read_json


@dataclass
class DemoSet:
    """A state-only demo set in memory, with where it came from."""

    env_id: str
    state_names: list[str]
    episodes: list[Episode]
    meta: dict = field(default_factory=dict)
    source: str | None = None
    revision: str | None = None
    commit: str | None = None

    @property
    def state_dim(self) -> int:
        return len(self.state_names)

    @property
    def num_frames(self) -> int:
        return sum(ep.states.shape[0] for ep in self.episodes)

    def describe(self, path: str | Path) -> dict:
        """What ``demos info`` reports: env, sizes, state layout, collection method, returns, pin."""
        return {
            "path": str(path),
            "env_id": self.env_id,
            "episodes": len(self.episodes),
            "frames": self.num_frames,
            "transitions": self.num_frames - len(self.episodes),
            "state_dim": self.state_dim,
            "state_names": self.state_names,
            "method": self.meta.get("collection", {}).get("method"),
            "return_stats": return_stats([ep.env_return for ep in self.episodes]),
            "repo_id": self.source if self.commit else None,
            "commit": self.commit,
        }

    def transitions(self, indices: list[int] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Stack ``(s, s')`` pairs over the chosen episodes (all by default); each ``(N, d)``."""
        eps = self.episodes if indices is None else [self.episodes[i] for i in indices]
        s = np.concatenate([ep.states[:-1] for ep in eps])
        s_next = np.concatenate([ep.states[1:] for ep in eps])
        return s, s_next

    def returns(self) -> np.ndarray:
        """Env return per episode, NaN where unknown; shape ``(episodes,)``."""
        return np.array([np.nan if ep.env_return is None else ep.env_return for ep in self.episodes])


def _check_episodes(episodes: list[Episode], state_dim: int) -> None:
    if not episodes:
        raise IlflowError("no episodes to write: a demo set needs at least one episode")
    action_dim = None
    for i, ep in enumerate(episodes):
        states = np.asarray(ep.states)
        if states.ndim != 2 or states.shape[1] != state_dim:
            raise IlflowError(f"episode {i}: states have shape {states.shape}, expected (T+1, {state_dim})")
        if states.shape[0] < 2:
            raise IlflowError(
                f"episode {i}: {states.shape[0]} frame(s); an episode needs at least 2 states (one transition)"
            )
        bad = ~np.isfinite(states)
        if bad.any():
            frame, dim = np.argwhere(bad)[0]
            raise IlflowError(f"episode {i}: state {frame} dimension {dim} is {states[frame, dim]} (not finite)")
        T = states.shape[0] - 1
        if ep.rewards is not None:
            r = np.asarray(ep.rewards)
            if r.shape != (T,):
                raise IlflowError(f"episode {i}: rewards have shape {r.shape}, expected ({T},) (one per transition)")
            if not np.isfinite(r).all():
                raise IlflowError(f"episode {i}: rewards contain NaN or inf")
        if ep.actions is not None:
            a = np.asarray(ep.actions)
            if a.ndim == 1:
                a = a[:, None]
            if a.shape[0] != T:
                raise IlflowError(f"episode {i}: {a.shape[0]} actions for {T} transitions (one per transition)")
            if action_dim is None:
                action_dim = a.shape[1]
            elif a.shape[1] != action_dim:
                raise IlflowError(f"episode {i}: actions have {a.shape[1]} dims, earlier episodes {action_dim}")
    with_actions = [ep.actions is not None for ep in episodes]
    if any(with_actions) and not all(with_actions):
        raise IlflowError("actions are given for some episodes but not all; give them for every episode or none")


def return_stats(returns: list[float | None]) -> dict | None:
    """Mean, std, min, max and count of the known returns (None: no episode has one)."""
    known = np.array([r for r in returns if r is not None], dtype=np.float64)
    if known.size == 0:
        return None
    return {
        "mean": float(known.mean()),
        "std": float(known.std()),
        "min": float(known.min()),
        "max": float(known.max()),
        "count": int(known.size),
    }


def build_meta(
    env,
    episodes: list[Episode],
    collection: dict,
) -> dict:
    """The ``meta/ilflow.json`` document for ``episodes`` collected from ``env`` (an EnvInfo)."""
    returns = [
        ep.env_return if ep.env_return is not None else (float(np.sum(ep.rewards)) if ep.rewards is not None else None)
        for ep in episodes
    ]
    return {
        "spec": spec.SPEC_NAME,
        "spec_version": spec.SPEC_VERSION,
        "env": {
            "id": env.id,
            "version": env.version,
            "max_episode_steps": env.max_episode_steps,
            "gymnasium_version": env.gymnasium_version,
        },
        "state_names": list(env.state_names),
        "collection": {
            "tool": f"ilflow-hub {__version__}",
            "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            **collection,
        },
        "episodes": [
            {
                "index": i,
                "transitions": ep.transitions,
                "env_return": None if r is None else float(r),
                "action_noise": None if ep.action_noise is None else float(ep.action_noise),
                "terminated": ep.terminated,
                "seed": ep.seed,
            }
            for i, (ep, r) in enumerate(zip(episodes, returns, strict=True))
        ],
        "return_stats": return_stats(returns),
    }


@contextlib.contextmanager
def _lerobot_without_row_embedding():
    """LeRobot's writer runs a per-row ``embed_images`` map over every episode, even with
    no image features: ~2.5 ms a frame, 10× the rest of the write (benchmarks/
    dataset_write.py). Our demo sets never hold images, so for the duration of our own
    writes that step is the identity it would compute anyway (the written parquet
    tables are equal; tests/test_demos.py checks LeRobot reads them back).
    """
    from unittest import mock

    with mock.patch("lerobot.datasets.dataset_writer.embed_images", lambda dataset: dataset):
        yield


def _write_lerobot(tmp: Path, name: str, env, env_id: str, features: dict, episodes: list[Episode],
                   has_actions: bool, action_dim: int) -> None:
    """Write the frames with LeRobot's writer into ``tmp`` (the writer lives only in this frame)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset.create(
        name,
        fps=env.fps,
        features=features,
        root=tmp,
        use_videos=False,
        video_backend="pyav",
    )
    with _lerobot_without_row_embedding():
        for i, ep in enumerate(episodes):
            n = ep.states.shape[0]
            reward = np.zeros((n, 1), np.float32)
            if ep.rewards is not None:
                reward[:-1, 0] = ep.rewards
            done = np.zeros((n, 1), bool)
            done[-2:] = True
            buffer = {
                "size": n,
                "task": [env_id] * n,
                "episode_index": i,
                "frame_index": np.arange(n),
                "timestamp": (np.arange(n) / env.fps).astype(np.float32),
                "observation.state": np.ascontiguousarray(ep.states, dtype=np.float32),
                "next.reward": reward,
                "next.done": done,
                "index": None,
                "task_index": None,
            }
            if has_actions:
                actions = np.zeros((n, action_dim), np.float32)
                actions[:-1] = np.asarray(ep.actions, np.float32).reshape(n - 1, action_dim)
                buffer["action"] = actions
            ds.save_episode(buffer)
        ds.finalize()


def write_demos(
    out: str | Path,
    env_id: str,
    episodes: list[Episode],
    collection: dict,
    *,
    env=None,
    repo_id: str | None = None,
    overwrite: bool = False,
) -> Path:
    """Write ``episodes`` as a spec-conforming LeRobot v3.0 dataset at ``out``, atomically.

    Args:
        out: destination directory; must not exist unless ``overwrite``.
        env_id: the gymnasium env id (also the LeRobot ``task`` of every frame).
        episodes: the episodes, states ``(T+1, d)`` each.
        collection: how they were made (``method`` is required; see the spec).
        env: an :class:`~ilflow_hub.demos.envinfo.EnvInfo`, built from ``env_id`` if None.
        repo_id: the LeRobot repo id recorded in the dataset (``local/<name>`` by default).
    """
    from ilflow_hub.demos.envinfo import env_info

    out = Path(out)
    env = env or env_info(env_id)
    _check_episodes(episodes, env.state_dim)
    meta = build_meta(env, episodes, collection)
    spec.check_meta(meta, where="metadata")
    has_actions = episodes[0].actions is not None
    action_dim = np.asarray(episodes[0].actions).reshape(episodes[0].transitions, -1).shape[1] if has_actions else 0

    features = {
        "observation.state": {"dtype": "float32", "shape": (env.state_dim,), "names": list(env.state_names)},
        "next.reward": {"dtype": "float32", "shape": (1,), "names": None},
        "next.done": {"dtype": "bool", "shape": (1,), "names": None},
    }
    if has_actions:
        features["action"] = {"dtype": "float32", "shape": (action_dim,), "names": None}

    with atomic_dir(out, overwrite=overwrite, what="dataset", create=False) as tmp:
        try:
            _write_lerobot(tmp, repo_id or f"local/{out.name}", env, env_id, features, episodes, has_actions,
                           action_dim)
        except BaseException as e:
            # LeRobot's writer flushes its buffered metadata from __del__: free it now, while the
            # temporary directory exists, or it recreates files there after the directory is removed
            traceback.clear_frames(e.__traceback__)
            raise
        (tmp / spec.META_FILE).write_text(json.dumps(meta, indent=2) + "\n")
        from ilflow_hub.demos.card import write_card

        write_card(tmp)
    return out


def states_sha256(episodes: list[Episode]) -> str:
    """The SHA-256 of the episodes' states (float32, in order, each episode's length first): what
    names a local dataset in a pushed reward (its path is not published), and equal for the same
    states wherever they are stored, a local copy or the Hub's."""
    digest = hashlib.sha256()
    for ep in episodes:
        states = np.ascontiguousarray(ep.states, dtype=np.float32)
        digest.update(np.int64(states.shape[0]).tobytes())
        digest.update(states.tobytes())
    return digest.hexdigest()


def read_local(root: str | Path, *, check: bool = True) -> DemoSet:
    """Read a demo set from a local LeRobot dataset directory (validated against the spec first)."""
    root = Path(root)
    if check:
        spec.check_dataset(root)
    meta = read_json(root / spec.META_FILE, spec.schema())
    info = read_json(root / spec.INFO_FILE, spec.INFO_SCHEMA)

    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from ilflow_hub.hub.client import local_read

    try:
        # A local read stays local: LeRobot downloads what it cannot find under `root` from
        # the Hub repo named by its first argument, into `root` (observed: it replaced our
        # meta files with a stranger's). Offline, such a fallback fails instead; and the
        # read needs no writable HF_HOME (local_read).
        columns = ["observation.state", "episode_index", "next.reward"]
        has_actions = "action" in info["features"]
        if has_actions:
            columns.append("action")
        with local_read():  # the table is read while the Arrow cache it points at exists
            ds = LeRobotDataset(f"local/{root.name}", root=root, video_backend="pyav")
            table = ds.hf_dataset.with_format("numpy", columns=columns)[:]
    except Exception as e:
        reason = " ".join(str(e).split())[:300]
        raise IlflowError(f"{root}: LeRobot could not load the dataset from its local files ({reason})") from e
    states = np.asarray(table["observation.state"], dtype=np.float32)
    ep_index = np.asarray(table["episode_index"])
    rewards = np.asarray(table["next.reward"], dtype=np.float32).reshape(-1)
    actions = np.asarray(table["action"], dtype=np.float32) if has_actions else None

    bounds = np.flatnonzero(np.diff(ep_index)) + 1
    starts = np.concatenate([[0], bounds])
    ends = np.concatenate([bounds, [len(ep_index)]])
    episodes = []
    for k, (a, b) in enumerate(zip(starts, ends, strict=True)):
        m = meta["episodes"][k]
        episodes.append(
            Episode(
                states=states[a:b],
                rewards=rewards[a : b - 1],
                actions=None if actions is None else actions[a : b - 1],
                terminated=m.get("terminated"),
                env_return=m.get("env_return"),
                action_noise=m.get("action_noise"),
                seed=m.get("seed"),
            )
        )
    return DemoSet(
        env_id=meta["env"]["id"],
        state_names=list(meta["state_names"]),
        episodes=episodes,
        meta=meta,
        source=str(root),
    )
