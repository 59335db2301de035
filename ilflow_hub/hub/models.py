"""Model artifacts (reward models, policies) on the Hub, through ``huggingface_hub``.

A model is a folder of safetensors + JSON + a model card. Pulls never fetch a file that
can carry a pickle, and refuse a repo that has one.
"""

from __future__ import annotations

import os
from pathlib import Path

from ilflow_hub.errors import HubError, IlflowError
from ilflow_hub.hub.client import (check_file_names, check_local_dir, check_pulled, check_push_branch,
                                   earlier_pull, hub_errors, is_offline, not_cached, prune_stale,
                                   staged_pull, write_pull_record)
from ilflow_hub.hub.ref import Pulled, Pushed, parse_ref, require_hub_id
from ilflow_hub.hub.upload import MODEL_FILE_PATTERNS, check_tree, known_files
from ilflow_hub.pickles import PICKLE_SUFFIXES, is_pickle_capable  # what torch/pickle can run code from

DEFAULT_ALLOW_PATTERNS = MODEL_FILE_PATTERNS
CARD_FILE = "README.md"


def pull_model(ref: str | os.PathLike, *, allow_patterns=DEFAULT_ALLOW_PATTERNS,
               local_dir: str | os.PathLike | None = None) -> Pulled:
    """Make the model at ``ref`` available locally; a Hub pull is pinned to its commit.

    Args:
        ref: a local folder, or ``user/name[@revision]`` on the Hub.
        allow_patterns: glob patterns of the repo files to download.
        local_dir: download into this folder (``hf download --local-dir``'s layout); if None,
            into the Hub cache. A later pull replaces the folder whole, and only once it
            succeeded: files the new revision dropped are gone, files the user added stay. A
            folder that holds files no earlier pull put there is refused.

    A local folder is returned as is. On the Hub the repo's file list is checked first
    and a repo with pickle-capable files is refused; offline (or with the Hub
    unreachable) the local cache answers, or an earlier pull into ``local_dir`` if it holds
    that repo and revision, whole (:func:`~ilflow_hub.hub.client.earlier_pull`).
    """
    ref = parse_ref(ref)
    if ref.is_local:
        return Pulled(path=ref.local_path)

    local_dir = Path(local_dir).expanduser() if local_dir is not None else None
    check_local_dir(local_dir, "config.json", what="model")
    what = f"Hub model {ref.repo_id}" + ("" if ref.revision is None else f"@{ref.revision}")
    info = _listing(ref)
    if info is None and local_dir is not None:  # offline or unreachable: what an earlier pull left answers
        if not local_dir.is_dir():
            raise not_cached(what)
        commit = earlier_pull(local_dir, ref.repo_id, ref.revision or "main", what=what)
        return Pulled(path=local_dir, repo_id=ref.repo_id, revision=ref.revision, commit=commit)
    from huggingface_hub import snapshot_download as snapshot

    ignore_patterns = [f"*{s}" for s in PICKLE_SUFFIXES]  # never on disk, whatever the patterns
    if local_dir is None:  # the Hub cache (or, offline, what it holds)
        with hub_errors(ref.repo_id, kind="model", revision=ref.revision):
            path = Path(snapshot(ref.repo_id, revision=ref.revision, allow_patterns=list(allow_patterns),
                                 ignore_patterns=ignore_patterns))
        _check_some_files(ref.repo_id, path, allow_patterns)
        return Pulled(path=path, repo_id=ref.repo_id, revision=ref.revision, commit=path.name)  # .../snapshots/<commit>
    from huggingface_hub.utils import filter_repo_objects

    keep = set(filter_repo_objects([s.rfilename for s in info.siblings or []], allow_patterns=list(allow_patterns),
                                   ignore_patterns=ignore_patterns))
    with staged_pull(local_dir, what="model") as into:  # the folder changes only if the pull succeeds
        prune_stale(into, keep)
        with hub_errors(ref.repo_id, kind="model", revision=ref.revision):
            # the files of the commit just listed, even if the branch moves meanwhile
            snapshot(ref.repo_id, revision=info.sha, allow_patterns=list(allow_patterns),
                     ignore_patterns=ignore_patterns, local_dir=into)
        _check_some_files(ref.repo_id, into, allow_patterns)
        check_pulled(into, info.sha, keep, what=what)
        write_pull_record(into, ref.repo_id, ref.revision, info.sha)
    return Pulled(path=local_dir, repo_id=ref.repo_id, revision=ref.revision, commit=info.sha)


