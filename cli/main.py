"""Entry point: the command tree and the mapping of errors to one-line messages."""

from __future__ import annotations

import os
import sys

from pathlib import Path
from typing import Annotated

import typer

from ilflow_hub import checks
from ilflow_hub.cli import baseline, bench, demos, expert, policy, reward
from ilflow_hub.cli.options import checked_by

CONTEXT = {"help_option_names": ["-h", "--help"]}  # inherited by every subcommand's context

app = typer.Typer(
    name="ilflow",
    help="Imitation learning from observation with IL-flOw: demos, flow rewards, policies.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    context_settings=CONTEXT,
)
app.add_typer(demos.app, name="demos")


app.add_typer(reward.app, name="reward")
app.add_typer(policy.app, name="policy")
app.add_typer(expert.app, name="expert")
app.add_typer(bench.app, name="bench")
app.add_typer(baseline.app, name="baseline")


def versions() -> dict[str, str | None]:
    """Versions of ilflow-hub and the libraries whose APIs it relies on."""
    from importlib.metadata import PackageNotFoundError, version

    from ilflow_hub import __version__

    out: dict[str, str | None] = {"ilflow-hub": __version__}
    for name in ("torch", "lerobot", "rerun-sdk", "gymnasium", "huggingface-hub", "typer"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = None
    return out


def _version(value: bool) -> None:
    if value:
        print("  ".join(f"{k} {v or 'not installed'}" for k, v in versions().items()))
        raise typer.Exit(0)


@app.callback()
def root(
    version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True,
                                          help="Print the versions of ilflow-hub, torch, lerobot, rerun, gymnasium "
                                               "and exit.")] = False,
) -> None:
    """Imitation learning from observation with IL-flOw: demos, flow rewards, policies."""


@app.command("view")
def view(
    run: Annotated[Path, typer.Argument(help="A run directory or an .rrd file.")],
    web: Annotated[bool, typer.Option("--web", help="Serve the web viewer (no display needed; for remote "
                                                    "machines) instead of opening a window.")] = False,
    port: Annotated[int, typer.Option("--port", callback=checked_by(checks.port),
                                      help="With --web: the HTTP port of the viewer page (1 to 65535).")] = 9090,
    bind: Annotated[str, typer.Option("--bind", help="With --web: the address to listen on (default: this "
                                                     "machine only; 0.0.0.0 exposes it).")] = "127.0.0.1",
) -> None:
    """Open a run's rollouts.rrd in the Rerun viewer, or serve it to a browser (--web).

    Examples:
      ilflow view runs/pendulum
      ilflow view runs/hopper --web --port 9090      (then open http://localhost:9090; from another
                                                      machine: ssh -L 9090:localhost:9090 -L 9876:localhost:9876)
    """
    from ilflow_hub.viz.viewer import open_viewer, recording_path, serve_web

    rrd = recording_path(run)  # a missing or garbage recording is one line, before "serving"
    if web:
        import socket

        host = socket.gethostname() if bind in ("0.0.0.0", "::") else ("localhost" if bind == "127.0.0.1" else bind)
        hint = "" if bind != "127.0.0.1" else (f"; this machine only: from elsewhere, ssh -L {port}:localhost:{port} "
                                                "-L 9876:localhost:9876, or --bind 0.0.0.0")
        print(f"serving {rrd} at http://{host}:{port} (the viewer page; the recording streams over gRPC on port "
              f"9876){hint}; Ctrl-C stops", file=sys.stderr, flush=True)
        serve_web(rrd, port=port, bind=bind)
    else:
        open_viewer(rrd)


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
    from ilflow_hub.cli.policy import summary_text
    from ilflow_hub.cli.progress import stage_progress

    with stage_progress() as progress:  # every stage on stderr, with --json too
        summary = qs.run(out, note=note, progress=progress)
    emit(summary, summary_text(summary), as_json=as_json)


