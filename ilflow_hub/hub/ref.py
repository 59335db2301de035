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
# 96 characters, no '--' or '..', not starting or ending with '-' or '.', not ending in '.git'.
_NAME = r"(?![^/@]*(?:--|\.\.))(?![^/@]*\.git(?:$|[/@]))[A-Za-z0-9_](?:[A-Za-z0-9_.\-]{0,94}[A-Za-z0-9_])?"
# A revision is a branch, tag or commit id: git ref characters only, and no part that could
# leave the cache once huggingface_hub writes it as a path (refs/<revision>): no '..', no
# empty or leading/trailing '/', no '.' at the start of a part.
_REVISION = r"(?!.*\.\.)(?!.*//)(?!/)(?!.*/$)(?!\.)(?!.*/\.)[A-Za-z0-9_.\-/]{1,255}"
_HUB_ID = re.compile(rf"(?P<repo_id>(?:{_NAME}/)?{_NAME})(?:@(?P<revision>{_REVISION}))?")


# What only a local file is named like (a Hub repo id has no such ending): a ref that ends so and
# does not exist is a missing file, not a Hub id.
FILE_SUFFIXES = frozenset({".zip", ".npz", ".npy", ".pt", ".pth", ".pkl", ".pickle", ".json", ".jsonl", ".safetensors",
                           ".parquet", ".h5", ".hdf5", ".csv", ".txt", ".tar", ".gz"})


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


def published(pin: dict) -> dict:
    """``pin`` as an artifact that may be pushed records it: a Hub source as it is (id and
    commit), a local one by its folder's name only, marked ``local``: a pushed model card or
    config must not publish where its user keeps files (``/home/alice/...``). The run's own
    ``run.json`` keeps the full pin: that is what it reloads from.

    Args:
        pin: a ``ref``/``commit`` dict as :meth:`Pulled.pin` writes it, maybe with ``path``
            (a run's reward, relative to the run) and fields of its own (``episodes``).
    """
    if pin.get("repo_id") is not None:
        return dict(pin)
    kept = {k: v for k, v in pin.items() if k not in ("ref", "path")}
    return {"ref": local_name(pin["ref"]), **kept, "local": True}


def local_name(path: str | os.PathLike) -> str:
    """A local folder's name, as artifacts that may be pushed name it (see :func:`published`)."""
    return Path(path).resolve().name or str(path)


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
    if path.suffix.lower() in FILE_SUFFIXES or text.startswith(("./", "../", "/", "~")):
        # a mistyped local path: never a Hub request that sends its name
        raise IlflowError(f"{text}: no such file or directory")
    match = _HUB_ID.fullmatch(text)
    if match is None:
        if re.search(r"^[^@]*\.git(?:@|$)", text):  # pasted from a git URL
            raise IlflowError(f"{text!r}: a Hub repo id has no .git ending; give user/name[@revision]")
        raise IlflowError(f"{text!r}: no such file or Hub id (expected a path or user/name[@revision])")
    return ArtifactRef(repo_id=match["repo_id"], revision=match["revision"])


def require_hub_id(repo_id: str) -> str:
    """Check that ``repo_id`` is a full ``user/name`` id (what a push needs)."""
    match = _HUB_ID.fullmatch(repo_id)
    if match is None or match["revision"] is not None or "/" not in repo_id:
        raise IlflowError(f"{repo_id!r}: not a Hub repo id; expected user/name (no @revision)")
    return repo_id


def check_revision(revision: str) -> str:
    """Check that ``revision`` (a ``--revision``) is a branch, tag or commit id that stays in the cache."""
    if re.fullmatch(_REVISION, revision) is None:
        raise IlflowError(f"--revision {revision!r}: not a branch, tag or commit id")
    return revision


def with_revision(ref: str, revision: str | None) -> str:
    """``ref`` with a ``--revision`` folded in as ``@revision``, the one spelling the resolver reads.

    Args:
        ref: a Hub id ``user/name`` or ``user/name@revision``.
        revision: a branch, tag or commit id, or None (``ref`` is returned as is).

    A ref whose own ``@revision`` differs from ``revision``, or a local path, is refused
    with one line.
    """
    if revision is None:
        return ref
    check_revision(revision)
    if Path(ref).expanduser().exists():
        raise IlflowError(f"{ref}: a local directory has no revision; --revision {revision} is for a Hub id")
    match = _HUB_ID.fullmatch(ref)
    if match is None:
        raise IlflowError(f"{ref!r}: not a Hub id (expected user/name[@revision])")
    if match["revision"] not in (None, revision):
        raise IlflowError(f"{ref} names revision {match['revision']!r} and --revision says {revision!r}; give one")
    return f"{match['repo_id']}@{revision}"


@dataclass(frozen=True)
class PushTarget:
    """Where a push goes: ``repo_id`` (and the ``revision`` its ``@`` named), from the folder ``path``.

    ``old_order`` is True when the arguments came as ``PATH REPO`` (the order before
    ``REPO PATH``, kept for one release).
    """

    repo_id: str
    revision: str | None
    path: Path
    old_order: bool = False


def _is_repo_id(text: str) -> bool:
    match = _HUB_ID.fullmatch(text)
    return match is not None and "/" in match["repo_id"]


def push_target(first: str, second: str) -> PushTarget:
    """Read a push's two arguments: ``REPO PATH`` (as ``hf upload``), or the deprecated ``PATH REPO``.

    Args:
        first, second: the arguments as given. ``REPO`` is a full Hub id
            ``user/name[@revision]``; ``PATH`` an existing local directory.

    The order is the one under which both fit. Where both orders fit (two existing
    directories, each also spelled like a repo id) the call is refused as ambiguous, with
    the way out: ``./`` before the directory, which no repo id starts with.
    """
    def is_dir(text: str) -> bool:
        return bool(text) and Path(text).expanduser().is_dir()

    new = _is_repo_id(first) and is_dir(second)
    old = is_dir(first) and _is_repo_id(second)
    if new and old:
        raise IlflowError(f"{first!r} and {second!r} are each a local directory and a Hub repo id: write the "
                          f"directory as ./{second} (REPO PATH)")
    if new or old:
        repo, path = (first, second) if new else (second, first)
        match = _HUB_ID.fullmatch(repo)
        return PushTarget(match["repo_id"], match["revision"], Path(path).expanduser(), old_order=old)
    if is_dir(second):
        raise IlflowError(f"{first!r}: not a Hub repo id; expected REPO PATH, REPO as user/name")
    if is_dir(first) and not _is_repo_id(second):
        raise IlflowError(f"{second!r}: not a Hub repo id; expected REPO PATH, REPO as user/name")
    if _is_repo_id(first):
        raise IlflowError(f"{second}: no such directory (expected REPO PATH: a Hub repo id, then a local directory)")
    raise IlflowError(f"neither {first!r} nor {second!r} is a local directory (expected REPO PATH: a Hub repo id "
                      "user/name, then a local directory)")
