"""Entry point: the command tree and the mapping of errors to one-line messages."""

from __future__ import annotations

import os
import sys

from pathlib import Path
from typing import Annotated

import typer

from ilflow_hub.cli import demos, expert, policy, reward

app = typer.Typer(
    name="ilflow",
    help="Imitation learning from observation with IL-flOw: demos, flow rewards, policies.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
app.add_typer(demos.app, name="demos")


app.add_typer(reward.app, name="reward")
app.add_typer(policy.app, name="policy")
app.add_typer(expert.app, name="expert")


@app.command("view")
def view(run: Annotated[Path, typer.Argument(help="A run directory or an .rrd file.")]) -> None:
    """Open a run's rollouts.rrd in the Rerun viewer.

    Example: ilflow view runs/pendulum
    """
    from ilflow_hub.viz import open_viewer

    open_viewer(run)


@app.command("quickstart")
def quickstart(
    out: Annotated[Path, typer.Option("--out", help="Where the demos, reward and run go.")] = Path("quickstart"),
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout.")] = False,
) -> None:
    """Run the whole chain locally: bundled expert → demos → flow reward → IL-flOw policy (Pendulum-v1).

    Example: ilflow quickstart --out quickstart
    """
    from ilflow_hub import quickstart as qs
    from ilflow_hub.cli.output import emit, note
    from ilflow_hub.cli.policy import _summary

    summary = qs.run(out, note=note)
    emit(summary, _summary(summary), as_json=as_json)


def main() -> None:
    """Run the CLI; user errors become one line on stderr and a non-zero exit."""
    from ilflow_hub.errors import IlflowError

    if not sys.stderr.isatty():  # no download/upload bars in logs and pipes
        os.environ.setdefault("HF_HUB_DISABLE_PROGRESS_BARS", "1")
        os.environ.setdefault("TQDM_DISABLE", "1")
    # Our networks are small: one intra-op thread is fastest, and on a machine shared with a
    # training run more threads oversubscribe the cores (flow training measured 10x slower).
    # Commands that want more (SAC's num_threads) set it explicitly; the user's setting wins.
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        rc = app(standalone_mode=False)  # click returns, not raises, an Exit's code here
    except IlflowError as e:
        if os.environ.get("ILFLOW_DEBUG"):
            raise
        print(f"error: {e}", file=sys.stderr)
        sys.exit(e.exit_code)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        sys.exit(130)
    except SystemExit:
        raise
    except Exception as e:  # click usage errors and the like
        import click

        if isinstance(e, click.exceptions.ClickException):
            e.show()
            sys.exit(e.exit_code)
        if isinstance(e, click.exceptions.Abort):
            sys.exit(1)
        if isinstance(e, click.exceptions.Exit):
            sys.exit(e.exit_code)
        raise
    sys.exit(rc if isinstance(rc, int) else 0)


if __name__ == "__main__":
    main()
