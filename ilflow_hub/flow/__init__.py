"""The noise-conditioned normalizing flow ``p̃(s'|s,h)`` of IL-flOw, and its training on arrays.

Submodules: ``config`` (:class:`FlowConfig`), ``spline`` (fused rational-quadratic
splines), ``coupling`` (stacked spline coupling flows), ``model``
(:class:`NoiseConditionedFlow`: densities in state units), ``train`` (:func:`train_flow`).
Names are imported lazily so that ``import ilflow_hub.flow`` does not import torch.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ilflow_hub.lazy import lazy_exports

_EXPORTS = {
    "FlowConfig": "ilflow_hub.flow.config",
    "NoiseConditionedFlow": "ilflow_hub.flow.model",
    "dataset_statistics": "ilflow_hub.flow.model",
    "SplineCouplingFlows": "ilflow_hub.flow.coupling",
    "train_flow": "ilflow_hub.flow.train",
}

__getattr__, __all__ = lazy_exports(__name__, _EXPORTS)


if TYPE_CHECKING:
    from ilflow_hub.flow.config import FlowConfig
    from ilflow_hub.flow.coupling import SplineCouplingFlows
    from ilflow_hub.flow.model import NoiseConditionedFlow, dataset_statistics
    from ilflow_hub.flow.train import train_flow
