"""Training run directories: the event log (``metrics.jsonl``), the lock, the layout (:class:`RunDir`).

A run is checkpointed at some step S and may be killed later; what it logged after S is
redone when it resumes, so a resume first cuts the log back to S (:func:`trim_metrics`).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import shutil
from pathlib import Path

from ilflow_hub.atomic import atomic_write_text
from ilflow_hub.checks import SEED_LIMIT
from ilflow_hub.errors import IlflowError
from ilflow_hub.jsonfile import check, parse_json, read_json

LOCK_NAME = ".lock"
# run.json as every kind of run writes it (a kind adds its own fields: RunDir.schema)
RUN_SCHEMA = {
    "type": "object",
    "required": ["format", "env_id"],
    "properties": {
        "format": {"type": "string"},
        "format_version": {"type": "integer", "minimum": 1},
        "env_id": {"type": "string", "minLength": 1},
        "seed": {"type": "integer", "minimum": 0, "maximum": SEED_LIMIT - 1},  # the rule every --seed follows
        "preset": {"type": "string"},
        **{k: {"type": "integer", "minimum": 1}
           for k in ("steps", "eval_every", "record_every", "eval_episodes", "buffer_size", "num_envs")},
        **{k: {"type": "integer", "minimum": 0} for k in ("eval_seed", "selection_seed", "final_seed")},
        "gamma": {"type": "number", "minimum": 0, "maximum": 1},
        # where the latest session trained, and each resume that moved the run (absent before devices: the CPU)
        "device": {"type": "string", "minLength": 1},
        "device_changes": {"type": "array", "items": {
            "type": "object", "required": ["step", "from", "to"],
            "properties": {"step": {"type": "integer", "minimum": 0}, "from": {"type": "string"},
                           "to": {"type": "string"}, "random_stream": {"enum": ["continued", "reseeded"]}}}},
    },
}
_STEPS_DONE = {"type": "object", "required": ["env_steps"], "properties": {"env_steps": {"type": "integer",
                                                                                         "minimum": 0}}}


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
        try:  # a log line may hold NaN (a learned return of an empty evaluation); its depth is bounded
            events.append(parse_json(line, f"{path}: line {i + 1}", nonfinite_ok=("$",)))
        except IlflowError as e:
            if i == len(lines) - 1:
                break
            raise IlflowError(f"{e}; the run log is damaged") from e
    return events


# metrics.jsonl event kind → {event key: TensorBoard tag}. ``train`` is the SAC trainer's event
# every ``log_every`` env steps (Trainer.training_event): the update's scalars under CleanRL's
# names, averaged over the interval, and env steps/s (SB3's time/fps).
TENSORBOARD_SCALARS = {
    "episode": {"return": "train/episode_return", "length": "train/episode_length"},
    "train": {**{k: f"train/{k}" for k in ("qf_loss", "actor_loss", "alpha", "alpha_loss", "entropy", "qf1_value",
                                           "qf2_value")},
              "env_steps_per_s": "time/env_steps_per_s"},
    "eval": {"return_mean": "eval/return_mean", "learned_return_mean": "eval/learned_return_mean",
             "normalized_return": "eval/normalized_return", "h_mean": "eval/h_mean"},
    "final": {"return_mean": "final/return_mean"},
}


def tensorboard_available() -> bool:
    """Whether TensorBoard's event writer can be imported (``pip install 'ilflow-hub[tensorboard]'``)."""
    import importlib.util

    return importlib.util.find_spec("tensorboard") is not None


def relative_to_run(folder: str | os.PathLike, run_root: str | os.PathLike) -> str:
    """``folder`` (an input a run reads: its reward, its demos) as a path relative to the run, so
    that a run moved or copied together with it (a bench directory) finds it where it moved."""
    return os.path.relpath(Path(folder).resolve(), Path(run_root).resolve())


def found_from_run(path: str | None, ref: str, run_root: str | os.PathLike) -> str:
    """What a run loads an input from: ``path`` (:func:`relative_to_run`) where it was recorded and
    is there, else ``ref`` as given (a Hub id, or a path from the working directory)."""
    if path is not None and (Path(run_root) / path).is_dir():
        return str(Path(run_root) / path)
    return ref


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
        fd = os.open(self.root / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o666)  # the umask decides
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            try:
                holder = os.read(fd, 32).decode(errors="replace").strip() or "unknown"
            finally:
                os.close(fd)
            raise IlflowError(f"{self.root}: another process (pid {holder}) is training in this directory; wait "
                              "for it to end or choose another --out") from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())  # who holds it, for the message above
        self._fd = fd
        return self

    @property
    def held(self) -> bool:
        """Whether this process holds the lock."""
        return self._fd is not None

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