def debug_enabled() -> bool:
    """``ILFLOW_DEBUG`` asks for tracebacks: any value but unset, empty, ``0``, ``false``, ``no`` or ``off``."""
    return os.environ.get("ILFLOW_DEBUG", "").strip().lower() not in ("", "0", "false", "no", "off")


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
    as_json = json_requested(sys.argv[1:])
    from ilflow_hub.cli.output import start_command

    start_command()
    try:
        rc = app(standalone_mode=False)  # click returns, not raises, an Exit's code here
    except IlflowError as e:
        if debug_enabled():
            raise
        _fail(f"error: {e}", str(e), e.exit_code, as_json=as_json)
    except KeyboardInterrupt:
        _fail("interrupted", "interrupted", 130, as_json=as_json)
    except OSError as e:  # read-only or full disk, a file where a directory should be, permissions
        if debug_enabled():
            raise
        message = (f"{e.filename}: " if e.filename else "") + str(e.strerror or e)
        _fail(f"error: {message}", message, 1, as_json=as_json)
    except SystemExit:
        raise
    except Exception as e:  # click usage errors and the like
        shown = _click_exit(e)
        if shown is None:
            raise
        line, message, code = shown
        if message is None:  # help, or an exit a command chose: no error to report
            if line:
                print(line, file=sys.stderr)
            sys.exit(code)
        _fail(line, message, code, as_json=as_json)
    if rc == 130:  # typer turns Ctrl-C into Exit(130), which click returns here
        _fail("interrupted", "interrupted", 130, as_json=as_json)
    sys.exit(rc if isinstance(rc, int) else 0)


def json_requested(args: list[str]) -> bool:
    """Whether the command line asks for ``--json`` (among the options, before any ``--``)."""
    return "--json" in (args[:args.index("--")] if "--" in args else args)


def _fail(line: str, message: str, code: int, *, as_json: bool) -> None:
    """End with an error: ``line`` on stderr and, with ``--json``, ``{"error": message}`` on stdout; exit ``code``."""
    print(line, file=sys.stderr)
    if as_json:
        from ilflow_hub.cli.output import emit_error

        emit_error(message)
    sys.exit(code)


def _click_exception_classes() -> dict[str, tuple[type, ...]]:
    """Click's exception classes from click itself and from typer's vendored copy (typer >= 0.29)."""
    modules = []
    try:
        import click.exceptions

        modules.append(click.exceptions)
    except ImportError:
        pass
    try:
        from typer._click import exceptions as vendored  # typer 0.29 raises these, not click's

        modules.append(vendored)
    except ImportError:
        pass
    return {name: tuple(getattr(m, name) for m in modules if hasattr(m, name))
            for name in ("NoArgsIsHelpError", "UsageError", "ClickException", "Abort", "Exit")}


def _no_such_option_message(e: Exception) -> str:
    """click's message, suggesting only options spelled nearly alike: click's own cut-off (difflib's 0.6)
    offers ``--env`` for ``--device``."""
    name, offered = getattr(e, "option_name", None), getattr(e, "possibilities", None)
    if not name or offered is None:
        return e.format_message()
    import difflib

    close = difflib.get_close_matches(name, offered, cutoff=0.8)
    return f"No such option: {name}" + (f" (did you mean {', '.join(close)}?)" if close else "")


def _click_exit(e: Exception) -> tuple[str, str | None, int] | None:
    """A click/typer exception the project's way: ``(line for stderr, error message, exit code)``, the
    message None where it is no error (help, a command's own exit); None: not one of click's."""
    kinds = _click_exception_classes()
    if kinds["NoArgsIsHelpError"] and isinstance(e, kinds["NoArgsIsHelpError"]):
        return (e.ctx.get_help() if e.ctx is not None else str(e)), None, 2
    if kinds["UsageError"] and isinstance(e, kinds["UsageError"]):
        where = e.ctx.command_path if e.ctx is not None else "ilflow"
        message = f"{' '.join(_no_such_option_message(e).split())} (see `{where} --help`)"
        return f"error: {message}", message, 2
    if kinds["ClickException"] and isinstance(e, kinds["ClickException"]):
        message = " ".join(e.format_message().split())
        return f"error: {message}", message, e.exit_code
    if kinds["Abort"] and isinstance(e, kinds["Abort"]):
        return "aborted", "aborted", 1
    if kinds["Exit"] and isinstance(e, kinds["Exit"]):
        if e.exit_code == 130:  # typer turns Ctrl-C into Exit(130) (from KeyboardInterrupt)
            return "interrupted", "interrupted", 130
        return "", None, e.exit_code
    return None


if __name__ == "__main__":
    main()
