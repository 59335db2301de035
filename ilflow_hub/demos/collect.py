"""Roll out an expert (or a random policy) and keep the states: ``ilflow demos collect``."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ilflow_hub.demos.dataset import Episode, write_demos
from ilflow_hub.envs.rollout import rollout
from ilflow_hub.errors import IlflowError


@dataclass
class ResolvedPolicy:
    """What acts in the env, and how to name it in the dataset's metadata."""

    act: Callable[[np.ndarray, np.random.Generator], np.ndarray] | None  # None: uniform random
    name: str
    commit: str | None = None
    # the same actions for a batch of observations (N, d) -> (N, a), where the policy does
    # not draw from the generator (a deterministic expert, zero actions); None: ``act`` per row
    act_batch: Callable[[np.ndarray], np.ndarray] | None = None


def resolve_expert(expert: str, env_id: str, env, *, deterministic: bool = True) -> ResolvedPolicy:
    """``builtin``, a local policy artifact directory, a Hub id ``user/name[@rev]``, or a
    Stable-Baselines3 ``.zip`` (:func:`~ilflow_hub.experts.sb3.load_sb3_policy`)."""
    from ilflow_hub.experts import builtin_expert
    from ilflow_hub.experts.sb3 import is_sb3_zip, load_sb3_policy
    from ilflow_hub.policy import load_policy

    commit = None
    if is_sb3_zip(expert):
        policy = load_sb3_policy(expert, env)
        if not deterministic and policy.deterministic_only:
            raise IlflowError(f"{expert}: a {policy.family.name} policy is deterministic; drop --stochastic")
        name = policy.name
    else:
        if expert == "builtin":
            path, name = builtin_expert(env_id), f"builtin:{env_id}"
        else:
            from ilflow_hub.hub import resolve
            from ilflow_hub.hub.ref import local_name

            # a local expert by its folder's name: a pushed dataset names no path
            pulled = resolve(expert, kind="model")
            path, name, commit = pulled.path, pulled.label if pulled.repo_id else local_name(expert), pulled.commit
        policy = load_policy(path, env=env)
        if policy.env_id != env_id:
            raise IlflowError(f"expert {name} was trained on {policy.env_id}, not {env_id}")
    return ResolvedPolicy(act=lambda obs, rng: policy.act(obs, deterministic=deterministic, rng=rng), name=name,
                          commit=commit, act_batch=(lambda obs: policy.act(obs, deterministic=True)) if deterministic
                          else None)


def _with_noise(action: np.ndarray, level: float, rng: np.random.Generator, low: np.ndarray,
                high: np.ndarray) -> np.ndarray:
    """``action`` plus Gaussian noise of std ``level`` half-ranges of the bounds, clipped to them."""
    half = (high - low) / 2
    return np.clip(action + level * half * rng.standard_normal(action.shape).astype(np.float32), low, high)


def collect_episodes(
    env_id: str,
    episodes: int,
    policy: ResolvedPolicy,
    *,
    seed: int = 0,
    action_noise: float | None = None,
    noise_range: tuple[float, float] | None = None,
    progress: Callable[[int, float], None] | None = None,
    env=None,
) -> list[Episode]:
    """Run ``episodes`` rollouts from reset seeds ``seed, seed+1, …`` and record their states.

    Action noise is Gaussian with std ``L`` in normalized action units (a fraction of the
    half-range of the action bounds: on MuJoCo's [-1, 1] actions exactly the paper's
    L), added to the policy's action and clipped to the bounds. ``noise_range`` draws
    one ``L ~ U(lo, hi)`` per episode (the paper's noisy-expert set uses 0–1.5).
    """
    from ilflow_hub.envs.registry import make_env

    if episodes < 1:
        raise IlflowError(f"--episodes must be at least 1, got {episodes}")
    from ilflow_hub.checks import finite

    finite("--action-noise", action_noise, 0.0)
    if noise_range is not None:
        finite("--noise-range LO", noise_range[0], 0.0)
        finite("--noise-range HI", noise_range[1], 0.0)
    if noise_range is not None and not (0 <= noise_range[0] <= noise_range[1]):
        raise IlflowError(f"--noise-range must be LO,HI with 0 <= LO <= HI, got {noise_range}")
    own_env = env is None
    env = env or make_env(env_id)
    from gymnasium.spaces import Box

    if not isinstance(env.action_space, Box):
        if own_env:
            env.close()
        raise IlflowError(f"--env {env_id}: its actions are {type(env.action_space).__name__}, not continuous "
                          "(Box): ilflow imitates with continuous-action learners")
    low, high = env.action_space.low.astype(np.float32), env.action_space.high.astype(np.float32)
    rng = np.random.default_rng(seed)
    out = []
    try:
        for i in range(episodes):
            level = float(rng.uniform(*noise_range)) if noise_range is not None else action_noise

            def act(obs, level=level):
                # Random actions and noise come from one generator, in this order, so a
                # seed gives the same dataset release after release.
                a = rng.uniform(low, high).astype(np.float32) if policy.act is None else \
                    np.asarray(policy.act(obs, rng), np.float32)
                if level:
                    a = _with_noise(a, level, rng, low, high)
                return a

            ep = rollout(env, act, seed + i, action_noise=level)
            out.append(ep)
            if progress is not None:
                progress(i + 1, ep.env_return)
    finally:
        if own_env:
            env.close()
    return out


