"""Address a demo set by local path or Hub id, check it, load it."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ilflow_hub.demos import spec
from ilflow_hub.demos.dataset import DemoSet, read_local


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


def _local_root(ref: str | Path) -> tuple[Path, str | None, str | None, str | None]:
    if Path(ref).exists():  # a local path always wins and never touches the network
        return Path(ref), None, None, None
    from ilflow_hub.hub import parse_ref, pull_dataset

    parsed = parse_ref(str(ref))
    if parsed.local_path is not None:
        return Path(parsed.local_path), None, None, None
    pulled = pull_dataset(str(ref))
    return Path(pulled.path), pulled.repo_id, pulled.revision, pulled.commit


def validate(ref: str | Path) -> Validation:
    """Check the dataset at ``ref`` (a path or ``user/name[@rev]``) against the spec."""
    root, repo_id, _, commit = _local_root(ref)
    return Validation(root=root, violations=spec.dataset_violations(root), repo_id=repo_id, commit=commit)


def load_demos(ref: str | Path) -> DemoSet:
    """Load a spec-conforming demo set from a local path or a Hub id (pinned to its commit)."""
    root, repo_id, revision, commit = _local_root(ref)
    demos = read_local(root)
    if repo_id is not None:
        demos.source, demos.revision, demos.commit = repo_id, revision, commit
    return demos
