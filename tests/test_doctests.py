"""The examples in the library's docstrings run (zuko's habit: a docstring example is a test)."""

from __future__ import annotations

import doctest
import importlib
import pkgutil

import pytest

import ilflow_hub


def _modules() -> list[str]:
    names = []
    for info in pkgutil.walk_packages(ilflow_hub.__path__, "ilflow_hub."):
        if ".cli" in info.name or info.name.endswith("__main__"):
            continue
        names.append(info.name)
    return names


MODULES_WITH_EXAMPLES = [m for m in _modules()
                         if ">>>" in (importlib.util.find_spec(m).loader.get_source(m) or "")]


def test_some_modules_have_examples():
    assert {"ilflow_hub.flow.model", "ilflow_hub.flow.spline", "ilflow_hub.flow.coupling"} <= set(MODULES_WITH_EXAMPLES)


@pytest.mark.parametrize("name", MODULES_WITH_EXAMPLES)
def test_docstring_examples_run(name):
    import numpy as np
    import torch

    module = importlib.import_module(name)
    result = doctest.testmod(module, extraglobs={"np": np, "torch": torch}, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0
