"""``reward train``'s log: ``metrics.jsonl`` in the reward's directory, and the progress of each stage.

The log follows a training run's ``metrics.jsonl`` (:mod:`ilflow_hub.runlog`): one JSON
object a line, told apart by ``kind``:

- ``kind="epoch"``: one per epoch of each flow fit: ``stage`` (``main flow``, ``contrast
  flow``), ``epoch``, ``total`` (the epochs asked for), ``train_ll`` (noisy training data,
  mixed h) and ``val_ll`` (held-out transitions at h = 0; None on epochs without
  validation), both in nats per transition, and ``state_train_ll``/``state_val_ll`` of the
  state flow where it is fitted beside the transition flow;
- ``kind="stage"``: one per stage as it ends: ``stage`` and its wall time ``seconds``.

Progress is told through an object with ``begin(stage, total, unit, message)``,
``advance(stage, done, total=None, **fields)`` and ``end(stage, seconds)``
(:class:`ilflow_hub.cli.progress.StageProgress` is the CLI's); None shows nothing.
"""

from __future__ import annotations

import contextlib
import json
import time
from collections.abc import Callable, Iterator
from pathlib import Path

METRICS_FILE = "metrics.jsonl"
CURVES_FILE = "curves.png"

Advance = Callable[..., None]  # advance(done, total=None, **fields): how far the stage has come


class TrainLog:
    """The events of one ``reward train``, kept until :meth:`write_to` names the directory they go to.

    The reward's directory is published by rename at the end (:func:`~ilflow_hub.atomic.atomic_dir`),
    so the log is written into the temporary directory as soon as it exists and appended to from then on.
    """

    def __init__(self, progress=None):
        self.progress, self.events, self.seconds = progress, [], {}
        self._path: Path | None = None

    def write_to(self, directory: str | Path) -> Path:
        """Write the events so far to ``directory/metrics.jsonl`` and append every later one there."""
        self._path = Path(directory) / METRICS_FILE
        self._path.write_text("".join(json.dumps(e) + "\n" for e in self.events))
        return self._path

    def log(self, event: dict) -> None:
        self.events.append(event)
        if self._path is not None:
            with open(self._path, "a") as f:
                f.write(json.dumps(event) + "\n")

    def log_fit(self, stage: str, history: dict, epochs: int) -> None:
        """One ``kind="epoch"`` event per epoch of a fit of ``epochs`` epochs, from
        :func:`~ilflow_hub.flow.train_flow`'s history."""
        val = dict(zip(history["val_epochs"], history["val_ll"]))
        state_val = dict(zip(history["val_epochs"], history["state_val_ll"]))
        for i, train_ll in enumerate(history["train_ll"]):
            epoch = i + 1
            event = {"kind": "epoch", "stage": stage, "epoch": epoch, "total": epochs, "train_ll": train_ll,
                     "val_ll": val.get(epoch)}
            if history["state_train_ll"]:
                event.update(state_train_ll=history["state_train_ll"][i], state_val_ll=state_val.get(epoch))
            self.log(event)

    @contextlib.contextmanager
    def stage(self, name: str, *, total: int | None = None, unit: str = "", message: str = "") -> Iterator[Advance]:
        """Time the stage ``name``, show its progress (``total`` ``unit``\\ s, None: unknown), log its time.

        Yields ``advance(done, total=None, **fields)``.
        """
        progress = self.progress
        if progress is not None:
            progress.begin(name, total, unit, message)

        def advance(done: int, total: int | None = None, **fields) -> None:
            if progress is not None:
                progress.advance(name, done, total, **fields)

        started = time.perf_counter()
        yield advance
        self.seconds[name] = round(time.perf_counter() - started, 2)
        self.log({"kind": "stage", "stage": name, "seconds": self.seconds[name]})
        if progress is not None:
            progress.end(name, self.seconds[name])


def tally_episodes(advance: Advance | None, total: int) -> Callable[[int, float], None] | None:
    """One episode callback (``progress(done, env_return)``, as
    :func:`~ilflow_hub.demos.collect.collect_episodes` calls it) for several collections that
    make up a stage's ``total`` episodes: it counts across them and tells ``advance``."""
    if advance is None:
        return None
    done = 0

    def episode(_done_in_collection: int, env_return: float) -> None:
        nonlocal done
        done += 1
        advance(done, total, **{"return": float(env_return)})

    return episode
