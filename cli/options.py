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
