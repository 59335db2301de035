"""Policy artifacts, expert training and the bundled experts."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest
import torch

from ilflow_hub.envs import make_env
from ilflow_hub.errors import IlflowError
from ilflow_hub.experts import builtin_expert, manifest, train_expert
from ilflow_hub.policy import evaluate_policy, load_policy, policy_config, save_policy
from ilflow_hub.sac import CPU
from ilflow_hub.sac.networks import Actor


@pytest.fixture
def artifact(tmp_path):
    env = make_env("Pendulum-v1")
    torch.manual_seed(0)
    actor = Actor(3, 1, (16, 16), "relu")
    config = policy_config(env, actor, env_id="Pendulum-v1", evaluation=None, training={"steps": 0})
    return save_policy(tmp_path / "policy", actor, config), actor


def test_save_load_round_trip_acts_like_the_actor(artifact):
    path, actor = artifact
    config = json.loads((path / "config.json").read_text())
    assert config["env_id"] == "Pendulum-v1"
    assert config["action_space"] == {"type": "Box", "shape": [1], "dtype": "float32", "low": [-2.0], "high": [2.0]}
    assert config["network"]["hidden"] == [16, 16] and config["obs_normalization"] is None
    assert config["library"]["name"] == "ilflow-hub"
    policy = load_policy(path, make_env("Pendulum-v1"))
    obs = np.random.default_rng(0).normal(size=(5, 3))
    expected = -2.0 + (actor.mode(torch.tensor(obs, dtype=torch.float32)).detach().numpy() + 1.0) * 2.0
    assert np.allclose(policy.act(obs), expected, atol=1e-6)
    assert policy.act(obs[0]).shape == (1,)
    stochastic = policy.act(obs, deterministic=False, rng=np.random.default_rng(1))
    assert stochastic.shape == (5, 1) and np.all(np.abs(stochastic) <= 2.0)
    assert not np.allclose(stochastic, policy.act(obs))
    result = evaluate_policy(policy, make_env("Pendulum-v1"), episodes=2, seed=0)
    assert result["episodes"] == 2 and len(result["returns"]) == 2


def test_refuses_pickles(artifact, tmp_path):
    path, _ = artifact
    (path / "model.safetensors").write_bytes(pickle.dumps({"weights": [1, 2]}))
    with pytest.raises(IlflowError, match="pickle"):
        load_policy(path)
    other = tmp_path / "torch_only"
    other.mkdir()
    (other / "policy.pt").write_bytes(b"PK\x03\x04...")
    with pytest.raises(IlflowError, match="policy.pt: pickle files are refused"):
        load_policy(other)
    with pytest.raises(IlflowError, match="pickle"):
        load_policy(other / "policy.pt")


def test_corrupt_and_mismatched_files_are_one_line_errors(artifact, tmp_path):
    path, _ = artifact
    config = json.loads((path / "config.json").read_text())
    config["network"]["hidden"] = [32, 32]
    (path / "config.json").write_text(json.dumps(config))
    with pytest.raises(IlflowError, match="weights do not match") as e:
        load_policy(path)
    assert "\n" not in str(e.value)
    (path / "config.json").write_text("{not json")
    with pytest.raises(IlflowError, match="not valid JSON"):
        load_policy(path)
    (path / "model.safetensors").write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00{garbage")
    with pytest.raises(IlflowError, match="corrupt"):
        load_policy(path)
    with pytest.raises(IlflowError, match="no such policy"):
        load_policy(tmp_path / "nothing")


def test_spaces_mismatch_with_env(artifact):
    path, _ = artifact
    with pytest.raises(IlflowError, match="observation space .* this policy is for Pendulum-v1"):
        load_policy(path, make_env("MountainCarContinuous-v0"))


def test_train_expert_writes_an_evaluated_artifact_and_resumes(tmp_path):
    events = []
    out = tmp_path / "run"
    tiny = CPU.replace(actor_hidden=(16, 16), critic_hidden=(16, 16), batch_size=32)
    kwargs = dict(config=tiny, eval_every=100, eval_episodes=3, learning_starts=50, progress=events.append)
    policy_dir = train_expert("Pendulum-v1", 200, out, seed=0, **kwargs)
    assert policy_dir == out / "best"  # the same slots as an IL-flOw run: best/ and policy/ (latest)
    config = json.loads((policy_dir / "config.json").read_text())
    assert config["evaluation"]["episodes"] == 10 and config["evaluation"]["seeds"][0] == 20_000
    assert config["training"]["total_steps"] == 200 and config["training"]["selection"]["episodes"] == 3
    assert config["training"]["config"]["finite_horizon"] is False
    latest = json.loads((out / "policy" / "config.json").read_text())
    assert latest["training"]["steps"] == 200
    assert [e["step"] for e in events if e["kind"] == "eval"] == [100, 200]
    assert events[-1]["kind"] == "final"
    load_policy(policy_dir, make_env("Pendulum-v1"))
    assert len((out / "metrics.jsonl").read_text().splitlines()) == len(events)
    run = json.loads((out / "run.json").read_text())
    assert run["format"] == "ilflow-expert-run" and run["seed"] == 0 and run["eval_every"] == 100

    with pytest.raises(IlflowError, match="exists; pass --resume"):
        train_expert("Pendulum-v1", 300, out, **kwargs)  # continuing is explicit
    with pytest.raises(IlflowError, match="--seed 1 conflicts with the run's 0"):
        train_expert("Pendulum-v1", 300, out, seed=1, resume=True, **kwargs)
    train_expert("Pendulum-v1", 300, out, seed=0, resume=True, **kwargs)  # an unchanged option is accepted
    assert [e["step"] for e in events if e["kind"] == "eval"] == [100, 200, 300]
    # events logged after the last checkpoint (a kill) are dropped on resume, not duplicated
    with open(out / "metrics.jsonl", "a") as f:
        f.write(json.dumps({"kind": "episode", "step": 350, "env": 0, "return": 0.0, "length": 50}) + "\n")
    train_expert("Pendulum-v1", 300, out, resume=True, **kwargs)
    logged = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert max(e["step"] for e in logged) == 300
    assert [e["step"] for e in logged if e["kind"] == "eval"] == [100, 200, 300]
    assert [e["step"] for e in logged if e["kind"] == "final"] == [200, 300, 300]  # one per session
    with pytest.raises(IlflowError, match="--steps 250 is below the 300 steps"):
        train_expert("Pendulum-v1", 250, out, resume=True, **kwargs)
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "x").write_text("")
    with pytest.raises(IlflowError, match="exists; pass --resume"):
        train_expert("Pendulum-v1", 100, tmp_path / "busy")
    with pytest.raises(IlflowError, match="not a run directory"):
        train_expert("Pendulum-v1", 100, tmp_path / "busy", resume=True)
    with pytest.raises(IlflowError, match="NoSuchEnv"):
        train_expert("NoSuchEnv-v0", 100, tmp_path / "new")
    assert not (tmp_path / "new").exists()


def test_expert_run_that_died_before_its_first_checkpoint_starts_again(tmp_path):
    out = tmp_path / "run"
    tiny = CPU.replace(actor_hidden=(16, 16), critic_hidden=(16, 16), batch_size=32)
    kwargs = dict(config=tiny, eval_every=100, eval_episodes=2, learning_starts=50, checkpoint_every=100)
    out.mkdir()
    (out / "run.json").write_text(json.dumps({"format": "ilflow-expert-run", "env_id": "Pendulum-v1", "seed": 0,
                                              "preset": "custom", "eval_every": 100}))
    (out / "metrics.jsonl").write_text('{"kind": "episode", "step": 10}\n')
    path = train_expert("Pendulum-v1", 100, out, resume=True, **kwargs)
    assert (path / "config.json").is_file()
    assert [json.loads(x)["step"] for x in (out / "metrics.jsonl").read_text().splitlines()][0] != 10


def test_builtin_experts_match_the_manifest():
    experts = manifest()["experts"]
    with pytest.raises(IlflowError, match="no bundled expert for env 'NoSuchEnv-v0'"):
        builtin_expert("NoSuchEnv-v0")
    for env_id, entry in experts.items():
        env = make_env(env_id)
        policy = load_policy(builtin_expert(env_id), env)
        assert policy.config["evaluation"]["episodes"] >= 10
        assert entry["return_mean"] == pytest.approx(policy.config["evaluation"]["return_mean"])


def test_policy_push_pull_and_collect_from_a_shared_policy(tmp_path, hub_server, hub_env):
    """A policy goes to the Hub with its card; someone else collects demos with it by its id."""
    import subprocess
    import sys

    from huggingface_hub import ModelCard

    policy = load_policy(builtin_expert("Pendulum-v1"))
    save_policy(tmp_path / "expert", policy.actor, policy.config)  # writes the card too
    card = ModelCard.load(tmp_path / "expert" / "README.md")
    result = card.data.eval_results[0]
    assert result.metric_type == "mean_reward" and result.metric_value.startswith(
        f"{policy.config['evaluation']['return_mean']:.2f} +/- ")

    def cli(*args):
        return subprocess.run([sys.executable, "-m", "ilflow_hub.cli.main", *args], capture_output=True, text=True,
                              env=hub_env, cwd=tmp_path, timeout=300)

    proc = cli("policy", "push", "expert", "alice/pendulum-expert", "--json")
    assert proc.returncode == 0, proc.stderr
    commit = json.loads(proc.stdout)["commit"]
    proc = cli("policy", "pull", "alice/pendulum-expert", "--json")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["commit"] == commit and json.loads(proc.stdout)["env_id"] == "Pendulum-v1"
    proc = cli("demos", "collect", "--env", "Pendulum-v1", "--episodes", "2", "--expert", "alice/pendulum-expert",
               "--out", "demos", "--json")
    assert proc.returncode == 0, proc.stderr
    meta = json.loads((tmp_path / "demos" / "meta" / "ilflow.json").read_text())
    assert commit in json.dumps(meta["collection"])  # provenance pins the shared policy's commit
    proc = cli("policy", "push", "demos", "alice/not-a-policy")
    assert proc.returncode == 1 and "neither a policy artifact" in proc.stderr and "Traceback" not in proc.stderr


def test_a_resumed_expert_run_logs_and_selects_what_an_uninterrupted_one_does(tmp_path):
    """The run loop an expert shares with policy training: evaluations, checkpoints and best/ across a resume."""
    from ilflow_hub.runlog import read_metrics

    tiny = CPU.replace(actor_hidden=(16, 16), critic_hidden=(16, 16), batch_size=32)
    kwargs = dict(config=tiny, eval_every=100, eval_episodes=2, learning_starts=50, checkpoint_every=150,
                  buffer_size=300, tensorboard=False)
    straight, resumed = tmp_path / "straight", tmp_path / "resumed"
    train_expert("Pendulum-v1", 300, straight, **kwargs)
    train_expert("Pendulum-v1", 200, resumed, **kwargs)
    train_expert("Pendulum-v1", 300, resumed, resume=True, **kwargs)

    def logged(run):
        clock = {"total", "wall_s", "env_steps_per_s", "path"}
        return [{k: v for k, v in e.items() if k not in clock} for e in read_metrics(run / "metrics.jsonl")
                if e["kind"] in ("episode", "train", "eval", "checkpoint")]

    resumed_log = logged(resumed)
    # the first session's end (200) is a checkpoint off the cadence, not logged as one
    assert [(e["kind"], e["step"]) for e in resumed_log if e["kind"] in ("eval", "checkpoint")] == \
        [("eval", 100), ("checkpoint", 150), ("eval", 200), ("eval", 300), ("checkpoint", 300)]
    assert resumed_log == logged(straight)
    assert (resumed / "best" / "model.safetensors").read_bytes() == (straight / "best" / "model.safetensors").read_bytes()
