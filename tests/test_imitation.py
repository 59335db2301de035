"""IL-flOw policy training end to end: reward pinned, runs never overwritten, recording readable."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from inprocess import run_ilflow

from ilflow_hub.errors import IlflowError
from ilflow_hub.reward.shaping import RewardShaping

ENV = "Pendulum-v1"


@pytest.fixture(scope="module")
def reward_dir(tmp_path_factory) -> Path:
    from ilflow_hub.demos.collect import collect
    from ilflow_hub.reward.fit import train_reward

    work = tmp_path_factory.mktemp("imitation")
    collect(ENV, 4, work / "demos", seed=0)
    train_reward(str(work / "demos"), work / "reward", epochs=15, state_flow=True, calibrate_expert="none")
    return work / "reward"


def small_config():
    from ilflow_hub.sac import CPU

    return CPU.replace(actor_hidden=(32, 32), critic_hidden=(32, 32), batch_size=64)


def test_falling_early_never_beats_surviving():
    shaping = RewardShaping(floor=-10.0, scale=4.0)
    rng = np.random.default_rng(0)
    for _ in range(200):
        survive = rng.uniform(-10.0, 5.0, size=50)  # any log-prob at or above the floor
        k = int(rng.integers(1, 50))
        fall = rng.uniform(-10.0, 5.0, size=k)  # episode ends after k steps
        # even a fall through the best steps loses to surviving through the worst ones
        assert shaping.episode_return(np.sort(fall)[::-1], 50) <= shaping.episode_return(
            np.concatenate([np.sort(fall)[::-1], np.full(50 - k, -10.0)]), 50) + 1e-12
        assert shaping.episode_return(survive, 50) >= 0
    # below the floor is clipped: nothing is worth less than the absorbing state
    assert shaping(np.array([-1e6]))[0] == 0.0


@pytest.mark.slow
def test_train_run_files_recording_and_resume(reward_dir, tmp_path):
    from ilflow_hub.imitation import evaluate_run, train_policy
    from ilflow_hub.runlog import read_metrics
    from ilflow_hub.viz import read_recording

    run = tmp_path / "run"
    summary = train_policy(str(reward_dir), ENV, 400, run, form="paper", state_weight=1.0, eval_every=200,
                           eval_episodes=10, config=small_config(), learning_starts=100)
    assert summary["steps"] == 400 and summary["normalized_return"] is not None
    assert (run / "curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and summary["curves"] == str(run / "curves.png")
    meta = json.loads((run / "run.json").read_text())
    assert meta["reward"]["ref"] == str(reward_dir) and meta["shaping"]["state_weight"] == 1.0
    assert meta["shaping"]["form"] == "paper"  # the paper's knob keeps the form's name
    assert meta["random"]["episodes"] == 10
    evals = [m for m in read_metrics(run / "metrics.jsonl") if m["kind"] == "eval"]
    assert [e["step"] for e in evals] == [200, 400]
    for e in evals:
        assert len(e["returns"]) == 10 and e["seeds"] == list(range(10_000, 10_010))
        assert 0.0 <= e["h_mean"] <= meta["h_max"] and np.isfinite(e["learned_return_mean"])
    assert 0 < evals[-1]["reward_share"] < 0.5  # batched labeling: the reward is not the cost
    # best/ is chosen by the learned return (never the env's) and reported beside the last evaluation
    top = max(evals, key=lambda e: e["learned_return_mean"])
    assert summary["best"]["step"] == top["step"] and summary["best"]["return_mean"] == top["return_mean"]
    assert [e["best"] for e in evals][0] is True and sum(e["best"] for e in evals) >= 1
    best_config = json.loads((run / "best" / "config.json").read_text())
    assert best_config["training"]["steps"] == top["step"]
    # the env the policy acts in, as its config says (paper: the h-action inside the time feature)
    assert best_config["wrappers"] == [{"name": "NoiseLevelAction", "h_max": meta["h_max"]},
                                       {"name": "TimeToHorizon", "horizon": 200}]

    proc = subprocess.run([str(Path(sys.executable).parent / "rerun"), "rrd", "verify", str(run / "rollouts.rrd")],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    entities = read_recording(run / "rollouts.rrd")
    assert any(e.endswith("/ep_0/bodies/rod") or "/ep_0/bodies/" in e for e in entities), sorted(entities)[:20]
    assert any(e.endswith("/ep_0/reward/learned") for e in entities)
    assert any(e.endswith("/ep_0/reward/env") for e in entities)
    assert any(e.endswith("/ep_0/h") for e in entities)
    assert any(e.startswith("/curves/") for e in entities)

    with pytest.raises(IlflowError, match="run directory exists"):
        train_policy(str(reward_dir), ENV, 400, run, config=small_config())
    summary = train_policy(None, None, 600, run, resume=True)  # keeps the run's eval_every (200)
    assert summary["steps"] == 600
    assert [m["step"] for m in read_metrics(run / "metrics.jsonl") if m["kind"] == "eval"] == [200, 400, 600]
    result = evaluate_run(run, episodes=3)
    assert result["episodes"] == 3 and result["normalized_return"] is not None

    # Killed after the checkpoint at 600 but before its evaluation was logged, with some
    # episodes of the next chunk logged: a resume drops those and redoes the evaluation.
    metrics = run / "metrics.jsonl"
    lines = metrics.read_text().splitlines()
    last_eval = max(i for i, line in enumerate(lines) if '"kind": "eval"' in line)
    stale = json.dumps({"kind": "episode", "step": 650, "env": 0, "return": -1.0, "length": 50, "total": 800})
    metrics.write_text("\n".join(lines[:last_eval] + lines[last_eval + 1:] + [stale]) + "\n")
    summary = train_policy(None, None, 600, run, resume=True, eval_every=200)
    events = read_metrics(metrics)
    assert [m["step"] for m in events if m["kind"] == "eval"] == [200, 400, 600]
    assert max(m["step"] for m in events) == 600 and summary["steps"] == 600


@pytest.mark.slow
def test_reward_for_another_env_is_refused(reward_dir, tmp_path):
    from ilflow_hub.imitation import train_policy

    with pytest.raises(IlflowError, match="trained on Pendulum-v1 demos, not InvertedPendulum-v5"):
        train_policy(str(reward_dir), "InvertedPendulum-v5", 100, tmp_path / "run")
    assert not (tmp_path / "run").exists()


@pytest.mark.slow
def test_policy_train_against_a_hub_reward_pins_the_commit(reward_dir, hub_server, hub_env, tmp_path):
    def cli(*args):
        return subprocess.run([sys.executable, "-m", "ilflow_hub.cli.main", *args], capture_output=True, text=True,
                              env=hub_env, cwd=tmp_path, timeout=600)

    proc = cli("reward", "push", str(reward_dir), "alice/pendulum-flow", "--json")
    assert proc.returncode == 0, proc.stderr
    commit = json.loads(proc.stdout)["commit"]
    proc = cli("policy", "train", "--reward", "alice/pendulum-flow", "--env", ENV, "--steps", "300",
               "--eval-every", "300", "--out", "run", "--preset", "cpu", "--json")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["reward"]["commit"] == commit
    assert json.loads((tmp_path / "run" / "run.json").read_text())["reward"]["ref"] == f"alice/pendulum-flow@{commit}"
    assert "Traceback" not in proc.stderr


@pytest.mark.slow
def test_reward_push_pull_through_the_hub_gives_identical_log_probs(reward_dir, hub_server, hub_env, tmp_path):
    import torch

    from ilflow_hub.reward import FlowRewardModel

    def cli(*args):
        return subprocess.run([sys.executable, "-m", "ilflow_hub.cli.main", *args], capture_output=True, text=True,
                              env=hub_env, cwd=tmp_path, timeout=300)

    assert cli("reward", "push", str(reward_dir), "alice/flow-roundtrip").returncode == 0
    proc = cli("reward", "pull", "alice/flow-roundtrip", "--json")
    assert proc.returncode == 0, proc.stderr
    pulled = json.loads(proc.stdout)
    for name in ("model.safetensors", "config.json", "ilflow_reward.json"):
        assert (Path(pulled["path"]) / name).read_bytes() == (reward_dir / name).read_bytes()
    assert "ilflow reward pull alice/flow-roundtrip " in (Path(pulled["path"]) / "README.md").read_text()  # its card
    local, remote = FlowRewardModel.from_pretrained(reward_dir), FlowRewardModel.from_pretrained(pulled["path"])
    s, s_next = torch.randn(64, 3), torch.randn(64, 3)
    h = torch.rand(64) * 4.5
    assert torch.equal(local.reward(s, s_next, h, state_weight=1.0), remote.reward(s, s_next, h, state_weight=1.0))


@pytest.mark.slow
def test_resume_refuses_conflicting_options_and_grows_the_replay_buffer(reward_dir, tmp_path):
    from ilflow_hub.imitation import train_policy
    from ilflow_hub.sac.checkpoint import read_checkpoint

    run = tmp_path / "run"
    train_policy(str(reward_dir), ENV, 300, run, form="paper", state_weight=1.0, eval_every=300, eval_episodes=2,
                 config=small_config(), learning_starts=100, buffer_size=300)
    assert json.loads((run / "run.json").read_text())["buffer_size"] == 300
    conflicts = [({"form": "paper", "state_weight": 0.0}, "--state-weight 0.0 conflicts"),
                 ({"state_weight": 1.0}, "--state-weight 1: .* no form is chosen"), ({"seed": 3}, "--seed 3 conflicts"),
                 ({"preset": "paper"}, "--preset paper conflicts"), ({"form": "contrast"}, "--form contrast conflicts"),
                 ({"reward": str(tmp_path / "other")}, "is not the run's reward"),
                 ({"buffer_size": 100}, "can grow its replay buffer, not shrink")]
    for kwargs, message in conflicts:
        with pytest.raises(IlflowError, match=message):
            kwargs = dict(kwargs)
            train_policy(kwargs.pop("reward", None), None, 600, run, resume=True, **kwargs)
    # the same values as recorded are fine, and the buffer grows past the first --steps
    summary = train_policy(str(reward_dir), ENV, 600, run, resume=True, form="paper", state_weight=1.0, seed=0,
                           buffer_size=1000)
    assert summary["steps"] == 600
    meta, tensors = read_checkpoint(run / "checkpoint")
    assert meta["config"]["buffer_size"] == 1000 and meta["buffer"]["added"] == 600
    assert meta["buffer"]["oldest"] == 0  # nothing of the first 300 steps was dropped
    assert json.loads((run / "run.json").read_text())["buffer_size"] == 1000


@pytest.mark.slow
def test_reward_forms_record_their_rule_in_the_run(reward_dir, tmp_path, capsys):
    import shutil

    from ilflow_hub.imitation import train_policy
    from ilflow_hub.reward import FlowRewardModel

    model = FlowRewardModel.from_pretrained(reward_dir)
    paper = RewardShaping.for_model(model, form="paper")
    contrast = RewardShaping.for_model(model, form="contrast")
    cal = model.config["calibration"]
    assert paper.floor == pytest.approx(cal["random"]["conditional_hmax"]) and paper.h_action
    assert paper.scale == pytest.approx(cal["expert"]["conditional_h0"] - cal["random"]["conditional_hmax"])
    assert contrast.conditional_weight == 0 and not contrast.h_action
    assert (contrast.floor, contrast.cap) == (cal["random"]["contrast_h0"], cal["expert"]["contrast_h0"])
    with pytest.raises(IlflowError, match="unknown; choose one of contrast, paper"):
        RewardShaping.for_model(model, form="bogus")
    with pytest.raises(IlflowError, match="finite number"):
        RewardShaping.for_model(model, float("nan"), form="paper")
    run = tmp_path / "run"
    train_policy(str(reward_dir), ENV, 200, run, eval_every=200, eval_episodes=2, config=small_config(),
                 learning_starts=100)
    meta = json.loads((run / "run.json").read_text())
    assert meta["shaping"]["form"] == "contrast" and meta["h_max"] is None  # the default; no h-action: h = 0
    assert meta["shaping"]["support_level"] == model.config["calibration"]["expert"]["state_q01_h0"]
    assert "note:" not in capsys.readouterr().err
    from ilflow_hub.imitation.run import RunFiles, load_run

    assert load_run(RunFiles(run)).make_env().action_space.shape == (1,)  # Pendulum's torque only
    # a reward fitted before the support veto trains as it paid, and the run says so
    old = tmp_path / "old-reward"
    shutil.copytree(reward_dir, old)
    config = json.loads((old / "ilflow_reward.json").read_text())
    del config["calibration"]["expert"]["state_q01_h0"]
    (old / "ilflow_reward.json").write_text(json.dumps(config))
    train_policy(str(old), ENV, 100, tmp_path / "old-run", eval_every=100, eval_episodes=1, config=small_config(),
                 learning_starts=50)
    assert json.loads((tmp_path / "old-run" / "run.json").read_text())["shaping"]["support_level"] is None
    assert f"note: reward {old} was fitted before the contrast's support veto" in capsys.readouterr().err


@pytest.mark.slow
def test_a_run_of_a_research_form_is_refused_in_one_line_and_left_as_it_is(reward_dir, tmp_path):
    """Runs trained while the research forms existed: a product form's run still reads, a research form's is
    refused naming run.json, the form and the forms there are, by every command that reads run.json."""
    from ilflow_hub.imitation import evaluate_run, train_policy

    run = tmp_path / "run"
    train_policy(str(reward_dir), ENV, 100, run, eval_every=100, eval_episodes=2, config=small_config(),
                 learning_starts=50)
    meta = json.loads((run / "run.json").read_text())
    # as runs recorded a product form then: the research forms' fields at their neutral values
    meta["shaping"].update(reference_weight=0.0, fixed_horizon=False, state_hinge=None)
    (run / "run.json").write_text(json.dumps(meta))
    assert evaluate_run(run, episodes=1)["episodes"] == 1
    meta["shaping"].update(form="state", conditional_weight=0.0)
    (run / "run.json").write_text(json.dumps(meta))
    before = (run / "run.json").read_bytes()
    expected = (f"{run / 'run.json'}: reward form 'state': a research form, no longer part of ilflow-hub "
                "(research/ keeps its numbers); choose one of contrast, paper")
    for attempt in (lambda: evaluate_run(run), lambda: train_policy(None, None, 200, run, resume=True)):
        with pytest.raises(IlflowError) as info:
            attempt()
        assert str(info.value) == expected
    proc = run_ilflow(["policy", "eval", run], timeout=300)
    assert proc.returncode == 1 and proc.stderr.strip() == f"error: {expected}", proc.stderr
    assert (run / "run.json").read_bytes() == before


@pytest.mark.slow
def test_runs_that_die_before_their_first_checkpoint_do_not_dead_end(reward_dir, tmp_path):
    from ilflow_hub.imitation import train_policy

    run = tmp_path / "run"
    with pytest.raises(IlflowError, match="preset 'gpu': unknown"):
        train_policy(str(reward_dir), ENV, 200, run, preset="gpu")
    assert not run.exists()  # nothing written before the options were checked
    train_policy(str(reward_dir), ENV, 200, run, eval_every=200, eval_episodes=2, config=small_config(),
                 learning_starts=100, seed=2)
    _as_if_killed_before_the_first_checkpoint(run)
    summary = train_policy(None, None, 200, run, resume=True, eval_every=200, eval_episodes=2)
    assert summary["steps"] == 200 and json.loads((run / "run.json").read_text())["seed"] == 2
    _as_if_killed_before_the_first_checkpoint(run)
    summary = train_policy(str(reward_dir), ENV, 200, run, eval_every=200, eval_episodes=2, config=small_config(),
                           learning_starts=100)  # a plain re-run starts it over
    assert summary["steps"] == 200
    shutil.rmtree(run / "checkpoint")  # a finished run without its checkpoint holds policies: kept, never restarted
    with pytest.raises(IlflowError, match="has no checkpoint/ to resume from but holds best, curves.png"):
        train_policy(None, None, 400, run, resume=True)
    assert (run / "best" / "model.safetensors").is_file()


def _as_if_killed_before_the_first_checkpoint(run: Path) -> None:
    """Leave what a run holds between run.json and its first checkpoint: run.json and its episodes' log."""
    episodes = [line for line in (run / "metrics.jsonl").read_text().splitlines()
                if json.loads(line)["kind"] == "episode"]
    for p in run.iterdir():
        if p.name not in ("run.json", ".lock", "tensorboard"):
            shutil.rmtree(p) if p.is_dir() else p.unlink()
    (run / "metrics.jsonl").write_text("".join(line + "\n" for line in episodes))


