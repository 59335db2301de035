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
