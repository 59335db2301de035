"""Checks of user-given numbers, each a one-line :class:`~ilflow_hub.errors.IlflowError` naming the option.

The library checks what it is given (the Python API is as exposed as the CLI); the CLI
passes the option's own spelling as ``name`` so the message names what the user typed.
"""

from __future__ import annotations

import math
import numbers

from ilflow_hub.errors import IlflowError

# Seeds are 0 <= seed < 2**32: numpy's and torch's generators take them, and so do the seeds
# derived from them (episode i of a collection resets with seed + i, the flows of a reward
# use seed + 1 and seed + 2, calibration sets seed + 1000...), which stay far inside the
# int64 columns of a dataset.
SEED_LIMIT = 2**32
# The state-density weight w of ``log p(s'|s,h) + w log p(s'|h)``: the measured weights are 0
# and 1; beyond this bound w only scales the shaping's floor and scale towards overflow.
STATE_WEIGHT_MAX = 1000.0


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


def seed(name: str, value):
    """``value`` unless it is None: an integer seed, ``0 <= value < 2**32`` (:data:`SEED_LIMIT`)."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or not 0 <= value < SEED_LIMIT:
        raise IlflowError(f"{name} must be an integer in [0, {SEED_LIMIT - 1}] (0 <= seed < 2**32), got {value!r}")
    return int(value)


def state_weight(name: str, value):
    """``value`` unless it is None: a state-density weight in ``[0, STATE_WEIGHT_MAX]``."""
    return finite(name, value, 0.0, STATE_WEIGHT_MAX)


def port(name: str, value):
    """``value`` unless it is None: a TCP port, ``1 <= value <= 65535``."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or not 1 <= value <= 65535:
        raise IlflowError(f"{name} must be a TCP port in [1, 65535], got {value!r}")
    return int(value)
