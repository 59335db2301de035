"""Talking to the Hub: the endpoint in use, offline mode, and the client's errors as one line.

``huggingface_hub`` reads ``HF_ENDPOINT`` and ``HF_HUB_OFFLINE`` once, at import; these
helpers ask it (never the environment) so they agree with what the client does.
"""

from __future__ import annotations

import contextlib
import os
import shutil
from collections.abc import Iterator
from pathlib import Path

from ilflow_hub.errors import HubError, IlflowError

PUBLIC_ENDPOINT = "https://huggingface.co"


def endpoint() -> str:
    """The Hub URL the client talks to (``HF_ENDPOINT``, default huggingface.co)."""
    from huggingface_hub import constants

    return constants.ENDPOINT


def is_offline() -> bool:
    """Whether the client refuses all network access (``HF_HUB_OFFLINE=1``)."""
    from huggingface_hub import constants

    return constants.is_offline_mode()


@contextlib.contextmanager
def offline() -> Iterator[None]:
    """Make every Hub request inside the block fail with ``OfflineModeIsEnabled``.

    Used around LeRobot's loader when only local files may be read: when a local load
    fails, LeRobot silently falls back to downloading from the Hub, into the same folder.
    The client checks this flag on each request, so flipping it here is enough.
    """
    from huggingface_hub import constants

    before = constants.HF_HUB_OFFLINE
    constants.HF_HUB_OFFLINE = True
    try:
        yield
    finally:
        constants.HF_HUB_OFFLINE = before


@contextlib.contextmanager
def local_read() -> Iterator[None]:
    """Read a local LeRobot dataset with neither the Hub nor a writable Hub cache (``HF_HOME``).

    Offline (see :func:`offline`), and with the ``datasets`` library's Arrow cache in a
    temporary directory: LeRobot's loader converts a dataset's parquet files into Arrow
    files under ``HF_HOME/datasets``, so a read-only or non-directory ``HF_HOME`` failed
    every local read (and LeRobot took the failure for missing files). Tables loaded in the
    block are memory-mapped from those files: read them before it ends (the files are then
    removed; on POSIX an open mapping stays valid).
    """
    import tempfile
    from unittest import mock

    import datasets.config

    with tempfile.TemporaryDirectory(prefix="ilflow-arrow-") as cache, offline(), \
            mock.patch.object(datasets.config, "HF_DATASETS_CACHE", cache):
        yield


@contextlib.contextmanager
def cards_validated_on_endpoint() -> Iterator[None]:
    """Keep ``RepoCard.push_to_hub`` from validating the card on the public Hub.

    huggingface_hub 1.x posts the card to ``https://huggingface.co/api/validate-yaml``
    whatever ``HF_ENDPOINT`` says: with a private endpoint that leaks the card to the
    public host, and without internet the push fails. The commit that uploads the card
    validates the same README.md against ``HF_ENDPOINT`` anyway (``HfApi.create_commit``),
    so with a custom endpoint the pre-check is skipped for the duration of the block.
    """
    if endpoint() == PUBLIC_ENDPOINT:
        yield
        return
    from unittest import mock

    from huggingface_hub.repocard import RepoCard

    with mock.patch.object(RepoCard, "validate", lambda self, repo_type=None: None):
        yield


def local_dir_commit(root: Path, filename: str) -> str | None:
    """The commit huggingface_hub recorded when it downloaded ``filename`` into the local dir
    ``root`` (``.cache/huggingface/download/<file>.metadata``: commit, etag, time); None if there
    is no record or the file changed since."""
    record = root / ".cache" / "huggingface" / "download" / f"{filename}.metadata"
    try:
        commit, _etag, timestamp = record.read_text().splitlines()[:3]
        if (root / filename).stat().st_mtime - 1 > float(timestamp):  # the same 1 s slack huggingface_hub allows
            return None
    except (OSError, ValueError):
        return None
    return commit.strip() or None


