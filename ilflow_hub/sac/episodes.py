"""What the trainer and its checkpoint agree on about an episode: its reset seed and its actions.

Both :mod:`ilflow_hub.sac.trainer` (which plays episodes) and :mod:`ilflow_hub.sac.checkpoint`
(which replays an unfinished one on resume) read these rules from here, so neither imports the other
for them.
"""

from __future__ import annotations

import numpy as np


def episode_seed(seed: int, env_index: int, episode: int) -> int:
    """The reset seed of episode ``episode`` of env ``env_index`` in a run seeded ``seed``."""
    return int(np.random.SeedSequence([seed, env_index, episode]).generate_state(1)[0])


def to_env_action(action: np.ndarray, low: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """Agent actions in [-1, 1], shape ``(*, A)``, mapped to the env's bounds ``low + (action + 1) * scale``
    (``scale`` is half the bounds' width)."""
    return low + (action + 1.0) * scale
