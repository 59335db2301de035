"""``metrics.jsonl``: the event log of a training run, one JSON object a line.

A run is checkpointed at some step S and may be killed later; what it logged after S is
redone when it resumes, so a resume first cuts the log back to S (:func:`trim_metrics`).
"""

from __future__ import annotations

import fcntl
import json
import os
from pathlib import Path

from ilflow_hub.atomic import atomic_write_text
from ilflow_hub.errors import IlflowError

LOCK_NAME = ".lock"


def read_metrics(path: Path) -> list[dict]:
    """The JSON lines of ``metrics.jsonl`` (missing file: none).

    A last line cut short by a kill mid-write is dropped (the resume redoes it); a bad
    line anywhere else is an error naming the file and line.
    """
    if not path.is_file():
        return []
    lines = [line for line in path.read_text().splitlines() if line.strip()]
    events = []
    for i, line in enumerate(lines):
        try:
            events.append(json.loads(line))
        except json.JSONDecodeError as e:
            if i == len(lines) - 1:
                break
            raise IlflowError(f"{path}: line {i + 1} is not JSON ({e}); the run log is damaged") from e
    return events


class RunLock:
    """An exclusive, non-blocking lock on a run directory (``DIR/.lock``, flock).

    Two trainings in one directory would interleave their logs and overwrite each other's
    checkpoints; the second one is refused instead. The lock dies with its process, so a
    kill never leaves a stale lock behind.
    """

    def __init__(self, root: Path):
        self.root, self._fd = Path(root), None

    def acquire(self) -> RunLock:
        if self._fd is not None:
            return self
        fd = os.open(self.root / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            raise IlflowError(f"{self.root}: another process is training in this directory; wait for it to end "
                              "or choose another --out") from None
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None


def trim_metrics(path: Path, step: int) -> list[dict]:
    """Drop the events logged after env step ``step`` (rewritten atomically); return the rest."""
    events = read_metrics(path)
    kept = [e for e in events if e.get("step", 0) <= step]
    raw_lines = sum(1 for line in path.read_text().splitlines() if line.strip()) if path.is_file() else 0
    if len(kept) != raw_lines:  # events past the checkpoint, or a line cut by a kill
        atomic_write_text(path, "".join(json.dumps(e) + "\n" for e in kept))
    return kept
