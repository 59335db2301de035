"""Nothing a user made is lost (issue 17, items 1, 3, 4): a failing command leaves every
pre-existing byte in place (the tree is hashed before and after), an output never replaces
its own input, and a failed write leaves nothing behind.

The artifacts are small Pendulum-v1 ones, built once: demos, a reward, a finished IL-flOw run
and a finished expert run.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mounts import MOUNTS
from inprocess import run_ilflow

from ilflow_hub.errors import IlflowError

ENV = "Pendulum-v1"


def tree_digest(root: Path) -> dict[str, str]:
    """Every entry under ``root`` (hidden ones too, links not followed): content hash, mode, link target.

    ``.lock`` is left out: taking the lock writes the holder's pid into it, by design.
    """
    out = {}
    for path in sorted(root.rglob("*")):
        rel = str(path.relative_to(root))
        if path.name == ".lock":
            continue
        st = path.lstat()
        if path.is_symlink():
            out[rel] = f"link {os.readlink(path)}"
        elif path.is_dir():
            out[rel] = f"dir {oct(st.st_mode)}"
        else:
            out[rel] = f"{oct(st.st_mode)} {hashlib.sha256(path.read_bytes()).hexdigest()}"
    return out


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    from ilflow_hub.demos.collect import collect
    from ilflow_hub.experts.train import train_expert
    from ilflow_hub.imitation import train_policy
    from ilflow_hub.reward.fit import train_reward

    w = tmp_path_factory.mktemp("safety")
    collect(ENV, 3, w / "demos", seed=0)
    train_reward(str(w / "demos"), w / "reward", epochs=3, calibrate_expert="none")
    train_policy(str(w / "reward"), ENV, 400, w / "finished", eval_every=200, eval_episodes=2)
    train_expert(ENV, 400, w / "expert", eval_every=200, eval_episodes=2, learning_starts=100)
    for run in ("finished", "expert"):  # finished runs whose checkpoint a user removed to save space
        shutil.rmtree(w / run / "checkpoint")
    # a run that died between run.json and its first checkpoint: run.json and its episodes' log
    (w / "dead").mkdir()
    shutil.copy(w / "finished" / "run.json", w / "dead" / "run.json")
    episodes = [line for line in (w / "finished" / "metrics.jsonl").read_text().splitlines()
                if json.loads(line)["kind"] == "episode"]
    (w / "dead" / "metrics.jsonl").write_text("".join(line + "\n" for line in episodes))
    (w / "fig.png").write_bytes(b"a figure the user keeps")
    (w / "notes.txt").write_text("notes the user keeps")
    (w / "afile").write_text("not a directory")
    obs = np.random.default_rng(0).uniform(-1, 1, (3, 201, 3)).astype(np.float32)
    obs[..., 0], obs[..., 1] = np.cos(obs[..., 2]), np.sin(obs[..., 2])
    np.savez(w / "demos.npz", observations=obs)
    return w


def ilflow(work: Path, *args: str) -> subprocess.CompletedProcess:
    return run_ilflow(args, cwd=work, timeout=600)


def one_line_error(proc: subprocess.CompletedProcess, culprit: str) -> None:
    assert proc.returncode in (1, 2), proc.stderr  # 2: a usage error, refused as the option is parsed
    assert "Traceback" not in proc.stderr, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    assert culprit in lines[0], lines[0]


POLICY = ("policy", "train", "--env", ENV, "--eval-every", "200")
UNTOUCHED = [
    # (args, culprit, the tree that must keep every byte) — item 1: a failing command never wipes a run
    ((*POLICY, "--reward", "no/such-reward", "--steps", "400", "--out", "finished"), "finished", "finished"),
    ((*POLICY, "--reward", "reward", "--steps", "400", "--out", "finished"), "finished", "finished"),
    (("policy", "train", "--steps", "400", "--out", "finished", "--resume"), "holds best", "finished"),
    (("policy", "train", "--steps", "800", "--out", "finished", "--resume"), "holds best", "finished"),
    (("expert", "train", "--env", ENV, "--steps", "400", "--out", "expert", "--resume"), "holds best", "expert"),
    (("expert", "train", "--env", ENV, "--steps", "400", "--out", "expert"), "expert", "expert"),
    # a run that did die before its first checkpoint is started over only once the inputs check out
    ((*POLICY, "--reward", "no/such-reward", "--steps", "400", "--out", "dead"), "no/such-reward", "dead"),
    ((*POLICY, "--reward", "reward", "--steps", "400", "--form", "bogus", "--out", "dead"), "bogus", "dead"),
    # item 3: an existing figure is not replaced unasked; an output never replaces its input
    (("reward", "calibrate", "--reward", "reward", "--figure", "fig.png"), "fig.png", "fig.png"),
    (("reward", "calibrate", "--reward", "reward", "--figure", "notes.txt"), "notes.txt", "notes.txt"),
    (("reward", "calibrate", "--reward", "reward", "--figure", "reward/model.safetensors", "--overwrite"),
     "reward/model.safetensors", "reward"),
    (("reward", "calibrate", "--reward", "reward", "--expert", "notes.txt", "--figure", "notes.txt", "--overwrite"),
     "is the input notes.txt", "notes.txt"),  # the expert is an input too (an SB3 model.zip became a PNG)
    (("reward", "train", "--dataset", "demos", "--out", "demos", "--overwrite", "--epochs", "1"), "is the input",
     "demos"),
    (("reward", "train", "--dataset", "demos", "--out", "demos/meta", "--overwrite", "--epochs", "1"),
     "is inside the input", "demos"),
    (("reward", "train", "--dataset", "demos/meta/..", "--out", ".", "--overwrite", "--epochs", "1"),
     "contains the input", "demos"),
    (("demos", "convert", "demos.npz", "--from", "npz", "--env", ENV, "--out", "demos.npz", "--overwrite"),
     "demos.npz", "demos.npz"),
    ((*POLICY, "--reward", "reward", "--steps", "400", "--out", "reward/run"), "inside the input", "reward"),
    # item 4: a replay buffer that cannot fit is refused before anything is written
    ((*POLICY, "--reward", "reward", "--steps", "400", "--buffer-size", str(10**12), "--out", "o"),
     "--buffer-size", "reward"),
]


@pytest.mark.parametrize("args, culprit, kept", UNTOUCHED, ids=[f"{i} {' '.join(c[0][:2])}"
                                                               for i, c in enumerate(UNTOUCHED)])
@pytest.mark.slow
def test_a_failing_command_leaves_every_byte_in_place(work, args, culprit, kept):
    target = work / kept
    before = tree_digest(target) if target.is_dir() else target.read_bytes()
    everything = sorted(p.name for p in work.iterdir())
    proc = ilflow(work, *args)
    one_line_error(proc, culprit)
    assert (tree_digest(target) if target.is_dir() else target.read_bytes()) == before
    assert sorted(p.name for p in work.iterdir()) == everything  # no new output, no leftover


@pytest.mark.slow
def test_a_dead_run_still_starts_over_and_a_failed_new_run_leaves_nothing(work, tmp_path):
    from ilflow_hub.imitation import train_policy

    dead = tmp_path / "dead"
    shutil.copytree(work / "dead", dead)
    summary = train_policy(None, None, 200, dead, resume=True, eval_every=200, eval_episodes=2)
    assert summary["steps"] == 200 and (dead / "best" / "model.safetensors").is_file()

    def fail_on_first_episode(event):
        raise RuntimeError("stop")

    new = tmp_path / "new"
    with pytest.raises(RuntimeError):  # e.g. a bug or Ctrl-C before the first checkpoint
        train_policy(str(work / "reward"), ENV, 400, new, eval_every=200, eval_episodes=2,
                     progress=fail_on_first_episode)
    assert not new.exists()  # nothing was trained, so nothing is left (not even .lock)
    empty = tmp_path / "empty"
    empty.mkdir()  # a directory the user made stays, empty
    with pytest.raises(RuntimeError):
        train_policy(str(work / "reward"), ENV, 400, empty, eval_every=200, eval_episodes=2,
                     progress=fail_on_first_episode)
    assert empty.is_dir() and not any(empty.iterdir())


@pytest.mark.slow
def test_an_expert_run_saves_no_policy_before_its_first_checkpoint(work, tmp_path):
    """A run without a checkpoint holds nothing to miss: the expert's first evaluation (5% of
    training, before the first scheduled checkpoint at 10%) checkpoints before it saves a slot."""
    from ilflow_hub.experts.train import train_expert
    from ilflow_hub.runlog import read_metrics

    seen = []

    def check(event):
        if event["kind"] == "eval":
            seen.append((tmp_path / "e" / "checkpoint").is_dir())

    train_expert(ENV, 400, tmp_path / "e", eval_every=100, checkpoint_every=400, eval_episodes=2,
                 learning_starts=100, progress=check)
    assert seen and all(seen)
    assert [e["step"] for e in read_metrics(tmp_path / "e" / "metrics.jsonl") if e["kind"] == "eval"] == \
        [100, 200, 300, 400]


@pytest.mark.slow
def test_an_output_onto_a_file_leaves_no_old_copy(work, tmp_path):
    from ilflow_hub.atomic import atomic_dir, clean_stale_temps

    target = tmp_path / "afile"
    target.write_text("replaced on purpose")
    with atomic_dir(target, overwrite=True) as tmp:
        (tmp / "x").write_text("new")
    assert (target / "x").read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]
    # the old copy of a writer killed between its two renames is removed by the next writer
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    (tmp_path / f".afile.old-{int(dead.stdout)}").write_text("stale")
    assert clean_stale_temps(target) == 1 and sorted(p.name for p in tmp_path.iterdir()) == ["afile"]


@pytest.mark.slow
def test_collect_over_a_file_with_overwrite_leaves_no_old_copy(work):
    proc = ilflow(work, "demos", "collect", "--env", ENV, "--episodes", "1", "--policy", "random", "--out", "afile",
                  "--overwrite")
    assert proc.returncode == 0, proc.stderr
    assert (work / "afile" / "meta" / "info.json").is_file()
    assert not [p.name for p in work.iterdir() if p.name.startswith(".afile")]


@MOUNTS
@pytest.mark.parametrize("size", ["24k", "32k"])
@pytest.mark.parametrize("command", [
    ("demos", "collect", "--env", ENV, "--episodes", "3", "--policy", "random", "--out", "M/d"),
    ("demos", "convert", "demos.npz", "--from", "npz", "--env", ENV, "--out", "M/d"),
], ids=["collect", "convert"])
@pytest.mark.slow
def test_a_disk_that_fills_while_a_dataset_is_written_leaves_nothing(work, tmp_path, size, command):
    """LeRobot's writer flushes buffered metadata from ``__del__``: after a failed write it must
    not recreate files in the removed temporary directory."""
    import shlex

    mount = tmp_path / "mnt"
    mount.mkdir()
    args = " ".join(shlex.quote(a.replace("M/", f"{mount}/")) for a in command)
    script = (f"mount -t tmpfs -o size={size} tmpfs {mount} && "
              f"{shlex.quote(sys.executable)} -m ilflow_hub.cli.main {args}; rc=$?; find {mount} -mindepth 1; "
              "exit $rc")
    proc = subprocess.run(["unshare", "-m", "sh", "-c", script], capture_output=True, text=True, cwd=work,
                          timeout=300)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr, proc.stderr
    errors = [line for line in proc.stderr.splitlines() if line.startswith("error: ")]  # progress lines come first
    assert len(errors) == 1 and str(mount) in errors[0], proc.stderr
    assert proc.stdout.strip() == "", f"left behind: {proc.stdout}"


def test_refuse_overlap_names_the_relation(tmp_path):
    from ilflow_hub.atomic import refuse_overlap

    (tmp_path / "data" / "meta").mkdir(parents=True)
    refuse_overlap(tmp_path / "elsewhere", [tmp_path / "data", None, "user/hub-id"])  # no overlap: fine
    refuse_overlap(tmp_path / "data2", [tmp_path / "data"])  # a common prefix is not containment
    for out, relation in ((tmp_path / "data", "is"), (tmp_path / "data" / "meta", "is inside"),
                          (tmp_path, "contains")):
        with pytest.raises(IlflowError, match=f"{relation} the input"):
            refuse_overlap(out, [tmp_path / "data"])


def test_a_second_process_that_loses_the_race_for_a_new_run_leaves_the_winners_run(tmp_path):
    """Two trainings start a new run in one directory at once (two benches on one bench
    directory): the one whose create fails never held the directory, so it removes nothing;
    it once took the winner's fresh run for a dead one and deleted its run.json and lock."""
    from ilflow_hub.errors import IlflowError
    from ilflow_hub.runlog import RunDir

    winner, loser = RunDir(tmp_path / "run", "ilflow-test"), RunDir(tmp_path / "run", "ilflow-test")
    with winner.training():
        winner.create({"seed": 0})
        with pytest.raises(IlflowError), loser.training():
            loser.create({"seed": 0})
        assert sorted(p.name for p in (tmp_path / "run").iterdir()) == [".lock", "run.json"]
        assert winner.lock.held


def test_a_users_folder_refused_as_a_run_directory_is_left_as_it_was(tmp_path):
    """The refusal once left the run lock (.lock) behind in the user's folder."""
    from ilflow_hub.errors import IlflowError
    from ilflow_hub.runlog import RunDir

    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("mine")
    run = RunDir(mine, "ilflow-test")
    with pytest.raises(IlflowError), run.training():
        run.create({"seed": 0})
    assert sorted(p.name for p in mine.iterdir()) == ["notes.txt"]
