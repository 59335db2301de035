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
    with pytest.raises(IlflowError, match=r"is not the one this run started with \(its model.safetensors changed"):
        train_policy(None, None, 400, run, resume=True)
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
