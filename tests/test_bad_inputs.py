"""A catalog of bad inputs across commands: each is one line naming the culprit, a non-zero exit,
no traceback, and nothing left behind (issue 11). Cases needing a dataset or reward share
small ones built once."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mounts import MOUNTS
from inprocess import run_ilflow


@pytest.fixture(scope="module")
def work(tmp_path_factory, pendulum_reward) -> Path:
    w = tmp_path_factory.mktemp("bad")
    shutil.copytree(pendulum_reward / "demos", w / "demos")
    shutil.copytree(pendulum_reward / "reward", w / "reward")
    (w / "run").mkdir()
    (w / "run" / "run.json").write_text("{not json")
    (w / "run" / "checkpoint").mkdir()
    (w / "afile").write_text("not a directory")
    import io
    import zipfile

    header = io.BytesIO()  # a 300-byte archive whose array header claims 112 GiB
    np.lib.format.write_array_header_1_0(header, {"descr": "<f8", "fortran_order": False, "shape": (120000, 125000)})
    with zipfile.ZipFile(w / "bomb.npz", "w") as z:
        z.writestr("observations.npy", header.getvalue() + b"\0" * 16)
    (w / "garbage.npz").write_bytes(b"PK\x03\x04 not really a zip")
    (w / "badrun").mkdir()
    (w / "badrun" / "checkpoint").mkdir()
    return w


CASES = [
    # (args, culprit in the message, output path that must not appear)
    (("policy", "train", "--reward", "reward", "--env", "Pendulum-v1", "--steps", "100", "--eval-every", "-1",
      "--out", "o"), "--eval-every", "o"),
    (("policy", "train", "--reward", "reward", "--env", "Pendulum-v1", "--steps", "0", "--out", "o"), "--steps", "o"),
    (("policy", "train", "--reward", "reward", "--env", "Pendulum-v1", "--steps", "100", "--state-weight", "nan",
      "--out", "o"), "--state-weight", "o"),
    (("policy", "train", "--reward", "reward", "--env", "Pendulum-v1", "--steps", "100", "--state-weight", "inf",
      "--out", "o"), "--state-weight", "o"),
    (("policy", "train", "--reward", "reward", "--env", "Pendulum-v1", "--steps", "100", "--state-weight", "-1",
      "--out", "o"), "--state-weight", "o"),
    (("policy", "train", "--reward", "reward", "--env", "Pendulum-v1", "--steps", "100", "--preset", "gpu",
      "--out", "o"), "gpu", "o"),
    (("policy", "train", "--reward", "reward", "--env", "Pendulum-v1", "--steps", "100", "--form", "bogus",
      "--out", "o"), "bogus", "o"),
    (("policy", "train", "--reward", "reward", "--env", "Pendulum-v1", "--steps", "100", "--buffer-size", "0",
      "--out", "o"), "--buffer-size", "o"),
    (("policy", "train", "--reward", "nowhere/none@../x", "--env", "Pendulum-v1", "--steps", "100", "--out", "o"),
     "nowhere/none@../x", "o"),
    (("policy", "train", "--reward", "reward", "--env", "Hopper-v5", "--steps", "100", "--out", "o"),
     "Pendulum-v1", "o"),
    (("policy", "train", "--reward", "reward", "--env", "NoSuchEnv-v0", "--steps", "100", "--out", "o"),
     "NoSuchEnv-v0", "o"),
    (("policy", "train", "--out", "run", "--steps", "100", "--resume"), "run.json", None),
    (("policy", "eval", "run"), "run.json", None),
    (("policy", "eval", "demos", "--episodes", "0"), "--episodes", None),
    (("demos", "collect", "--env", "Pendulum-v1", "--episodes", "2", "--action-noise", "nan", "--out", "o"),
     "--action-noise", "o"),
    (("demos", "collect", "--env", "Pendulum-v1", "--episodes", "2", "--action-noise", "-0.5", "--out", "o"),
     "--action-noise", "o"),
    (("demos", "collect", "--env", "Pendulum-v1", "--episodes", "0", "--out", "o"), "--episodes", "o"),
    (("reward", "score", "--reward", "reward", "--dataset", "demos", "--h", "-5"), "--h", None),
    (("reward", "score", "--reward", "reward", "--dataset", "demos", "--h", "nan"), "--h", None),
    (("reward", "score", "--reward", "reward", "--dataset", "demos", "--state-weight", "nan"), "--state-weight", None),
    (("reward", "pull", "user/name@../../../../outside"), "user/name@../../../../outside", None),
    (("reward", "info", "demos"), "config.json", None),
    (("expert", "train", "--env", "Pendulum-v1", "--steps", "100", "--eval-every", "-1", "--out", "o"),
     "--eval-every", "o"),
    (("expert", "train", "--env", "Pendulum-v1", "--steps", "-3", "--out", "o"), "--steps", "o"),
    (("policy", "train", "--reward", "reward", "--env", "Pendulum-v1", "--steps", "100", "--out", "afile"),
     "afile", None),
    (("expert", "train", "--env", "Pendulum-v1", "--steps", "100", "--out", "afile"), "afile", None),
    (("reward", "train", "--dataset", "demos", "--out", "afile", "--epochs", "1"), "afile", None),
    (("demos", "convert", "bomb.npz", "--from", "npz", "--env", "Pendulum-v1", "--out", "o"), "GiB", "o"),
    (("demos", "convert", "garbage.npz", "--from", "npz", "--env", "Pendulum-v1", "--out", "o"), "garbage.npz", "o"),
    (("demos", "convert", "nothere.npz", "--from", "npz", "--env", "Pendulum-v1", "--out", "o"), "nothere.npz", "o"),
    (("demos", "convert", "bomb.npz", "--from", "bogus", "--env", "Pendulum-v1", "--out", "o"), "bogus", "o"),
    (("demos", "info", "nowhere"), "nowhere", None),
    (("demos", "info", "afile"), "afile", None),
    (("reward", "train", "--dataset", "demos", "--out", "o", "--epochs", "0"), "--epochs", "o"),
    (("reward", "train", "--dataset", "demos", "--out", "o", "--noise", "uniform"), "uniform", "o"),
    (("reward", "calibrate", "--reward", "reward", "--env", "Hopper-v5"), "Pendulum-v1", None),
    (("policy", "train", "--out", "badrun", "--steps", "100", "--resume"), "badrun", None),
    (("policy", "train", "--reward", "reward", "--env", "Pendulum-v1", "--steps", "100", "--gamma", "1.5",
      "--out", "o"), "--gamma", "o"),
    (("view", "nowhere.rrd"), "nowhere.rrd", None),
    (("policy", "pull", "u/n@../x"), "u/n@../x", None),
    (("policy", "push", "demos", "alice/x"), "neither a policy artifact", None),
]


@pytest.mark.parametrize("args, culprit, output", CASES, ids=[" ".join(c[0][:2]) + f" {i}" for i, c in enumerate(CASES)])
def test_bad_input_is_one_line_naming_the_culprit(work, args, culprit, output):
    proc = run_ilflow(args, cwd=work, timeout=300)
    assert proc.returncode != 0, proc.stdout
    assert "Traceback" not in proc.stderr, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    assert culprit in lines[0], lines[0]
    if output is not None:
        assert not (work / output).exists()
    assert json.loads((work / "demos" / "meta" / "info.json").read_text())  # inputs untouched


@pytest.mark.slow
def test_ctrl_c_in_reward_train_says_interrupted_and_leaves_nothing(work):
    import signal
    import time

    # Ctrl-C in a terminal: SIGINT at its default disposition in the child (a shell's background
    # job, e.g. CI started with `&`, hands its children SIGINT ignored, and Python keeps that)
    proc = subprocess.Popen([sys.executable, "-m", "ilflow_hub.cli.main", "reward", "train", "--dataset", "demos",
                             "--out", "interrupted", "--epochs", "20000"], cwd=work, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 600  # a loaded machine can take minutes to import torch and lerobot
    line = ""
    while time.monotonic() < deadline and not line.startswith("main flow: "):  # plain lines: not a terminal
        line = proc.stderr.readline()
    assert line.startswith("main flow: "), "reward train printed no progress line"
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130
    assert err.strip().splitlines()[-1] == "interrupted" and "Traceback" not in err
    assert not (work / "interrupted").exists()


FS_CASES = [
    # (mount options, command after `ilflow`, output under the mount, stderr must not contain)
    ("ro", ("demos", "collect", "--env", "Pendulum-v1", "--episodes", "2", "--out", "M/demos"), "collecting"),
    ("size=4k", ("demos", "collect", "--env", "Pendulum-v1", "--episodes", "2", "--out", "M/demos"), None),
    ("ro", ("reward", "train", "--dataset", "demos", "--epochs", "2", "--calibrate-expert", "none", "--out", "M/r"),
     "fitting"),
    ("ro", ("policy", "train", "--reward", "reward", "--env", "Pendulum-v1", "--steps", "100", "--out", "M/run"),
     None),
    ("ro", ("expert", "train", "--env", "Pendulum-v1", "--steps", "100", "--out", "M/run"), None),
]


@MOUNTS
@pytest.mark.parametrize("options, args, not_started", FS_CASES, ids=[f"{c[0]} {c[1][0]} {c[1][1]}" for c in FS_CASES])
@pytest.mark.slow
def test_read_only_or_full_filesystem_is_one_line_naming_the_output(work, tmp_path, options, args, not_started):
    """A read-only --out is refused before any work; a full disk mid-write is one line; nothing is left."""
    import shlex

    mount = tmp_path / "mnt"
    mount.mkdir()
    command = " ".join(shlex.quote(a.replace("M/", f"{mount}/")) for a in args)
    script = (f"mount -t tmpfs -o {options} tmpfs {mount} && "
              f"{shlex.quote(sys.executable)} -m ilflow_hub.cli.main {command}; rc=$?; "
              f"ls -A {mount}; exit $rc")
    proc = subprocess.run(["unshare", "-m", "sh", "-c", script], capture_output=True, text=True, cwd=work,
                          timeout=300)
    assert proc.returncode == 1, proc.stderr
    assert "Traceback" not in proc.stderr, proc.stderr
    errors = [line for line in proc.stderr.splitlines() if line.startswith("error: ")]
    assert len(errors) == 1 and str(mount) in errors[0], proc.stderr
    if not_started is not None:
        assert not_started not in proc.stderr, "the work started before the output was checked"
    assert proc.stdout.strip() == "", f"left behind: {proc.stdout}"
