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


@contextlib.contextmanager
def staged_pull(root: Path | None, *, what: str) -> Iterator[Path | None]:
    """Pull into a copy of ``root`` that replaces it only when the block succeeds.

    ``huggingface_hub`` updates a local dir in place: a pull that fails half-way (a dropped
    connection, a full disk) would leave files of two revisions under one download record.
    The copy keeps the files' times, so the client still skips the files that did not change.
    A ``root`` that is a link to a folder stays a link; the folder it names is replaced.
    Yields None (nothing to stage) when ``root`` is None.
    """
    if root is None:
        yield None
        return
    from ilflow_hub.atomic import atomic_dir

    real = Path(os.path.realpath(root))
    with atomic_dir(real, overwrite=True, what=f"{what} pull into", create=False) as tmp:
        if real.is_dir():
            shutil.copytree(real, tmp, symlinks=True)
        else:
            tmp.mkdir()
        yield tmp


def prune_stale(root: Path, keep: set[str]) -> list[str]:
    """Remove from the local dir ``root`` the files an earlier pull put there that are not in
    ``keep`` (the repo files the pull at hand downloads); their names, sorted.

    ``huggingface_hub`` never deletes in a local dir, so pulling a newer revision over an
    older one kept the files the newer one dropped: LeRobot's loader, which reads every
    ``data/*/*.parquet``, then served another revision's frames. Only files with a download
    record are touched: whatever the user put into the folder stays.
    """
    records = root / ".cache" / "huggingface" / "download"
    if not records.is_dir() or records.is_symlink():
        return []
    removed = []
    for record in sorted(records.rglob("*.metadata")):
        name = record.relative_to(records).as_posix().removesuffix(".metadata")
        if name in keep or record.is_symlink():
            continue
        target = root / name
        if os.path.realpath(target).startswith(os.path.realpath(root) + os.sep) and not target.is_symlink():
            target.unlink(missing_ok=True)
            _remove_empty_parents(target.parent, root)
        record.unlink()
        record.with_suffix(".lock").unlink(missing_ok=True)
        _remove_empty_parents(record.parent, records)
        removed.append(name)
    return removed


def _remove_empty_parents(folder: Path, stop: Path) -> None:
    while folder != stop and folder.is_relative_to(stop):
        try:
            folder.rmdir()
        except OSError:
            return  # not empty
        folder = folder.parent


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