def check_local_dir(root: Path | None, filename: str, *, what: str) -> None:
    """Refuse to pull into ``root`` if it holds files that no earlier pull put there (checked by
    ``filename``'s download record), so a pull never mixes a download into someone's folder."""
    if root is not None and root.exists() and not root.is_dir():
        raise IlflowError(f"{root}: exists and is not a directory; choose another directory to pull into")
    if root is not None and root.is_dir() and any(root.iterdir()) and local_dir_commit(root, filename) is None:
        raise IlflowError(f"{root}: exists and is not an earlier pull of a Hub {what}; choose another directory")


DOWNLOAD_RECORDS = Path(".cache") / "huggingface" / "download"  # huggingface_hub's per-file records in a local dir
PULL_RECORD = Path(".cache") / "huggingface" / "ilflow-pull.json"  # ours: which repo and revision the folder holds


@contextlib.contextmanager
def staged_pull(root: Path | None, *, what: str) -> Iterator[Path | None]:
    """Pull into a copy of ``root`` that replaces it only when the block succeeds.

    ``huggingface_hub`` updates a local dir in place: a pull that fails half-way (a dropped
    connection, a full disk) would leave files of two revisions under one download record.
    The copy hard-links the files (the client replaces a file by renaming a new one over it)
    and copies its own records (which it rewrites in place); the files' times are kept, so the
    client still skips the files that did not change. A ``root`` that is a link to a folder
    stays a link; the folder it names is replaced. Where the folder cannot be swapped (the
    working directory is in it, it is a mount point, its parent is not writable) the pull
    works in place: its record of the pull is removed first and written last, so an
    interrupted pull there is refused offline (:func:`earlier_pull`). Yields None (nothing to
    stage) when ``root`` is None.
    """
    if root is None:
        yield None
        return
    from ilflow_hub.atomic import atomic_dir

    real = Path(os.path.realpath(root))
    cwd = Path(os.path.realpath(Path.cwd()))
    if real.is_dir() and (cwd == real or real in cwd.parents or os.path.ismount(real)
                          or not os.access(real.parent, os.W_OK | os.X_OK)):
        (real / PULL_RECORD).unlink(missing_ok=True)
        yield real
        return
    with atomic_dir(real, overwrite=True, what=f"{what} pull into", create=False) as tmp:
        if real.is_dir():
            _stage_copy(real, tmp)
        else:
            tmp.mkdir()
        yield tmp


def _stage_copy(src: Path, dst: Path) -> None:
    def link_or_copy(a: str, b: str) -> None:
        try:
            os.link(a, b)
        except OSError:  # another filesystem below src, or links not allowed
            shutil.copy2(a, b)

    shutil.copytree(src, dst, symlinks=True, copy_function=link_or_copy,
                    ignore=lambda folder, names: [".cache"] if Path(folder) == src else [])
    if (src / ".cache").is_dir() and not (src / ".cache").is_symlink():
        shutil.copytree(src / ".cache", dst / ".cache", symlinks=True)  # rewritten in place: real copies


def _records(root: Path) -> dict[str, Path]:
    """The download records in the local dir ``root``: repo file name → its record."""
    records = root / DOWNLOAD_RECORDS
    if not records.is_dir() or records.is_symlink():
        return {}
    return {r.relative_to(records).as_posix().removesuffix(".metadata"): r for r in sorted(records.rglob("*.metadata"))
            if not r.is_symlink()}


def _record_commit(record: Path) -> str | None:
    try:
        return record.read_text().splitlines()[0].strip() or None
    except (OSError, IndexError, UnicodeDecodeError):
        return None


def check_pulled(root: Path, commit: str, names, *, what: str) -> None:
    """After a pull of ``commit`` into ``root``: every file of ``names`` that the client recorded
    must be recorded at that commit. The client keeps a local file as it is when the Hub does
    not answer for it mid-pull, and still succeeds: the folder would then mix two commits."""
    records = _records(root)
    stale = sorted(n for n in names if n in records and _record_commit(records[n]) != commit)
    if stale:
        raise HubError(f"{what}: the Hub did not answer for {', '.join(stale[:3])} (still the earlier pull's "
                       f"files); pull again")


