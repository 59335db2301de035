"""LeRobot datasets on the Hub, through LeRobot's own ``push_to_hub`` and loader.

LeRobot picks a dataset's revision from its codebase-version tag (``v3.0``), which its
``push_to_hub`` sets; a pull records the commit that tag (or the asked-for revision)
resolved to.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

from ilflow_hub.errors import HubError, IlflowError
from ilflow_hub.hub.client import (
    cards_validated_on_endpoint,
    check_file_names,
    check_pulled,
    earlier_pull,
    check_local_dir,
    endpoint,
    first_line,
    hub_errors,
    is_offline,
    local_read,
    not_cached,
    prune_stale,
    staged_pull,
    write_pull_record,
)
from ilflow_hub.hub.ref import ArtifactRef, Pulled, Pushed, parse_ref, require_hub_id
from ilflow_hub.hub.upload import check_tree


DATASET_PARTS = ("meta", "data", "videos")  # what LeRobot's loader reads, and all a push uploads but the card


def pull_dataset(ref: str | os.PathLike, *, root: str | os.PathLike | None = None) -> Pulled:
    """Make the LeRobot dataset at ``ref`` available locally, pinned to its Hub commit.

    Args:
        ref: a local dataset folder (returned as is), or ``user/name[@revision]``; without
            a revision LeRobot's rule applies (the ``v3.0`` tag).
        root: download into this folder; if None, into LeRobot's revision-safe cache under
            ``$HF_LEROBOT_HOME/hub``. A later pull replaces the folder whole, and only once it
            succeeded: files the new revision dropped are gone (LeRobot's loader reads every
            ``data/*/*.parquet`` it finds), files the user added stay.

    Offline (or with the Hub unreachable) the cache, or an earlier pull into ``root``,
    answers; the pulled folder is then the one recorded at that earlier pull.
    """
    ref = parse_ref(ref)
    if ref.is_local:
        return Pulled(path=ref.local_path)

    import httpx

    root = Path(root) if root is not None else None
    check_local_dir(root, "meta/info.json", what="dataset")
    if not is_offline():
        try:  # the folder changes only if the pull succeeds; the client's errors are one line inside it
            with staged_pull(root, what="dataset") as into, \
                    hub_errors(ref.repo_id, kind="dataset", revision=ref.revision):
                try:
                    pulled = _pull_online(ref, into)
                except httpx.TransportError as e:
                    raise _Unreachable from e
            return pulled if root is None else dataclasses.replace(pulled, path=root)
        except _Unreachable:
            pass  # fall back on what an earlier pull left
    with hub_errors(ref.repo_id, kind="dataset", revision=ref.revision):
        return _pull_cached(ref, root)


class _Unreachable(Exception):
    """The Hub did not answer during a pull: the staged copy is dropped and the cache answers."""


def _load(repo_id: str, **kwargs):
    """LeRobot's loader, with "not a LeRobot dataset" and version errors as one line."""
    from huggingface_hub.errors import LocalEntryNotFoundError
    from lerobot.datasets.dataset_metadata import CODEBASE_VERSION
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.datasets.utils import CompatibilityError

    where = f"{kwargs['root']}" if kwargs.get("root") else f"Hub dataset {repo_id}"
    try:
        return LeRobotDataset(repo_id, video_backend="pyav", **kwargs)
    except LocalEntryNotFoundError:
        raise  # not cached: hub_errors says so
    except FileNotFoundError as e:
        raise HubError(f"{where} is not a LeRobot dataset (no {Path(e.filename or 'meta/info.json').name})") from e
    except CompatibilityError as e:
        raise HubError(f"{where} was written by another LeRobot codebase version; this needs {CODEBASE_VERSION}") from e


def _pull_online(ref: ArtifactRef, root: Path | None) -> Pulled:
    from lerobot.datasets.dataset_metadata import CODEBASE_VERSION
    from lerobot.datasets.utils import get_safe_version

    revision = ref.revision
    if revision is None:
        try:
            revision = get_safe_version(ref.repo_id, CODEBASE_VERSION)
        except RuntimeError as e:  # LeRobot's "no codebase version tag"
            raise HubError(
                f"Hub dataset {ref.repo_id} has no LeRobot version tag ({CODEBASE_VERSION}); "
                "push it with LeRobot's push_to_hub, or name a revision with @"
            ) from e
    from huggingface_hub import HfApi

    info = HfApi().dataset_info(ref.repo_id, revision=revision)
    names = [s.rfilename for s in info.siblings or []]
    check_file_names(f"Hub dataset {ref.repo_id}", names)
    # force_cache_sync: a pull fetches the revision's current files even when a copy is
    # on disk (LeRobot would otherwise load any local copy without asking the Hub).
    if root is None:  # LeRobot's cache, by the revision's name (so that offline the name finds it)
        dataset = _load(ref.repo_id, root=None, revision=revision, force_cache_sync=True)
        path = Path(dataset.root)
        commit = path.name if path.parent.name == "snapshots" else None  # .../snapshots/<commit>
        return Pulled(path=path, repo_id=ref.repo_id, revision=revision, commit=commit)
    prune_stale(root, set(names))  # huggingface_hub never deletes in a local dir: drop what this commit lacks
    _load(ref.repo_id, root=root, revision=info.sha, force_cache_sync=True)  # the commit just listed
    what = f"Hub dataset {ref.repo_id}@{revision}"
    check_pulled(root, info.sha, [n for n in names if n.split("/")[0] in ("meta", "data", "videos")], what=what)
    write_pull_record(root, ref.repo_id, revision, info.sha)
    return Pulled(path=root, repo_id=ref.repo_id, revision=revision, commit=info.sha)


def _pull_cached(ref: ArtifactRef, root: Path | None) -> Pulled:
    from huggingface_hub import try_to_load_from_cache
    from lerobot.datasets.dataset_metadata import CODEBASE_VERSION
    from lerobot.utils.constants import HF_LEROBOT_HUB_CACHE

    what = f"Hub dataset {ref.repo_id}"
    revision = ref.revision or CODEBASE_VERSION
    if root is not None:
        if not root.is_dir():
            raise not_cached(what)
        commit = earlier_pull(root, ref.repo_id, revision, what=f"{what}@{revision}")
        with local_read():
            dataset = _load(ref.repo_id, root=root)
        return Pulled(path=Path(dataset.root), repo_id=ref.repo_id, revision=revision, commit=commit)
    cached = try_to_load_from_cache(
        ref.repo_id, "meta/info.json", cache_dir=HF_LEROBOT_HUB_CACHE, revision=revision, repo_type="dataset"
    )
    if not isinstance(cached, str):
        raise not_cached(f"{what}@{revision}")
    commit = Path(cached).parents[1].name  # .../snapshots/<commit>/meta/info.json
    with local_read():
        dataset = _load(ref.repo_id, revision=commit)
    return Pulled(path=Path(dataset.root), repo_id=ref.repo_id, revision=revision, commit=commit)


def push_dataset(root: str | os.PathLike, repo_id: str, *, private: bool = False, card: dict | None = None) -> Pushed:
    """Upload the LeRobot dataset at ``root`` with LeRobot's own ``push_to_hub``.

    Args:
        root: a finalized LeRobot v3.0 dataset folder.
        repo_id: ``user/name``; created if missing.
        private: create the repo private (an existing repo keeps its visibility).
        card: ``tags`` and fields of LeRobot's dataset-card template (``dataset_description``,
            ``paper``, ``citation_bibtex``...), e.g. :func:`ilflow_hub.demos.card.card_fields`.

    LeRobot uploads the dataset's ``meta/``, ``data/`` and ``videos/`` and a dataset card to
    ``main`` and moves the ``v3.0`` tag there; the returned commit is the one the tag points
    to. Other files of the folder (notes, a ``.env``) are not uploaded; the repo's dataset
    files that the folder no longer holds are deleted first. A folder with a symlink that
    leads outside it, a special file, or a pickle-capable file in its dataset parts is refused
    before any request (:func:`~ilflow_hub.hub.upload.check_tree`).
    """
    root = Path(root)
    if not (root / "meta" / "info.json").is_file():
        raise IlflowError(f"{root}: not a LeRobot dataset (no meta/info.json)")
    require_hub_id(repo_id)
    shared = [f for f in check_tree(root, what="dataset", within=DATASET_PARTS) if f.split("/")[0] in DATASET_PARTS]
    from ilflow_hub.pickles import is_pickle_capable

    pickles = sorted(filter(is_pickle_capable, shared))
    if pickles:
        raise IlflowError(f"{root}: refusing to push pickle-capable files ({', '.join(pickles[:3])}); a pull refuses them")
    if is_offline():
        raise HubError(f"cannot push Hub dataset {repo_id}: the network is off (HF_HUB_OFFLINE=1)")

    from huggingface_hub import HfApi
    from huggingface_hub.errors import OfflineModeIsEnabled
    from lerobot.datasets.dataset_metadata import CODEBASE_VERSION

    # Only what is on disk may be read: a dataset with missing files must be an error,
    # not a download from the Hub into `root`.
    try:
        with local_read():
            dataset = _load(repo_id, root=root)
    except OfflineModeIsEnabled as e:
        raise IlflowError(f"{root}: incomplete LeRobot dataset (files are missing); finalize() it before pushing") from e
    except HubError as e:
        raise IlflowError(str(e)) from e
    except Exception as e:  # a corrupt file: LeRobot's own error, on one line
        raise IlflowError(f"{root}: LeRobot could not load the dataset ({type(e).__name__}: {first_line(e)})") from e

    from huggingface_hub import CommitOperationDelete

    with hub_errors(repo_id, kind="dataset", pushing=True), cards_validated_on_endpoint():
        card = dict(card or {})
        api = HfApi()
        # the repo's dataset files this push does not hold (a parquet file dropped since the last
        # push): LeRobot's loader would read them beside the new ones, so they go first (the
        # v3.0 tag, which readers follow, still names the old commit until the push moves it)
        stale = [] if not api.repo_exists(repo_id, repo_type="dataset") else [
            f for f in api.list_repo_files(repo_id, repo_type="dataset")
            if f.split("/")[0] in DATASET_PARTS and f not in shared]
        if stale:
            api.create_commit(repo_id, [CommitOperationDelete(path_in_repo=f) for f in stale], repo_type="dataset",
                              commit_message=f"Remove {len(stale)} file(s) the new push of {root.name} does not hold")
        dataset.push_to_hub(private=private, tags=card.pop("tags", None),
                            allow_patterns=[f"{part}/*" for part in DATASET_PARTS], **card)
        commit = HfApi().dataset_info(repo_id, revision=CODEBASE_VERSION).sha
    return Pushed(repo_id=repo_id, commit=commit, url=f"{endpoint()}/datasets/{repo_id}")