@pytest.mark.slow
def test_a_second_training_in_the_same_run_directory_is_refused(reward_dir, tmp_path):
    from ilflow_hub.imitation import train_policy
    from ilflow_hub.runlog import RunLock

    run = tmp_path / "run"
    train_policy(str(reward_dir), ENV, 100, run, eval_every=100, eval_episodes=2, config=small_config(),
                 learning_starts=50)
    holder = RunLock(run).acquire()  # another process training here (flock is per open file)
    try:
        with pytest.raises(IlflowError, match=rf"another process \(pid {os.getpid()}\) is training in this directory"):
            train_policy(None, None, 200, run, resume=True)
    finally:
        holder.release()
    with pytest.raises(IlflowError, match="--steps 50 is below the 100 steps this run has done"):
        train_policy(None, None, 50, run, resume=True)
    assert train_policy(None, None, 200, run, resume=True)["steps"] == 200
    # TensorBoard event files beside metrics.jsonl, read with TensorBoard's own reader: one
    # evaluation per step across the resume, the same numbers as the log
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(run / "tensorboard"))
    events.Reload()
    scalars = events.Scalars("eval/return_mean")
    logged = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    evals = [e for e in logged if e["kind"] == "eval"]
    assert [s.step for s in scalars] == [e["step"] for e in evals] == [100, 200]
    assert [s.value for s in scalars] == pytest.approx([e["return_mean"] for e in evals])
    assert "train/episode_return" in events.Tags()["scalars"]


