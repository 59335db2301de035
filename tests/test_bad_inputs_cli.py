"""Bad inputs at the CLI edge, issue 17 items 7, 9, 11 and 13 (the messages): each is one line on
stderr naming the option or file and the value, a non-zero exit (2 for what fails at parsing), no
traceback and nothing left behind.

- 7: `view` of a file that is not a Rerun recording (given directly or as a run's rollouts.rrd)
  is refused before the viewer starts (it used to log "Not an RRD file" and keep serving);
- 9: one rule for seeds, ``0 <= seed < 2**32``, at the CLI edge and in the library entry points
  (negative or huge seeds were tracebacks, and `policy train` left run.json + .lock behind);
- 11: `--port` outside 1..65535 is refused, a viewer that fails is a non-zero exit, and
  ``ILFLOW_DEBUG=0`` (``false``, ``no``, ``off``, empty) leaves debugging off;
- 13: `--first-episodes` named as such, `--state-weight` bounded so the shaping stays finite, a
  `--figure` that is a directory refused before any work, and `reward score` of a dataset of
  another env names both envs.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from inprocess import run_ilflow

from ilflow_hub.errors import IlflowError

HUGE = str(2**70)


@pytest.fixture(scope="module")
def work(tmp_path_factory, pendulum_reward) -> Path:
    import rerun as rr

    from ilflow_hub.demos.collect import collect

    w = tmp_path_factory.mktemp("bad_cli")
    collect("Hopper-v5", 2, w / "hopper", random_policy=True, seed=0)
    shutil.copytree(pendulum_reward / "demos", w / "demos")
    shutil.copytree(pendulum_reward / "reward", w / "reward")
    recording = rr.RecordingStream("ilflow-test")  # a real, small recording
    recording.save(str(w / "small.rrd"))
    recording.log("x", rr.Scalars(1.0))
    recording.flush()
    (w / "garbage.rrd").write_bytes(b"not a recording at all")
    (w / "garbagerun").mkdir()
    (w / "garbagerun" / "rollouts.rrd").write_bytes(b"\0" * 64)
    (w / "adir").mkdir()
    return w


def run_cli(args, cwd: Path, env: dict | None = None, timeout: float = 120) -> subprocess.CompletedProcess:
    """The CLI in its own process group, killed whole (the viewer too) if it outlives ``timeout``."""
    return run_ilflow(args, cwd=cwd, env={**os.environ, **(env or {})}, timeout=timeout)


COLLECT = ("demos", "collect", "--env", "Pendulum-v1", "--episodes", "2", "--out", "o")
FIT = ("reward", "train", "--dataset", "demos", "--out", "o", "--epochs", "1")
POLICY = ("policy", "train", "--reward", "reward", "--env", "Pendulum-v1", "--steps", "100", "--out", "o")
EXPERT = ("expert", "train", "--env", "Pendulum-v1", "--steps", "100", "--out", "o")
CASES = {
    # root cause -> [(args, what the line names, output that must not appear)]
    "seed out of range (9)": [
        ((*COLLECT, "--seed", "-1"), ("--seed", "got -1"), "o"),
        ((*COLLECT, "--seed", HUGE), ("--seed", HUGE), "o"),
        ((*FIT, "--seed", HUGE), ("--seed", HUGE), "o"),
        ((*POLICY, "--seed", HUGE), ("--seed", HUGE), "o"),  # no run.json, no .lock
        ((*POLICY, "--seed", "-1"), ("--seed", "got -1"), "o"),
        ((*EXPERT, "--seed", HUGE), ("--seed", HUGE), "o"),
    ],
    "not a recording (7)": [
        (("view", "garbage.rrd", "--web", "--port", "19091"), "garbage.rrd: not a readable Rerun recording", None),
        (("view", "garbagerun", "--web", "--port", "19091"), "garbagerun/rollouts.rrd: not a readable Rerun recording", None),
        (("view", "garbage.rrd"), "garbage.rrd: not a readable Rerun recording", None),  # before "no display"
    ],
    "port out of range (11)": [
        (("view", "small.rrd", "--web", "--port", "99999"), ("--port", "99999"), None),
        (("view", "small.rrd", "--web", "--port", "0"), ("--port", "got 0"), None),
    ],
    "wrong name or unbounded value in the message (13)": [
        ((*FIT, "--first-episodes", "100"), "--first-episodes 100", "o"),
        (("reward", "score", "--reward", "reward", "--dataset", "demos", "--state-weight", "1e308"), "--state-weight",
         None),
        ((*POLICY, "--state-weight", "1e308"), "--state-weight", "o"),
        (("reward", "calibrate", "--reward", "reward", "--figure", "adir"), "--figure adir", None),
        (("reward", "score", "--reward", "reward", "--dataset", "hopper"), ("Hopper-v5", "Pendulum-v1"), None),
    ],
}
FLAT = [(cause, *case) for cause, cases in CASES.items() for case in cases]


@pytest.mark.parametrize("cause, args, culprit, output", FLAT,
                         ids=[f"{c[0].split(' (')[0]}: {' '.join(c[1][:2])} {i}" for i, c in enumerate(FLAT)])
def test_bad_input_is_one_line_naming_it(work, cause, args, culprit, output):
    proc = run_cli(args, work)
    assert proc.returncode != 0, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    for named in (culprit,) if isinstance(culprit, str) else culprit:
        assert named in lines[0], lines[0]
    if output is not None:
        assert not (work / output).exists()  # for policy train: no run.json, no .lock
    assert not list(work.glob("calibration*.png"))


@pytest.mark.parametrize("value", ["0", "false", "no", "off", ""])
def test_ilflow_debug_off_values_keep_the_one_line(work, value, monkeypatch):
    from ilflow_hub.cli.main import debug_enabled

    monkeypatch.setenv("ILFLOW_DEBUG", value)
    assert not debug_enabled()
    monkeypatch.setenv("ILFLOW_DEBUG", "1")
    assert debug_enabled()
    if value == "0":  # and the whole CLI: a user error is still one line, not a traceback
        proc = run_cli(("view", "nowhere.rrd"), work, env={"ILFLOW_DEBUG": value})
        assert proc.returncode == 1 and proc.stderr.startswith("error: ") and "Traceback" not in proc.stderr


@pytest.mark.parametrize("value", [-1, 2**32, 2**63, 2**70, 1.5, True, "3", None])
def test_the_seed_rule(value):
    from ilflow_hub.checks import seed

    if value is None:
        assert seed("--seed", None) is None
        return
    with pytest.raises(IlflowError, match=r"--seed must be an integer in \[0, 4294967295\]"):
        seed("--seed", value)


def test_seeds_inside_the_rule_pass():
    from ilflow_hub.checks import seed

    assert [seed("--seed", v) for v in (0, 2**32 - 1, np.int64(7))] == [0, 2**32 - 1, 7]


def test_library_entry_points_check_the_seed_before_writing(work, tmp_path):
    from ilflow_hub.demos.collect import collect
    from ilflow_hub.experts.train import train_expert
    from ilflow_hub.imitation.train import train_policy
    from ilflow_hub.reward.fit import train_reward

    calls = {
        "collect": lambda out: collect("Pendulum-v1", 2, out, seed=-1),
        "train_reward": lambda out: train_reward(str(work / "demos"), out, epochs=1, seed=2**70,
                                                 calibrate_expert="none"),
        "train_policy": lambda out: train_policy(str(work / "reward"), "Pendulum-v1", 100, out, seed=2**70),
        "train_expert": lambda out: train_expert("Pendulum-v1", 100, out, seed=2**70),
    }
    for name, call in calls.items():
        with pytest.raises(IlflowError, match="--seed"):
            call(tmp_path / name)
        assert not (tmp_path / name).exists(), name


def test_state_weight_is_bounded_in_the_library(work, tmp_path):
    from ilflow_hub.imitation.train import train_policy
    from ilflow_hub.reward.model import load_reward
    from ilflow_hub.reward.shaping import RewardShaping

    model, _ = load_reward(str(work / "reward"))
    with pytest.raises(IlflowError, match="--state-weight must be in"):
        RewardShaping.for_model(model, 1e308, form="paper")
    assert np.isfinite(RewardShaping.for_model(model, 1000.0, form="paper").floor)
    with pytest.raises(IlflowError, match="--state-weight must be in"):  # the shaping, not its floor
        train_policy(str(work / "reward"), "Pendulum-v1", 100, tmp_path / "run", state_weight=1e308)
    assert not (tmp_path / "run").exists()


def test_serve_web_fails_when_the_viewer_fails(work):
    from ilflow_hub.viz.viewer import serve_web

    with pytest.raises(IlflowError, match="--port"):
        serve_web(work / "small.rrd", port=70000)
    with pytest.raises(IlflowError, match="exited with status"):  # rerun refuses the address and exits non-zero
        serve_web(work / "small.rrd", port=19092, bind="not an address")


def test_calibration_figure_path_is_checked_first(work):
    from ilflow_hub.reward.calibrate import check_figure

    with pytest.raises(IlflowError, match="is a directory"):
        check_figure(work / "adir")
    (work / "afile").write_text("a file, not a directory")
    with pytest.raises(IlflowError, match="not a directory"):
        check_figure(work / "afile" / "fig.png")
    assert check_figure(work / "fig.png") == work / "fig.png"
