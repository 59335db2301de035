"""Atomic publishing: all or nothing at the destination, with ordinary permissions."""

from __future__ import annotations

import os
import re
import stat
from pathlib import Path

import pytest

from ilflow_hub.atomic import atomic_dir, atomic_write_text
from ilflow_hub.errors import IlflowError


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


def test_reading_the_umask_never_changes_it_for_other_threads(tmp_path):
    """``published_mode`` runs beside writer threads (TensorBoard's, Rerun's): while it reads the
    umask, a file created elsewhere still gets the user's mode, never a world-writable one."""
    import threading

    from ilflow_hub.atomic import current_umask, published_mode

    old = os.umask(0o022)
    stop = threading.Event()
    created: list[Path] = []

    def create_files() -> None:
        while not stop.is_set() and len(created) < 2000:
            p = tmp_path / f"f{len(created)}"
            p.write_bytes(b"")
            created.append(p)

    writer = threading.Thread(target=create_files)
    try:
        writer.start()
        for _ in range(2000):
            assert published_mode(directory=False) == 0o644 and current_umask() == 0o022
        stop.set()
        writer.join()
    finally:
        stop.set()
        os.umask(old)
    modes = {stat.S_IMODE(p.stat().st_mode) for p in created}
    assert created and modes == {0o644}


@pytest.fixture(scope="module", params=[0o022, 0o077], ids=["umask 022", "umask 077"])
def expert_run_under_umask(request, tmp_path_factory) -> tuple[Path, int]:
    """A short expert run (policy weights, checkpoint, log, TensorBoard, curves, lock) and a Rerun
    recording, written under one umask."""
    import gymnasium as gym

    from ilflow_hub.experts.train import train_expert
    from ilflow_hub.viz import RolloutRecorder

    mask = request.param
    root = tmp_path_factory.mktemp(f"umask{mask:03o}")
    before = os.umask(mask)
    try:
        train_expert("Pendulum-v1", 200, root / "run", eval_every=200, eval_episodes=1, learning_starts=100,
                     tensorboard=True)
        env = gym.make("Pendulum-v1")
        with RolloutRecorder(root / "run" / "rollouts.rrd", "Pendulum-v1") as rec:
            env.reset(seed=0)
            rec.begin_episode(env, "eval_000200/ep_0")
            rec.log_step(1, env, env_reward=env.step(env.action_space.sample())[1])
        env.close()
    finally:
        os.umask(before)
    return root / "run", mask


@pytest.mark.slow
def test_every_output_of_a_run_follows_the_umask(expert_run_under_umask):
    """Issue 23 item 7: policy weights, the checkpoint, rollouts.rrd and everything else get
    ``0666 & ~umask`` (``0777 & ~umask`` for directories), as a plain ``open`` would."""
    run, mask = expert_run_under_umask
    modes = {p.relative_to(run).as_posix(): stat.S_IMODE(p.stat().st_mode) for p in [run, *run.rglob("*")]}
    assert {"best/model.safetensors", "policy/model.safetensors", "checkpoint/state.safetensors", "rollouts.rrd",
            "metrics.jsonl", ".lock"} <= set(modes)
    assert any(name.startswith("tensorboard/") for name in modes)
    wrong = {name: oct(m) for name, m in modes.items()
             if m != ((0o777 if (run / name).is_dir() else 0o666) & ~mask)}
    assert not wrong, f"under umask {mask:03o}: {wrong}"


def test_the_run_lock_follows_a_group_writable_umask(tmp_path):
    """Under umask 002 (user-private groups) the lock is 0664 like the rest, not a fixed 0644."""
    from ilflow_hub.runlog import LOCK_NAME, RunLock

    before = os.umask(0o002)
    try:
        lock = RunLock(tmp_path).acquire()
        lock.release()
    finally:
        os.umask(before)
    assert stat.S_IMODE((tmp_path / LOCK_NAME).stat().st_mode) == 0o664


