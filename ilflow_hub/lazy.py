"""Lazy package exports: names resolve to their submodule on first use.

Every subpackage re-exports its public names this way, so that ``import ilflow_hub.X``
(and so ``ilflow --help``) never pulls in torch, LeRobot or MuJoCo by itself::

    __getattr__, __all__ = lazy_exports(__name__, {"Trainer": "trainer"})
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any


def lazy_exports(package: str, names: dict[str, str]) -> tuple[Callable[[str], Any], list[str]]:
    """A module ``__getattr__`` and ``__all__`` for ``names`` → submodule (relative or absolute)."""
    modules = {name: mod if mod.startswith("ilflow_hub.") else f"{package}.{mod}" for name, mod in names.items()}

    def __getattr__(name: str) -> Any:
        if name in modules:
            return getattr(importlib.import_module(modules[name]), name)
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    return __getattr__, sorted(modules)
