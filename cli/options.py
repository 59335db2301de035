"""Option types shared by several commands, declared once."""

from __future__ import annotations

import math
import os
import sys
from pathlib import Path
from typing import Annotated

import typer

from ilflow_hub import checks
from ilflow_hub.devices import check_device_name
from ilflow_hub.errors import IlflowError


def checked_by(check):
    """A typer callback that runs one of :mod:`ilflow_hub.checks` on an option as it is parsed.

    A bad value is a usage error (exit 2) naming the option and the value, before any import
    or work; the library runs the same check for Python callers.
    """
    def callback(param: typer.CallbackParam, value):
        name = max(param.opts, key=len)
        try:
            return check(name, value)
        except IlflowError as e:
            raise typer.BadParameter(str(e).removeprefix(name).lstrip(), param=param) from None

    return callback


#: Multiplies every ``--steps`` and ``--epochs`` (at least 1 remains): a smoke run of a command as
#: written, at a fraction of its budget (how the test suite runs the README's and the cards' commands).
BUDGET_SCALE_ENV = "ILFLOW_BUDGET_SCALE"


def scaled_budget(param: typer.CallbackParam, value):
    """A budget option (``--steps``, ``--epochs``) times ``ILFLOW_BUDGET_SCALE`` (unset or empty: 1),
    said on stderr when it changes the value; a scale outside ``(0, 1]`` is a usage error."""
    raw = os.environ.get(BUDGET_SCALE_ENV, "").strip()
    if value is None or not raw:
        return value
    try:
        scale = float(raw)
    except ValueError:
        scale = math.nan
    if not 0 < scale <= 1:
        raise typer.BadParameter(f"{BUDGET_SCALE_ENV}={raw!r} must be a number in (0, 1] (unset it for the "
                                 "full budget)", param=param)
    scaled = max(1, round(value * scale))
    if scaled != value:
        print(f"note: {BUDGET_SCALE_ENV}={raw}: {max(param.opts, key=len)} {value} -> {scaled}", file=sys.stderr)
    return scaled


def seed_option(help: str):
    """``--seed`` under the one rule for seeds, ``0 <= seed < 2**32`` (:func:`ilflow_hub.checks.seed`)."""
    return typer.Option("--seed", callback=checked_by(checks.seed), help=f"{help} 0 <= seed < 2**32.")


def state_weight_option(help: str = "Weight w of the state-density term."):
    """``--state-weight`` within ``[0, 1000]`` (:func:`ilflow_hub.checks.state_weight`)."""
    return typer.Option("--state-weight", callback=checked_by(checks.state_weight),
                        help=f"{help} 0 <= w <= 1000.")


def check_form(name: str, value: str | None) -> str | None:
    """``--form``: one of the reward forms (:data:`ilflow_hub.reward.shaping.FORMS`), or None for
    the reward's default; another name is refused naming the forms (:func:`~ilflow_hub.reward.shaping.form_named`)."""
    if value is None:
        return None
    from ilflow_hub.reward.shaping import form_named

    return form_named(value).name


def form_option(help: str):
    """``--form``, checked as it is parsed: ``contrast`` or ``paper``."""
    return typer.Option("--form", callback=checked_by(check_form), help=help)


def paper_knob(ctx: typer.Context, state_weight: float | None, form: str | None) -> None:
    """``--state-weight`` is the paper form's knob: without ``--form paper`` it is a usage error
    (exit 2, before any work), never a switch of the form."""
    if state_weight is not None and form != "paper":
        given = f"here --form is {form}" if form else "without --form the reward's default form is used"
        raise typer.BadParameter(f"{state_weight:g} is w of the form paper (log p(s'|s,h) + w·log p(s'|h)) and "
                                 f"{given}; give --form paper with it, or leave --state-weight out", ctx=ctx,
                                 param_hint="--state-weight")


JsonOpt = Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout instead of a summary.")]
OverwriteOpt = Annotated[bool, typer.Option("--overwrite", help="Replace the output if it already exists.")]
EnvOpt = Annotated[str, typer.Option("--env", help="Gymnasium env id, e.g. Hopper-v5.")]
OutDirOpt = Annotated[Path, typer.Option("--out", help="Output directory (must not exist).")]
RefArg = Annotated[str, typer.Argument(help="A local directory, or a Hub repo id `user/name[@revision]`.")]
PullRefArg = Annotated[str, typer.Argument(metavar="REPO", help="Hub repo id `user/name[@revision]`.")]
# A push takes `REPO PATH`, as `hf upload` does; `PATH REPO` (the order before) still works for one release.
PushRepoArg = Annotated[str, typer.Argument(metavar="REPO", help="Hub repo id `user/name` (the order PATH REPO "
                                                                 "still works, deprecated).")]
RevisionOpt = Annotated[str | None, typer.Option("--revision", help="Branch, tag or commit id; the same as "
                                                                    "REPO@revision (both given must agree).")]
PushRevisionOpt = Annotated[str | None, typer.Option("--revision", help="Branch to commit to (created from main if "
                                                                        "missing); the same as REPO@branch.")]
LocalDirOpt = Annotated[Path | None, typer.Option("--local-dir", help="Download into this directory (default: the "
                                                                      "cache); a later pull replaces it with the new "
                                                                      "revision's files once it succeeds.")]
PrivateOpt = Annotated[bool, typer.Option("--private", help="Create the Hub repo as private.")]
MaxBytesOpt = Annotated[int | None, typer.Option("--max-bytes", min=1, help="Refuse an npz archive that decompresses to more "
                                          "than this many bytes in all (default 2000000000: 2 GB).")]

