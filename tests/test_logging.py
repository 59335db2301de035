"""What a training run logs (issue 23 item 4): what SB3 and CleanRL log, besides the returns.

``policy train`` and ``expert train`` write, every ``log_every`` env steps, a ``kind="train"``
line to ``metrics.jsonl`` and the same scalars to TensorBoard: the critics' and the actor's
losses, α and its loss, the policy's entropy, each critic's mean Q, and env steps/s.
"""

from __future__ import annotations

import math
from pathlib import Path

import gymnasium as gym
import pytest
import torch

from ilflow_hub.runlog import TENSORBOARD_SCALARS, read_metrics
from ilflow_hub.sac import CPU, Trainer
from ilflow_hub.sac.agent import UPDATE_SCALARS

pytest.importorskip("tensorboard")
STEPS, LEARNING_STARTS = 1_000, 100  # one training event (the default cadence, every 1000 env steps)
TRAIN_TAGS = {f"train/{k}" for k in UPDATE_SCALARS} | {"time/env_steps_per_s"}
SMALL = CPU.replace(actor_hidden=(32, 32), critic_hidden=(32, 32), batch_size=32)  # the cpu preset, small nets


def tensorboard_tags(run: Path) -> dict[str, list[float]]:
    """Every scalar tag of the run's TensorBoard event files, with its values."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(run / "tensorboard"))
    events.Reload()
    return {tag: [e.value for e in events.Scalars(tag)] for tag in events.Tags()["scalars"]}


def check_training_lines(run: Path) -> None:
    lines = [e for e in read_metrics(run / "metrics.jsonl") if e["kind"] == "train"]
    assert [e["step"] for e in lines] == [STEPS]
    [line] = lines
    assert set(UPDATE_SCALARS) | {"env_steps_per_s", "updates"} <= set(line)
    assert line["updates"] == STEPS - LEARNING_STARTS + 1  # the first at the step that reaches learning_starts
    assert all(math.isfinite(line[k]) for k in (*UPDATE_SCALARS, "env_steps_per_s"))
    assert line["alpha"] > 0 and line["qf_loss"] >= 0 and line["env_steps_per_s"] > 0
    tags = tensorboard_tags(run)
    assert TRAIN_TAGS <= set(tags), sorted(tags)
    assert tags["train/qf_loss"] == [pytest.approx(line["qf_loss"], rel=1e-6)]
    assert tags["time/env_steps_per_s"] == [pytest.approx(line["env_steps_per_s"], rel=1e-6)]
    assert "train/episode_return" in tags and "eval/return_mean" in tags  # the returns, as before


@pytest.mark.slow
def test_an_expert_runs_log_holds_losses_alpha_entropy_q_and_steps_per_s(tmp_path):
    from ilflow_hub.experts.train import train_expert

    train_expert("Pendulum-v1", STEPS, tmp_path / "run", eval_every=STEPS, eval_episodes=1, config=SMALL.classic(),
                 learning_starts=LEARNING_STARTS, tensorboard=True)
    check_training_lines(tmp_path / "run")


@pytest.mark.slow
def test_a_policy_runs_log_holds_losses_alpha_entropy_q_and_steps_per_s(tmp_path):
    from ilflow_hub.demos.collect import collect
    from ilflow_hub.imitation import train_policy
    from ilflow_hub.reward.fit import train_reward

    collect("Pendulum-v1", 2, tmp_path / "demos", seed=0)
    train_reward(str(tmp_path / "demos"), tmp_path / "reward", epochs=2, calibrate_expert="none")
    train_policy(str(tmp_path / "reward"), "Pendulum-v1", STEPS, tmp_path / "run", eval_every=STEPS,
                 eval_episodes=1, learning_starts=LEARNING_STARTS, config=SMALL, tensorboard=True)
    check_training_lines(tmp_path / "run")


def test_tensorboard_names_every_scalar_of_the_training_event():
    assert {f"train/{k}" for k in UPDATE_SCALARS} | {"time/env_steps_per_s"} == set(
        TENSORBOARD_SCALARS["train"].values())


def test_the_training_event_averages_every_update_since_the_last_one():
    """Means over the interval's updates (not the last update's values), gathered once per event."""
    config = CPU.classic().replace(actor_hidden=(16, 16), critic_hidden=(16, 16), batch_size=16, buffer_size=500,
                                   learning_starts=20)
    trainer = Trainer(lambda: gym.make("Pendulum-v1"), config, seed=0, log_every=0)
    while trainer.env_steps < config.learning_starts:
        trainer.step()
    trainer.training_event()  # the warm-up's interval: steps, no updates
    seen = []
    for _ in range(30):
        trainer.step()
        seen.append(torch.stack([trainer.last_losses[k] for k in UPDATE_SCALARS]))
    event = trainer.training_event()
    expected = torch.stack(seen).mean(0).tolist()
    assert [event[k] for k in UPDATE_SCALARS] == pytest.approx(expected, rel=1e-5)
    assert event["updates"] == trainer.updates == 31 and event["step"] == config.learning_starts + 30
    assert trainer.training_event().keys() == {"kind", "step", "updates"}  # a new interval: nothing yet


def test_train_calls_back_every_log_every_env_steps():
    config = CPU.classic().replace(actor_hidden=(16, 16), critic_hidden=(16, 16), batch_size=16, buffer_size=500,
                                   learning_starts=20)
    events = []
    trainer = Trainer(lambda: gym.make("Pendulum-v1"), config, seed=0, num_envs=2, log_every=50)
    trainer.train(200, callback=events.append)
    steps = [e["step"] for e in events if e["kind"] == "train"]
    assert steps == [50, 100, 150, 200]
    assert all("qf_loss" in e for e in events if e["kind"] == "train")
