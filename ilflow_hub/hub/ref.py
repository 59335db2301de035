"""Address an artifact: a local path, or a Hub repo id with an optional ``@revision``.

An existing local path always wins and never touches the network; anything else must
look like a Hub id (``name``, ``user/name``, ``user/name@rev``).
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

from ilflow_hub.errors import IlflowError

# The Hub's own rule for each part of a repo id: letters, digits, '-', '_', '.', at most
# 96 characters, no '--' or '..', not starting or ending with '-' or '.'.
_NAME = r"(?![^/@]*(?:--|\.\.))[A-Za-z0-9_](?:[A-Za-z0-9_.\-]{0,94}[A-Za-z0-9_])?"
# A revision is a branch, tag or commit id: git ref characters only, and no part that could
# leave the cache once huggingface_hub writes it as a path (refs/<revision>): no '..', no
# empty or leading/trailing '/', no '.' at the start of a part.
_REVISION = r"(?!.*\.\.)(?!.*//)(?!/)(?!.*/$)(?!\.)(?!.*/\.)[A-Za-z0-9_.\-/]{1,255}"
_HUB_ID = re.compile(rf"(?P<repo_id>(?:{_NAME}/)?{_NAME})(?:@(?P<revision>{_REVISION}))?")


@dataclass(frozen=True)
class ArtifactRef:
    """Where an artifact lives: ``local_path`` for a directory, else ``repo_id`` (+ ``revision``)."""

    local_path: Path | None = None
    repo_id: str | None = None
    revision: str | None = None

    @property
    def is_local(self) -> bool:
        return self.local_path is not None

    def __str__(self) -> str:
        if self.local_path is not None:
            return str(self.local_path)
        return f"{self.repo_id}@{self.revision}" if self.revision else str(self.repo_id)


@dataclass(frozen=True)
class Pulled:
    """An artifact made available locally; ``commit`` pins the Hub commit its files came from."""

    path: Path
    repo_id: str | None = None
    revision: str | None = None
    commit: str | None = None

    @property
    def label(self) -> str:
        """How runs and datasets name the source: the local path, or ``user/name@commit``."""
        return str(self.path) if self.repo_id is None else f"{self.repo_id}@{self.commit}"

    def pin(self) -> dict:
        """The source as recorded in ``run.json`` and JSON output: ``ref`` and ``commit``
        (None for a local folder), plus ``repo_id`` and ``revision`` for a Hub pull."""
        if self.repo_id is None:
            return {"ref": self.label, "commit": None}
        return {"ref": self.label, "repo_id": self.repo_id, "revision": self.revision, "commit": self.commit}


@dataclass(frozen=True)
class Pushed:
    """The outcome of a push: the commit that now holds the files, the repo's URL, and the
    local files that were not uploaded (not part of the artifact)."""

    repo_id: str
    commit: str
    url: str
    skipped: tuple[str, ...] = ()


def parse_ref(ref: str | os.PathLike) -> ArtifactRef:
    """Turn ``ref`` into an :class:`ArtifactRef`; an existing local path always wins.

    Args:
        ref: a path (``str`` or ``PathLike``), or a Hub id ``name``, ``user/name`` or
            ``user/name@revision`` (a branch, tag or commit id). A ``PathLike`` is
            always a path.
    """
    if isinstance(ref, os.PathLike):
        path = Path(ref).expanduser()
        if not path.exists():
            raise IlflowError(f"{path}: no such file or directory")
        return ArtifactRef(local_path=path)
    text = str(ref).strip()
    path = Path(text).expanduser()
    if text and path.exists():
        return ArtifactRef(local_path=path)
    match = _HUB_ID.fullmatch(text)
    if match is None:
        raise IlflowError(f"{text!r}: no such file or Hub id (expected a path or user/name[@revision])")
    return ArtifactRef(repo_id=match["repo_id"], revision=match["revision"])


def require_hub_id(repo_id: str) -> str:
    """Check that ``repo_id`` is a full ``user/name`` id (what a push needs)."""
    match = _HUB_ID.fullmatch(repo_id)
    if match is None or match["revision"] is not None or "/" not in repo_id:
        raise IlflowError(f"{repo_id!r}: not a Hub repo id; expected user/name (no @revision)")
    return repo_id