def _listing(ref):
    """The repo's file list at the revision (checked: no pickle-capable files, no names that leave
    the folder), or None offline or with the Hub unreachable."""
    import httpx
    from huggingface_hub import HfApi

    if is_offline():
        return None
    with hub_errors(ref.repo_id, kind="model", revision=ref.revision):
        try:
            info = HfApi().model_info(ref.repo_id, revision=ref.revision)
        except httpx.TransportError:
            return None  # unreachable: the cache may still have it
    check_file_names(f"Hub model {ref.repo_id}", [s.rfilename for s in info.siblings or []])
    return info


def _check_some_files(repo_id: str, path: Path, allow_patterns) -> None:
    if not path.is_dir() or not any(p.name != ".cache" for p in path.iterdir()):
        raise HubError(f"Hub model {repo_id} has no files matching {', '.join(allow_patterns)}")


def push_model(
    folder: str | os.PathLike,
    repo_id: str,
    *,
    revision: str | None = None,
    private: bool = False,
    commit_message: str | None = None,
    card: str | None = None,
    replace: dict[str, bytes] | None = None,
) -> Pushed:
    """Upload the model ``folder`` to the Hub repo ``repo_id`` (created if missing).

    Args:
        folder: a local model folder (safetensors + JSON + card); no pickle-capable files.
        repo_id: ``user/name``.
        revision: the branch to commit to (created from ``main`` if missing); ``main`` if None.
        private: create the repo private (an existing repo keeps its visibility).
        commit_message: defaults to "Upload <folder name> with ilflow-hub".
        card: the ``README.md`` to upload in place of the folder's own (the folder is not
            changed), e.g. a model card that names ``repo_id``; None uploads the folder's.
        replace: other top-level files to upload with these contents instead of the folder's
            (the folder is not changed), e.g. a config with a local path taken out.

    Only the artifact's known files are uploaded: the top-level ``*.safetensors``,
    ``*.json``, ``*.md`` and ``*.png`` (:data:`~ilflow_hub.hub.upload.MODEL_FILE_PATTERNS`,
    what a pull downloads); any other file is left out and named in ``Pushed.skipped``.
    A folder with a symlink that leads outside it, or a special file, is refused before
    any request (:func:`~ilflow_hub.hub.upload.check_tree`).

    The repo's files a pull downloads that this push does not hold (dropped since the last push)
    are deleted in the same commit, so the revision holds this artifact alone. Unchanged files
    are not uploaded again; if nothing changed, no commit is made and the current head is returned.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise IlflowError(f"{folder}: not a model folder (no such directory)")
    require_hub_id(repo_id)
    local = check_tree(folder, what="model", within=())  # a model is its top-level files
    pickles = sorted(filter(is_pickle_capable, local))
    if pickles:
        raise IlflowError(f"{folder}: refusing to push pickle-capable files ({', '.join(pickles)}); save safetensors")
    uploaded, skipped = known_files(local)
    skipped += sorted(f"{d.name}/" for d in folder.iterdir() if d.is_dir() and d.name != ".cache")  # not walked
    if not uploaded:
        raise IlflowError(f"{folder}: no model files to push (none of {', '.join(MODEL_FILE_PATTERNS)})")

    import fnmatch

    from huggingface_hub import CommitOperationAdd, CommitOperationDelete, HfApi

    operations = [CommitOperationAdd(path_in_repo=f, path_or_fileobj=str(folder / f)) for f in uploaded
                  if not (card is not None and f == CARD_FILE) and f not in (replace or {})]
    if card is not None:
        operations.append(CommitOperationAdd(path_in_repo=CARD_FILE, path_or_fileobj=card.encode()))
    operations += [CommitOperationAdd(path_in_repo=f, path_or_fileobj=data) for f, data in (replace or {}).items()
                   if f in uploaded]
    api = HfApi()
    with hub_errors(repo_id, kind="model", revision=revision, pushing=True):
        if is_offline():
            raise HubError(f"cannot push Hub model {repo_id}: the network is off (HF_HUB_OFFLINE=1)")
        url = api.create_repo(repo_id, private=private, exist_ok=True)
        check_push_branch(api, repo_id, revision)
        if revision not in (None, "main"):
            api.create_branch(repo_id, branch=revision, exist_ok=True)
        # what a pull would bring back that this push does not hold (a file dropped since the last
        # push, another artifact's on a branch made from main): deleted in the same commit
        sent = {op.path_in_repo for op in operations}
        stale = [f for f in api.list_repo_files(repo_id, revision=revision)
                 if f not in sent and any(fnmatch.fnmatchcase(f, p) for p in MODEL_FILE_PATTERNS)]
        commit = api.create_commit(  # exactly the files checked above; unchanged ones are not sent again
            repo_id,
            operations + [CommitOperationDelete(path_in_repo=f) for f in stale],
            revision=revision,
            commit_message=commit_message or f"Upload {folder.name} with ilflow-hub",
        )
    return Pushed(repo_id=repo_id, commit=commit.oid, url=str(url), skipped=tuple(skipped))
