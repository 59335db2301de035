"""One way to address an artifact: a local path, or a Hub repo id with optional ``@revision``.

:func:`resolve` is the one entry point every command uses to turn such a reference into
a local folder and its pin.

Models go through ``huggingface_hub``; datasets through LeRobot's own ``push_to_hub`` and
loader. Every pull records the commit it resolved. ``HF_ENDPOINT`` picks the Hub;
``HF_HUB_OFFLINE=1`` (or an unreachable Hub) means the local cache answers or a
one-line :class:`~ilflow_hub.errors.HubError` says it cannot.

The client libraries are imported inside the functions, so importing this is cheap.
"""

from ilflow_hub.hub.datasets import pull_dataset, push_dataset
from ilflow_hub.hub.models import PICKLE_SUFFIXES, pull_model, push_model
from ilflow_hub.hub.ref import ArtifactRef, Pulled, Pushed, PushTarget, parse_ref, push_target, with_revision
from ilflow_hub.hub.resolve import resolve

__all__ = [
    "PICKLE_SUFFIXES",
    "ArtifactRef",
    "Pulled",
    "PushTarget",
    "Pushed",
    "parse_ref",
    "pull_dataset",
    "pull_model",
    "push_dataset",
    "push_model",
    "push_target",
    "resolve",
    "with_revision",
]
