"""Address a demo set by local path or Hub id, check it, load it."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ilflow_hub.demos import spec
from ilflow_hub.demos.dataset import DemoSet, read_local
from ilflow_hub.hub.resolve import resolve


@dataclass
class Validation:
    """The outcome of checking a dataset against the spec."""

    root: Path
    violations: list[str]
    repo_id: str | None = None
    commit: str | None = None

    @property
    def ok(self) -> bool:
        return not self.violations


def validate(ref: str | Path) -> Validation:
    """Check the dataset at ``ref`` (a path or ``user/name[@rev]``) against the spec."""
    pulled = resolve(ref, kind="dataset")
    return Validation(root=pulled.path, violations=spec.dataset_violations(pulled.path), repo_id=pulled.repo_id,
                      commit=pulled.commit)


def load_demos(ref: str | Path) -> DemoSet:
    """Load a spec-conforming demo set from a local path or a Hub id (pinned to its commit)."""
    pulled = resolve(ref, kind="dataset")
    demos = read_local(pulled.path)
    if pulled.repo_id is not None:
        demos.source, demos.revision, demos.commit = pulled.repo_id, pulled.revision, pulled.commit
    return demos