def test_replacing_a_directory_never_leaves_it_missing(tmp_path, monkeypatch):
    """A directory replaced in one atomic exchange where the OS has one (Linux); elsewhere in two
    renames, and a writer killed between them leaves the old copy aside, which the next reader of
    a run (and the next writer) puts back instead of deleting."""
    import subprocess
    import sys

    from ilflow_hub import atomic
    from ilflow_hub.runlog import RunDir

    with atomic_dir(tmp_path / "checkpoint") as d:
        (d / "state.json").write_text("1")
    renames = []
    real_replace = os.replace
    monkeypatch.setattr(atomic.os, "replace", lambda a, b: (renames.append((a, b)), real_replace(a, b))[1])
    with atomic_dir(tmp_path / "checkpoint", overwrite=True) as d:
        (d / "state.json").write_text("2")
    assert (tmp_path / "checkpoint" / "state.json").read_text() == "2" and sorted(os.listdir(tmp_path)) == ["checkpoint"]
    if atomic._renameat2() is not None:
        assert renames == []  # swapped in one step: no moment without a checkpoint
    # what a writer killed between the two renames leaves: the old copy aside, the new one a temp
    dead = int(subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                              text=True).stdout)
    real_replace(tmp_path / "checkpoint", tmp_path / f".checkpoint.old-{dead}")
    (tmp_path / f".checkpoint.{dead}.abc.tmp").mkdir()
    run = RunDir(tmp_path, "test-run")
    assert run.started and (tmp_path / "checkpoint" / "state.json").read_text() == "2"
    real_replace(tmp_path / "checkpoint", tmp_path / f".checkpoint.old-{dead}")
    with atomic_dir(tmp_path / "checkpoint", overwrite=True) as d:  # the next writer puts it back, then replaces it
        (d / "state.json").write_text("3")
    assert (tmp_path / "checkpoint" / "state.json").read_text() == "3" and sorted(os.listdir(tmp_path)) == ["checkpoint"]


def test_without_an_atomic_exchange_a_directory_is_replaced_in_two_renames(tmp_path, monkeypatch):
    from ilflow_hub import atomic

    monkeypatch.setattr(atomic, "_exchange", lambda a, b: False)  # another OS, or an old C library
    for value in ("1", "2"):
        with atomic_dir(tmp_path / "out", overwrite=True) as d:
            (d / "x").write_text(value)
    assert (tmp_path / "out" / "x").read_text() == "2" and os.listdir(tmp_path) == ["out"]


def test_a_publish_that_fails_leaves_the_old_output_whole_and_no_temporary(tmp_path, monkeypatch):
    """A destination that cannot be swapped (EBUSY: a mount point) fails in one line; the old
    output is where it was, and the finished copy does not stay behind as a hidden sibling."""
    import errno

    import ilflow_hub.atomic as atomic

    out = tmp_path / "out"
    out.mkdir()
    (out / "old.txt").write_text("old")
    real_replace = os.replace

    def replace(src, dst):
        if Path(dst) == out and not Path(src).name.startswith(".out.old-"):
            raise OSError(errno.EBUSY, "Device or resource busy")
        return real_replace(src, dst)

    monkeypatch.setattr(atomic, "_exchange", lambda a, b: False)  # the two-step path, as without renameat2
    monkeypatch.setattr(atomic.os, "replace", replace)
    with pytest.raises(IlflowError, match=r"^output .*out: could not be published \(\[Errno 16\]"):
        with atomic.atomic_dir(out, overwrite=True) as tmp:
            (tmp / "new.txt").write_text("new")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    assert sorted(p.name for p in out.iterdir()) == ["old.txt"]


def test_an_output_made_by_another_command_meanwhile_is_not_replaced(tmp_path):
    """Checked free at the start, the output was swapped in at the end over whatever another
    command had written there since (two `demos collect --out race`, the later one's 2 episodes
    replacing the 40 the first reported): now nothing is replaced, and this output is kept beside."""
    import re

    out = tmp_path / "race"
    with pytest.raises(IlflowError) as info:
        with atomic_dir(out) as tmp:
            (tmp / "mine.txt").write_text("mine")
            out.mkdir()
            (out / "theirs.txt").write_text("theirs")
    assert re.fullmatch(rf"output {out}: appeared while this one was being written \(another command\?\); it is "
                        rf"left as it is, and this output is at {out}\.new-\d+", str(info.value)), info.value
    assert sorted(p.name for p in out.iterdir()) == ["theirs.txt"]
    [kept] = [p for p in tmp_path.iterdir() if p.name.startswith("race.new-")]
    assert (kept / "mine.txt").read_text() == "mine"


@pytest.mark.parametrize("name", [".", ".."])
def test_the_working_directory_is_no_output_to_replace(tmp_path, monkeypatch, name):
    """`--out . --overwrite` was a ValueError traceback that left a temporary sibling behind."""
    from ilflow_hub.atomic import check_free

    monkeypatch.chdir(tmp_path)
    with pytest.raises(IlflowError, match=rf"^output {re.escape(name)}: name the output itself"):
        check_free(name, overwrite=True)
    assert list(tmp_path.iterdir()) == []