@pytest.mark.slow
def test_truncated_last_metrics_line_is_dropped_on_resume(reward_dir, tmp_path):
    from ilflow_hub.imitation import train_policy

    run = tmp_path / "run"
    train_policy(str(reward_dir), ENV, 100, run, eval_every=100, eval_episodes=2, config=small_config(),
                 learning_starts=50)
    with open(run / "metrics.jsonl", "a") as f:
        f.write('{"kind": "episode", "st')  # killed mid-write
    assert train_policy(None, None, 200, run, resume=True)["steps"] == 200


@pytest.mark.slow
def test_the_discount_defaults_to_the_forms_measured_design(reward_dir, tmp_path):
    from ilflow_hub.imitation import train_policy
    from ilflow_hub.reward import shaping

    # contrast hops on Hopper-v5 with 0.99 (research/locomotion.md, section 18); the paper's form stays undiscounted
    assert shaping.default_gamma("contrast") == 0.99 and shaping.default_gamma("paper") == 1.0
    assert shaping.default_gamma("custom") == 1.0
    train_policy(str(reward_dir), ENV, 150, tmp_path / "a", eval_every=150, eval_episodes=2, learning_starts=100)
    assert json.loads((tmp_path / "a" / "run.json").read_text())["gamma"] == 0.99
    train_policy(str(reward_dir), ENV, 150, tmp_path / "b", form="paper", gamma=0.95, eval_every=150,
                 eval_episodes=2, learning_starts=100)  # given, it wins
    assert json.loads((tmp_path / "b" / "run.json").read_text())["gamma"] == 0.95