# Training runs (`expert train`, `policy train`): one meaning per option.
RunOutOpt = Annotated[Path, typer.Option("--out", help="Run directory (never overwritten; see --resume).")]
StepsOpt = Annotated[int, typer.Option("--steps", callback=scaled_budget,
                                        help="Total env steps (a resumed run continues to this total).")]
RunSeedOpt = Annotated[int | None, seed_option("Run seed (default 0).")]
PresetOpt = Annotated[str | None, typer.Option("--preset", help="SAC preset: cpu (default) or paper.")]
ResumeOpt = Annotated[bool, typer.Option("--resume", help="Continue the run in --out from its checkpoint; "
                                                          "options that differ from its run.json are refused.")]
TensorboardOpt = Annotated[bool | None, typer.Option("--tensorboard/--no-tensorboard",
                                                     help="Also write TensorBoard event files to RUN/tensorboard "
                                                          "(default: when the tensorboard package is installed).")]
EvalEveryOpt = Annotated[int | None, typer.Option("--eval-every", help="Env steps between evaluations "
                                                                       "(kept by a resume).")]
# The spelling is checked as the option is parsed; whether this machine has the device, by the library.
DeviceOpt = Annotated[str, typer.Option("--device", callback=checked_by(check_device_name),
                                        help="Where to train: auto (CUDA when available, default), cpu or cuda[:N].")]

# Reward models: one meaning per option.
RewardOpt = Annotated[str, typer.Option("--reward", help="Reward model: a path or user/name[@rev].")]
FormOpt = Annotated[str | None, form_option(
    "Reward form: contrast (the default where the reward has its flows: log p(s') - log p_D(s') at h = 0, p_D "
    "the density of degenerate behaviour, vetoed where log p(s') is below the expert's 1% quantile, zero level "
    "at uniform random, capped at the expert) or paper (IL-flOw "
    "as published: log p(s'|s,h), the agent choosing h, zero level at uniform random scored at h_max; the "
    "default for a reward without the contrast flow).")]
PaperStateWeightOpt = Annotated[float | None, state_weight_option("Weight w of the state-density term "
                                                                  "w·log p(s'|h), with --form paper only "
                                                                  "(default 0).")]
StateWeightOpt = Annotated[float, state_weight_option()]
EpochsOpt = Annotated[int, typer.Option("--epochs", callback=scaled_budget, help="Passes over the transitions (paper: 1000).")]
FitSeedOpt = Annotated[int, seed_option("Seed of the flows' initialization and batches.")]

# Demo collection.
CollectSeedOpt = Annotated[int, seed_option("Episode i resets with seed + i.")]


def renamed(value, old_value, *, new: str, old: str):
    """Merge an option renamed for one meaning per name with its old, hidden spelling.

    The old spelling still works for one release (with a note on stderr); giving both is
    a usage error.
    """
    import sys

    if old_value is None:
        return value
    if value is not None:
        raise typer.BadParameter(f"give {new} (the new name of {old}), not both")
    print(f"note: {old} is now {new} here; the old name goes away in the next release", file=sys.stderr)
    return old_value


def _usage_error(error: IlflowError, hint: str) -> typer.BadParameter:
    return typer.BadParameter(str(error), param_hint=hint)


def pull_ref(ref: str, revision: str | None) -> str:
    """A pull's ``REPO`` with ``--revision`` folded in (:func:`ilflow_hub.hub.with_revision`);
    two different revisions are a usage error (exit 2)."""
    from ilflow_hub.hub import with_revision

    try:
        return with_revision(ref, revision)
    except IlflowError as e:
        raise _usage_error(e, "REPO / --revision") from None


def push_target(command: str, first: str, second: str, revision: str | None = None, *, branches: bool = True):
    """A push's two arguments as ``(repo_id, revision, path, note)``: ``REPO PATH``, or the deprecated
    ``PATH REPO`` (:func:`ilflow_hub.hub.push_target` tells them apart), whose ``note`` the command
    prints on stderr once the push is done (an error stays one line); None for ``REPO PATH``.

    Args:
        command: the command, for the note (``ilflow reward push``).
        first, second: the arguments as given.
        revision: ``--revision``; it and ``REPO@revision`` must agree.
        branches: whether the artifact can go to a branch; if not, a revision is a usage error.

    A missing directory, an ambiguous pair or two different revisions is a usage error (exit 2).
    """
    from ilflow_hub.hub import push_target as read

    try:
        target = read(first, second)
    except IlflowError as e:
        raise _usage_error(e, "REPO PATH") from None
    if revision is not None and target.revision not in (None, revision):
        raise typer.BadParameter(f"{target.repo_id}@{target.revision} and --revision {revision} name two "
                                 "revisions; give one", param_hint="REPO / --revision")
    revision = revision or target.revision
    if revision is not None:
        from ilflow_hub.hub.ref import check_revision

        try:
            check_revision(revision)
        except IlflowError as e:
            raise _usage_error(e, "--revision") from None
    if revision is not None and not branches:
        raise typer.BadParameter(f"{target.repo_id}@{revision}: {command} pushes to main (LeRobot moves the v3.0 "
                                 "tag there); leave out the revision", param_hint="REPO")
    note = (f"note: `{command} PATH REPO` is now `{command} REPO PATH` (as `hf upload`); the old order goes away "
            "in the next release") if target.old_order else None
    return target.repo_id, revision, target.path, note
