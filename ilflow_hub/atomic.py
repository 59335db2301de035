"""Publish outputs atomically: write under a temporary sibling, then rename.

A command that fails half-way leaves nothing at the destination, and a reader never
sees a half-written file or directory.
"""

from __future__ import annotations

import contextlib
import glob
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

from ilflow_hub.errors import IlflowError


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _published_mode(directory: bool) -> int:
    """The mode a plain ``open``/``mkdir`` would give (tempfile's are private: 0600/0700)."""
    return (0o777 if directory else 0o666) & ~_umask()


def _temp_prefix(path: Path) -> str:
    """Temporary siblings carry the writer's pid, so a later writer can tell a dead one's leftovers."""
    return f".{path.name}.{os.getpid()}."


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def clean_stale_temps(path: Path) -> int:
    """Remove the temporary siblings of ``path`` left by writers that died (``kill -9``); returns how many."""
    removed = 0
    if not path.parent.is_dir():
        return 0
    for p in path.parent.glob(f".{glob.escape(path.name)}.*.tmp"):
        parts = p.name[len(path.name) + 2:].split(".")
        if not parts or not parts[0].isdigit() or _alive(int(parts[0])):
            continue  # not ours, or its writer is still at work
        shutil.rmtree(p, ignore_errors=True) if p.is_dir() and not p.is_symlink() else p.unlink(missing_ok=True)
        removed += 1
    return removed


def check_free(path: str | os.PathLike, *, overwrite: bool = False, what: str = "output") -> Path:
    """Return ``path`` as a Path, refusing an existing one unless ``overwrite``, and one that
    cannot be written (its nearest existing ancestor is not a writable directory: a file,
    a read-only filesystem, no permission), before any work is done."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise IlflowError(f"{what} {path} already exists; choose another path or pass --overwrite")
    check_writable(path, what=what)
    return path


def check_writable(path: str | os.PathLike, *, what: str = "output") -> None:
    """Refuse ``path`` if it cannot be created: checked on its nearest existing ancestor."""
    path = Path(path)
    ancestor = path.parent
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise IlflowError(f"{what} {path}: {ancestor} is not a directory")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise IlflowError(f"{what} {path}: cannot write into {ancestor} (read-only filesystem or no permission)")


@contextlib.contextmanager
def atomic_dir(
    path: str | os.PathLike, *, overwrite: bool = False, what: str = "output", create: bool = True
) -> Iterator[Path]:
    """Yield a temporary sibling directory that becomes ``path`` when the block succeeds.

    With ``create=False`` the yielded path does not exist yet (for writers such as
    LeRobot's that insist on creating their root themselves). On any exception the
    temporary directory is removed and ``path`` is untouched.
    """
    path = check_free(path, overwrite=overwrite, what=what)
    path.parent.mkdir(parents=True, exist_ok=True)
    clean_stale_temps(path)
    tmp = Path(tempfile.mkdtemp(prefix=_temp_prefix(path), suffix=".tmp", dir=path.parent))
    if not create:
        tmp.rmdir()
    else:
        tmp.chmod(_published_mode(directory=True))
    try:
        yield tmp
    except OSError as e:  # a full disk or a vanished directory mid-write: say where, leave nothing
        shutil.rmtree(tmp, ignore_errors=True)
        raise IlflowError(f"{what} {path}: could not be written ({e})") from e
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if path.exists():
        old = path.with_name(f".{path.name}.old-{os.getpid()}")
        os.replace(path, old)
        os.replace(tmp, path)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, path)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same directory."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    clean_stale_temps(path)
    fd, tmp = tempfile.mkstemp(prefix=_temp_prefix(path), suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, _published_mode(directory=False))
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    atomic_write_bytes(path, text.encode("utf-8"))
