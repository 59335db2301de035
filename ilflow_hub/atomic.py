"""Publish outputs atomically: write under a temporary sibling, then rename.

A command that fails half-way leaves nothing at the destination, and a reader never
sees a half-written file or directory.
"""

from __future__ import annotations

import contextlib
import functools
import glob
import os
import shutil
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path

from ilflow_hub.errors import IlflowError


_UMASK_LOCK = threading.Lock()


def current_umask() -> int:
    """The process's umask, read without changing it where the OS tells it (Linux's ``/proc``).

    The only portable way to read it, ``os.umask(0)`` then back, sets it process-wide for a
    moment: a file another thread creates meanwhile (TensorBoard's and Rerun's writers run
    beside training) would be created world-writable. That fallback runs under a lock, so at
    least our own callers never interleave.
    """
    try:
        with open("/proc/self/status", encoding="ascii", errors="replace") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    with _UMASK_LOCK:
        mask = os.umask(0o077)  # the safe value while it is out, should a thread create a file now
        os.umask(mask)
    return mask


def published_mode(directory: bool) -> int:
    """The mode a plain ``open``/``mkdir`` would give under the user's umask (0644/0755 under
    022, 0600/0700 under 077), for outputs written through private temporaries (tempfile's
    are 0600/0700 whatever the umask)."""
    return (0o777 if directory else 0o666) & ~current_umask()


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


def recover_replaced(path: Path) -> bool:
    """Put back the output a writer that died between its two renames had moved aside
    (``.NAME.old-PID`` while ``NAME`` is missing, see :func:`atomic_dir`); whether it did. Where
    the directory swap is one atomic exchange (Linux) there is no such window."""
    path = Path(path)
    if path.exists() or path.is_symlink() or not path.parent.is_dir():
        return False
    for old in sorted(path.parent.glob(f".{glob.escape(path.name)}.old-*")):
        pid = old.name[len(path.name) + 6:]
        if pid.isdigit() and not _alive(int(pid)):
            os.replace(old, path)
            return True
    return False


def clean_stale_temps(path: Path) -> int:
    """Remove the temporary siblings of ``path`` left by writers that died (``kill -9``); returns how many.

    Two kinds: ``.NAME.PID.*.tmp`` (a new output being written) and ``.NAME.old-PID`` (the
    output it replaced, between the two renames: put back first if ``path`` is missing).
    """
    removed = 0
    if not path.parent.is_dir():
        return 0
    recover_replaced(path)
    stale = [(p, p.name[len(path.name) + 2:].split(".")[0]) for p in path.parent.glob(f".{glob.escape(path.name)}.*.tmp")]
    stale += [(p, p.name[len(path.name) + 6:]) for p in path.parent.glob(f".{glob.escape(path.name)}.old-*")]
    for p, pid in stale:
        if not pid.isdigit() or _alive(int(pid)):
            continue  # not ours, or its writer is still at work
        _remove(p)
        removed += 1
    return removed


def _remove(p: Path) -> None:
    """Remove a file, a link or a directory tree (never following a link)."""
    if p.is_dir() and not p.is_symlink():
        shutil.rmtree(p, ignore_errors=True)
    else:
        with contextlib.suppress(FileNotFoundError):
            p.unlink()


def refuse_overlap(path: str | os.PathLike, inputs, *, what: str = "output") -> None:
    """Refuse an output that is, contains or lies inside one of ``inputs`` (paths; None skipped).

    Replacing it would destroy an input of the same command (``reward train --dataset d --out d``),
    so this holds even with ``--overwrite``.
    """
    out = Path(path).resolve()
    for given in inputs:
        if given is None or not Path(given).exists():
            continue  # a Hub id, or nothing on disk to protect
        source = Path(given).resolve()
        if out == source or source in out.parents or out in source.parents:
            relation = "is" if out == source else ("is inside" if source in out.parents else "contains")
            raise IlflowError(f"{what} {path} {relation} the input {given}; choose an output outside it")


