"""Atomic publishing: all or nothing at the destination, with ordinary permissions."""

from __future__ import annotations

import os
import stat

import pytest

from ilflow_hub.atomic import atomic_dir, atomic_write_text


def test_published_files_and_dirs_get_the_umask_mode_not_tempfile_private_ones(tmp_path):
    old = os.umask(0o022)
    try:
        atomic_write_text(tmp_path / "a.json", "{}")
        with atomic_dir(tmp_path / "artifact") as d:
            atomic_write_text(d / "config.json", "{}")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "a.json").stat().st_mode) == 0o644
    assert stat.S_IMODE((tmp_path / "artifact").stat().st_mode) == 0o755
    assert stat.S_IMODE((tmp_path / "artifact" / "config.json").stat().st_mode) == 0o644


def test_a_failed_block_leaves_nothing(tmp_path):
    with pytest.raises(RuntimeError):
        with atomic_dir(tmp_path / "out") as d:
            (d / "half.bin").write_bytes(b"x")
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_temporaries_of_a_killed_writer_are_cleaned_by_the_next_one(tmp_path):
    import subprocess
    import sys

    from ilflow_hub.atomic import atomic_dir, atomic_write_text

    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    pid = int(dead.stdout)  # a process that has exited
    (tmp_path / f".out.{pid}.abc123.tmp").mkdir()  # what kill -9 mid-write leaves
    (tmp_path / f".f.json.{pid}.xyz.tmp").write_text("half")
    alive = tmp_path / f".out.{os.getpid()}.live.tmp"
    alive.mkdir()  # a writer still at work: left alone
    with atomic_dir(tmp_path / "out") as d:
        (d / "x").write_text("1")
    atomic_write_text(tmp_path / "f.json", "{}")
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["out", "f.json", alive.name])
