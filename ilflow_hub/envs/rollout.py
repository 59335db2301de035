"""The one rollout: run a policy (or uniform-random actions) for one episode and keep it.

Collection (``demos collect``), evaluation (IL-flOw runs, experts, the SAC trainer),
random baselines and the bundled experts' manifest all step an env through
:func:`rollout` and get back an :class:`Episode`, the same type a demo set holds.

Seeds: an episode starts from ``env.reset(seed=seed)``; random actions and action noise
come from the caller's ``rng``. Evaluations of trained policies use reset seeds
``EVAL_SEED + i`` (:data:`EVAL_SEED`, the one such constant), which no training episode
uses (training resets are seeded from the run seed, :func:`ilflow_hub.sac.episodes.episode_seed`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

EVAL_SEED = 10_000

Act = Callable[[np.ndarray], np.ndarray]
# on_step(t, obs, action, reward, next_obs, info), called after the t-th env.step (t = 1, 2, …)
OnStep = Callable[[int, np.ndarray, np.ndarray, float, np.ndarray, dict], None]


@dataclass
class Episode:
    """One state-only episode: T+1 states and, optionally, what the env said about it.

    Args:
        states: ``(T+1, d)`` float32 states s_0 … s_T.
        rewards: ``(T,)`` env rewards, one per transition, or None.
        actions: ``(T, a)`` actions, one per transition, or None (never used for learning).
        terminated: whether the episode ended by termination (not the time limit).
        env_return: the env return; defaults to ``rewards.sum()`` when rewards are given.
        action_noise: the std of the Gaussian action noise it was collected with.
        seed: the env reset seed.
        h: ``(T,)`` the noise level the agent chose per step (``info["h"]``), or None.
    """

    states: np.ndarray
    rewards: np.ndarray | None = None
    actions: np.ndarray | None = None
    terminated: bool | None = None
    env_return: float | None = None
    action_noise: float | None = None
    seed: int | None = None
    h: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.env_return is None and self.rewards is not None:
            self.env_return = float(np.sum(self.rewards, dtype=np.float64))

    @property
    def transitions(self) -> int:
        """Number of transitions T (one less than the number of states)."""
        return int(self.states.shape[0]) - 1


def rollout(
    env,
    act: Act | None,
    seed: int,
    *,
    rng: np.random.Generator | None = None,
    state_of: Callable[[np.ndarray], np.ndarray] | None = None,
    on_reset: Callable[[np.ndarray], None] | None = None,
    on_step: OnStep | None = None,
    action_noise: float | None = None,
) -> Episode:
    """Run one episode of ``env`` from ``reset(seed=seed)`` until it terminates or truncates.

    Args:
        env: a gymnasium env with a Box action space.
        act: ``obs -> action`` in the env's action space; None: uniform-random actions
            drawn from ``rng`` within the bounds.
        seed: the reset seed (recorded in the episode).
        rng: the generator of random actions (needed when ``act`` is None).
        state_of: what to keep of an observation (default: all of it), e.g. the raw state
            without the time feature.
        on_reset: called with the first observation, right after the reset.
        on_step: called after every step with ``(t, obs, action, reward, next_obs, info)``.
        action_noise: recorded in the episode (the caller's ``act`` applies it).

    Returns:
        An :class:`Episode` with float32 states and actions, env rewards, ``terminated``,
        and ``h`` when the env reports ``info["h"]``.
    """
    if act is None:
        if rng is None:
            raise ValueError("rollout: random actions need an rng")
        low = env.action_space.low.astype(np.float32)
        high = env.action_space.high.astype(np.float32)
        act = lambda _obs: rng.uniform(low, high).astype(np.float32)  # noqa: E731
    keep = state_of or (lambda o: o)
    obs, _ = env.reset(seed=seed)
    if on_reset is not None:
        on_reset(obs)
    states, actions, rewards, hs = [np.asarray(keep(obs), np.float32)], [], [], []
    terminated = truncated = False
    t = 0
    while not (terminated or truncated):
        action = act(obs)  # stepped as given; kept as float32
        next_obs, r, terminated, truncated, info = env.step(action)
        t += 1
        if on_step is not None:
            on_step(t, obs, action, float(r), next_obs, info)
        states.append(np.asarray(keep(next_obs), np.float32))
        actions.append(np.asarray(action, np.float32))
        rewards.append(float(r))
        if "h" in info:
            hs.append(float(info["h"]))
        obs = next_obs
    return Episode(
        states=np.stack(states),
        rewards=np.asarray(rewards, np.float32),
        actions=np.stack(actions) if actions else np.zeros((0,) + env.action_space.shape, np.float32),
        terminated=bool(terminated),
        env_return=float(np.sum(rewards)),
        action_noise=action_noise,
        seed=int(seed),
        h=np.asarray(hs) if hs else None,
    )


def random_returns(make_env: Callable[[], object], *, episodes: int = 10, seed: int = EVAL_SEED) -> dict:
    """A uniform-random policy's env returns from reset seeds ``seed + i`` (actions from
    ``default_rng(seed)``): the baseline of every normalized score."""
    env = make_env()
    rng = np.random.default_rng(seed)
    try:
        returns = [rollout(env, None, seed + i, rng=rng).env_return for i in range(episodes)]
    finally:
        env.close()
    return {"episodes": episodes, "return_mean": float(np.mean(returns)), "return_std": float(np.std(returns)),
            "returns": returns}


# act_rows(obs (k, d), rows) -> actions (k, a): the actions of the episodes ``rows`` (indices
# into the seeds), whose current observations are the rows of ``obs``
ActRows = Callable[[np.ndarray, list[int]], np.ndarray]


def rollouts(make_env: Callable[[], object], seeds: list[int], act_rows: ActRows, *, width: int = 32,
             noise_of: Callable[[int], float | None] | None = None,
             progress: Callable[[int, float], None] | None = None) -> list[Episode]:
    """Run one episode per reset seed, up to ``width`` at once, with one ``act_rows`` call per step.

    What :func:`rollout` does for one episode, for many: the policy is called once per
    step on the observations of every running episode (a batch of up to ``width``), which
    is what makes expert rollouts cheap (one small-matmul call instead of ``width``). Each
    of the ``width`` envs runs its own episode and starts the next seed when it ends.

    A list of envs stepped in a loop, not :class:`gymnasium.vector.SyncVectorEnv`: every
    episode needs its own reset seed, an env whose episode ended must not be stepped
    again, and episodes end at different steps; the vector env's autoreset modes do none
    of that without masks at every step, and its info merging costs more than the step.

    Returns the episodes in the order of ``seeds`` (``action_noise`` from ``noise_of(i)``);
    ``progress(done, env_return)`` is told as each one ends, in the order they end.
    """
    width = max(1, min(int(width), len(seeds)))
    envs = [make_env() for _ in range(width)]
    out: list[Episode | None] = [None] * len(seeds)
    try:
        running: dict[int, tuple] = {}  # slot -> (episode index, obs, states, actions, rewards)
        queue = iter(range(len(seeds)))

        def start(slot: int) -> None:
            i = next(queue, None)
            if i is None:
                running.pop(slot, None)
                return
            obs, _ = envs[slot].reset(seed=int(seeds[i]))
            running[slot] = (i, obs, [np.asarray(obs, np.float32)], [], [])

        for slot in range(width):
            start(slot)
        while running:
            slots = list(running)
            rows = [running[s][0] for s in slots]
            actions = np.asarray(act_rows(np.stack([running[s][1] for s in slots]), rows), np.float32)
            for slot, action in zip(slots, actions):
                i, _, states, acts, rewards = running[slot]
                next_obs, r, terminated, truncated, _ = envs[slot].step(action)
                states.append(np.asarray(next_obs, np.float32))
                acts.append(action)
                rewards.append(float(r))
                if terminated or truncated:
                    out[i] = Episode(states=np.stack(states), rewards=np.asarray(rewards, np.float32),
                                     actions=np.stack(acts), terminated=bool(terminated),
                                     env_return=float(np.sum(rewards)),
                                     action_noise=noise_of(i) if noise_of is not None else None, seed=int(seeds[i]))
                    if progress is not None:
                        progress(sum(ep is not None for ep in out), out[i].env_return)
                    start(slot)
                else:
                    running[slot] = (i, next_obs, states, acts, rewards)
    finally:
        for env in envs:
            env.close()
    return out  # type: ignore[return-value]
