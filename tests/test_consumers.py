"""One learned reward: every consumer pays the same for the same transitions (issue 19).

One small Pendulum reward (with the state and contrast flows) and the demos it was fitted
on. For the reward's default form and for ``paper`` (at a nonzero h, the h-action's), the
per-transition rewards of a demo episode from policy training's labelling (a run's shaping
and ``RunSetup.training_reward``, as ``policy train`` builds them), evaluation, ``FlowReward``
stepping through the episode and LeRobot's ``compute_reward``, and the episode returns of
``reward score --json`` and ``reward calibrate --json``, are one reward.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from ilflow_hub.errors import IlflowError

torch.set_num_threads(1)
ENV = "Pendulum-v1"
TRANSITIONS = 100  # of the first demo episode
PAPER_U = -0.8  # the paper agent's h-action coordinate in [-1, 1]: h = 0.45 of h_max 4.5
CASES = {"default": (None, None), "paper": ("paper", PAPER_U)}  # (form, h-action coordinate; None: no h-action)


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> tuple[Path, Path]:
    from ilflow_hub.demos.collect import collect
    from ilflow_hub.reward.fit import train_reward

    work = tmp_path_factory.mktemp("consumers")
    collect(ENV, 3, work / "demos", seed=0)
    train_reward(str(work / "demos"), work / "reward", epochs=2, calibrate_expert="none")
    return work / "reward", work / "demos"


@pytest.fixture(scope="module")
def model(trained):
    from ilflow_hub.reward import FlowRewardModel

    return FlowRewardModel.from_pretrained(trained[0])


@pytest.fixture(scope="module")
def episode(trained) -> np.ndarray:
    """The first TRANSITIONS transitions of the first demo episode, as states (T+1, d)."""
    from ilflow_hub.demos import load_demos

    return load_demos(trained[1]).episodes[0].states[:TRANSITIONS + 1]


def training_labels(model, form, u, states: np.ndarray) -> torch.Tensor:
    """What ``policy train`` labels the transitions of ``states`` with: the run's shaping
    (``RewardShaping.for_model(model, state_weight, form=form)``, as ``train_policy`` builds it)
    and ``RunSetup.training_reward`` on replay-buffer rows (time feature, h-action coordinate ``u``)."""
    from ilflow_hub.imitation.run import PolicyRun, RewardPin, RunSetup
    from ilflow_hub.reward.shaping import RewardShaping

    shaping = RewardShaping.for_model(model, None, form=form)
    assert shaping.h_action == (u is not None)
    run = PolicyRun(env_id=ENV, reward=RewardPin("reward"), shaping=shaping, random={"return_mean": 0.0},
                    h_max=model.h_max if shaping.h_action else None)
    setup = RunSetup(None, run, model)
    env = setup.make_env()
    try:
        reward_fn = setup.training_reward(env)
        action_dim = env.action_space.shape[0]
    finally:
        env.close()
    s, s_next = torch.from_numpy(states[:-1]), torch.from_numpy(states[1:])
    time_left = torch.zeros(len(s), 1)  # the time-to-horizon feature the agent sees
    action = torch.zeros(len(s), action_dim)
    if u is not None:
        action[:, -1] = u
    return reward_fn(torch.cat([s, time_left], 1), action, torch.cat([s_next, time_left], 1))


def h_of(model, u) -> float:
    """The noise level the h-action coordinate ``u`` chooses (0 without the h-action), as training maps it."""
    from ilflow_hub.envs.noise_level import NoiseLevelAction

    return 0.0 if u is None else float(NoiseLevelAction.h_of(torch.tensor([u]), model.h_max)[0])


class Replay(gym.Env):
    """An env that steps through recorded states whatever the action (the demos keep no actions)."""

    def __init__(self, states: np.ndarray):
        self.states = states
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, states.shape[1:], np.float32)
        self.action_space = gym.spaces.Box(-2.0, 2.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        self.t = 0
        return self.states[0], {}

    def step(self, action):
        self.t += 1
        return self.states[self.t], 0.0, False, self.t == len(self.states) - 1, {}


def cli(*args: str) -> dict:
    """``ilflow ARGS --json`` in-process; its JSON."""
    from typer.testing import CliRunner

    from ilflow_hub.cli.main import app

    result = CliRunner().invoke(app, [*args, "--json"])
    assert result.exit_code == 0, (result.output, result.exception)
    return json.loads(result.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_the_default_form_is_contrast_and_differs_from_the_paper(model, episode):
    """What the rest proves is not vacuous: the two forms pay differently on these transitions."""
    from ilflow_hub.reward.shaping import LearnedReward

    default, paper = (training_labels(model, form, u, episode) for form, u in CASES.values())
    assert LearnedReward.of(model).form == "contrast" == model.config["default_form"]
    assert (default - paper).abs().max() > 0.05


@pytest.mark.parametrize("case", CASES)
def test_every_consumer_pays_policy_trainings_reward_per_transition(trained, model, episode, case):
    from ilflow_hub.envs.rollout import Episode
    from ilflow_hub.imitation.evaluate import learned_log_probs
    from ilflow_hub.lerobot_plugin import IlflowFlowConfig, IlflowFlowRewardModel
    from ilflow_hub.reward import FlowReward
    from ilflow_hub.reward.shaping import LearnedReward

    form, u = CASES[case]
    h = h_of(model, u)
    expected = training_labels(model, form, u, episode)
    s, s_next = torch.from_numpy(episode[:-1]), torch.from_numpy(episode[1:])

    learned = LearnedReward.of(model, form)
    torch.testing.assert_close(learned(s, s_next, h), expected)

    evaluation = learned_log_probs(model, Episode(episode, h=np.full(TRANSITIONS, h)), learned.shaping)
    torch.testing.assert_close(torch.from_numpy(learned.shaping(evaluation)).float(), expected)

    env = FlowReward(Replay(episode), model, form=form, h=h)
    env.reset(seed=0)
    stepped = [env.step(env.action_space.sample())[1] for _ in range(TRANSITIONS)]
    torch.testing.assert_close(torch.tensor(stepped), expected)

    config = None if form is None else IlflowFlowConfig(form=form, h=h)
    lerobot = IlflowFlowRewardModel.from_pretrained(trained[0], config=config)
    assert lerobot.form == learned.form
    torch.testing.assert_close(lerobot.compute_reward({"observation.state": torch.stack([s, s_next], 1)}), expected)


@pytest.mark.parametrize("case", CASES)
def test_reward_score_json_sums_policy_trainings_reward(trained, model, case):
    from ilflow_hub.demos import load_demos

    form, u = CASES[case]
    h = h_of(model, u)
    args = ["reward", "score", "--reward", str(trained[0]), "--dataset", str(trained[1])]
    scored = cli(*args, *(["--form", form, "--h", repr(h)] if form else []))
    assert scored["form"] == (form or "contrast") and scored["h"] == h
    episodes = load_demos(trained[1]).episodes
    assert len(scored["episodes"]) == len(episodes)
    for row, ep in zip(scored["episodes"], episodes, strict=True):
        assert row["learned_return"] == pytest.approx(float(training_labels(model, form, u, ep.states).sum()),
                                                      rel=1e-5)


@pytest.fixture(scope="module")
def sets():
    from ilflow_hub.reward.calibrate import collect_sets

    return collect_sets(ENV)


def _mean_returns(model, form, sets) -> dict:
    """Per set, the mean over episodes of policy training's reward summed (scored at h = 0)."""
    u = None if form is None else -1.0  # the h-action coordinate of h = 0
    return {name: float(np.mean([training_labels(model, form, u, ep.states).double().sum() for ep in eps]))
            for name, eps in sets.items()}