def _logged(run: Path, kinds=("episode", "train", "eval")) -> list[dict]:
    """The run's events of ``kinds`` without what depends on the clock or on the session's total."""
    from ilflow_hub.runlog import read_metrics

    clock = {"total", "wall_s", "reward_share", "env_steps_per_s"}
    return [{k: v for k, v in e.items() if k not in clock} for e in read_metrics(run / "metrics.jsonl")
            if e["kind"] in kinds]


@pytest.mark.slow
def test_a_resumed_run_logs_and_selects_what_an_uninterrupted_one_does(reward_dir, tmp_path):
    from ilflow_hub.imitation import train_policy

    kwargs = dict(eval_every=100, record_every=100, eval_episodes=2, config=small_config(), learning_starts=50,
                  buffer_size=300, tensorboard=False)
    straight, resumed = tmp_path / "straight", tmp_path / "resumed"
    train_policy(str(reward_dir), ENV, 300, straight, **kwargs)
    train_policy(str(reward_dir), ENV, 200, resumed, **kwargs)
    train_policy(None, None, 300, resumed, resume=True, tensorboard=False)
    assert [e["step"] for e in _logged(resumed, ("eval",))] == [100, 200, 300]
    assert _logged(resumed) == _logged(straight)  # episodes, training scalars, evaluations and their best flags
    for slot in ("best", "policy", "snapshots/step_000000300"):
        assert (resumed / slot / "model.safetensors").read_bytes() == (straight / slot / "model.safetensors").read_bytes()