def grown_buffer(recorded: int | None, size: int | None, option: str = "--buffer-size") -> int | None:
    """A resume's replay capacity: ``size`` if it grows the ``recorded`` one, the recorded one if ``size`` is None;
    a shrink is refused."""
    if size is None:
        return recorded
    if size < (recorded or 0):
        raise IlflowError(f"{option} {size}: a resumed run can grow its replay buffer, not shrink it "
                          f"(it holds {recorded})")
    return size


def device_session(device, *, step: int = 0, resumed_from=None, reseeded: bool = False) -> tuple[dict, dict | None]:
    """The ``kind="device"`` event of a session on ``device``, and the change a run records (None: none).

    A resume (``resumed_from``: the checkpoint's device) onto another device is a change: the
    step, the checkpoint's device and whether the random stream had to be reseeded (CPU ↔ CUDA).
    """
    device = str(device)
    event = {"kind": "device", "step": step, "device": device, "resumed_from": None, "reseeded": reseeded,
             "message": f"training on {device}"}
    if resumed_from is None:
        return event, None
    previous = str(resumed_from)
    event.update(resumed_from=previous, message=f"resuming on {device}")
    if previous == device:
        return event, None
    stream = "reseeded" if reseeded else "continued"
    event["message"] += f" (the checkpoint was written on {previous}; " + (
        f"the random stream changed: a {previous} generator's state cannot continue on {device}, so the run "
        f"goes on from its checkpoint, but not bit for bit as it would have on {previous})" if reseeded
        else "the random stream continues)")
    return event, {"step": step, "from": previous, "to": device, "random_stream": stream}


