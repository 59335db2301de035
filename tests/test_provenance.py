"""What an artifact that may be pushed says about its sources: a Hub source by id and commit, a
local one by its folder's name, never by the path where its user keeps it."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from ilflow_hub.errors import IlflowError
from ilflow_hub.hub.ref import published

ENV = "Pendulum-v1"


def pushable_text(folder: Path) -> str:
    """Every file of ``folder`` that a push uploads (its top-level JSON, JSONL and Markdown)."""
    return "\n".join(p.read_text() for p in sorted(folder.iterdir()) if p.suffix in (".json", ".jsonl", ".md"))


def tiny_sac():
    from ilflow_hub.sac import CPU

    return CPU.replace(actor_hidden=(32, 32), critic_hidden=(32, 32), batch_size=64)


def test_a_reward_names_its_local_dataset_by_folder_name_and_the_states_hash(pendulum_reward, tmp_path):
    from ilflow_hub.demos import load_demos
    from ilflow_hub.demos.dataset import states_sha256

    reward = pendulum_reward / "reward"
    text = pushable_text(reward)
    assert str(pendulum_reward) not in text and str(pendulum_reward.parent) not in text
    dataset = json.loads((reward / "ilflow_reward.json").read_text())["dataset"]
    assert dataset["source"] == "demos" and dataset["local"] is True and dataset["repo_id"] is None
    # the hash names the states, not where they are kept: a copy elsewhere has the same one
    copy = tmp_path / "elsewhere" / "my-demos"
    shutil.copytree(pendulum_reward / "demos", copy)
    assert dataset["states_sha256"] == states_sha256(load_demos(str(copy)).episodes)
    assert f"`demos` (a local dataset, states SHA-256 `{dataset['states_sha256']}`)" in (reward / "README.md").read_text()
    changed = load_demos(str(copy)).episodes
    changed[0].states[0, 0] += 1.0
    assert states_sha256(changed) != dataset["states_sha256"]


def test_a_policy_names_its_local_reward_by_folder_name_and_its_run_still_finds_it(pendulum_reward, tmp_path):
    from ilflow_hub.imitation.run import evaluate_run
    from ilflow_hub.imitation.train import train_policy
    from ilflow_hub.reward.fit import train_reward
    from ilflow_hub.reward.model import weights_sha256

    reward = tmp_path / "private" / "alice" / "reward"
    shutil.copytree(pendulum_reward / "reward", reward)
    run = tmp_path / "run"
    train_policy(str(reward), ENV, 200, run, eval_every=200, eval_episodes=1, config=tiny_sac())
    sha = weights_sha256(reward)
    for folder in (run / "policy", run / "best"):
        assert "private" not in pushable_text(folder), folder
        pin = json.loads((folder / "config.json").read_text())["training"]["reward"]
        assert pin == {"ref": "reward", "commit": None, "sha256": sha, "local": True}
    assert json.loads((run / "run.json").read_text())["reward"]["ref"] == str(reward)  # the run keeps the full pin
    assert evaluate_run(run, episodes=1)["episodes"] == 1
    # the folder retrained since (other weights under the same name): the run refuses it, in one line
    other = tmp_path / "other"
    train_reward(str(pendulum_reward / "demos"), other, epochs=3, calibrate_expert="none", seed=1)
    shutil.copyfile(other / "model.safetensors", reward / "model.safetensors")
    before = (run / "run.json").read_bytes()
    with pytest.raises(IlflowError, match=r"is not the one this run started with \(its model.safetensors changed"):
        train_policy(None, None, 400, run, resume=True)
    assert (run / "run.json").read_bytes() == before  # the refused session's 400 steps were once recorded
    with pytest.raises(IlflowError, match="is not the one this run started with"):
        evaluate_run(run, episodes=1)


def test_a_baseline_policy_names_its_local_demos_by_folder_name(pendulum_reward, tmp_path):
    from ilflow_hub.baselines.train import train_baseline

    demos = tmp_path / "private" / "alice" / "demos"
    shutil.copytree(pendulum_reward / "demos", demos)
    train_baseline("gaifo", str(demos), ENV, 300, tmp_path / "run", sac=tiny_sac(), eval_every=300, eval_episodes=1,
                   device="cpu")
    policy = tmp_path / "run" / "policy"
    assert "private" not in pushable_text(policy)
    pin = json.loads((policy / "config.json").read_text())["training"]["demos"]
    assert pin["ref"] == "demos" and pin["local"] is True and pin["episodes"] == 3


@pytest.mark.parametrize("pin, expected", [
    ({"ref": "/home/alice/runs/reward", "commit": None, "path": "../reward"}, {"ref": "reward", "commit": None,
                                                                            "local": True}),
    ({"ref": "alice/flow@abc", "repo_id": "alice/flow", "revision": None, "commit": "abc"},
     {"ref": "alice/flow@abc", "repo_id": "alice/flow", "revision": None, "commit": "abc"}),
])
def test_published_pins(pin, expected):
    assert published(pin) == expected


@pytest.mark.slow
def test_a_push_of_an_older_artifact_takes_its_local_paths_out(pendulum_reward, hub_server, hub_env, tmp_path):
    """Artifacts saved before sources were recorded by name hold their user's paths: a push uploads
    their configs with the paths taken out, and leaves the folders as they are."""
    import subprocess
    import sys

    from ilflow_hub.imitation.train import train_policy

    reward = tmp_path / "reward"
    shutil.copytree(pendulum_reward / "reward", reward)
    config = json.loads((reward / "ilflow_reward.json").read_text())
    secret = "/home/alice/secret-project/demos"
    config["dataset"] = {k: v for k, v in config["dataset"].items() if k not in ("local", "states_sha256")}
    config["dataset"]["source"] = secret  # as the reward of an older version recorded it
    (reward / "ilflow_reward.json").write_text(json.dumps(config, indent=2))
    run = tmp_path / "run"
    train_policy(str(reward), ENV, 200, run, eval_every=200, eval_episodes=1, config=tiny_sac())
    policy_config = json.loads((run / "policy" / "config.json").read_text())
    policy_config["training"]["reward"] = {"ref": "/home/alice/secret-project/reward", "commit": None,
                                           "path": "../reward"}  # as an older version saved it
    (run / "policy" / "config.json").write_text(json.dumps(policy_config, indent=2))
    before = {p: p.read_bytes() for p in (reward / "ilflow_reward.json", run / "policy" / "config.json")}

    def ilflow(*args):
        proc = subprocess.run([sys.executable, "-m", "ilflow_hub.cli.main", *args], cwd=tmp_path, env=hub_env,
                              capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr[-2000:]

    ilflow("reward", "push", "alice/old-flow", "reward")
    ilflow("policy", "push", "alice/old-policy", str(run / "policy"))
    ilflow("reward", "pull", "alice/old-flow", "--local-dir", "pulled-reward")
    ilflow("policy", "pull", "alice/old-policy", "--local-dir", "pulled-policy")
    for folder in (tmp_path / "pulled-reward", tmp_path / "pulled-policy"):
        assert "secret-project" not in pushable_text(folder), folder
    assert json.loads((tmp_path / "pulled-reward" / "ilflow_reward.json").read_text())["dataset"]["source"] == "demos"
    pin = json.loads((tmp_path / "pulled-policy" / "config.json").read_text())["training"]["reward"]
    assert pin == {"ref": "reward", "commit": None, "local": True}
    assert all(p.read_bytes() == data for p, data in before.items())  # the local folders are as they were
