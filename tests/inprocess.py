"""``ilflow ARGS`` in a fork of the test process: a process of its own, without importing torch again.

A subprocess of ``python -m ilflow_hub.cli.main`` spends most of a short command importing torch
and the command tree (2-8 s on a busy 2-core machine). A fork of the test process, where both are
imported once, runs the same ``main()`` (its one-line errors, its exit codes) in a process of its
own: its stdout and stderr are its file descriptors 1 and 2 (what C code and child processes write
lands there too), its environment, working directory, warnings, log handlers and module state die
with it, and a timeout kills its whole process group.

Keep a real subprocess where a fresh interpreter is the point: what a module reads from the
environment when it is first imported (the Hub client's ``HF_*``, ``HF_HUB_OFFLINE``), how the
installed entry point starts, signals sent from outside.
"""

from __future__ import annotations

import atexit
import os
import selectors
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

# What Python ignores when nothing sets warning filters (no -W, no PYTHONWARNINGS), as in a
# subprocess of the CLI; every other warning is shown once per place, on stderr.
_IGNORED_BY_PYTHON = (DeprecationWarning, PendingDeprecationWarning, ImportWarning, ResourceWarning)


def run_ilflow(args, *, cwd: str | Path | None = None, env: dict[str, str] | None = None,
               timeout: float = 900) -> subprocess.CompletedProcess:
    """Run ``ilflow ARGS`` in a fork; its exit status, stdout and stderr, as ``subprocess.run`` returns them.

    ``env``, like ``subprocess.run``'s, is the command's whole environment. A command still running
    after ``timeout`` seconds is killed with its process group, and the test fails.
    """
    import pytest
    import torch  # noqa: F401  imported before the fork, so that no command imports it again

    import ilflow_hub.cli.main  # noqa: F401  the command tree likewise

    argv = ["ilflow", *map(str, args)]
    out_r, out_w = os.pipe()
    err_r, err_w = os.pipe()
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "This process .* is multi-threaded", DeprecationWarning)
        pid = os.fork()
    if pid == 0:  # the command's process: it never returns into pytest
        os.close(out_r)
        os.close(err_r)
        _child(argv, out_w, err_w, cwd, env)
    os.close(out_w)
    os.close(err_w)
    chunks = {out_r: [], err_r: []}
    deadline = time.monotonic() + timeout
    with selectors.DefaultSelector() as sel:
        for fd in chunks:
            sel.register(fd, selectors.EVENT_READ)
        while sel.get_map() and time.monotonic() < deadline:
            for key, _ in sel.select(timeout=1.0):
                data = os.read(key.fd, 65536)
                if data:
                    chunks[key.fd].append(data)
                else:
                    sel.unregister(key.fd)
        timed_out = bool(sel.get_map())
    if timed_out:
        try:
            os.killpg(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    _, status = os.waitpid(pid, 0)
    for fd in chunks:
        os.close(fd)
    if timed_out:
        pytest.fail(f"`ilflow {' '.join(argv[1:])}` still running after {timeout} s")
    text = {fd: b"".join(parts).decode("utf-8", "replace") for fd, parts in chunks.items()}
    return subprocess.CompletedProcess(argv, os.waitstatus_to_exitcode(status), text[out_r], text[err_r])


def _child(argv: list[str], out_w: int, err_w: int, cwd, env) -> None:
    """Run ``main()`` as the command's process would, then leave without returning to the caller."""
    code = 1
    try:
        os.setpgid(0, 0)  # its own process group, which a timeout kills whole
        os.dup2(out_w, 1)
        os.dup2(err_w, 2)
        os.close(out_w)
        os.close(err_w)
        sys.stdout = sys.__stdout__ = open(1, "w", encoding="utf-8", closefd=False)
        sys.stderr = sys.__stderr__ = open(2, "w", encoding="utf-8", errors="backslashreplace", closefd=False)
        sys.stdin = open(os.devnull)
        if env is not None:
            os.environ.clear()
            os.environ.update(env)
        if cwd is not None:
            os.chdir(cwd)
        sys.argv = argv
        atexit._clear()  # pytest's exit handlers stay with pytest; the command registers its own
        import logging

        logging.getLogger().handlers = []  # pytest's capture handlers: log records reach stderr, as in a shell
        warnings.resetwarnings()  # pytest's "record everything" filters, for Python's defaults
        for category in _IGNORED_BY_PYTHON:
            warnings.simplefilter("ignore", category)
        warnings.showwarning = _show_on_stderr
        import torch

        # main() asks for one torch thread through OMP_NUM_THREADS, which only a fresh interpreter reads
        torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS") or 1))
        from ilflow_hub.cli.main import main

        try:
            main()
            code = 0
        except SystemExit as e:
            code = _exit_status(e.code)
        except BaseException:  # what Python prints for an exception nothing caught, and its status
            import traceback

            traceback.print_exc()
            code = 1
        atexit._run_exitfuncs()
        import threading

        threading._shutdown()  # a command's non-daemon threads finish first, as at interpreter exit
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except Exception:
                pass
        os._exit(code)


def _exit_status(code) -> int:
    """The status a process exits with for ``sys.exit(code)`` (a message is printed, status 1)."""
    if code is None:
        return 0
    if isinstance(code, int):
        return code
    print(code, file=sys.stderr)
    return 1


def _show_on_stderr(message, category, filename, lineno, file=None, line=None):
    sys.stderr.write(warnings.formatwarning(message, category, filename, lineno, line))