def write_pull_record(root: Path, repo_id: str, revision: str | None, commit: str) -> None:
    """Note in ``root`` which repo, revision and commit it now holds (read back offline)."""
    import json

    from ilflow_hub.atomic import atomic_write_text

    (root / PULL_RECORD).parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(root / PULL_RECORD, json.dumps({"repo_id": repo_id, "revision": revision, "commit": commit}))


def looks_like_commit(revision: str) -> bool:
    """Whether ``revision`` reads as a (short or full) commit id: 7 to 40 lowercase hex digits."""
    return 7 <= len(revision) <= 40 and all(c in "0123456789abcdef" for c in revision)


def earlier_pull(root: Path, repo_id: str, revision: str, *, what: str) -> str:
    """The commit an earlier pull of ``repo_id@revision`` left whole in the local dir ``root``, for
    a pull that cannot reach the Hub; a one-line error if ``root`` holds another repo or
    revision, or files of several commits (a pull that was interrupted)."""
    import json

    commits = {_record_commit(r) for r in _records(root).values()}
    if not commits:
        raise not_cached(what)
    if len(commits) != 1 or None in commits:
        raise HubError(f"{root}: holds files of several commits (an interrupted pull of {what}); pull it again online")
    [commit] = commits
    try:
        pulled = json.loads((root / PULL_RECORD).read_text())
        held = (pulled["repo_id"], pulled["revision"] or "main", pulled["commit"])
    except (OSError, ValueError, KeyError, TypeError):
        held = None  # a folder pulled before ilflow kept this record: its files say the commit only
    if held is not None and (held[0] != repo_id or held[2] != commit):
        raise HubError(f"{root}: holds {held[0]}@{held[2][:12]}, not {what}; pull it once online")
    if looks_like_commit(revision):
        if not commit.startswith(revision):
            raise HubError(f"{root}: holds commit {commit[:12]}, not {revision}; pull {what} once online")
    elif held is None or held[1] != revision:
        got = "an unrecorded revision" if held is None else f"revision {held[1]!r}"
        raise HubError(f"{root}: holds {got} ({commit[:12]}), not {revision!r}; pull {what} once online")
    return commit


def prune_stale(root: Path, keep: set[str]) -> list[str]:
    """Remove from the local dir ``root`` the files an earlier pull put there that are not in
    ``keep`` (the repo files the pull at hand downloads); their names, sorted.

    ``huggingface_hub`` never deletes in a local dir, so pulling a newer revision over an
    older one kept the files the newer one dropped: LeRobot's loader, which reads every
    ``data/*/*.parquet``, then served another revision's frames. Only files with a download
    record are touched: whatever the user put into the folder stays.
    """
    records_dir = root / DOWNLOAD_RECORDS
    removed = []
    for name, record in _records(root).items():
        if name in keep:
            continue
        target = root / name
        if os.path.realpath(target).startswith(os.path.realpath(root) + os.sep) and not target.is_symlink():
            target.unlink(missing_ok=True)
            _remove_empty_parents(target.parent, root)
        record.unlink()
        record.with_suffix(".lock").unlink(missing_ok=True)
        _remove_empty_parents(record.parent, records_dir)
        removed.append(name)
    return removed


def _remove_empty_parents(folder: Path, stop: Path) -> None:
    while folder != stop and folder.is_relative_to(stop):
        try:
            folder.rmdir()
        except OSError:
            return  # not empty
        folder = folder.parent


def check_file_names(what: str, names: list[str]) -> None:
    """Refuse a repo (``what``: "Hub model user/name") whose file names leave its folder or that
    holds pickle-capable files, from its file list, before anything is downloaded."""
    from ilflow_hub.pickles import is_pickle_capable

    unsafe = [n for n in names if n.startswith("/") or "\\" in n or ":" in n
              or any(part in ("", ".", "..") for part in n.split("/"))]
    if unsafe:
        raise IlflowError(f"{what}: refusing a repo whose file names leave its folder "
                          f"({', '.join(map(repr, unsafe[:3]))})")
    pickles = sorted(filter(is_pickle_capable, names))
    if pickles:
        raise IlflowError(f"{what}: refusing a repo with pickle-capable files ({', '.join(pickles)}); "
                          "ilflow loads safetensors only")