@pytest.mark.slow
@pytest.mark.parametrize("case", CASES)
def test_reward_calibrate_json_and_figure_name_the_form_and_sum_its_reward(trained, model, sets, case, tmp_path):
    form, _ = CASES[case]
    figure = tmp_path / "calibration.png"
    numbers = cli("reward", "calibrate", "--reward", str(trained[0]), "--figure", str(figure),
                  *(["--form", form] if form else []))
    assert numbers["form"] == (form or "contrast") and figure.stat().st_size > 0
    expected = _mean_returns(model, form, sets)
    for name, got in numbers["sets"].items():
        assert got["env_return_mean"] == pytest.approx(np.mean([ep.env_return for ep in sets[name]]))  # the same sets
        assert got["learned_return_mean"] == pytest.approx(expected[name], rel=1e-5)


@pytest.mark.slow
def test_reward_trains_calibration_and_card_are_the_default_forms(model, sets, tmp_path):
    """`reward train`'s calibration (calibrate_forms): the default form's numbers and figure first, the paper's
    beside them, labelled; the card's calibration and its model-index metric are the default form's."""
    import copy

    from huggingface_hub import ModelCard

    from ilflow_hub.reward.calibrate import calibrate_forms
    from ilflow_hub.reward.card import card_text

    figure = calibrate_forms(model, sets, tmp_path)
    assert figure["default_form"] == "contrast"
    keys = ("contrast", "conditional", "with_state_term")  # the paper's under the keys older artifacts use
    assert [(figure[k]["label"], figure[k]["figure"]) for k in keys] == [
        ("contrast", "calibration.png"), ("paper", "calibration_paper.png"), ("paper, w=1", "calibration_state_w1.png")]
    assert all((tmp_path / figure[k]["figure"]).stat().st_size > 0 for k in keys)
    for key, form in (("contrast", None), ("conditional", "paper")):
        expected = _mean_returns(model, form, sets)
        for name, got in figure[key]["sets"].items():
            assert got["learned_return_mean"] == pytest.approx(expected[name], rel=1e-5)

    trained = copy.copy(model)
    trained.config = copy.deepcopy(model.config)
    trained.config["calibration"]["figure"] = {**figure, "expert": "builtin"}
    card = ModelCard(card_text(trained))
    [spearman] = [r for r in card.data.eval_results if r.metric_type == "spearmanr"]
    assert spearman.metric_name.endswith("form contrast")
    assert spearman.metric_value == pytest.approx(figure["contrast"]["noisy_spearman"]["learned_return"], abs=1e-4)
    calibration = card.text.split("## Calibration", 1)[1].split("## Trap audit", 1)[0]
    assert "form `contrast`" in calibration.split("\n\n", 2)[1]  # the first paragraph: the default form's shaping
    headings = [line for line in calibration.splitlines() if line.startswith("### ")]
    assert headings[0].startswith("### Form `contrast` (the default)") and "### Form `paper`" in headings[1]
    assert "](calibration.png)" in calibration.split("### Form `paper`", 1)[0]


