"""The demos as the baselines' learners read them: transitions ``(s, s')`` as tensors on the training device."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor


@dataclass(frozen=True)
class DemoTensors:
    """Every demo transition, stacked episode after episode: ``states (N, d)``, ``next_states (N, d)``
    (float32), and ``episode_starts (E,)``, ``episode_lengths (E,)``: where each episode's rows are."""

    states: Tensor
    next_states: Tensor
    episode_starts: Tensor
    episode_lengths: Tensor

    @property
    def state_dim(self) -> int:
        return self.states.shape[1]

    def episode_rows(self, picks: Tensor) -> tuple[Tensor, Tensor]:
        """The rows of episodes ``picks (K,)`` one after another, and each row's position ``0..K-1`` in ``picks``."""
        rows, index = [], []
        for k, e in enumerate(picks.tolist()):
            start, length = int(self.episode_starts[e]), int(self.episode_lengths[e])
            rows.append(torch.arange(start, start + length, device=self.states.device))
            index.append(torch.full((length,), k, device=self.states.device))
        return torch.cat(rows), torch.cat(index)

    @classmethod
    def from_demos(cls, demos, device: torch.device | str = "cpu") -> DemoTensors:
        """From a :class:`~ilflow_hub.demos.dataset.DemoSet` (all its episodes)."""
        s, s_next = demos.transitions()
        lengths = np.array([ep.states.shape[0] - 1 for ep in demos.episodes])
        starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
        as_tensor = lambda a: torch.as_tensor(np.asarray(a, dtype=np.float32), device=device)  # noqa: E731
        return cls(as_tensor(s), as_tensor(s_next), torch.as_tensor(starts, device=device),
                   torch.as_tensor(lengths, device=device))