@pytest.mark.slow
def test_run_json_reads_back_typed_and_a_run_of_an_earlier_version_resumes(reward_dir, tmp_path):
    """run.json is a PolicyRun; one written before a field was recorded reads with its default and resumes."""
    from ilflow_hub.imitation import PolicyRun, train_policy
    from ilflow_hub.imitation.run import RewardPin, RunFiles

    run = tmp_path / "run"
    train_policy(str(reward_dir), ENV, 100, run, form="paper", eval_every=100, eval_episodes=2,
                 config=small_config(), learning_starts=50, tensorboard=False)
    typed = RunFiles(run).read_run()
    assert isinstance(typed.reward, RewardPin) and typed.reward.ref == str(reward_dir)
    assert isinstance(typed.shaping, RewardShaping) and typed.shaping.form == "paper"
    assert (typed.steps, typed.eval_every, typed.record_every, typed.buffer_size, typed.gamma, typed.device) == \
        (100, 100, 100, 100, 1.0, "cpu")
    written = json.loads((run / "run.json").read_text())
    assert {"format": "ilflow-imitation-run", **typed.to_json()} == written  # the same file, key for key
    assert list(written) == ["format", *typed.to_json()]

    # as an earlier version wrote it: no discount, cadence, buffer size, device, labelling rule or versions
    lacking = ("gamma", "eval_every", "record_every", "buffer_size", "device", "training_reward", "eval_seed",
               "format_version", "tool")
    old = {k: v for k, v in written.items() if k not in lacking}
    old["written_by_a_newer_field"] = {"kept": True}
    (run / "run.json").write_text(json.dumps(old))
    typed = RunFiles(run).read_run()
    assert (typed.gamma, typed.eval_every, typed.record_every, typed.buffer_size, typed.device, typed.eval_seed,
            typed.training_reward) == (1.0, None, None, None, "cpu", 10_000, None)
    assert PolicyRun.from_json(typed.to_json(), "run.json") == typed
    summary = train_policy(None, None, 200, run, resume=True, eval_every=100, tensorboard=False)
    assert summary["steps"] == 200 and [e["step"] for e in _logged(run, ("eval",))] == [100, 200]
    rewritten = json.loads((run / "run.json").read_text())
    assert rewritten["steps"] == 200 and rewritten["written_by_a_newer_field"] == {"kept": True}
    assert "buffer_size" not in rewritten and "eval_every" not in rewritten  # never recorded: not made up


