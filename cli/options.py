"""Option types shared by several commands, declared once."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

JsonOpt = Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout instead of a summary.")]
OverwriteOpt = Annotated[bool, typer.Option("--overwrite", help="Replace the output if it already exists.")]
EnvOpt = Annotated[str, typer.Option("--env", help="Gymnasium env id, e.g. Hopper-v5.")]
OutDirOpt = Annotated[Path, typer.Option("--out", help="Output directory (must not exist).")]
RefArg = Annotated[str, typer.Argument(help="A local directory, or a Hub repo id `user/name[@revision]`.")]
RepoIdArg = Annotated[str, typer.Argument(help="Hub repo id `user/name`.")]
PrivateOpt = Annotated[bool, typer.Option("--private", help="Create the Hub repo as private.")]

# Training runs (`expert train`, `policy train`): one meaning per option.
RunOutOpt = Annotated[Path, typer.Option("--out", help="Run directory (never overwritten; see --resume).")]
StepsOpt = Annotated[int, typer.Option("--steps", help="Total env steps (a resumed run continues to this total).")]
RunSeedOpt = Annotated[int | None, typer.Option("--seed", help="Run seed (default 0).")]
PresetOpt = Annotated[str | None, typer.Option("--preset", help="SAC preset: cpu (default) or paper.")]
ResumeOpt = Annotated[bool, typer.Option("--resume", help="Continue the run in --out from its checkpoint; "
                                                          "options that differ from its run.json are refused.")]
TensorboardOpt = Annotated[bool | None, typer.Option("--tensorboard/--no-tensorboard",
                                                     help="Also write TensorBoard event files to RUN/tensorboard "
                                                          "(default: when the tensorboard package is installed).")]
EvalEveryOpt = Annotated[int | None, typer.Option("--eval-every", help="Env steps between evaluations "
                                                                       "(kept by a resume).")]

# Reward models: one meaning per option.
RewardOpt = Annotated[str, typer.Option("--reward", help="Reward model: a path or user/name[@rev].")]
StateWeightOpt = Annotated[float, typer.Option("--state-weight", help="Weight w of the state-density term.")]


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
