"""What can carry a pickle: the one list of such file suffixes, and the one reader of torch files.

Reward models, policies and Hub pulls refuse files with these suffixes (torch
``.pt``/``.bin``/``.ckpt``, plain pickles, joblib, and SB3's ``.zip``, which wraps pickles).
Where ilflow does read a torch file (an f-IRL expert tensor, the ``policy.pth`` weights of
a Stable-Baselines3 ``.zip``), it goes through :func:`load_weights_only`: torch's restricted
unpickler, which builds tensors and plain containers and refuses every other global before
anything could run.
"""

from __future__ import annotations

import io
from pathlib import Path

from ilflow_hub.errors import IlflowError

PICKLE_SUFFIXES = (".bin", ".pt", ".pth", ".pkl", ".pickle", ".ckpt", ".joblib", ".zip")


def is_pickle_capable(name: str) -> bool:
    """Whether a file named ``name`` may hold a pickle (by suffix, case-insensitive)."""
    return name.lower().endswith(PICKLE_SUFFIXES)


def load_weights_only(source: str | Path | bytes, where: str | Path):
    """``torch.load(source, weights_only=True)`` on the cpu: tensors, numbers, strings and
    plain containers, never an object whose pickle would run code.

    Args:
        source: a file path, or the bytes of a ``torch.save`` file (a zip member).
        where: how errors name it, e.g. ``model.zip:policy.pth``.

    Every refusal is one :class:`~ilflow_hub.errors.IlflowError` line naming ``where``.
    """
    import pickle
    import warnings
    import zipfile

    import torch

    try:
        with warnings.catch_warnings():  # torch warns about the pickle protocol before refusing
            warnings.simplefilter("ignore", UserWarning)
            return torch.load(io.BytesIO(source) if isinstance(source, bytes) else source, map_location="cpu",
                              weights_only=True)
    except pickle.UnpicklingError as e:
        # torch's message says what it refused ("Unsupported global: GLOBAL ..." or "Trying to
        # load unsupported GLOBAL posix.system ..."); its advice to load with weights_only=False is dropped
        reason = next((line.strip().rstrip(".") for line in str(e).splitlines() if "nsupported" in line), "")
        raise IlflowError(f"{where}: holds pickled objects other than tensors, which are never unpickled"
                          f"{f' ({reason})' if reason else ''}") from e
    except (RuntimeError, EOFError, OSError, ValueError, zipfile.BadZipFile, KeyError, IndexError, TypeError,
            AttributeError) as e:  # torch's restricted unpickler fails on garbage with any of these
        raise IlflowError(f"{where}: not a readable torch file (corrupt or truncated): "
                          f"{type(e).__name__} {' '.join(str(e).split())[:200]}") from e
