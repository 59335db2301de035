"""CLI conventions: usage errors are one line and exit 2, -h is --help, --version lists the stack."""

from __future__ import annotations

import subprocess
import sys

import pytest


def ilflow(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ilflow_hub.cli.main", *args], capture_output=True, text=True,
                          timeout=120)


@pytest.mark.parametrize("args, culprit", [
    (("reward", "pull", "--bogus"), "--bogus"),
    (("reward", "pull", "user/x", "--out", "d"), "--out"),
    (("policy", "train", "--steps", "abc", "--out", "r"), "--steps"),
    (("bogus",), "bogus"),
    (("demos", "collect", "--env", "Pendulum-v1"), "--episodes"),
])
def test_usage_errors_are_one_line_exit_2_and_name_the_culprit(args, culprit):
    proc = ilflow(*args)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and culprit in lines[0], proc.stderr
    assert "--help" in lines[0]  # the hint


@pytest.mark.parametrize("args", [("-h",), ("--help",), ("reward", "-h"), ("policy", "train", "-h")])
def test_short_help_works_like_long_help(args):
    proc = ilflow(*args)
    assert proc.returncode == 0 and "Traceback" not in proc.stderr
    assert "Usage" in proc.stdout and "--help" in proc.stdout


def test_no_arguments_shows_help_without_a_traceback():
    proc = ilflow()
    assert proc.returncode == 2 and "Traceback" not in proc.stderr + proc.stdout
    assert "Usage" in proc.stderr + proc.stdout


def test_version_lists_the_stack():
    from importlib.metadata import version

    proc = ilflow("--version")
    assert proc.returncode == 0, proc.stderr
    for name in ("ilflow-hub", "torch", "lerobot", "rerun-sdk", "gymnasium"):
        assert name in proc.stdout
    assert f"torch {version('torch')}" in proc.stdout and f"typer {version('typer')}" in proc.stdout


def test_policy_train_help_names_every_reward_form():
    from ilflow_hub.reward.shaping import FORMS

    proc = ilflow("policy", "train", "-h")
    assert proc.returncode == 0, proc.stderr
    text = " ".join(proc.stdout.replace("│", " ").split())
    missing = [name for name in FORMS if f"{name} (" not in text]  # "contrast (the default ..." counts
    assert not missing, f"--form help lacks {missing}"


def test_reward_train_reports_each_stage_after_the_fit(tmp_path):
    """The bar covers the epochs; the contrast, audit and calibration stages say what they do (the
    reference flow, read only by research forms, is fitted only under --reference)."""
    from ilflow_hub.demos.collect import collect

    collect("Pendulum-v1", 3, tmp_path / "demos", seed=0)
    proc = subprocess.run([sys.executable, "-m", "ilflow_hub.cli.main", "reward", "train", "--dataset",
                           str(tmp_path / "demos"), "--out", str(tmp_path / "r"), "--epochs", "2",
                           "--calibrate-expert", "none"], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    import re

    said = [line for line in proc.stderr.splitlines() if line.split(":")[0] in
            ("main flow", "reference flow", "contrast flow", "shaping numbers", "trap audit")]
    timed = [line.split(":")[0] for line in said if re.fullmatch(r"[a-z ]+: \d+\.\d s", line)]
    announced = [line.split(":")[0] for line in said if not re.fullmatch(r"[a-z ]+: \d+\.\d s", line)]
    assert announced == ["contrast flow", "trap audit", "trap audit"], proc.stderr[-2000:]
    # each stage's wall time as it ends, and all of them in the closing summary
    assert timed == ["main flow", "contrast flow", "shaping numbers", "trap audit"], proc.stderr[-2000:]
    assert re.search(r"^stages: main flow \d+\.\d s, contrast flow", proc.stdout, re.M), proc.stdout
