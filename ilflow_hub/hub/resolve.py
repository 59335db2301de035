"""The one resolver: a local path or ``user/name[@rev]`` → a local folder and its pin.

Every command that takes an artifact (demo sets, reward models, policies, the LeRobot
plugin) goes through :func:`resolve`. An existing local path always wins and never
constructs a Hub request (:func:`~ilflow_hub.hub.ref.parse_ref`); a Hub id is pulled
safetensors/JSON-only and pinned to the commit it resolved.
"""

from __future__ import annotations

import os
from typing import Literal

from ilflow_hub.hub.ref import Pulled


def resolve(ref: str | os.PathLike, *, kind: Literal["model", "dataset"], root: str | os.PathLike | None = None
            ) -> Pulled:
    """Make the artifact at ``ref`` available locally.

    Args:
        ref: a local folder, or ``user/name[@revision]`` on the Hub.
        kind: ``model`` (reward models and policies, through ``huggingface_hub``) or
            ``dataset`` (LeRobot datasets, through LeRobot's loader).
        root: download into this folder (replaced whole by a later pull) instead of the
            cache (models: the Hub cache; datasets: LeRobot's).

    Returns:
        :class:`Pulled`: ``path``; for a Hub pull also ``repo_id``, ``revision`` and
        ``commit``; ``label`` and ``pin()`` say how to record it.
    """
    if kind == "model":
        from ilflow_hub.hub.models import pull_model

        return pull_model(ref, local_dir=root)
    if kind == "dataset":
        from ilflow_hub.hub.datasets import pull_dataset

        return pull_dataset(ref, root=root)
    raise ValueError(f"kind must be 'model' or 'dataset', got {kind!r}")
