"""CLI conventions: usage errors are one line and exit 2, -h is --help, --version lists the stack."""

from __future__ import annotations

import subprocess
import sys

import pytest
from inprocess import run_ilflow


def ilflow(*args: str) -> subprocess.CompletedProcess:
    return run_ilflow(args, timeout=120)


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


@pytest.mark.parametrize("args, says", [
    (("demos", "collect", "--device", "cpu"), "No such option: --device (see"),  # click offered --env
    (("demos", "collect", "--episode", "3"), "No such option: --episode (did you mean --episodes?)"),
])
def test_an_unknown_option_suggests_only_options_spelled_nearly_alike(args, says):
    proc = ilflow(*args)
    assert proc.returncode == 2 and says in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr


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


def test_policy_train_help_offers_exactly_the_product_forms():
    import os
    import re

    from ilflow_hub.reward.shaping import FORMS, RESEARCH_FORMS

    proc = run_ilflow(["policy", "train", "-h"], timeout=120, env={**os.environ, "COLUMNS": "400"})
    assert proc.returncode == 0, proc.stderr
    text = " ".join(proc.stdout.replace("│", " ").split())
    form_help = text.split("--form <str>", 1)[1].split("--state-weight", 1)[0]  # the option, not an example
    assert re.findall(r"(\w+) \(", form_help) == list(FORMS) == ["contrast", "paper"]  # "contrast (the default ..."
    assert not [name for name in RESEARCH_FORMS if re.search(rf"\b{name}\b", form_help)], form_help
    assert "--reference" not in ilflow("reward", "train", "-h").stdout


@pytest.mark.parametrize("form", [None, "contrast"])
def test_a_state_weight_without_the_paper_form_is_a_usage_error_and_writes_nothing(tmp_path, form):
    """--state-weight is w of the paper's form: never a switch of the form, with the default form or another."""
    out = tmp_path / "run"
    proc = ilflow("policy", "train", "--reward", str(tmp_path / "reward"), "--env", "Pendulum-v1", "--steps", "100",
                  "--out", str(out), "--state-weight", "1", *(["--form", form] if form else []))
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    assert "--state-weight: 1 is w of the form paper" in lines[0] and "give --form paper with it" in lines[0]
    assert ("here --form is contrast" if form else "without --form the reward's default form is used") in lines[0]
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_reward_summaries_say_what_their_trap_margins_are_measured_against():
    """`reward train` (the demos' held-out episodes) and `reward calibrate` (fresh expert episodes) measure the
    margin against different experts; each says so, and correlations print with three digits."""
    from ilflow_hub.cli.reward import calibrate_summary, train_summary

    result = {"path": "r", "val_ll": 1.23456, "seconds": 2.0, "epochs_run": 3, "stage_seconds": {"main flow": 2.0},
              "calibration_summary": {"form": "contrast", "orders_expert_noisy_random": True,
                                      "spearman_learned_return": 0.912345678901234},
              "trap_margin": {"paper": -0.0123, "contrast": 0.998}, "trap_margin_basis": "1 held-out demo episode"}
    text = train_summary(result)
    assert "noisy-set Spearman 0.912\n" in text + "\n"
    assert ("trap margin over 1 held-out demo episode (`reward calibrate` measures it again over fresh expert "
            "episodes;") in text and text.endswith("paper -0.01, contrast 1.00")
    sets = {"expert": {"episodes": 10, "env_return_mean": -150.0, "learned_return_mean": 180.0}}
    audit = {"forms": {"contrast": {"learned_return": {"expert (held out)": 180.0}, "trap_margin": 0.99}},
             "behaviours": {"expert (held out)": {"episodes": 10, "length_mean": 200, "env_return_mean": -150.0}},
             "expert_source": "fresh expert episodes"}
    numbers = {"figure": "fig.png", "form": "contrast", "formula": "log p(s'|h) − log p_D(s'|h)", "sets": sets,
               "orders_expert_noisy_random": True,
               "noisy_spearman": {"learned_return": 0.876543210987654, "logp_mean": None}, "audit": audit,
               "trap_margin_basis": "10 fresh expert episodes", "card_trap_margin_basis": "1 held-out demo episode"}
    text = calibrate_summary(numbers)
    assert "noisy-set Spearman learned return 0.877, per-step mean n/a" in text
    assert ("trap audit over 10 fresh expert episodes; the card's, from reward train, over 1 held-out demo episode:"
            in text)
    # the sets and the audit's expert row say which episodes they are, not a bare "expert (held out)"
    assert "expert (10 episodes): env return -150.0" in text and "| expert: 10 fresh expert episodes | 10 |" in text
    assert "held out)" not in text


