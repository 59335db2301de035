"""How commands print: results on stdout (a summary, or one JSON object), messages on stderr."""

from __future__ import annotations

import json
import sys


_printed = {"json": False}  # whether this command has printed its one JSON object (main() resets it)


def start_command() -> None:
    """A new command begins: it has printed nothing yet (main() may run more than once in a process)."""
    _printed["json"] = False


def emit(result: dict, summary: str, *, as_json: bool) -> None:
    """Print ``result`` as JSON with ``--json``, else the human ``summary``."""
    if as_json:
        sys.stdout.write(json.dumps(result, default=str) + "\n")
        _printed["json"] = True
    else:
        sys.stdout.write(summary.rstrip("\n") + "\n")


def emit_error(message: str) -> None:
    """With ``--json``, an error is the one JSON object on stdout, ``{"error": message}`` (besides its line on
    stderr), unless the command already printed its result (a bench whose trials failed, say)."""
    if not _printed["json"]:
        sys.stdout.write(json.dumps({"error": message}) + "\n")
        sys.stdout.flush()
        _printed["json"] = True


def note(message: str) -> None:
    """A progress or status message for humans (stderr, so stdout stays data)."""
    sys.stderr.write(message.rstrip("\n") + "\n")


def report_pushed(folder, pushed, *, revision: str | None = None, deprecation: str | None = None,
                  as_json: bool) -> None:
    """Print a push's outcome: the commit (on ``revision``, if a branch); on stderr what was left out and
    the ``deprecation`` note of the arguments' old order, if any."""
    note_skipped(folder, pushed)
    where = pushed.repo_id if revision in (None, "main") else f"{pushed.repo_id}@{revision}"
    emit({"repo_id": pushed.repo_id, "revision": revision, "commit": pushed.commit, "url": pushed.url,
          "path": str(folder)}, f"pushed {folder} to {where} at {pushed.commit}", as_json=as_json)
    if deprecation:
        note(deprecation)


def note_skipped(folder, pushed) -> None:
    """Say on stderr which local files a model push left out (not part of the artifact)."""
    if pushed.skipped:
        note(f"warning: {folder}: not pushed (not artifact files): {', '.join(pushed.skipped)}")


def pull_and_report(ref: str, *, load, as_json: bool, local_dir=None) -> None:
    """Pull ``ref`` (safetensors, JSON, the card, figures and the log, nothing pickled; into
    ``local_dir`` if given, else the cache), check it with ``load(path)``, print the pinned commit."""
    from ilflow_hub.hub import resolve

    pulled = resolve(ref, kind="model", root=local_dir)
    extra = load(pulled.path) or {}
    emit({"path": str(pulled.path), "repo_id": pulled.repo_id, "revision": pulled.revision, "commit": pulled.commit,
          **extra}, f"pulled {pulled.repo_id}@{pulled.commit} to {pulled.path}", as_json=as_json)