@pytest.mark.slow
def test_a_new_run_acts_with_the_slow_average_by_default(reward_dir, tmp_path):
    """policy/ and best/ hold the actor averaged at 1e-4 (research/steadiness.md §10); the trained
    actor is evaluated beside it, and a run given --act-with trained acts as before."""
    from ilflow_hub.imitation import train_policy
    from ilflow_hub.imitation.config import DEFAULT_ACT_WITH

    kwargs = dict(eval_every=150, eval_episodes=2, learning_starts=50, tensorboard=False)
    train_policy(str(reward_dir), ENV, 300, tmp_path / "default", **kwargs)
    train_policy(str(reward_dir), ENV, 300, tmp_path / "trained", act_with="trained", **kwargs)
    assert DEFAULT_ACT_WITH == "ema-0.0001"
    assert json.loads((tmp_path / "default" / "run.json").read_text())["act_with"] == "ema-0.0001"
    default, trained = _logged(tmp_path / "default", ("eval",)), _logged(tmp_path / "trained", ("eval",))
    # one training (same seed): the default's score is the trained run's slow average, and back
    assert default[-1]["return_mean"] == next(a for a in trained[-1]["ema"] if a["rate"] == 1e-4)["return_mean"]
    assert default[-1]["trained"]["return_mean"] == trained[-1]["return_mean"]
    policy = json.loads((tmp_path / "default" / "policy" / "config.json").read_text())
    assert policy["training"]["actor"] == "ema-0.0001"


