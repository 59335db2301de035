"""Benchmark protocols: a grid of trials on Ray, resumable, reported with confidence intervals.

``load_protocol`` reads a TOML protocol (:mod:`~ilflow_hub.bench.config`), ``run_bench``
runs it (:mod:`~ilflow_hub.bench.runner`; ``ilflow bench``), ``rebuild_report`` rebuilds
the report from the run directories (:mod:`~ilflow_hub.bench.report`; ``ilflow bench report``).
Importing this package imports neither Ray nor rliable; running a bench does.
"""

from __future__ import annotations

from ilflow_hub.lazy import lazy_exports

_EXPORTS = {
    "load_protocol": "config",
    "plan": "planner",
    "run_bench": "runner",
    "rebuild_report": "runner",
    "write_report": "report",
}

__getattr__, __all__ = lazy_exports(__name__, _EXPORTS)
