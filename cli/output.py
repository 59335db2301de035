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


def push_and_report(folder, repo_id: str, *, private: bool, check, as_json: bool) -> None:
    """Check a local artifact with ``check(folder)`` (refuse to publish a broken one), push it, print the commit."""
    from ilflow_hub.hub import push_model

    check(folder)
    pushed = push_model(folder, repo_id, private=private)
    note_skipped(folder, pushed)
    emit({"repo_id": pushed.repo_id, "commit": pushed.commit, "url": pushed.url, "path": str(folder)},
         f"pushed {folder} to {pushed.repo_id} at {pushed.commit}", as_json=as_json)


def note_skipped(folder, pushed) -> None:
    """Say on stderr which local files a model push left out (not part of the artifact)."""
    if pushed.skipped:
        note(f"warning: {folder}: not pushed (not artifact files): {', '.join(pushed.skipped)}")


def pull_and_report(ref: str, *, load, as_json: bool) -> None:
    """Pull ``ref`` (safetensors and JSON only), check it with ``load(path)``, print the pinned commit."""
    from ilflow_hub.hub import resolve

    pulled = resolve(ref, kind="model")
    extra = load(pulled.path) or {}
    emit({"path": str(pulled.path), "repo_id": pulled.repo_id, "revision": pulled.revision, "commit": pulled.commit,
          **extra}, f"pulled {pulled.repo_id}@{pulled.commit} to {pulled.path}", as_json=as_json)