@pytest.mark.slow
def test_a_preset_run_evaluates_its_averaged_actors_beside_the_trained_one(reward_dir, tmp_path):
    """Every evaluation of a run on a preset also scores the two averaged actors (ACTOR_EMA), with
    the trained actor's numbers exactly those of a run that tracks none."""
    from ilflow_hub.imitation import train_policy
    from ilflow_hub.imitation.config import ACTOR_EMA
    from ilflow_hub.sac import CPU

    kwargs = dict(eval_every=150, eval_episodes=3, learning_starts=50, tensorboard=False)
    train_policy(str(reward_dir), ENV, 300, tmp_path / "preset", act_with="trained", **kwargs)
    gamma = json.loads((tmp_path / "preset" / "run.json").read_text())["gamma"]
    train_policy(str(reward_dir), ENV, 300, tmp_path / "plain", config=CPU, gamma=gamma, **kwargs)
    # a config that tracks no average acts with the trained actor, whatever the default
    assert json.loads((tmp_path / "plain" / "run.json").read_text())["act_with"] == "trained"
    preset, plain = _logged(tmp_path / "preset", ("eval",)), _logged(tmp_path / "plain", ("eval",))
    assert [e["step"] for e in preset] == [150, 300]
    for with_ema, without in zip(preset, plain, strict=True):
        averaged = with_ema.pop("ema")
        assert with_ema == without  # tracking the averages changed nothing the run learned or selected
        assert [a["rate"] for a in averaged] == list(ACTOR_EMA)
        for a in averaged:
            assert len(a["returns"]) == 3 and np.isfinite(a["learned_return_mean"])
            assert a["normalized_return"] is not None and 0 <= a["terminated"] <= 3
    assert "ema" not in plain[0]
    # past the warm-up the averages act differently from the trained actor
    assert preset[-1]["return_mean"] != averaged[0]["return_mean"] or preset[-1]["returns"] != averaged[0]["returns"]


@pytest.mark.slow
def test_policy_eval_takes_a_runs_policy_folder_or_one_on_its_own(reward_dir, tmp_path):
    """`policy eval RUN/best` evaluates that policy in the run (the numbers it was selected on);
    a copy of it on its own is evaluated in the env its config records, with the env's reward."""
    import shutil

    from ilflow_hub.experts.bundled import builtin_expert
    from ilflow_hub.imitation import train_policy
    from inprocess import run_ilflow

    run = tmp_path / "run"
    train_policy(str(reward_dir), ENV, 300, run, eval_every=150, eval_episodes=4, config=small_config(),
                 learning_starts=50, tensorboard=False)
    selected = json.loads((run / "best" / "config.json").read_text())["evaluation"]
    proc = run_ilflow(["policy", "eval", str(run / "best"), "--episodes", "4", "--json"])
    assert proc.returncode == 0, proc.stderr
    in_run = json.loads(proc.stdout)
    assert in_run["returns"] == selected["returns"] and "learned_return_mean" in in_run
    proc = run_ilflow(["policy", "eval", ".", "--episodes", "4", "--json"], cwd=run / "best")  # as its card says
    assert proc.returncode == 0 and json.loads(proc.stdout)["returns"] == selected["returns"], proc.stderr
    alone = tmp_path / "pulled"
    shutil.copytree(run / "best", alone)
    proc = run_ilflow(["policy", "eval", str(alone), "--episodes", "4", "--json"])
    assert proc.returncode == 0, proc.stderr
    on_its_own = json.loads(proc.stdout)
    assert on_its_own["returns"] == selected["returns"]  # the same env, rebuilt from the recorded wrappers
    assert on_its_own["normalized_by"] == "bundled expert" and on_its_own["normalized_return"] is not None
    proc = run_ilflow(["policy", "eval", str(builtin_expert(ENV)), "--episodes", "2"])  # an expert: no wrappers
    assert proc.returncode == 0 and "env reward only" in proc.stdout, proc.stderr
    for bad, message in ((tmp_path, "neither a run directory"), (alone, "--record rebuilds a run's recording")):
        proc = run_ilflow(["policy", "eval", str(bad), *(["--record"] if bad == alone else [])])
        assert proc.returncode != 0 and message in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.slow
