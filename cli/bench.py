"""`ilflow bench`: a protocol's grid of trials on Ray, resumable; the report with rliable aggregates."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer
from typer.core import TyperGroup

from ilflow_hub.cli.options import JsonOpt, PrivateOpt, PushRevisionOpt
from ilflow_hub.cli.output import emit, note


class _RunByDefault(TyperGroup):
    """``ilflow bench PROTOCOL ...`` is ``ilflow bench run PROTOCOL ...``."""

    def parse_args(self, ctx, args):
        if args and args[0] not in self.commands and not args[0].startswith("-"):
            args = ["run", *args]
        return super().parse_args(ctx, args)


app = typer.Typer(cls=_RunByDefault, no_args_is_help=True,
                  help="Benchmark protocols: env × method × demos × seed trials on Ray, reported with CIs.\n\n"
                       "ilflow bench PROTOCOL.toml --out DIR [--workers N | --address ADDR] runs `bench run`: "
                       "--workers N concurrent trials on a local Ray (default: the cores; 127.0.0.1 only, no "
                       "dashboard), --address ADDR joins an existing Ray cluster instead (DIR on storage every "
                       "node sees). Rerun the same command to resume.")


def _summary_text(summary: dict) -> str:
    chosen = "" if summary["selected"] == summary["trials"] else f" ({summary['selected']} chosen by --only)"
    lines = [f"bench      {summary['out']}: {summary['trials']} trials{chosen}, {summary['ran']} run now, "
             f"{summary['skipped']} already finished, {len(summary['failed'])} failed",
             f"report     {summary['report']}   {summary['markdown']}", ""]
    lines.append(Path(summary["markdown"]).read_text())
    return "\n".join(lines)


def _duration(seconds: float) -> str:
    seconds = int(seconds)
    return f"{seconds // 3600}h{seconds % 3600 // 60:02d}m" if seconds >= 3600 else f"{seconds // 60}m{seconds % 60:02d}s"


class _Progress:
    """One line per finished (or failed, or skipped) trial with the count and an ETA, and on a
    terminal an overall bar of the trials left (rich prints the lines above it)."""

    def __init__(self):
        self.bar = self.task = None

    def __call__(self, event: dict) -> None:
        if event["kind"] == "planned" and event["total"] and sys.stderr.isatty():
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, \
                TimeRemainingColumn

            self.bar = Progress(TextColumn("trials"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                                TextColumn("eta"), TimeRemainingColumn(), console=Console(stderr=True), transient=True)
            self.bar.start()
            self.task = self.bar.add_task("trials", total=event["total"])
        _tell(event)
        if self.bar is not None and event["kind"] in ("done", "failed"):
            self.bar.update(self.task, completed=event["done"])

    def close(self) -> None:
        if self.bar is not None:
            self.bar.stop()


def _tell(event: dict) -> None:
    """The line an event gets on stderr (none for ``planned``)."""
    kind = event["kind"]
    if kind == "planned":
        return
    if kind == "ray":
        note(event["message"])
        return
    if kind == "skipped":
        note(f"skip   {event['label']}: already finished")
        return
    eta = "unknown" if event["eta_s"] is None else _duration(event["eta_s"])
    count = f"[{event['done']}/{event['total']}, {_duration(event['elapsed_s'])} elapsed, eta {eta}]"
    if kind == "progress":
        running = "; ".join(f"{r['label']} at {r['step']}/{r['steps']}" for r in event["running"])
        note(f"run    {running} {count}")
        return
    if kind == "failed":
        note(f"FAILED {event['label']} after {event['attempts']} attempt(s): {event['error']} {count}")
        return
    r = event["record"]
    final, best = r["final"]["normalized"], r["best"]["normalized"]
    show = lambda v: "unknown" if v is None else f"{v:.2f}"  # noqa: E731
    note(f"done   {event['label']}: final {show(final)}  best {show(best)} (step {r['best']['step']})  "
         f"{_duration(r['wall_s'])} {count}")


def _stoppable() -> None:
    """Stop the bench as Ctrl-C does (Ray shut down, trials resumable) on SIGTERM, and on SIGINT
    also when the shell started it in the background (``nohup ilflow bench … &`` ignores SIGINT,
    so ``kill -INT`` did nothing)."""
    import signal

    def interrupt(signum, frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, interrupt)
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)


@app.command("run")
def run(
    protocol: Annotated[Path, typer.Argument(help="The protocol: a TOML file (see benchmarks/protocols/).")],
    out: Annotated[Path, typer.Option("--out", help="The bench directory: new, or this protocol's from an earlier "
                                                    "run (finished trials are skipped, unfinished ones resumed).")],
    workers: Annotated[int | None, typer.Option("--workers", min=1, help="Concurrent trials of the local Ray "
                                                "(default: the number of cores; 1 CPU each). Ignored with "
                                                "--address, where the cluster's CPUs decide.")] = None,
    address: Annotated[str | None, typer.Option("--address", help="Join this Ray cluster (host:port or "
                                                "ray://host:port) instead of starting a local Ray. Every node "
                                                "needs ilflow-hub installed, and --out must be on storage all "
                                                "nodes see at the same path. 127.0.0.1:PORT joins a Ray on this "
                                                "machine started with --node-ip-address 127.0.0.1.")] = None,
    gpus_per_trial: Annotated[float, typer.Option("--gpus-per-trial", min=0, help="GPUs Ray reserves per trial: "
                                                  "a fraction of one, or whole GPUs (default 0: trials train on "
                                                  "the CPU). More than a node of the Ray has is refused.")] = 0.0,
    only: Annotated[list[str] | None, typer.Option("--only", metavar="PATTERN", help="Run only the trials whose "
                                                   "id (ENV/METHOD/demosN/PRESET-STEPS/seedK, as under "
                                                   "OUT/trials/) matches this glob; repeat for more. To share a "
                                                   "protocol among machines without a cluster, or run its cheap "
                                                   "trials first. The report covers every finished trial.")] = None,
    progress_every: Annotated[float, typer.Option("--progress-every", min=1, metavar="SECONDS",
                                                  help="While no trial finishes, a line this often with each "
                                                  "running trial's step and an ETA from the steps trained so "
                                                  "far.")] = 900.0,
    as_json: JsonOpt = False,
) -> None:
    """Run a protocol's trials on Ray and write OUT/bench.json and OUT/bench.md; rerun to resume.

    Without --address a local Ray starts with --workers CPUs, listening on 127.0.0.1 only, with no dashboard and no job server. Demos and rewards are made once per (env, demo count, data seed) and shared. A failed trial is retried once, then reported; the others go on, and the command exits non-zero naming the failed ones.

    Examples:
      ilflow bench benchmarks/protocols/smoke.toml --out bench/smoke --workers 2
      ilflow bench benchmarks/protocols/table1-cpu.toml --out bench/table1 --address head-node:6379
      ilflow bench benchmarks/protocols/table1-cpu.toml --out bench/table1 --only 'Hopper-v5/*' --only '*/bco/*'
    """
    from ilflow_hub.bench import load_protocol, run_bench
    from ilflow_hub.errors import IlflowError

    _stoppable()
    progress = _Progress()
    try:
        summary = run_bench(load_protocol(protocol), out, workers=workers, address=address,
                            gpus_per_trial=gpus_per_trial, only=only, on_event=progress,
                            progress_every=progress_every)
    finally:
        progress.close()
    emit(summary, _summary_text(summary), as_json=as_json)
    if summary["failed"]:
        names = "; ".join(f"{f['id']} ({f['error']})" for f in summary["failed"])
        raise IlflowError(f"{len(summary['failed'])} trial(s) failed: {names}; the others finished "
                          f"(see {summary['report']})")


@app.command("report")
def report(
    out: Annotated[Path, typer.Argument(help="A bench directory.")],
    push: Annotated[str | None, typer.Option("--push", metavar="REPO", help="Then share the report as the Hub "
                                             "dataset REPO (user/name): bench.json, bench.md, the plots, "
                                             "protocol.toml and a card; no weights or checkpoints.")] = None,
    revision: PushRevisionOpt = None,
    private: PrivateOpt = False,
    as_json: JsonOpt = False,
) -> None:
    """Rebuild OUT/bench.json and OUT/bench.md from the run directories; --push REPO shares them on the Hub.

    Examples:
      ilflow bench report bench/smoke
      ilflow bench report bench/table1 --push user/ilflow-table1-cpu
    """
    from ilflow_hub.bench import rebuild_report

    if push is not None:
        from ilflow_hub.hub.ref import require_hub_id

        require_hub_id(push)  # before the report is rebuilt
    if revision is not None and push is None:
        raise typer.BadParameter("needs --push REPO", param_hint="'--revision'")
    result = rebuild_report(out)
    text = Path(result["markdown"]).read_text()
    if push is not None:
        from ilflow_hub.bench.share import push_report

        pushed = push_report(out, push, revision=revision, private=private)
        result.update(repo_id=pushed.repo_id, revision=revision, commit=pushed.commit, url=pushed.url)
        where = pushed.repo_id if revision in (None, "main") else f"{pushed.repo_id}@{revision}"
        text += f"\npushed {out} to dataset {where} at {pushed.commit}"
    emit(result, text, as_json=as_json)