def check_push_branch(api, repo_id: str, revision: str | None, *, repo_type: str = "model") -> None:
    """Refuse a push ``--revision`` that is no branch name to make: an existing tag (a branch of the
    same name beside it leaves ``@NAME`` ambiguous: git reads the tag) or what reads as a commit id."""
    if revision in (None, "main"):
        return
    if looks_like_commit(revision):
        raise IlflowError(f"--revision {revision}: reads as a commit id; name a branch to push to")
    tags = {t.name for t in api.list_repo_refs(repo_id, repo_type=repo_type).tags}
    if revision in tags:
        raise IlflowError(f"--revision {revision}: {repo_id} has a tag of that name; a branch beside it would "
                          f"make @{revision} ambiguous: name another branch")


def not_cached(what: str) -> HubError:
    """The error for an artifact that must come from the cache but is not there."""
    if is_offline():
        return HubError(
            f"{what} is not in the local cache and the network is off (HF_HUB_OFFLINE=1); pull it once online"
        )
    return HubError(f"{what} is not in the local cache and the Hub at {endpoint()} is unreachable")


@contextlib.contextmanager
def hub_errors(repo_id: str, *, kind: str, revision: str | None = None, pushing: bool = False) -> Iterator[None]:
    """Re-raise the client's errors about ``repo_id`` as one-line :class:`HubError` s.

    Args:
        repo_id: the repo the block works on.
        kind: ``"model"`` or ``"dataset"``, for the message.
        revision: the revision asked for, for the message.
        pushing: the block writes to the Hub (offline then means "cannot push", not "not cached").
    """
    import httpx
    from huggingface_hub import errors as hf

    what = f"Hub {kind} {repo_id}"
    try:
        yield
    except HubError:
        raise
    except hf.RevisionNotFoundError as e:
        raise HubError(f"{what} has no revision {revision or 'main'!r} at {endpoint()}") from e
    except hf.GatedRepoError as e:
        raise HubError(f"Hub repo {repo_id} is gated: accept its conditions on {endpoint()} and set HF_TOKEN") from e
    except hf.RepositoryNotFoundError as e:
        raise HubError(f"Hub repo {repo_id} not found at {endpoint()}") from e
    except hf.RemoteEntryNotFoundError as e:
        raise HubError(f"{what}: a file is missing on the Hub at {endpoint()} ({first_line(e)})") from e
    except (hf.LocalEntryNotFoundError, hf.OfflineModeIsEnabled, httpx.TransportError) as e:
        if not pushing:
            raise not_cached(what) from e
        if is_offline():
            raise HubError(f"cannot push {what}: the network is off (HF_HUB_OFFLINE=1)") from e
        raise HubError(f"cannot push {what}: {_host_of(e)} is unreachable ({type(e).__name__})") from e
    except hf.HfHubHTTPError as e:
        raise HubError(f"{what}: the Hub at {endpoint()} refused the request ({first_line(e)})") from e
    except hf.HFValidationError as e:  # an id the client's own rules refuse (ours let it through)
        raise HubError(f"{repo_id!r}: not a valid Hub repo id ({first_line(e)})") from e


def _host_of(error: BaseException) -> str:
    """The server a failed request went to (not always the endpoint: see cards_validated_on_endpoint)."""
    try:
        url = error.request.url  # httpx errors carry their request; OfflineModeIsEnabled does not
    except (AttributeError, RuntimeError):
        return f"the Hub at {endpoint()}"
    return f"the Hub at {endpoint()}" if str(url).startswith(endpoint()) else f"{url.scheme}://{url.host}"


def first_line(error: BaseException) -> str:
    """The first non-empty line of an error's message (client errors run to many lines)."""
    lines = [line.strip() for line in str(error).splitlines() if line.strip()]
    return lines[0] if lines else type(error).__name__
