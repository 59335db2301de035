"""The one list of file suffixes that can carry a pickle, which no artifact load ever opens.

Reward models, policies and Hub pulls all refuse these (torch ``.pt``/``.bin``/``.ckpt``,
plain pickles, joblib, and SB3's ``.zip``, which wraps pickles).
"""

from __future__ import annotations

PICKLE_SUFFIXES = (".bin", ".pt", ".pth", ".pkl", ".pickle", ".ckpt", ".joblib", ".zip")


def is_pickle_capable(name: str) -> bool:
    """Whether a file named ``name`` may hold a pickle (by suffix, case-insensitive)."""
    return name.lower().endswith(PICKLE_SUFFIXES)
