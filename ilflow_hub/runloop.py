"""The run loop every training run follows: train, checkpoint, evaluate, select ``best/``, log.

``expert train`` (:mod:`ilflow_hub.experts.train`) and ``policy train``
(:mod:`ilflow_hub.imitation.train`) both drive their SAC trainer through :class:`RunLoop`
over a :class:`~ilflow_hub.runlog.RunDir`. What differs between them is a parameter: how a
policy is evaluated, which number of an evaluation selects ``best/`` (the env return for an
expert; the learned return for IL-flOw, which never selects on the env's reward), the
checkpoint cadence, and whether the last step is always evaluated.

At each evaluation point the loop saves the checkpoint first (when one is due), then
evaluates, fills the slots (``policy/`` always, ``best/`` when the score beats every earlier
one, ``snapshots/step_N/`` at the recording points) and logs one ``kind="eval"`` event. A run
killed after a checkpoint and before its evaluation was logged redoes that evaluation when it
resumes (the checkpoint's state evaluates to the same numbers), so a resumed run logs what an
uninterrupted one would. A slot is never saved before the run's first checkpoint
(:meth:`~ilflow_hub.runlog.RunDir.is_dead`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

from ilflow_hub.runlog import RunDir

# What of an evaluation a policy artifact keeps (its config.json ``evaluation``)
ARTIFACT_EVALUATION = ("episodes", "return_mean", "return_std", "returns", "seeds")


def best_logged(events: list[dict], score: str) -> float:
    """The best ``score`` of the evaluations in ``events`` (a resumed run's log); -inf without one."""
    return max((e[score] for e in events if e.get("kind") == "eval"), default=-math.inf)


class RunLoop:
    """Train ``trainer`` to ``steps`` env steps in ``run_dir``, evaluating every ``eval_every``.

    Args:
        run_dir: the run's directory (the log, the checkpoint and the slots).
        trainer: a :class:`~ilflow_hub.sac.trainer.Trainer`, new or resumed from ``run_dir``'s checkpoint.
        steps: the total env steps (a resumed run continues to it).
        eval_every: env steps between evaluations.
        evaluate: the evaluation of the trainer's current policy: the ``kind="eval"`` event's
            fields (``return_mean``, ``score`` and the rest; the loop adds ``kind``, ``step``,
            ``total`` and ``flag``).
        save: ``save(where, evaluation)`` writes the current policy's artifact to the slot
            directory ``where``, with ``evaluation`` as its config's ``evaluation``.
        score: the evaluation's field that selects ``best/`` (higher is better).
        flag: the eval event's field that says whether it became ``best/``.
        best: the best score so far (a resume: of the evaluations before its checkpoint).
        logged: the events a resumed run kept (:meth:`~ilflow_hub.runlog.RunDir.resume_to`).
        progress: called with every event as it is logged.
        checkpoint_every: env steps between checkpoints, each logged as a
            ``kind="checkpoint"`` event; None: a checkpoint (not logged) at every evaluation.
            Either way one at ``steps``.
        evaluate_at_end: also evaluate at ``steps`` when it is not on the cadence.
        record_every: env steps between snapshots (``snapshots/step_N/``; the first evaluation
            and the last step are recorded too); None: no snapshots.
    """

    def __init__(self, run_dir: RunDir, trainer, steps: int, *, eval_every: int,
                 evaluate: Callable[[], dict], save: Callable[[Path, dict], None], score: str, flag: str,
                 best: float, logged: list[dict], progress: Callable[[dict], None] | None = None,
                 checkpoint_every: int | None = None, evaluate_at_end: bool = True,
                 record_every: int | None = None):
        self.run_dir, self.trainer, self.steps, self.eval_every = run_dir, trainer, steps, eval_every
        self._evaluate, self._save, self.score, self.flag, self.best = evaluate, save, score, flag, best
        self.logged, self.progress = logged, progress
        self.checkpoint_every, self.evaluate_at_end, self.record_every = \
            checkpoint_every, evaluate_at_end, record_every
        self.last_recorded = max(run_dir.snapshot_steps(), default=-1)

    def log(self, event: dict) -> None:
        """Append ``event`` to the run's log (and TensorBoard) and tell ``progress``."""
        self.run_dir.log(event)
        if self.progress is not None:
            self.progress(event)

    def _on_trainer_event(self, event: dict) -> None:
        self.log({**event, "total": self.steps})

    def _on_cadence(self, step: int, every: int | None) -> bool:
        return bool(every) and step % every < self.trainer.num_envs

    def _next_point(self, step: int) -> int:
        """The next env step past ``step`` at which the loop evaluates or checkpoints."""
        points = [(step // self.eval_every + 1) * self.eval_every, self.steps]
        if self.checkpoint_every:
            points.append((step // self.checkpoint_every + 1) * self.checkpoint_every)
        return min(points)

    def run(self, session: dict) -> None:
        """Log ``session`` (where this session trains), redo a lost evaluation, train to the end."""
        trainer = self.trainer
        self.log({**session, "total": self.steps})
        at = trainer.env_steps
        # killed after the checkpoint at `at`, before its evaluation was logged: redo it
        if at > 0 and not any(e.get("kind") == "eval" and e.get("step") == at for e in self.logged) and \
                (self.checkpoint_every is None or self._on_cadence(at, self.eval_every)):
            self.evaluate()
        while trainer.env_steps < self.steps:
            trainer.train(self._next_point(trainer.env_steps), callback=self._on_trainer_event)
            at = trainer.env_steps
            end = at >= self.steps
            on_checkpoints = self._on_cadence(at, self.checkpoint_every)
            evaluating = self._on_cadence(at, self.eval_every) or (end and self.evaluate_at_end)
            if end or on_checkpoints or (self.checkpoint_every is None and evaluating):
                trainer.save_checkpoint(self.run_dir.checkpoint)
            if evaluating:
                self.evaluate()
            if on_checkpoints:
                self.log({"kind": "checkpoint", "step": at, "path": str(self.run_dir.checkpoint), "total": self.steps})

    def evaluate(self) -> None:
        """Evaluate the current policy, fill the slots, log the ``kind="eval"`` event."""
        if not self.run_dir.started:
            self.trainer.save_checkpoint(self.run_dir.checkpoint)  # a slot is never saved before a checkpoint
        step = self.trainer.env_steps
        result = self._evaluate()
        became_best = self.save_slots(result)
        if self.record_every is not None and (step >= self.steps or self.last_recorded < 0
                                              or step - self.last_recorded >= self.record_every):
            self._save(self.run_dir.slot(step), {"return_mean": result["return_mean"]})
            self.last_recorded = step
        self.log({"kind": "eval", "step": step, "total": self.steps, **result, self.flag: became_best})

    def save_slots(self, result: dict) -> bool:
        """Save the current policy as ``policy/``, and as ``best/`` if ``result`` beats the best so far (True)."""
        evaluation = {k: result[k] for k in ARTIFACT_EVALUATION}
        self._save(self.run_dir.policy, evaluation)
        if result[self.score] > self.best:
            self.best = result[self.score]
            self._save(self.run_dir.best, evaluation)
            return True
        return False
