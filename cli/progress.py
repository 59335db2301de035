"""Progress on stderr: rich bars on a terminal, plain milestone lines in a log, with or without --json.

Progress never goes to stdout, which holds the result (a summary, or the one JSON object of
``--json``). A run under nohup or a batch scheduler has no terminal; it still gets one line
per 5 % of the work (with the same fields the bar shows), so a log file says how far it got.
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


def _bar(*columns, transient: bool = True):
    """A rich progress display on stderr (rich's default console is stdout)."""
    from rich.console import Console
    from rich.progress import Progress

    return Progress(*columns, console=Console(stderr=True), transient=transient)


@contextlib.contextmanager
def episode_progress(total: int, description: str) -> Iterator[Callable[[int, float], None]]:
    """Yield ``update(done, last_return)`` driving a bar of ``total`` episodes."""
    if not sys.stderr.isatty():
        log = _log_lines(total, description)
        yield lambda done, last: log(done, **{"return": float(last)})
        return
    from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn

    with _bar(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
              TextColumn("return {task.fields[ret]}"), TimeElapsedColumn()) as bar:
        task = bar.add_task(description, total=total, ret="–")
        yield lambda done, last: bar.update(task, completed=done, ret=f"{last:.1f}")


@contextlib.contextmanager
def step_progress(total: int, description: str) -> Iterator[Callable[..., None]]:
    """Yield ``update(done, **fields)`` driving a bar of ``total`` steps with free-form fields."""
    if not sys.stderr.isatty():
        yield _log_lines(total, description)
        return
    from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    with _bar(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[info]}"),
              TimeElapsedColumn(), TimeRemainingColumn()) as bar:
        task = bar.add_task(description, total=total, info="")
        yield lambda done, **fields: bar.update(
            task, completed=done, info=_fields_text(fields))


@contextlib.contextmanager
def run_progress(total: int, description: str, shown: dict[str, str] | None = None
                 ) -> Iterator[Callable[[dict], None]]:
    """Yield a training run's ``progress`` callback: a :func:`step_progress` bar at each event's
    step, showing the last evaluation's fields (``shown``: bar field → eval key; default the
    return as ``ret``); a device event's message as a note on stderr."""
    from ilflow_hub.cli.output import note

    shown = shown or {"ret": "return_mean"}
    last: dict = {}
    with step_progress(total, description) as bar:
        def on_event(event: dict) -> None:
            if event["kind"] == "device":
                note(event["message"])
            if event["kind"] == "eval":
                last.update({name: event[key] for name, key in shown.items()})
            bar(event["step"], **last)

        yield on_event


class StageProgress:
    """A command's stages, one after another, on stderr.

    On a terminal each stage is a rich row (bar, count, fields, elapsed) from the moment it
    begins, kept with its time once it ends; in a log a stage is a line saying what it does, a
    line per 5 % of its work and a line ``STAGE: 1.2 s`` as it ends. A log's first line of a
    stage waits for its first progress (or its end), and a failed command's unfinished rows are
    taken off the terminal: a bad input found as a stage starts stays the one line of its
    error. The library's stages report through ``begin``/``advance``/``end``
    (:mod:`ilflow_hub.reward.trainlog`); a command's own through :meth:`stage`.
    """

    def __init__(self, bar=None):
        self._bar, self._tasks, self._totals, self._lines, self._said = bar, {}, {}, {}, {}

    def begin(self, stage: str, total: int | None = None, unit: str = "", message: str = "") -> None:
        self._totals[stage] = total
        if self._bar is not None:
            self._tasks[stage] = self._bar.add_task(stage, total=total, unit=unit, info=message)
            return
        count = f"{total} {unit}".strip() if total else ""
        said = "; ".join(x for x in (message, count) if x)
        self._said[stage] = f"{stage}: {said}" if said else stage  # printed once the stage has done something
        self._lines[stage] = _log_lines(total or 0, stage)

    def _say(self, stage: str) -> None:
        said = self._said.pop(stage, None)
        if said is not None:
            print(said, file=sys.stderr, flush=True)

    def advance(self, stage: str, done: int, total: int | None = None, **fields) -> None:
        if total is not None and total != self._totals.get(stage):  # a total first known as the work starts
            self._totals[stage] = total
            self._lines[stage] = _log_lines(total, stage)
        if self._bar is not None:
            self._bar.update(self._tasks[stage], completed=done, total=self._totals[stage], info=_fields_text(fields))
        else:
            self._say(stage)
            self._lines[stage](done, **fields)

    def end(self, stage: str, seconds: float) -> None:
        if self._bar is None:
            self._say(stage)
            print(f"{stage}: {seconds:.1f} s", file=sys.stderr, flush=True)
            return
        task, total = self._tasks.pop(stage), self._totals.get(stage) or 1
        self._bar.update(task, total=total, completed=total, info=f"done in {seconds:.1f} s")
        self._bar.stop_task(task)

    def drop_unfinished(self) -> None:
        """Take the rows of the stages that did not end off the terminal (the command failed)."""
        for task in self._tasks.values():
            self._bar.remove_task(task)
        self._tasks.clear()

    @contextlib.contextmanager
    def stage(self, name: str, *, total: int | None = None, unit: str = "", message: str = "") -> Iterator[Callable]:
        """Show the stage ``name`` while the block runs; yields ``advance(done, total=None, **fields)``."""
        self.begin(name, total, unit, message)
        started = time.perf_counter()
        yield lambda done, total=None, **fields: self.advance(name, done, total, **fields)
        self.end(name, time.perf_counter() - started)


@contextlib.contextmanager
def stage_progress() -> Iterator[StageProgress]:
    """Yield a :class:`StageProgress` on stderr: rich rows on a terminal, plain lines otherwise."""
    if not sys.stderr.isatty():
        yield StageProgress()
        return
    from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn

    with _bar(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[unit]}"),
              TextColumn("{task.fields[info]}"), TimeElapsedColumn(), transient=False) as bar:
        progress = StageProgress(bar)
        try:
            yield progress
        except BaseException:
            progress.drop_unfinished()
            raise
