"""Where training runs: ``auto``, ``cpu``, ``cuda`` or ``cuda:N``, resolved to a ``torch.device``.

``auto`` is CUDA when torch sees a GPU, else the CPU. A device that this machine cannot give
(a misspelling, ``cuda`` without CUDA, an index beyond the GPUs) is a one-line
:class:`~ilflow_hub.errors.IlflowError` naming the value, raised before anything is written.
:func:`check_device_name` checks the spelling alone, without importing torch (the CLI runs it
as the option is parsed); :func:`resolve_device` also asks torch what the machine has.
"""

from __future__ import annotations

import re
from typing import TYPE_CHECKING

from ilflow_hub.errors import IlflowError

if TYPE_CHECKING:
    import torch

DEVICE_CHOICES = "auto, cpu, cuda or cuda:N"
_SPELLING = re.compile(r"auto|cpu|cuda(?::(\d+))?")


def check_device_name(option: str, value):
    """``value`` unless it is None: one of ``auto``, ``cpu``, ``cuda``, ``cuda:N`` (spelling only)."""
    if value is None:
        return None
    if not isinstance(value, str) or _SPELLING.fullmatch(value) is None:
        raise IlflowError(f"{option} must be one of {DEVICE_CHOICES}, got {value!r}")
    return value


def resolve_device(name: str, *, option: str = "--device") -> torch.device:
    """The ``torch.device`` that ``name`` stands for on this machine.

    Args:
        name: ``auto`` (CUDA when available, else CPU), ``cpu``, ``cuda`` (the current CUDA
            device) or ``cuda:N``; a ``torch.device`` is taken by its string.
        option: how the error messages name the setting.

    Raises:
        IlflowError: a misspelling, ``cuda`` on a machine without CUDA, or ``cuda:N`` with
            ``N`` beyond the GPUs torch sees.

    Example:
        >>> resolve_device("cpu")
        device(type='cpu')
    """
    import torch

    if isinstance(name, torch.device):
        name = str(name)
    check_device_name(option, name)
    if name == "cpu" or (name == "auto" and not torch.cuda.is_available()):
        return torch.device("cpu")
    if not torch.cuda.is_available():
        raise IlflowError(f"{option} {name}: CUDA is not available on this machine (torch {torch.__version__}); "
                          "use --device cpu or auto")
    index = _SPELLING.fullmatch(name).group(1)
    count = torch.cuda.device_count()
    index = torch.cuda.current_device() if index is None else int(index)
    if index >= count:
        raise IlflowError(f"{option} {name}: this machine has {count} CUDA device{'s' if count != 1 else ''} "
                          f"(cuda:0 to cuda:{count - 1})")
    return torch.device("cuda", index)
