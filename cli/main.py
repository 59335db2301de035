"""Entry point: the command tree and the mapping of errors to one-line messages."""

from __future__ import annotations

import os
import sys

import typer

from ilflow_hub.cli import demos

app = typer.Typer(
    name="ilflow",
    help="Imitation learning from observation with IL-flOw: demos, flow rewards, policies.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
app.add_typer(demos.app, name="demos")


@app.command("reward", context_settings={"allow_extra_args": True, "ignore_unknown_options": True})
def reward_placeholder() -> None:
    """Train, score, calibrate and share flow reward models (coming in a later release)."""
    raise typer.Exit(_not_yet("reward"))


@app.command("policy", context_settings={"allow_extra_args": True, "ignore_unknown_options": True})
def policy_placeholder() -> None:
    """Train a policy against a pulled reward with finite-horizon SAC (coming later)."""
    raise typer.Exit(_not_yet("policy"))


def _not_yet(name: str) -> int:
    print(f"error: `ilflow {name}` is not available in this version yet", file=sys.stderr)
    return 2


def main() -> None:
    """Run the CLI; user errors become one line on stderr and a non-zero exit."""
    from ilflow_hub.errors import IlflowError

    if not sys.stderr.isatty():  # no download/upload bars in logs and pipes
        os.environ.setdefault("HF_HUB_DISABLE_PROGRESS_BARS", "1")
        os.environ.setdefault("TQDM_DISABLE", "1")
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