def check_free(path: str | os.PathLike, *, overwrite: bool = False, what: str = "output", inputs=(),
               kind: str | None = None) -> Path:
    """Return ``path`` as a Path, refusing before any work is done: an existing one unless
    ``overwrite``; one that is, contains or is inside one of ``inputs`` (even with
    ``overwrite``); one of the wrong ``kind`` (``"file"`` or ``"dir"``) to replace; and one that
    cannot be written (its nearest existing ancestor is not a writable directory: a file,
    a read-only filesystem, no permission)."""
    path = Path(path)
    refuse_overlap(path, inputs, what=what)
    if path.name in ("", ".", ".."):  # the working directory or its parent: not something to replace
        raise IlflowError(f"{what} {path}: name the output itself (e.g. {what.split()[-1]}-1), not . or ..")
    if path.exists() or path.is_symlink():
        if not overwrite:
            raise IlflowError(f"{what} {path} already exists; choose another path or pass --overwrite")
        if kind == "file" and (path.is_dir() or not path.is_file()):
            raise IlflowError(f"{what} {path} is a directory or a special file, not a file to replace")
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
    path: str | os.PathLike, *, overwrite: bool = False, what: str = "output", create: bool = True, inputs=()
) -> Iterator[Path]:
    """Yield a temporary sibling directory that becomes ``path`` when the block succeeds.

    With ``create=False`` the yielded path does not exist yet (for writers such as
    LeRobot's that insist on creating their root themselves). On any exception the
    temporary directory is removed and ``path`` is untouched. ``inputs``: see :func:`check_free`.
    """
    path = check_free(path, overwrite=overwrite, what=what, inputs=inputs)
    path.parent.mkdir(parents=True, exist_ok=True)
    clean_stale_temps(path)
    tmp = Path(tempfile.mkdtemp(prefix=_temp_prefix(path), suffix=".tmp", dir=path.parent))
    if not create:
        tmp.rmdir()
    else:
        tmp.chmod(published_mode(directory=True))
    try:
        yield tmp
    except OSError as e:  # a full disk or a vanished directory mid-write: say where, leave nothing
        shutil.rmtree(tmp, ignore_errors=True)
        raise IlflowError(f"{what} {path}: could not be written ({e})") from e
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    try:
        _fsync_tree(tmp)  # on disk before it is published: a power loss leaves the old output or the new, whole
    except OSError as e:
        shutil.rmtree(tmp, ignore_errors=True)
        raise IlflowError(f"{what} {path}: could not be written ({e})") from e
    if not overwrite:  # checked free at the start; another command may have written it since
        _publish_new(tmp, path, what=what)
        _fsync_dir(path.parent)
        return
    try:
        _publish(tmp, path)
    except OSError as e:  # e.g. EBUSY: ``path`` is a mount point; what is left at tmp is not the output
        _remove(tmp)
        raise IlflowError(f"{what} {path}: could not be published ({e})") from e
    finally:
        _fsync_dir(path.parent)


def _publish_new(tmp: Path, path: Path, *, what: str) -> None:
    """Rename the finished ``tmp`` to ``path`` only if nothing is there (Linux:
    ``renameat2(RENAME_NOREPLACE)``, one step); if something is, keep the new output beside it
    (``NAME.new-PID``) and say so: a run's hours of work are neither lost nor written over another's."""
    import errno

    renameat2 = _renameat2()
    if renameat2 is not None:
        if renameat2(-100, os.fsencode(tmp), -100, os.fsencode(path), _RENAME_NOREPLACE) == 0:
            return
        import ctypes

        code = ctypes.get_errno()
        if code not in (errno.EEXIST, errno.EINVAL, errno.ENOSYS):
            _remove(tmp)
            raise IlflowError(f"{what} {path}: could not be published ({os.strerror(code)})")
        if code != errno.EEXIST:
            renameat2 = None  # the filesystem has no such flag: check, then rename
    if renameat2 is None and not (path.exists() or path.is_symlink()):
        os.replace(tmp, path)
        return
    kept = path.with_name(f"{path.name}.new-{os.getpid()}")
    os.replace(tmp, kept)
    raise IlflowError(f"{what} {path}: appeared while this one was being written (another command?); it is left "
                      f"as it is, and this output is at {kept}")


def _publish(tmp: Path, path: Path) -> None:
    """Rename the finished ``tmp`` to ``path``, replacing what is there."""
    if path.exists() or path.is_symlink():
        if _exchange(tmp, path):  # one step: the old output is now at tmp
            _remove(tmp)
            return
        old = path.with_name(f".{path.name}.old-{os.getpid()}")  # a file or a link replaced by a directory too
        os.replace(path, old)  # killed before the next rename: recover_replaced puts it back
        try:
            os.replace(tmp, path)
        except OSError:
            os.replace(old, path)  # the old output back where it was
            raise
        _remove(old)
    else:
        os.replace(tmp, path)


def _fsync_tree(root: Path) -> None:
    """fsync every regular file under ``root`` and every directory (links are not followed)."""
    for folder, _, files in os.walk(root):
        for name in files:
            file = Path(folder, name)
            if file.is_file() and not file.is_symlink():
                fd = os.open(file, os.O_RDONLY)
                try:
                    os.fsync(fd)
                finally:
                    os.close(fd)
        _fsync_dir(Path(folder))


def _fsync_dir(folder: Path) -> None:
    """fsync a directory's entries (where the OS allows opening one)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


_RENAME_NOREPLACE = 1  # renameat2's flags (linux/fs.h)
_RENAME_EXCHANGE = 2  # linux/fs.h


def _exchange(a: Path, b: Path) -> bool:
    """Swap ``a`` and ``b`` in one atomic step (Linux's ``renameat2(RENAME_EXCHANGE)``); False where
    the OS, its C library or the filesystem has no such call (the caller renames in two steps)."""
    renameat2 = _renameat2()
    if renameat2 is None:
        return False
    at_fdcwd = -100
    return renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), _RENAME_EXCHANGE) == 0


@functools.cache
def _renameat2():
    """The C library's ``renameat2``, or None (not Linux, or a C library without it: glibc < 2.28)."""
    import ctypes
    import sys

    if not sys.platform.startswith("linux"):
        return None
    try:
        renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):
        return None
    renameat2.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    renameat2.restype = ctypes.c_int
    return renameat2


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
        os.chmod(tmp, published_mode(directory=False))
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    atomic_write_bytes(path, text.encode("utf-8"))
