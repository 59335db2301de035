"""Checks of user-given numbers, each a one-line :class:`~ilflow_hub.errors.IlflowError` naming the option.

The library checks what it is given (the Python API is as exposed as the CLI); the CLI
passes the option's own spelling as ``name`` so the message names what the user typed.
"""

from __future__ import annotations

import math

from ilflow_hub.errors import IlflowError


def at_least(name: str, value, low: int = 1):
    """``value`` unless it is None: an integer ``>= low``."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise IlflowError(f"{name} must be an integer >= {low}, got {value!r}")
    return value


def finite(name: str, value, low: float | None = None, high: float | None = None):
    """``value`` unless it is None: a finite number within ``[low, high]``."""
    if value is None:
        return None
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise IlflowError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise IlflowError(f"{name} must be a finite number, got {value!r}")
    if (low is not None and v < low) or (high is not None and v > high):
        bounds = f">= {low}" if high is None else (f"<= {high}" if low is None else f"in [{low}, {high}]")
        raise IlflowError(f"{name} must be {bounds}, got {value!r}")
    return v