@pytest.mark.slow
def test_reward_train_shows_every_stage_on_stderr_also_with_json(tmp_path):
    """Each stage of `reward train` says what it does as it begins, how far it is and its time as it ends, on
    stderr also under --json; stdout is then exactly the one JSON object."""
    from ilflow_hub.demos.collect import collect

    collect("Pendulum-v1", 3, tmp_path / "demos", seed=0)
    proc = run_ilflow(["reward", "train", "--dataset", str(tmp_path / "demos"), "--out", str(tmp_path / "r"),
                       "--epochs", "2", "--calibrate-expert", "none", "--json"], timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    import json
    import re

    assert proc.stdout.count("\n") == 1
    result = json.loads(proc.stdout)
    stages = ["load demos", "main flow", "contrast data", "contrast flow", "shaping numbers", "trap audit", "write"]
    assert list(result["stage_seconds"]) == stages
    lines = proc.stderr.splitlines()
    for stage in stages:
        said = [line for line in lines if line.startswith(f"{stage}: ")]
        assert len(said) >= 2 and re.fullmatch(rf"{stage}: \d+\.\d s", said[-1]), (stage, proc.stderr[-3000:])
    assert "load demos: importing torch and LeRobot" in proc.stderr  # the start is not silent
    for stage, total in (("main flow", "2/2"), ("contrast data", "90/90"), ("trap audit", "16/16")):
        assert re.search(rf"^{stage}: {total} \(100%\)", proc.stderr, re.M), (stage, proc.stderr[-3000:])
    assert result["trap_margin_basis"] == "1 demo episode (none held out: the last, trained on)"
    assert (tmp_path / "r" / "metrics.jsonl").is_file() and (tmp_path / "r" / "curves.png").is_file()


def test_demos_collect_keeps_its_progress_on_stderr_with_json(tmp_path):
    proc = ilflow("demos", "collect", "--env", "Pendulum-v1", "--episodes", "2", "--out", str(tmp_path / "d"),
                  "--json")
    assert proc.returncode == 0, proc.stderr
    assert "collecting Pendulum-v1: 2/2 (100%)" in proc.stderr
    import json

    assert proc.stdout.count("\n") == 1 and json.loads(proc.stdout)["episodes"] == 2


@pytest.mark.parametrize("args, code, says", [
    (("reward", "info", "no/such/dir", "--json"), 1, "no/such/dir"),  # the command's own error
    (("policy", "train", "--steps", "abc", "--out", "r", "--json"), 2, "--steps"),  # a usage error
])
def test_an_error_under_json_is_also_one_json_object_on_stdout(args, code, says):
    import json

    proc = ilflow(*args)
    assert proc.returncode == code, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and says in lines[0], proc.stderr
    assert proc.stdout.count("\n") == 1 and json.loads(proc.stdout) == {"error": lines[0].removeprefix("error: ")}
    without = ilflow(*[a for a in args if a != "--json"])
    assert without.returncode == code and without.stdout == "" and without.stderr == proc.stderr


def test_stage_progress_on_a_terminal_draws_on_stderr_and_keeps_each_stage(capsys, monkeypatch):
    """rich's console is stdout by default; a bar there would break --json's one object on stdout."""
    from ilflow_hub.cli.progress import stage_progress

    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)
    with stage_progress() as progress:
        with progress.stage("rollouts", total=3, unit="episodes") as advance:
            for done in range(1, 4):
                advance(done, **{"return": -1.0})
    out, err = capsys.readouterr()
    assert out == "" and "rollouts" in err and "3/3" in err and "done in" in err


def test_each_command_run_in_one_process_prints_its_own_json_error(monkeypatch, capsys):
    """main() run twice in a process (a notebook, a test's fork): the second command's error is its
    one JSON object too (the first's printed object once silenced every later one)."""
    import json

    from ilflow_hub.cli.main import main

    for _ in range(2):
        monkeypatch.setattr(sys, "argv", ["ilflow", "reward", "info", "no/such/dir", "--json"])
        with pytest.raises(SystemExit) as done:
            main()
        out = capsys.readouterr().out
        assert done.value.code == 1 and "no/such/dir" in json.loads(out)["error"]


def test_a_bench_started_in_the_background_stops_on_sigint_and_sigterm():
    """A shell starts `nohup ilflow bench … &` with SIGINT ignored: kill -INT did nothing, and
    SIGTERM ended it without shutting Ray down. Both now stop it as Ctrl-C does."""
    import subprocess

    code = ("import signal; signal.signal(signal.SIGINT, signal.SIG_IGN)\n"
            "from ilflow_hub.cli.bench import _stoppable\n_stoppable()\n"
            "print(signal.getsignal(signal.SIGINT) is signal.default_int_handler)\n"
            "try:\n    signal.raise_signal(signal.SIGTERM)\nexcept KeyboardInterrupt:\n    print('interrupted')\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.stdout.split() == ["True", "interrupted"], out.stderr
