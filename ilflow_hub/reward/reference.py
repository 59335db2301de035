"""The reference behaviour of the density-ratio reward: what the dynamics do under non-expert actions.

The conditional flow ``p̃(s'|s)`` fitted on expert transitions mostly learns what the
dynamics allow from ``s`` (on Hopper-v5 it scores standing still as high as the expert:
``research/locomotion.md``). For deterministic dynamics ``s' = f(s, a)``,
``log p_E(s'|s) − log p_ref(s'|s) = log π_E(a|s) − log π_ref(a|s)``: the Jacobian of ``f``
cancels, and what remains is how much more likely the expert's choice is than the
reference's. The reference here is uniform-random actions, taken

- from the demo states themselves, where the simulator can be put in them (planar MuJoCo
  walkers observe ``qpos[1:]`` and ``qvel``; the x position does not change the
  dynamics), so the two flows are compared where the expert goes;
- and along uniform-random rollouts from the env's resets, everywhere else.

No expert policy is needed (this is learning from observation): only the env and the demos.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

REFERENCE_SEED = 92_000  # action draws and reset seeds of the reference behaviour
RESET_EPISODES = 50


def planar_state_setter(env) -> Callable[[np.ndarray], np.ndarray] | None:
    """``put(obs) -> obs`` placing a planar MuJoCo walker in the state ``obs`` observes; None elsewhere.

    Returns the observation the env then reports (equal to ``obs`` up to float32 rounding).
    """
    base = env.unwrapped
    model = getattr(base, "model", None)
    if model is None or not hasattr(model, "nq") or not hasattr(base, "set_state"):
        return None
    nq, nv = int(model.nq), int(model.nv)
    if env.observation_space.shape != (nq - 1 + nv,) or not getattr(base, "_exclude_current_positions_from_observation",
                                                                    False):
        return None

    def put(obs: np.ndarray) -> np.ndarray:
        qpos = np.concatenate([[0.0], obs[: nq - 1]]).astype(np.float64)
        base.set_state(qpos, np.asarray(obs[nq - 1:], np.float64))
        return np.asarray(base._get_obs(), np.float32)

    return put


def reference_transitions(env_id: str, demo_states: np.ndarray, *, seed: int = REFERENCE_SEED,
                          reset_episodes: int = RESET_EPISODES) -> tuple[np.ndarray, np.ndarray, dict]:
    """Transitions ``(s, s')`` of uniform-random actions from the demo states and from resets.

    Args:
        env_id: the gymnasium env.
        demo_states: ``(N, d)`` states of the demos (one random action from each, where the
            env can be put in them).
        seed: seeds the action draws and the reset rollouts.
        reset_episodes: uniform-random rollouts from the env's resets.

    Returns:
        ``s, s_next`` (float32, ``(M, d)``) and a description for the reward's config.
    """
    from ilflow_hub.demos.collect import ResolvedPolicy, collect_episodes
    from ilflow_hub.envs.registry import make_env

    env = make_env(env_id)
    rng = np.random.default_rng(seed)
    s, s_next = [], []
    try:
        put = planar_state_setter(env)
        from_demos = 0
        if put is not None:
            low, high = env.action_space.low, env.action_space.high
            env.reset(seed=seed)
            for state in np.asarray(demo_states, np.float32):
                start = put(state)
                obs = env.unwrapped.step(rng.uniform(low, high).astype(np.float32))[0]
                s.append(start)
                s_next.append(np.asarray(obs, np.float32))
            from_demos = len(s)
        episodes = collect_episodes(env_id, reset_episodes, ResolvedPolicy(None, "random"), seed=seed + 1, env=env)
    finally:
        env.close()
    s_r = np.concatenate([ep.states[:-1] for ep in episodes])
    s_next_r = np.concatenate([ep.states[1:] for ep in episodes])
    s_all = np.concatenate([np.asarray(s, np.float32).reshape(-1, s_r.shape[1]), s_r])
    s_next_all = np.concatenate([np.asarray(s_next, np.float32).reshape(-1, s_r.shape[1]), s_next_r])
    keep = np.isfinite(s_all).all(1) & np.isfinite(s_next_all).all(1)
    info = {"behaviour": "uniform-random actions", "from_demo_states": int(from_demos),
            "from_resets": int(len(s_r)), "reset_episodes": reset_episodes, "seed": seed}
    return s_all[keep], s_next_all[keep], info


CONTRAST_SEED = 93_000  # reset seeds and action draws of the degenerate behaviour (form `contrast`)
CONTRAST_EPISODES = {"uniform random": 60, "zero actions": 10, "0.1 x uniform random": 20}


def degenerate_states(env_id: str, *, seed: int = CONTRAST_SEED) -> tuple[np.ndarray, np.ndarray, dict]:
    """States of degenerate behaviour from the env's resets: uniform-random, zero and small actions.

    The `contrast` form divides the expert's state density by the density of these states,
    so that what an agent reaches by doing little (standing, lying, falling slowly, flailing)
    scores below what the expert reaches, while states near the expert's stay graded by how
    much more expert-like than degenerate they are (``research/locomotion.md``, section 16).

    Returns:
        ``s, s_next`` (float32, ``(M, d)``: the flow is fitted on transitions, its state
        half models ``s_next``) and a description for the reward's config.
    """
    from ilflow_hub.demos.collect import ResolvedPolicy, collect_episodes
    from ilflow_hub.envs.registry import make_env
    from ilflow_hub.reward.audit import random_policy, small_random_policy, zero_policy

    env = make_env(env_id)
    try:
        nu = int(np.prod(env.action_space.shape))
        policies: dict[str, ResolvedPolicy] = {"uniform random": random_policy(), "zero actions": zero_policy(nu),
                                               "0.1 x uniform random": small_random_policy(nu)}
        episodes = []
        for i, (name, count) in enumerate(CONTRAST_EPISODES.items()):
            episodes += collect_episodes(env_id, count, policies[name], seed=seed + 1_000 * i, env=env)
    finally:
        env.close()
    s = np.concatenate([ep.states[:-1] for ep in episodes]).astype(np.float32)
    s_next = np.concatenate([ep.states[1:] for ep in episodes]).astype(np.float32)
    keep = np.isfinite(s).all(1) & np.isfinite(s_next).all(1)
    info = {"behaviour": dict(CONTRAST_EPISODES), "from_resets": int(keep.sum()), "seed": seed}
    return s[keep], s_next[keep], info