def test_an_old_cards_calibration_is_labelled_the_paper_form(model):
    """Rewards calibrated before the default form was (``conditional`` / ``with_state_term`` only) say whose numbers
    they are."""
    import copy

    from ilflow_hub.reward.card import card_text

    old = copy.copy(model)
    old.config = copy.deepcopy(model.config)
    numbers = {"sets": {"expert": {"episodes": 1, "env_return_mean": -1.0, "learned_return_mean": 2.0,
                                   "logp_per_step_mean": 0.5}}, "noisy_spearman": {"learned_return": 0.25}}
    old.config["calibration"]["figure"] = {"conditional": numbers, "with_state_term": numbers, "expert": "builtin"}
    text = card_text(old)
    assert "noisy-expert set, form paper" in text and "### Form `paper`: ℓ = log p(s'|s,h)" in text
    assert "(the default)" not in text


def _main(args, monkeypatch, capsys) -> tuple[int, str]:
    """``ilflow ARGS`` through the real entry point (its error mapping), in-process."""
    from ilflow_hub.cli.main import main

    monkeypatch.setattr(sys, "argv", ["ilflow", *args])
    with pytest.raises(SystemExit) as done:
        main()
    return done.value.code, capsys.readouterr().err


KNOB = "--state-weight: {w} is w of the form paper (log p(s'|s,h) + w·log p(s'|h)) and {given}; give --form paper"


