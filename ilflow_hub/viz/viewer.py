"""Open a recording in the Rerun viewer, and read one back with Rerun's own reader.

The viewer is the ``rerun`` binary that ships inside the rerun-sdk wheel (package
``rerun_cli``), so it always matches the SDK that wrote the file.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
import sys
from pathlib import Path

from ilflow_hub.errors import IlflowError

RECORDING_NAME = "rollouts.rrd"
# Every .rrd starts with a 12-byte header: the FourCC "RRF" + the format's generation (rerun-sdk
# 0.46 writes "RRF2"), the SDK version and an options word. Checked before the viewer starts, as
# the viewer itself only logs "Not an RRD file" and keeps serving.
RRD_MAGIC = b"RRF"
RRD_HEADER_BYTES = 12


def rerun_binary() -> Path | None:
    """The ``rerun`` executable shipped with rerun-sdk, else one on PATH, else None."""
    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.origin is not None:
        shipped = Path(spec.origin).parent / ("rerun.exe" if sys.platform == "win32" else "rerun")
        if shipped.is_file():
            return shipped
    found = shutil.which("rerun")
    return Path(found) if found else None


def recording_path(path: str | os.PathLike) -> Path:
    """The ``.rrd`` file meant by ``path``: the file itself, or ``RUN/rollouts.rrd`` for a run directory."""
    path = Path(path)
    rrd = path / RECORDING_NAME if path.is_dir() else path
    if not rrd.is_file():
        where = f"run directory {path} has no {RECORDING_NAME}" if path.is_dir() else f"{path} does not exist"
        raise IlflowError(f"{where}; record one with `ilflow policy eval RUN --record`")
    with rrd.open("rb") as f:
        header = f.read(RRD_HEADER_BYTES)
    if len(header) < RRD_HEADER_BYTES or not header.startswith(RRD_MAGIC):
        raise IlflowError(f"{rrd}: not a readable Rerun recording (no .rrd header); record one with "
                          "`ilflow policy eval RUN --record`")
    return rrd


def open_viewer(path: str | os.PathLike, *, wait: bool = True) -> subprocess.Popen:
    """Open the Rerun viewer on a recording or a run directory.

    Args:
        path: an ``.rrd`` file or a run directory holding ``rollouts.rrd``.
        wait: block until the viewer window is closed.
    """
    rrd = recording_path(path)
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise IlflowError(
            f"cannot open the Rerun viewer on {rrd}: no display (DISPLAY and WAYLAND_DISPLAY are unset); "
            "serve it to a browser instead: `ilflow view RUN --web` (then open http://<this host>:9090)"
        )
    binary = rerun_binary()
    if binary is None:
        raise IlflowError(f"cannot open {rrd}: the `rerun` viewer binary was not found; reinstall rerun-sdk")
    try:
        viewer = subprocess.Popen([str(binary), str(rrd)])
    except OSError as e:
        raise IlflowError(f"cannot start the Rerun viewer {binary}: {e}") from e
    if wait and viewer.wait() != 0:
        raise IlflowError(f"the Rerun viewer on {rrd} exited with status {viewer.returncode}")
    return viewer


def serve_web(path: str | os.PathLike, *, port: int = 9090, bind: str = "127.0.0.1", wait: bool = True,
              grpc_port: int | None = None) -> subprocess.Popen:
    """Serve a recording to web browsers with the Rerun web viewer (no display needed).

    Runs the bundled ``rerun --serve-web`` on the recording: the viewer page at
    ``http://<host>:port`` and the recording over gRPC (``grpc_port``, Rerun's default
    9876) on ``bind`` — this machine only by default (a recording can hold what a run
    should not publish). For a machine where RL runs and nobody sits (a cluster node, a
    cloud box): forward the two ports over ssh (``ssh -L 9090:localhost:9090 -L
    9876:localhost:9876``), or pass an explicit reachable ``bind`` address.
    """
    from ilflow_hub.checks import port as check_port

    check_port("--port", port)
    check_port("grpc_port", grpc_port)
    rrd = recording_path(path)
    binary = rerun_binary()
    if binary is None:
        raise IlflowError(f"cannot serve {rrd}: the `rerun` viewer binary was not found; reinstall rerun-sdk")
    cmd = [str(binary), "--serve-web", "--web-viewer-port", str(port), "--bind", bind]
    if grpc_port is not None:
        cmd += ["--port", str(grpc_port)]
    try:
        server = subprocess.Popen([*cmd, str(rrd)])
    except OSError as e:
        raise IlflowError(f"cannot start the Rerun web viewer {binary}: {e}") from e
    if wait and server.wait() != 0:
        raise IlflowError(f"the Rerun web viewer on {rrd} exited with status {server.returncode}")
    return server


def read_recording(path: str | os.PathLike) -> set[str]:
    """Open an ``.rrd`` with Rerun's reader and return its entity paths, e.g. ``"/rollouts/ep_0/h"``.

    Raises IlflowError when the file is missing or Rerun cannot read it.
    """
    from rerun.chunk import RrdReader

    rrd = recording_path(path)
    try:
        return set(RrdReader(rrd).store().schema().entity_paths())
    except (ValueError, OSError, RuntimeError) as e:  # the bindings raise RuntimeError for a corrupt file
        raise IlflowError(f"{rrd}: not a readable Rerun recording ({e})") from e
