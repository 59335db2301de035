"""Replay buffer: preallocated tensors, typed batches, rewards labeled in chunks.

With a learned, stationary reward the buffer stores transitions unlabeled and a reward
function labels them in batches (``label``); sampling only ever draws labeled rows. With
the env reward, rows arrive labeled. The tensors live on the training device: rows from the
env are copied there as they are added, and batches are drawn there.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple, Protocol

import numpy as np
import torch
from torch import Tensor

RewardFn = Callable[[Tensor, Tensor, Tensor], Tensor]
"""``reward_fn(obs (N, d), action (N, a), next_obs (N, d)) -> reward (N,)`` on the agent's view."""


class Batch(NamedTuple):
    """A minibatch of transitions; ``bootstrap`` is 0 where the target must not bootstrap."""

    obs: Tensor  # (B, d)
    actions: Tensor  # (B, a), in [-1, 1]
    rewards: Tensor  # (B,)
    next_obs: Tensor  # (B, d)
    bootstrap: Tensor  # (B,), 1.0 or 0.0


class RewardLearner(Protocol):
    """A reward that learns during training (the trainer's ``reward_learner``): it labels each
    sampled batch as it is drawn, and its state is part of the trainer's checkpoint."""

    def update(self, trainer) -> None:
        """Learn from the trainer's buffer (called before the agent's updates of every step past the warm-up)."""

    def batch_rewards(self, batch: Batch) -> Tensor:
        """Rewards ``(B,)`` of ``batch`` under the current reward, on the batch's device."""

    def state_dict(self) -> tuple[dict[str, Tensor], dict]:
        """CPU tensors and JSON scalars for a checkpoint."""

    def load_state_dict(self, tensors: dict[str, Tensor], meta: dict) -> None:
        """Restore what :meth:`state_dict` wrote."""


def buffer_bytes(capacity: int, obs_dim: int, act_dim: int) -> int:
    """Memory a :class:`ReplayBuffer` of ``capacity`` rows allocates (float32 obs, next obs,
    action, reward, bootstrap)."""
    return 4 * int(capacity) * (2 * int(obs_dim) + int(act_dim) + 2)


def check_buffer_fits(capacity: int, make_env: Callable, *, option: str = "--buffer-size",
                      device: torch.device | str = "cpu") -> None:
    """Refuse a replay capacity larger than the memory of ``device`` (this machine's, or the
    GPU's) for the agent's view of ``make_env()`` (its observation and action widths), before
    anything is written."""
    import os

    from ilflow_hub.errors import IlflowError

    env = make_env()
    try:
        need = buffer_bytes(capacity, int(np.prod(env.observation_space.shape)), int(np.prod(env.action_space.shape)))
    finally:
        env.close()
    device = torch.device(device)
    if device.type == "cuda":
        total, where = torch.cuda.get_device_properties(device).total_memory, f"{device}'s"
    else:
        total, where = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"), "this machine's"
    if need > total:
        raise IlflowError(f"{option} {capacity}: the replay buffer would need {need / 2**30:,.1f} GiB, more than "
                          f"{where} {total / 2**30:.1f} GiB of memory")


