"""State-only demonstrations as LeRobot v3.0 datasets: write, read, check, convert.

Public API (imported lazily, so this package is cheap to import)::

    from ilflow_hub.demos import Episode, DemoSet, write_demos, load_demos, validate
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ilflow_hub.demos.dataset import DemoSet, Episode, write_demos
    from ilflow_hub.demos.load import load_demos, validate

_EXPORTS = {
    "Episode": "ilflow_hub.demos.dataset",
    "DemoSet": "ilflow_hub.demos.dataset",
    "write_demos": "ilflow_hub.demos.dataset",
    "load_demos": "ilflow_hub.demos.load",
    "validate": "ilflow_hub.demos.load",
    "convert": "ilflow_hub.demos.convert",
}

__all__ = list(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        import importlib

        module = importlib.import_module(_EXPORTS[name])
        return getattr(module, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
