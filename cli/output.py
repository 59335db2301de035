"""How commands print: results on stdout (a summary, or one JSON object), messages on stderr."""

from __future__ import annotations

import json
import sys


def emit(result: dict, summary: str, *, as_json: bool) -> None:
    """Print ``result`` as JSON with ``--json``, else the human ``summary``."""
    if as_json:
        sys.stdout.write(json.dumps(result, default=str) + "\n")
    else:
        sys.stdout.write(summary.rstrip("\n") + "\n")


def note(message: str) -> None:
    """A progress or status message for humans (stderr, so stdout stays data)."""
    sys.stderr.write(message.rstrip("\n") + "\n")