class ReplayBuffer:
    """A ring of ``capacity`` float32 transitions.

    Args:
        capacity: rows kept; the oldest are overwritten.
        obs_dim, act_dim: widths of observation and action rows.
        device: where the tensors live (batches are drawn there).
    """

    FIELDS = ("obs", "actions", "rewards", "next_obs", "bootstrap")

    def __init__(self, capacity: int, obs_dim: int, act_dim: int, device: torch.device | str = "cpu"):
        self.capacity = int(capacity)
        self.device = torch.device(device)
        self.obs = torch.zeros(self.capacity, obs_dim, device=self.device)
        self.actions = torch.zeros(self.capacity, act_dim, device=self.device)
        self.rewards = torch.zeros(self.capacity, device=self.device)
        self.next_obs = torch.zeros(self.capacity, obs_dim, device=self.device)
        self.bootstrap = torch.zeros(self.capacity, device=self.device)
        self.added = 0  # rows ever written; row g (in write order) sits at g % capacity
        self.oldest = 0  # write index of the oldest row still held
        self.unlabeled = 0  # the newest rows that still need a reward

    @property
    def size(self) -> int:
        return self.added - self.oldest

    @property
    def labeled(self) -> int:
        return self.size - self.unlabeled

    def add(
        self,
        obs: np.ndarray,
        actions: Tensor,
        rewards: np.ndarray | None,
        next_obs: np.ndarray,
        bootstrap: np.ndarray,
    ) -> None:
        """Append ``n`` rows (``obs (n, d)`` …, ``actions`` on the buffer's device); ``rewards=None``
        leaves them for :meth:`label`."""
        n = len(obs)
        start = self.added % self.capacity
        rows = slice(start, start + n) if start + n <= self.capacity else \
            torch.arange(start, start + n, device=self.device) % self.capacity
        self.obs[rows] = self._rows(obs)
        self.actions[rows] = actions
        self.next_obs[rows] = self._rows(next_obs)
        self.bootstrap[rows] = self._rows(bootstrap)
        if rewards is None:
            self.unlabeled = min(self.unlabeled + n, self.capacity)
        else:
            self.rewards[rows] = self._rows(rewards)
        self.added += n
        self.oldest = max(self.oldest, self.added - self.capacity)

    def _rows(self, values: np.ndarray) -> Tensor:
        """Env rows as float32 on the buffer's device (on the CPU: numpy's memory, no copy)."""
        return torch.as_tensor(np.asarray(values, dtype=np.float32), device=self.device)

    @torch.no_grad()
    def label(self, reward_fn: RewardFn, chunk: int = 16_384) -> int:
        """Compute rewards for the unlabeled rows with ``reward_fn``, ``chunk`` rows a call; returns rows labeled."""
        todo = self.unlabeled
        first = self.added - todo
        for lo in range(0, todo, chunk):
            rows = torch.arange(first + lo, first + min(lo + chunk, todo), device=self.device) % self.capacity
            r = reward_fn(self.obs[rows], self.actions[rows], self.next_obs[rows])
            if r.shape != rows.shape:
                raise ValueError(f"reward_fn returned shape {tuple(r.shape)}, expected ({len(rows)},)")
            self.rewards[rows] = r.to(device=self.device, dtype=self.rewards.dtype)
        self.unlabeled = 0
        return todo

    def sample(self, batch_size: int, generator: torch.Generator) -> Batch:
        """Uniform minibatch over labeled rows."""
        n = self.labeled
        if n <= 0:
            raise ValueError("ReplayBuffer.sample: no labeled transitions yet")
        j = torch.randint(0, n, (batch_size,), generator=generator, device=self.device)
        if self.oldest:  # row i of the held ones, oldest first, was written as oldest + i
            j = (j + self.oldest) % self.capacity
        return Batch(self.obs[j], self.actions[j], self.rewards[j], self.next_obs[j], self.bootstrap[j])

    def rows_of(self, first: int, count: int, stride: int = 1) -> Tensor:
        """Ring indices (on the CPU) of rows ``first, first+stride, …`` (``count`` of them) by write order."""
        idx = first + stride * torch.arange(count)
        if count and (idx[0] < self.oldest or idx[-1] >= self.added):
            raise IndexError("ReplayBuffer: rows were overwritten or never written")
        return idx % self.capacity

    def state_dict(self) -> tuple[dict[str, Tensor], dict]:
        """CPU tensors (ring positions up to the last one ever filled) and scalars for a checkpoint."""
        n = min(self.added, self.capacity)
        tensors = {f"buffer.{k}": getattr(self, k)[:n].cpu().contiguous() for k in self.FIELDS}
        return tensors, {"capacity": self.capacity, "added": self.added, "oldest": self.oldest,
                         "unlabeled": self.unlabeled}

    def load_state_dict(self, tensors: dict[str, Tensor], meta: dict) -> None:
        """Restore what :meth:`state_dict` wrote, into a buffer of the same or a larger capacity.

        Row ``g`` (the g-th ever written) sits at ``g % capacity``; growing the buffer moves
        each kept row to its place in the larger ring, so nothing is lost and later writes
        and :meth:`rows_of` work as if the buffer had always been this large. The tensors may
        be on any device; they are copied to the buffer's.
        """
        old = int(meta["capacity"])
        if old > self.capacity:
            raise ValueError(f"ReplayBuffer: checkpoint capacity {old} > {self.capacity}; a buffer can grow, not shrink")
        added = int(meta["added"])
        oldest = int(meta.get("oldest", max(0, added - old)))
        written = torch.arange(oldest, added)  # the write order of the kept rows
        src, dst = written % old, written % self.capacity
        dst = dst.to(self.device)
        for k in self.FIELDS:
            getattr(self, k)[dst] = tensors[f"buffer.{k}"][src].to(self.device)
        self.added, self.oldest, self.unlabeled = added, oldest, int(meta["unlabeled"])