class RunDir:
    """A training run's directory; one layout for expert runs and IL-flOw runs::

        run.json          what was asked and resolved (``format`` names the kind of run)
        checkpoint/       the trainer's state (safetensors + JSON), replaced atomically
        policy/           slot ``latest``: the policy of the latest evaluation
        best/             slot ``best``: the policy of the best evaluation by the run's
                          selection rule (env return for experts, learned return for IL-flOw)
        snapshots/step_N/ slot N: policies kept at recording points
        metrics.jsonl     events (episodes, evaluations, checkpoints), one JSON object a line
        summary.json, curves.png   written at the end

    The rules every run follows: :meth:`create` refuses a directory that holds anything
    (continuing one is explicit: :meth:`read` it and resume); the caller checks its inputs before
    creating; a run that died before its first checkpoint and holds nothing else
    (:meth:`is_dead`) is cleared and started again, once the new run's inputs are checked
    (:meth:`clear_dead`), and a directory that holds more but no checkpoint is never touched
    (:meth:`refuse_unresumable`); a resume cuts the log and the snapshots back to the
    checkpoint (:meth:`resume_to`); options that conflict with ``run.json`` are refused
    (:meth:`refuse_conflicts`); one process at a time (:attr:`lock`).
    """

    schema = RUN_SCHEMA  # what :meth:`read` checks run.json against

    def __init__(self, root: str | Path, fmt: str, *, what: str = "run", tensorboard: bool | None = None):
        self.root, self.fmt, self.what = Path(root), fmt, what
        self.lock = RunLock(self.root)
        self.tensorboard = tensorboard_available() if tensorboard is None else bool(tensorboard)
        self._tb = None
        self._tb_from = 0

    # ── paths ──────────────────────────────────────────────────────────
    @property
    def run_json(self) -> Path:
        return self.root / "run.json"

    @property
    def checkpoint(self) -> Path:
        return self.root / "checkpoint"

    @property
    def metrics(self) -> Path:
        return self.root / "metrics.jsonl"

    @property
    def snapshots(self) -> Path:
        return self.root / "snapshots"

    @property
    def summary(self) -> Path:
        return self.root / "summary.json"

    @property
    def curves(self) -> Path:
        return self.root / "curves.png"

    @property
    def policy(self) -> Path:
        """Slot ``latest``."""
        return self.slot("latest")

    @property
    def best(self) -> Path:
        """Slot ``best``."""
        return self.slot("best")

    def slot(self, name: str | int) -> Path:
        """Where a policy slot lives: ``latest``, ``best``, or a snapshot's env step."""
        if name == "latest":
            return self.root / "policy"
        if name == "best":
            return self.root / "best"
        if isinstance(name, int) and not isinstance(name, bool) and name >= 0:
            return self.snapshots / f"step_{name:09d}"
        raise ValueError(f"policy slot must be 'latest', 'best' or an env step, got {name!r}")

    # ── state ──────────────────────────────────────────────────────────
    def holds_anything(self) -> bool:
        return self.root.is_dir() and any(p.name != LOCK_NAME for p in self.root.iterdir())

    @property
    def started(self) -> bool:
        """Whether training has checkpointed at least once (there is something to resume); a
        checkpoint that a writer killed mid-replace had moved aside is put back first."""
        from ilflow_hub.atomic import recover_replaced

        return self.checkpoint.is_dir() or (recover_replaced(self.checkpoint) and self.checkpoint.is_dir())

    def refuse_fewer_steps(self, steps: int) -> None:
        """A resume continues to ``steps``: refuse a total below what the checkpoint has done."""
        try:
            done = read_json(self.checkpoint / "state.json", _STEPS_DONE)["env_steps"]
        except IlflowError:
            return  # an unreadable checkpoint is reported by the trainer's own load
        if steps < done:
            raise IlflowError(f"{self.root}: --steps {steps} is below the {done} steps this run has done; a resume "
                              "continues to a larger total")

    def read(self) -> dict:
        """``run.json``, checked to be this kind of run; a missing or unreadable file is one line."""
        if not os.path.lexists(self.run_json):
            raise IlflowError(f"{self.root}: not a run directory (no run.json)")
        run = read_json(self.run_json)
        if not isinstance(run, dict) or run.get("format") != self.fmt:
            raise IlflowError(f"{self.run_json}: not an ilflow {self.what}")
        check(run, self.schema, self.run_json)  # types and ranges of what a resume reads
        return run

    def write(self, run: dict) -> None:
        """Replace ``run.json`` atomically."""
        atomic_write_text(self.run_json, json.dumps(run, indent=2) + "\n")

    def refuse_existing(self) -> None:
        """A new run needs a new (or empty) directory: continuing one is explicit."""
        if self.holds_anything():
            raise IlflowError(f"{self.root}: run directory exists; pass --resume to continue it or choose "
                              "another --out")

    def grow_buffer(self, run: dict, size: int | None, option: str = "--buffer-size") -> None:
        """Record a resume's replay capacity in ``run``: it may grow, never shrink (None: keep it)."""
        if size is not None:
            run["buffer_size"] = grown_buffer(run.get("buffer_size"), size, option)

    def record_device(self, run: dict, device, *, step: int = 0, resumed_from=None, reseeded: bool = False) -> dict:
        """Record in ``run`` the device this session trains on; return the event that tells the user.

        A resume may move the run (it is not a conflict): ``run["device"]`` becomes this
        session's and ``run["device_changes"]`` gains the change (:func:`device_session`).
        The caller writes ``run``.
        """
        event, change = device_session(device, step=step, resumed_from=resumed_from, reseeded=reseeded)
        run["device"] = event["device"]
        if change is not None:
            run.setdefault("device_changes", []).append(change)
        return event

    def create(self, run: dict) -> None:
        """Start a new run: refuse a directory that holds anything, lock it, write ``run.json``."""
        self.refuse_existing()
        self.root.mkdir(parents=True, exist_ok=True)
        self.lock.acquire()
        self.write(dict(run, format=self.fmt))

    # What a run writes before its first checkpoint; a slot (policy/, best/, snapshots/) is only
    # ever saved after one, so a run that holds anything else has something a user would miss.
    BEFORE_CHECKPOINT = frozenset({"run.json", "metrics.jsonl", "tensorboard", LOCK_NAME})

    def _is_temp(self, name: str) -> bool:
        """A temporary sibling of an atomic write inside the run (``.NAME.PID.*.tmp``, ``.NAME.old-PID``)."""
        return name.startswith(".") and (name.endswith(".tmp") or ".old-" in name)

    def kept_files(self) -> list[str]:
        """What in the directory is more than a run that died before its first checkpoint wrote."""
        if not self.root.is_dir():
            return []
        return sorted(p.name for p in self.root.iterdir() if p.name not in self.BEFORE_CHECKPOINT
                      and not self._is_temp(p.name))

    def is_dead(self) -> bool:
        """Whether this is one of our runs that died before its first checkpoint and holds nothing else.

        Its log may hold the episodes it played (redone from scratch), never an evaluation.
        """
        if self.started or not self.run_json.is_file() or self.kept_files():
            return False
        self.read()  # only a directory that is one of our runs can be dead (and ever be cleared)
        return not any(e.get("kind") in ("eval", "final", "checkpoint") for e in read_metrics(self.metrics))

    def refuse_unresumable(self) -> None:
        """A directory without a checkpoint that holds what a user would miss is kept, never restarted."""
        kept = self.kept_files()
        if kept and not self.started and self.run_json.is_file():  # one of our runs (else refuse_existing speaks)
            raise IlflowError(f"{self.root}: has no checkpoint/ to resume from but holds {', '.join(kept[:6])}; "
                              "it is kept as it is: choose another --out")

    def clear_dead(self) -> None:
        """Remove what a dead run wrote (:meth:`is_dead`; checked again here), keeping the lock.

        Called only once every input of the new run has been checked, just before :meth:`create`.
        """
        if not self.is_dead():
            raise IlflowError(f"{self.root}: not a run that died before its first checkpoint; it is kept")
        self._remove_all_but_lock()

    def _remove_all_but_lock(self) -> None:
        for p in self.root.iterdir():
            if p.name != LOCK_NAME:
                shutil.rmtree(p) if p.is_dir() and not p.is_symlink() else p.unlink()

    def discard_if_unstarted(self, created_root: bool) -> None:
        """After a failed new run: remove what it wrote if it never checkpointed (nothing was
        trained, nothing is lost), the lock file too, and the directory if this call made it."""
        if not self.lock.held:
            return  # it never held the directory (another process does, and this one's create failed): not ours
        try:
            if not self.root.is_dir() or not self.is_dead():
                return
        except IlflowError:
            return  # not ours to clean (the caller's own error is the one to report)
        self._remove_all_but_lock()
        self.lock.release()
        (self.root / LOCK_NAME).unlink(missing_ok=True)
        if created_root:
            with contextlib.suppress(OSError):
                self.root.rmdir()

    @contextlib.contextmanager
    def training(self):
        """Hold the directory for one training session: locked (an existing directory before anything
        in it is read; a new one once :meth:`create` makes it), the TensorBoard writer closed at the
        end, and, when a new run fails before its first checkpoint, what it wrote removed
        (:meth:`discard_if_unstarted`: nothing was trained, so nothing is lost)."""
        new_root = not self.root.exists()
        made_lock = not (self.root / LOCK_NAME).exists()
        if not new_root:
            self.lock.acquire()  # before anything in it is read or changed
        new_run = not self.run_json.is_file()
        try:
            yield self
        except BaseException:
            self.close()
            if new_run:
                self.discard_if_unstarted(new_root)
                if made_lock and self.lock.held and not self.run_json.is_file():  # a folder refused as --out:
                    self.lock.release()  # as the user left it, without the lock file this call made
                    (self.root / LOCK_NAME).unlink(missing_ok=True)
            raise
        finally:
            self.close()
            self.lock.release()

    def resume_to(self, step: int) -> list[dict]:
        """Cut the log and the snapshots back to env step ``step``; return the events kept."""
        self._tb_from = step + 1  # TensorBoard events past it are purged when the writer opens
        kept = trim_metrics(self.metrics, step)
        for at, p in self._snapshots():
            if at > step:
                shutil.rmtree(p)
        return kept

    def snapshot_steps(self) -> list[int]:
        return sorted(at for at, _ in self._snapshots())

    def _snapshots(self) -> list[tuple[int, Path]]:
        """The run's own ``snapshots/step_N`` folders (a folder the user put there, named otherwise, is left alone)."""
        if not self.snapshots.is_dir():
            return []
        return [(int(p.name[5:]), p) for p in self.snapshots.glob("step_*") if p.name[5:].isdigit() and p.is_dir()]

    def log(self, event: dict) -> None:
        """Append one event to ``metrics.jsonl`` (and its scalars to ``tensorboard/`` when on)."""
        with open(self.metrics, "a") as f:
            f.write(json.dumps(event) + "\n")
        if self.tensorboard:
            self._log_tensorboard(event)

    def _log_tensorboard(self, event: dict) -> None:
        if self._tb is None:
            from torch.utils.tensorboard import SummaryWriter

            self._tb = SummaryWriter(str(self.root / "tensorboard"), purge_step=self._tb_from or None)
        step = int(event.get("step", 0))
        keys = TENSORBOARD_SCALARS.get(event.get("kind"), {})
        for key, tag in keys.items():
            value = event.get(key)
            if isinstance(value, (int, float)) and not isinstance(value, bool) and value == value:
                self._tb.add_scalar(tag, float(value), step)
        if event.get("kind") in ("eval", "final"):
            self._tb.flush()

    def close(self) -> None:
        """Flush and close the TensorBoard writer (if one was opened)."""
        if self._tb is not None:
            self._tb.close()
            self._tb = None

    def refuse_conflicts(self, checks: list[tuple[str, object, object]]) -> None:
        """Refuse a resume option that differs from what the run recorded.

        Args:
            checks: ``(option, given, recorded)``; ``given`` None means "not given" (accepted).
        """
        for option, given, recorded in checks:
            if given is not None and given != recorded:
                raise IlflowError(f"{self.root}: {option} {given} conflicts with the run's {recorded}; a resume "
                                  "continues the run as started (leave the option out, or start a new --out)")
