"""Real read-only and full filesystems for the tests: a tmpfs in a private mount namespace.

Root ignores permissions, so a read-only or full filesystem has to be a real mount; tests
that need one are marked :data:`MOUNTS` and run where a process may mount a tmpfs in its own
mount namespace (root in a container with CAP_SYS_ADMIN, as CI is).
"""

from __future__ import annotations

import shutil
import subprocess
import tempfile

import pytest


def can_mount() -> bool:
    """Whether ``unshare -m`` may mount a tmpfs here."""
    if shutil.which("unshare") is None:
        return False
    with tempfile.TemporaryDirectory() as d:
        return subprocess.run(["unshare", "-m", "sh", "-c", f"mount -t tmpfs -o size=4k tmpfs {d}"],
                              capture_output=True).returncode == 0


MOUNTS = pytest.mark.skipif(not can_mount(), reason="needs unshare + mount (a private mount namespace)")
