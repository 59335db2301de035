"""Degenerate behaviour: what an agent reaches by doing little, the `contrast` form's denominator.

``reward train`` fits a state flow ``p̃_D(s')`` on these states beside the expert's flows;
the default form ``contrast`` scores ``log p̃(s') − log p̃_D(s')``, so that standing, lying,
falling slowly and flailing score below what the expert reaches while states near the
expert's stay graded (``research/locomotion.md``, section 16). Only the env is needed, no
expert policy (this is learning from observation).
"""

from __future__ import annotations

import numpy as np

CONTRAST_SEED = 93_000  # reset seeds and action draws of the degenerate behaviour
CONTRAST_EPISODES = {"uniform random": 60, "zero actions": 10, "0.1 x uniform random": 20}


def degenerate_states(env_id: str, *, seed: int = CONTRAST_SEED, progress=None) -> tuple[np.ndarray, np.ndarray, dict]:
    """States of degenerate behaviour from the env's resets: uniform-random, zero and small actions.

    Args:
        env_id: the gymnasium env.
        seed: first reset seed (each behaviour starts 1000 further on).
        progress: told ``progress(done, env_return)`` as each episode ends
            (:func:`~ilflow_hub.reward.trainlog.tally_episodes` counts across the behaviours).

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
            episodes += collect_episodes(env_id, count, policies[name], seed=seed + 1_000 * i, env=env,
                                         progress=progress)
    finally:
        env.close()
    s = np.concatenate([ep.states[:-1] for ep in episodes]).astype(np.float32)
    s_next = np.concatenate([ep.states[1:] for ep in episodes]).astype(np.float32)
    keep = np.isfinite(s).all(1) & np.isfinite(s_next).all(1)
    info = {"behaviour": dict(CONTRAST_EPISODES), "from_resets": int(keep.sum()), "seed": seed}
    return s[keep], s_next[keep], info
