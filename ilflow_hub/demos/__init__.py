"""State-only demonstrations as LeRobot v3.0 datasets: write, read, check, convert.

Public API (imported lazily, so this package is cheap to import)::

    from ilflow_hub.demos import Episode, DemoSet, write_demos, load_demos, validate
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ilflow_hub.demos.dataset import DemoSet, Episode, write_demos
    from ilflow_hub.demos.load import load_demos, validate

from ilflow_hub.lazy import lazy_exports

_EXPORTS = {
    "Episode": "ilflow_hub.demos.dataset",
    "DemoSet": "ilflow_hub.demos.dataset",
    "write_demos": "ilflow_hub.demos.dataset",
    "load_demos": "ilflow_hub.demos.load",
    "validate": "ilflow_hub.demos.load",
    "convert": "ilflow_hub.demos.convert",
}

__getattr__, __all__ = lazy_exports(__name__, _EXPORTS)

