"""Progress bars on stderr (rich), silent with --json or when stderr is not a terminal."""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Callable, Iterator


@contextlib.contextmanager
def episode_progress(total: int, description: str, *, quiet: bool = False) -> Iterator[Callable[[int, float], None]]:
    """Yield ``update(done, last_return)`` driving a bar of ``total`` episodes."""
    if quiet or not sys.stderr.isatty():
        yield lambda done, last: None
        return
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                  TextColumn("return {task.fields[ret]}"), TimeElapsedColumn(), transient=True) as bar:
        task = bar.add_task(description, total=total, ret="–")
        yield lambda done, last: bar.update(task, completed=done, ret=f"{last:.1f}")


@contextlib.contextmanager
def step_progress(total: int, description: str, *, quiet: bool = False) -> Iterator[Callable[..., None]]:
    """Yield ``update(done, **fields)`` driving a bar of ``total`` steps with free-form fields."""
    if quiet or not sys.stderr.isatty():
        yield lambda done, **fields: None
        return
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[info]}"),
                  TimeElapsedColumn(), TimeRemainingColumn(), transient=True) as bar:
        task = bar.add_task(description, total=total, info="")
        yield lambda done, **fields: bar.update(
            task, completed=done, info="  ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}"
                                                 for k, v in fields.items()))
