"""Progress on stderr: rich bars on a terminal, plain milestone lines in a log, nothing with --json.

A run under nohup or a batch scheduler has no terminal; it still gets one line per 5 %
of the work (with the same fields the bar shows), so a log file says how far it got.
"""

from __future__ import annotations

import contextlib
import sys
import time
from collections.abc import Callable, Iterator

LOG_EVERY = 0.05  # fraction of the total between two plain progress lines


def _fields_text(fields: dict) -> str:
    return "  ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}" for k, v in fields.items())


def _log_lines(total: int, description: str) -> Callable[..., None]:
    """An ``update(done, **fields)`` that prints a line each time ``done`` passes a 5 % milestone."""
    start = time.monotonic()
    state = {"next": total * LOG_EVERY}

    def update(done: int, **fields) -> None:
        if total <= 0 or done < state["next"]:
            return
        state["next"] = (int(done / (total * LOG_EVERY)) + 1) * total * LOG_EVERY
        elapsed = time.monotonic() - start
        print(f"{description}: {done}/{total} ({100 * done / total:.0f}%)  {_fields_text(fields)}  "
              f"{elapsed:.0f}s elapsed", file=sys.stderr, flush=True)

    return update


@contextlib.contextmanager
def episode_progress(total: int, description: str, *, quiet: bool = False) -> Iterator[Callable[[int, float], None]]:
    """Yield ``update(done, last_return)`` driving a bar of ``total`` episodes."""
    if quiet:
        yield lambda done, last: None
        return
    if not sys.stderr.isatty():
        log = _log_lines(total, description)
        yield lambda done, last: log(done, **{"return": float(last)})
        return
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                  TextColumn("return {task.fields[ret]}"), TimeElapsedColumn(), transient=True) as bar:
        task = bar.add_task(description, total=total, ret="–")
        yield lambda done, last: bar.update(task, completed=done, ret=f"{last:.1f}")


@contextlib.contextmanager
def step_progress(total: int, description: str, *, quiet: bool = False) -> Iterator[Callable[..., None]]:
    """Yield ``update(done, **fields)`` driving a bar of ``total`` steps with free-form fields."""
    if quiet:
        yield lambda done, **fields: None
        return
    if not sys.stderr.isatty():
        yield _log_lines(total, description)
        return
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[info]}"),
                  TimeElapsedColumn(), TimeRemainingColumn(), transient=True) as bar:
        task = bar.add_task(description, total=total, info="")
        yield lambda done, **fields: bar.update(
            task, completed=done, info=_fields_text(fields))
