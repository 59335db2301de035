"""``metrics.jsonl``: the event log of a training run, one JSON object a line.

A run is checkpointed at some step S and may be killed later; what it logged after S is
redone when it resumes, so a resume first cuts the log back to S (:func:`trim_metrics`).
"""

from __future__ import annotations

import json
from pathlib import Path

from ilflow_hub.atomic import atomic_write_text


def read_metrics(path: Path) -> list[dict]:
    """The JSON lines of ``metrics.jsonl`` (missing file: none)."""
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def trim_metrics(path: Path, step: int) -> list[dict]:
    """Drop the events logged after env step ``step`` (rewritten atomically); return the rest."""
    events = read_metrics(path)
    kept = [e for e in events if e.get("step", 0) <= step]
    if len(kept) != len(events):
        atomic_write_text(path, "".join(json.dumps(e) + "\n" for e in kept))
    return kept