@pytest.mark.parametrize("args, culprit, code", [
    (("score", "--state-weight", "1"), KNOB.format(w=1, given="without --form the reward's default form is used"), 2),
    (("score", "--h", "0.5"), "--h 0.5: the form contrast is scored at h = 0", 1),
    (("score", "--form", "bogus"), "'bogus': unknown; choose one of contrast, paper", 2),
    (("score", "--form", "strict"), "'strict': a research form, no longer part of ilflow-hub", 2),
    (("calibrate", "--state-weight", "1", "--figure", "{tmp}/fig.png"),
     KNOB.format(w=1, given="without --form the reward's default form is used"), 2),
    (("calibrate", "--form", "contrast", "--state-weight", "0", "--figure", "{tmp}/fig.png"),
     KNOB.format(w=0, given="here --form is contrast"), 2),
])
def test_a_knob_of_another_form_is_one_line_not_a_silent_switch(trained, args, culprit, code, monkeypatch, capsys,
                                                                 tmp_path):
    """The state weight is the paper's knob: without --form paper it is a usage error naming both options."""
    command, *rest = args
    data = ["--dataset", str(trained[1])] if command == "score" else []
    rest = [a.replace("{tmp}", str(tmp_path)) for a in rest]
    got, err = _main(["reward", command, "--reward", str(trained[0]), *data, *rest], monkeypatch, capsys)
    lines = [line for line in err.splitlines() if line.strip()]
    assert got == code and len(lines) == 1 and lines[0].startswith("error: ") and culprit in lines[0], err
    assert not (tmp_path / "fig.png").exists()


def test_the_paper_forms_knobs_are_taken_with_the_paper_form(trained):
    scored = cli("reward", "score", "--reward", str(trained[0]), "--dataset", str(trained[1]), "--form", "paper",
                 "--state-weight", "1")
    assert (scored["form"], scored["state_weight"]) == ("paper", 1.0)
    assert scored["formula"] == "log p(s'|s,h) + log p(s'|h)"


def test_library_consumers_refuse_a_knob_of_another_form(trained, model, episode):
    from ilflow_hub.lerobot_plugin import IlflowFlowConfig, IlflowFlowRewardModel
    from ilflow_hub.reward import FlowReward

    with pytest.raises(IlflowError, match="state_weight 1: the state weight is a knob of the form paper"):
        FlowReward(Replay(episode), model, state_weight=1.0)
    with pytest.raises(IlflowError, match="h 0.3: the form contrast is scored at h = 0"):
        FlowReward(Replay(episode), model, h=0.3)
    with pytest.raises(IlflowError, match="ilflow_flow: state_weight 1: .* no form is chosen"):
        IlflowFlowRewardModel.from_pretrained(trained[0], config=IlflowFlowConfig(state_weight=1.0))
    with pytest.raises(IlflowError, match="ilflow_flow: state_weight 1: .* the form here is contrast"):
        IlflowFlowRewardModel.from_pretrained(trained[0], config=IlflowFlowConfig(form="contrast", state_weight=1.0))
    with pytest.raises(IlflowError, match="ilflow_flow: h 0.3: the form contrast"):
        IlflowFlowRewardModel.from_pretrained(trained[0], config=IlflowFlowConfig(h=0.3))
    with pytest.raises(IlflowError, match="'bogus': unknown"):
        IlflowFlowRewardModel.from_pretrained(trained[0], config=IlflowFlowConfig(form="bogus"))
    paper = IlflowFlowRewardModel.from_pretrained(trained[0], config=IlflowFlowConfig(form="paper", h=0.3,
                                                                                      state_weight=1.0))
    assert paper.form == "paper" and paper.learned.shaping.state_weight == 1.0