def collect_episodes_batched(
    env_id: str,
    episodes: int,
    policy: ResolvedPolicy,
    *,
    seed: int = 0,
    action_noise: float | None = None,
    noise_range: tuple[float, float] | None = None,
    width: int = 32,
    progress: Callable[[int, float], None] | None = None,
) -> list[Episode]:
    """:func:`collect_episodes` with up to ``width`` episodes at once and one policy call per step.

    For the rollouts that only score a reward (the trap audit, the calibration figure):
    the same behaviours from the same reset seeds ``seed + i``, but every episode draws
    its random actions and noise from its own generator ``default_rng([seed, i])`` (and
    ``noise_range``'s levels come first from ``default_rng(seed)``), so an episode does not
    depend on how many run beside it. :func:`collect_episodes` keeps its single stream:
    ``demos collect`` gives the same dataset for a seed, release after release.
    """
    from ilflow_hub.envs.registry import make_env
    from ilflow_hub.envs.rollout import rollouts

    if episodes < 1:
        raise IlflowError(f"--episodes must be at least 1, got {episodes}")
    if noise_range is not None:
        levels = np.random.default_rng(seed).uniform(noise_range[0], noise_range[1], episodes)
    else:
        levels = np.full(episodes, float(action_noise or 0.0))
    probe = make_env(env_id)
    low, high = probe.action_space.low.astype(np.float32), probe.action_space.high.astype(np.float32)
    probe.close()
    rngs = [np.random.default_rng([seed, i]) for i in range(episodes)]

    def act_rows(obs: np.ndarray, rows: list[int]) -> np.ndarray:
        if policy.act is None:
            actions = np.stack([rngs[i].uniform(low, high).astype(np.float32) for i in rows])
        elif policy.act_batch is not None:
            actions = np.asarray(policy.act_batch(obs), np.float32).reshape(len(rows), -1)
        else:
            actions = np.stack([np.asarray(policy.act(o, rngs[i]), np.float32) for o, i in zip(obs, rows)])
        for j, i in enumerate(rows):
            if levels[i]:
                actions[j] = _with_noise(actions[j], levels[i], rngs[i], low, high)
        return actions

    noisy = noise_range is not None or bool(action_noise)
    return rollouts(lambda: make_env(env_id), [seed + i for i in range(episodes)], act_rows, width=width,
                    noise_of=lambda i: float(levels[i]) if noisy else action_noise, progress=progress)


def collect(
    env_id: str,
    episodes: int,
    out: str | Path,
    *,
    expert: str = "builtin",
    random_policy: bool = False,
    seed: int = 0,
    deterministic: bool = True,
    action_noise: float | None = None,
    noise_range: tuple[float, float] | None = None,
    overwrite: bool = False,
    progress: Callable[[int, float], None] | None = None,
) -> Path:
    """Collect a spec-conforming demo set at ``out`` (see :func:`collect_episodes`)."""
    from ilflow_hub.envs.registry import make_env

    from ilflow_hub.atomic import check_free
    from ilflow_hub.checks import seed as check_seed
    from ilflow_hub.demos.envinfo import env_info

    check_seed("--seed", seed)
    check_free(out, overwrite=overwrite, what="dataset", inputs=[] if random_policy or expert == "builtin" else [expert])
    info = env_info(env_id)
    if action_noise is not None and noise_range is not None:
        raise IlflowError("give --action-noise or --noise-range, not both")
    env = make_env(env_id)
    try:
        policy = ResolvedPolicy(act=None, name="random") if random_policy else resolve_expert(
            expert, env_id, env, deterministic=deterministic)
        eps = collect_episodes(env_id, episodes, policy, seed=seed, action_noise=action_noise,
                               noise_range=noise_range, progress=progress, env=env)
    finally:
        env.close()
    if random_policy:
        method = "random"
    elif noise_range is not None or action_noise:
        method = "noisy-expert"
    else:
        method = "expert"
    collection = {
        "method": method,
        "policy": policy.name,
        "policy_commit": policy.commit,
        "deterministic": None if random_policy else deterministic,
        "seed": seed,
        "action_noise": action_noise,
        "noise_range": list(noise_range) if noise_range is not None else None,
    }
    return write_demos(out, env_id, eps, collection, env=info, overwrite=overwrite)
