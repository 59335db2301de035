"""Torch's intra-op thread count, set for a scope and restored after it.

Our networks are small: one thread is fastest, and on a machine shared with another run
more threads oversubscribe the cores. Library calls that train (flows, SAC) run inside
:func:`torch_threads` so that they neither depend on nor change the caller's setting.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator


@contextlib.contextmanager
def torch_threads(n: int | None) -> Iterator[None]:
    """Run the block with ``torch.set_num_threads(n)`` (None: leave it alone), then restore it.

    Cheap enough to wrap one small call (a gymnasium wrapper's step): when the setting is
    ``n`` already, nothing is set.
    """
    if n is None:
        yield
        return
    import torch

    previous = torch.get_num_threads()
    if previous == int(n):
        yield
        return
    torch.set_num_threads(int(n))
    try:
        yield
    finally:
        torch.set_num_threads(previous)
