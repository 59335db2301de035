"""What ``ilflow policy train`` is asked: one frozen dataclass, checked once where it is built.

A field left None means "the default" for a new run and "the run's own" for a resume (a
resume refuses a given value that contradicts what ``run.json`` recorded). What a run
resolved from these settings is :class:`~ilflow_hub.imitation.run.PolicyRun`, the typed
``run.json``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from ilflow_hub.errors import IlflowError
from ilflow_hub.reward.shaping import RewardShaping, check_paper_knob, form_named
from ilflow_hub.sac.config import SACConfig


# The averaged actors every new policy-train run on a preset tracks and evaluates beside the
# trained one (SACConfig.actor_ema, Polyak rates per actor step: time constants of ~1k and ~10k
# updates). A measurement of whether an average acts more steadily late in a run than the actor
# itself (research/steadiness.md): they never act in training and fill neither policy/ nor best/.
ACTOR_EMA = (1e-3, 1e-4)
# What a run may act with at evaluation and save as policy/ and best/: the trained actor, or one
# of the averages above (``policy train --act-with``)
ACTORS = ("trained", *(f"ema-{rate:g}" for rate in ACTOR_EMA))
# New runs act with the slow average: over table1-cpu's six contrast runs (Hopper-v5, Walker2d-v5,
# 3 seeds each) the trained actor fell in at least half of an evaluation's episodes after it had
# learned to move in four runs, once inside the final window (Hopper-v5 seed 0: final 0.66, best
# 0.90); the average at 1e-4 never did, and ends level with it or higher (final 0.88 there;
# research/steadiness.md §10). A run whose SAC config tracks no such average acts with the trained one.
DEFAULT_ACT_WITH = "ema-0.0001"


def actor_rate(act_with: str) -> float | None:
    """The Polyak rate of an ``--act-with`` name (None: the trained actor).

    Example:
        >>> actor_rate("ema-0.0001"), actor_rate("trained")
        (0.0001, None)
    """
    return None if act_with == "trained" else float(act_with.removeprefix("ema-"))


def warmup_steps(steps: int) -> int:
    """Uniform-random steps before the first update when none are given: 10% of ``steps`` in
    [256, 5000]. Policy train's rule, and every bench method's (baselines, ``sac-env``)."""
    return min(5_000, max(steps // 10, 256))


@dataclass(frozen=True)
class PolicyRunConfig:
    """The settings of one ``policy train`` session.

    Args:
        steps: total env steps (a resumed run continues to this total).
        reward: reward model path or Hub id (pinned at its commit in ``run.json``); on
            resume it may be None (the pinned one is used).
        env_id: the gymnasium env; must match the reward's.
        seed: run seed (networks, resets, warm-up); default 0.
        preset: SAC preset, ``cpu`` (default) or ``paper`` (finite-horizon either way).
        sac: a full :class:`~ilflow_hub.sac.SACConfig` instead of the preset.
        form: the reward form, ``contrast`` or ``paper`` (:data:`~ilflow_hub.reward.shaping.FORMS`;
            None: the reward's default, ``contrast`` where it has the flows).
        state_weight: w of the state-density term, the knob of ``form="paper"`` (refused with
            another form or none: a weight never chooses the form).
        shaping: a full :class:`~ilflow_hub.reward.shaping.RewardShaping` instead of
            ``form`` and ``state_weight``.
        eval_every: env steps between evaluations (default ``steps // 10``; a resumed run
            keeps the one it started with, recorded in run.json; given again, it holds for
            this session).
        record_every: env steps between recorded snapshots (default ``steps // 5``; kept
            on resume likewise).
        eval_episodes: deterministic evaluation episodes (fixed seeds) of a new run.
        learning_starts: uniform-random warm-up steps of a new run (default: 10% of
            ``steps``, at least 256, at most 5000).
        buffer_size: replay capacity in transitions (default: ``steps``, at most the
            preset's 1M), recorded in run.json; a resume may grow it.
        gamma: discount inside the horizon (default: the form's measured design, 0.99 for
            ``contrast``, 1 (the paper's undiscounted objective) for ``paper``; a given
            ``sac`` keeps its own; the horizon still ends every bootstrap).
        act_with: the actor evaluations score and ``policy/`` and ``best/`` hold (:data:`ACTORS`):
            an average of its weights, ``ema-0.0001`` (new runs' default, :data:`DEFAULT_ACT_WITH`)
            or ``ema-0.001``, or the ``trained`` actor itself (the default where the SAC config
            tracks no average); ``best/`` is selected by that actor's learned return, and the
            others are still evaluated beside it. A resume keeps the run's.
        device: where to train: ``auto`` (CUDA when available), ``cpu`` or ``cuda[:N]``
            (:func:`~ilflow_hub.devices.resolve_device`), resolved here to the device's name.
            The agent, the replay buffer and the reward that labels it live there
            (evaluation scores on the CPU); recorded in ``run.json``. A resume may train on
            another device than the run did.

    Example:
        >>> PolicyRunConfig(steps=20_000, reward="rewards/pendulum", env_id="Pendulum-v1", device="cpu").form is None
        True
        >>> PolicyRunConfig(steps=0)
        Traceback (most recent call last):
        ...
        ilflow_hub.errors.IlflowError: --steps must be an integer >= 1, got 0
    """

    steps: int
    reward: str | None = None
    env_id: str | None = None
    seed: int | None = None
    preset: str | None = None
    sac: SACConfig | None = None
    form: str | None = None
    state_weight: float | None = None
    shaping: RewardShaping | None = None
    eval_every: int | None = None
    record_every: int | None = None
    eval_episodes: int = 10
    learning_starts: int | None = None
    buffer_size: int | None = None
    gamma: float | None = None
    device: str = "auto"
    act_with: str | None = None

    def __post_init__(self) -> None:
        from ilflow_hub.checks import at_least, finite, seed as check_seed, state_weight as check_state_weight
        from ilflow_hub.devices import resolve_device
        from ilflow_hub.sac.config import preset as sac_preset

        at_least("--steps", self.steps)
        check_seed("--seed", self.seed)
        at_least("--eval-every", self.eval_every)
        at_least("--record-every", self.record_every)
        at_least("--eval-episodes", self.eval_episodes)
        at_least("--buffer-size", self.buffer_size)
        at_least("learning_starts", self.learning_starts, 0)
        check_state_weight("--state-weight", self.state_weight)
        check_paper_knob(self.state_weight, self.form, "--state-weight")
        if self.form is not None:
            form_named(self.form)  # an unknown or research form fails here, before anything is written
        object.__setattr__(self, "device", str(resolve_device(self.device)))
        if self.gamma is not None and not (finite("--gamma", self.gamma) > 0 and self.gamma <= 1):
            raise IlflowError(f"--gamma must be in (0, 1], got {self.gamma}")
        if self.preset is not None and self.sac is None:
            sac_preset(self.preset)  # an unknown preset fails here, before anything is written
        if self.act_with is not None and self.act_with not in ACTORS:
            raise IlflowError(f"--act-with {self.act_with!r}: choose one of {', '.join(ACTORS)}")

    def replace(self, **changes) -> PolicyRunConfig:
        """A copy with ``changes`` applied (checked like the constructor)."""
        return dataclasses.replace(self, **changes)
