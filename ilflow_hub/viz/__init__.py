"""Rerun recordings of rollouts and training: bodies, rewards, h, learning curves.

- :mod:`ilflow_hub.viz.recording`: :class:`RolloutRecorder` writes ``RUN/rollouts.rrd``
  (its docstring lists the entity layout).
- :mod:`ilflow_hub.viz.scene`: an env's bodies as 3D primitives (MuJoCo geoms, Pendulum).
- :mod:`ilflow_hub.viz.viewer`: :func:`open_viewer` and :func:`read_recording`.

Names are imported lazily so that ``import ilflow_hub.viz`` does not load rerun.
"""

from __future__ import annotations

from ilflow_hub.lazy import lazy_exports

_EXPORTS = {
    "RolloutRecorder": "ilflow_hub.viz.recording",
    "open_viewer": "ilflow_hub.viz.viewer",
    "read_recording": "ilflow_hub.viz.viewer",
    "rerun_binary": "ilflow_hub.viz.viewer",
}

__getattr__, __all__ = lazy_exports(__name__, _EXPORTS)