def test_a_run_can_act_with_an_average_of_its_actor(reward_dir, tmp_path):
    """--act-with ema-R: evaluations score the average first, policy/ and best/ hold its weights and
    best/ is selected by its learned return; the trained actor is evaluated beside it; a resume keeps it."""
    import torch
    from safetensors.torch import load_file

    from ilflow_hub.imitation import train_policy
    from ilflow_hub.imitation.config import PolicyRunConfig

    run = tmp_path / "run"
    kwargs = dict(eval_every=150, eval_episodes=2, learning_starts=50, tensorboard=False)
    train_policy(str(reward_dir), ENV, 300, run, act_with="ema-0.001", **kwargs)
    assert json.loads((run / "run.json").read_text())["act_with"] == "ema-0.001"
    evals = _logged(run, ("eval",))
    for e in evals:
        fast, slow = e["ema"]
        assert fast["rate"] == 1e-3 and fast["returns"] == e["returns"]  # the acting average, not evaluated twice
        assert slow["rate"] == 1e-4 and set(e["trained"]) >= {"return_mean", "learned_return_mean", "returns"}
    checkpoint = load_file(str(run / "checkpoint" / "state.safetensors"))
    policy = load_file(str(run / "policy" / "model.safetensors"))
    flat = torch.cat([policy[f"actor.{i // 2}.{'weight' if i % 2 == 0 else 'bias'}"].flatten() for i in range(6)])
    assert torch.equal(flat, checkpoint["actor_ema.0"])  # policy/ holds the average's weights
    assert not torch.equal(flat, checkpoint["actor"])
    best = max(evals, key=lambda e: e["learned_return_mean"])
    assert json.loads((run / "best" / "config.json").read_text())["training"]["steps"] == best["step"]
    assert json.loads((run / "best" / "config.json").read_text())["training"]["actor"] == "ema-0.001"
    with pytest.raises(IlflowError, match="--act-with trained conflicts with the run's ema-0.001"):
        train_policy(None, None, 450, run, resume=True, act_with="trained")
    with pytest.raises(IlflowError, match="--act-with 'ema-0.5': choose one of trained, ema-0.001, ema-0.0001"):
        PolicyRunConfig(steps=10, act_with="ema-0.5")
    with pytest.raises(IlflowError, match="tracks no average at rate 0.001"):
        train_policy(str(reward_dir), ENV, 300, tmp_path / "custom", act_with="ema-0.001", config=small_config(),
                     **kwargs)
    assert not (tmp_path / "custom").exists()  # refused before anything is written


def test_a_run_labelled_before_the_cap_is_not_resumed_with_mixed_labels(reward_dir, tmp_path):
    """A run an earlier version trained (no `training_reward` in run.json) labelled its buffer
    without the cap: resuming it with a capped shaping would mix two rewards in one buffer."""
    from ilflow_hub.imitation import train_policy

    run = tmp_path / "run"
    train_policy(str(reward_dir), ENV, 200, run, eval_every=200, eval_episodes=1, config=small_config(),
                 learning_starts=50, tensorboard=False)
    written = json.loads((run / "run.json").read_text())
    assert written["shaping"]["cap"] is not None and written["training_reward"]["cap"] is True
    del written["training_reward"]
    (run / "run.json").write_text(json.dumps(written))
    with pytest.raises(IlflowError, match="labelled before the reward's cap"):
        train_policy(None, None, 400, run, resume=True)
