"""What a push may upload: a folder whose every byte is its own, and, for models, its known files.

The client uploads what a path *points to*: a symlink ``README.md -> ~/secret.txt`` in a
model folder would publish the secret. :func:`check_tree` refuses such a folder before
any request; :func:`known_files` picks the files a model push uploads.
"""

from __future__ import annotations

import fnmatch
import os
import stat
from pathlib import Path

from ilflow_hub.errors import IlflowError

# The files of a model artifact (reward model or policy): weights, JSON configs, the card
# and its figures, and a reward's training log (metrics.jsonl), at the top of the folder. A
# pull downloads the same patterns.
MODEL_FILE_PATTERNS = ("*.safetensors", "*.json", "*.jsonl", "*.md", "*.png")
HUB_CACHE = ".cache/huggingface"  # the client's own bookkeeping, never uploaded


def check_tree(folder: str | os.PathLike, *, what: str, within: tuple[str, ...] | None = None) -> list[str]:
    """The files under ``folder`` (POSIX paths relative to it), refusing a tree that reaches outside it.

    Args:
        folder: the folder to be pushed.
        what: how the message names it ("model", "dataset").
        within: the top-level folders a push uploads from (``()``: the top level's files only,
            a model's); None: everything. What a push leaves out is neither listed nor checked (a
            FIFO in a run's ``logs/`` does not refuse the push of its model).

    Every entry is checked, resolved: a symlink whose target is outside ``folder`` (or
    missing), and anything that is not a regular file or a directory (a FIFO, a socket, a
    device) is refused with one line naming it. A symlink that stays inside is allowed:
    its bytes are the folder's own. Files under ``.cache/huggingface`` are not listed.
    """
    folder = Path(folder)
    root = folder.resolve()
    files = []
    for dirpath, dirnames, filenames in os.walk(folder, followlinks=False):
        if within is not None and Path(dirpath) == folder:
            dirnames[:] = [d for d in dirnames if d in within]  # the subfolders a push leaves out: not walked
        for name in sorted(dirnames) + sorted(filenames):
            path = Path(dirpath) / name
            mode = _mode_within(path, root, what=what)
            if stat.S_ISREG(mode):
                rel = path.relative_to(folder).as_posix()
                if not rel.startswith(HUB_CACHE + "/"):
                    files.append(rel)
    return files


def _mode_within(path: Path, root: Path, *, what: str) -> int:
    """The mode of what ``path`` stands for, refusing a symlink out of ``root`` or a special file."""
    try:
        mode = path.lstat().st_mode
        if stat.S_ISLNK(mode):
            target = path.resolve(strict=True)
            if not target.is_relative_to(root):
                raise IlflowError(f"{path}: a symlink to {target}, outside the {what} folder {root}; refusing to "
                                  "push it (copy the file in, or remove the link)")
            mode = target.stat().st_mode
    except (FileNotFoundError, RuntimeError) as e:  # dangling, or a loop of links
        raise IlflowError(f"{path}: a broken symlink in the {what} folder; refusing to push it") from e
    except OSError as e:
        raise IlflowError(f"{path}: cannot be read ({e.strerror or e}); refusing to push the {what} folder") from e
    if not (stat.S_ISREG(mode) or stat.S_ISDIR(mode)):
        raise IlflowError(f"{path}: not a regular file (a FIFO, socket or device); refusing to push the {what} folder")
    return mode


def known_files(files: list[str]) -> tuple[list[str], list[str]]:
    """Split a model folder's ``files`` into ``(uploaded, skipped)``: uploaded are the top-level
    files matching :data:`MODEL_FILE_PATTERNS`, skipped everything else."""
    uploaded, skipped = [], []
    for f in files:
        top = "/" not in f
        (uploaded if top and any(fnmatch.fnmatchcase(f, p) for p in MODEL_FILE_PATTERNS) else skipped).append(f)
    return uploaded, skipped
