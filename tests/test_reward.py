"""The reward artifact: save/load round trip and one-line errors for every bad input."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

from ilflow_hub.errors import IlflowError
from ilflow_hub.flow import FlowConfig, NoiseConditionedFlow, dataset_statistics
from ilflow_hub.reward.model import CONFIG_FILE, FORMAT_VERSION, MODEL_FILE, FlowRewardModel

torch.set_num_threads(1)
DIM = 3


def _reward(state_flow: bool = True) -> FlowRewardModel:
    rng = np.random.default_rng(0)
    s = rng.normal(size=(100, DIM))
    s_next = 0.9 * s + 0.1 * rng.normal(size=(100, DIM))
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        stats = dataset_statistics(s, s_next, increment=True)
        flow = NoiseConditionedFlow(FlowConfig(state_flow=state_flow), DIM, stats)
        with torch.no_grad():
            for p in [*flow.flows.out_weights, *flow.flows.out_biases]:
                p.normal_(0, 0.05)
    return FlowRewardModel(flow, env_id="Pendulum-v1", state_names=["cos", "sin", "omega"],
                           dataset={"id": "user/pendulum-demos", "revision": "abc123"}, training={"epochs_run": 1})


def _states(n: int = 5):
    gen = torch.Generator().manual_seed(1)
    return torch.randn(n, DIM, generator=gen), torch.randn(n, DIM, generator=gen)


@pytest.fixture
def saved(tmp_path):
    path = tmp_path / "reward"
    _reward().save_pretrained(path)
    return path


def _load_error(path) -> str:
    with pytest.raises(IlflowError) as info:
        FlowRewardModel.from_pretrained(path)
    message = str(info.value)
    assert "\n" not in message
    return message


@pytest.mark.parametrize("weight", [0.0, 2.0])
def test_save_load_round_trip_gives_identical_rewards(saved, weight):
    original = _reward()
    loaded = FlowRewardModel.from_pretrained(saved)
    s, s_next = _states()
    assert not loaded.flow.training
    torch.testing.assert_close(loaded.reward(s, s_next, 0.7, state_weight=weight),
                               original.reward(s, s_next, 0.7, state_weight=weight), rtol=0, atol=0)
    torch.testing.assert_close(loaded.state_log_prob(s_next, 1.0), original.state_log_prob(s_next, 1.0), rtol=0, atol=0)
    config = json.loads((saved / CONFIG_FILE).read_text())
    assert config["state_dim"] == DIM and config["env_id"] == "Pendulum-v1"
    assert config["dataset"] == {"id": "user/pendulum-demos", "revision": "abc123"}
    assert config["has_state_flow"] and config["flow"]["h_max"] == 4.5


def test_reward_is_the_sum_of_both_log_densities(saved):
    model = FlowRewardModel.from_pretrained(saved)
    s, s_next = _states()
    expected = model.log_prob(s, s_next, 0.5) + 2.0 * model.state_log_prob(s_next, 0.5)
    torch.testing.assert_close(model.reward(s, s_next, 0.5, state_weight=2.0), expected)


def test_state_weight_without_state_flow_is_refused(tmp_path):
    _reward(state_flow=False).save_pretrained(tmp_path / "r")
    model = FlowRewardModel.from_pretrained(tmp_path / "r")
    s, s_next = _states()
    assert model.reward(s, s_next, 0.0).shape == (5,)
    with pytest.raises(IlflowError):
        model.reward(s, s_next, 0.0, state_weight=1.0)


def test_weights_not_matching_the_config(saved):
    config = json.loads((saved / CONFIG_FILE).read_text())
    config["flow"]["hidden"] = [16, 16]
    (saved / CONFIG_FILE).write_text(json.dumps(config))
    assert "do not match" in _load_error(saved)


@pytest.mark.parametrize("change", ["missing", "unexpected"])
def test_missing_or_unexpected_weights(saved, change):
    tensors = load_file(saved / MODEL_FILE)
    if change == "missing":
        key = sorted(tensors)[0]
        tensors.pop(key)
    else:
        key = "extra.weight"
        tensors[key] = torch.zeros(2)
    save_file(tensors, saved / MODEL_FILE)
    message = _load_error(saved)
    assert "do not match" in message and key in message


def test_config_from_a_newer_format(saved):
    config = json.loads((saved / CONFIG_FILE).read_text())
    config["format_version"] = FORMAT_VERSION + 1
    (saved / CONFIG_FILE).write_text(json.dumps(config))
    assert "upgrade" in _load_error(saved)


def test_nan_weights(saved):
    tensors = load_file(saved / MODEL_FILE)
    name = next(k for k in tensors if "out_weights" in k)
    tensors[name][0, 0, 0] = float("nan")
    save_file(tensors, saved / MODEL_FILE)
    assert "NaN" in _load_error(saved)


class _Tripwire:
    """Unpickling this creates a file: proof that a loader unpickled."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


@pytest.mark.parametrize("name", ["pytorch_model.bin", "model.pt", "weights.pth", "extra.pkl"])
def test_pickle_files_are_refused_and_never_unpickled(saved, tmp_path, name):
    marker = tmp_path / "unpickled"
    (saved / name).write_bytes(pickle.dumps(_Tripwire(marker)))
    assert name in _load_error(saved)
    assert not marker.exists()


def test_corrupt_or_missing_files(saved):
    (saved / MODEL_FILE).write_bytes(b"not safetensors")
    assert "corrupt" in _load_error(saved)
    (saved / CONFIG_FILE).unlink()
    assert "missing" in _load_error(saved)


def test_state_dim_or_env_mismatch(saved):
    model = FlowRewardModel.from_pretrained(saved)
    model.check_env("Pendulum-v1", DIM)
    for env_id, dim in (("Pendulum-v1", DIM + 1), ("Hopper-v5", DIM)):
        with pytest.raises(IlflowError) as info:
            model.check_env(env_id, dim)
        assert "\n" not in str(info.value)


def test_states_of_the_wrong_dimension(saved):
    model = FlowRewardModel.from_pretrained(saved)
    states = np.zeros((4, DIM + 1), np.float32)
    with pytest.raises(IlflowError) as info:
        model.reward(states, states, 0.0)
    assert f"{DIM}-dim" in str(info.value) and "\n" not in str(info.value)


@pytest.mark.slow
def test_the_wrapper_never_rewards_falling_on_hopper(tmp_path):
    """FlowReward on Hopper-v5 (the README's Stable-Baselines3 block runs as written in test_snippets):
    random actions fall over, and no step alive pays less than falling, where raw log-probabilities would."""
    import gymnasium as gym

    from ilflow_hub.demos.collect import collect
    from ilflow_hub.reward import FlowReward, FlowRewardModel
    from ilflow_hub.reward.fit import train_reward

    collect("Hopper-v5", 2, tmp_path / "demos", seed=0)
    train_reward(str(tmp_path / "demos"), tmp_path / "reward", epochs=3, calibrate_expert="none")
    config = json.loads((tmp_path / "reward" / "ilflow_reward.json").read_text())
    assert {"floor", "scale", "state_weight", "zero_level", "h_action"} <= set(config["shaping"]["paper"])
    env = FlowReward(gym.make("Hopper-v5"), FlowRewardModel.from_pretrained(tmp_path / "reward"))
    env.action_space.seed(0)
    rewards, raw, lengths = [], [], []
    for seed in range(5):
        env.reset(seed=seed)
        done, n = False, 0
        while not done:
            _, r, terminated, truncated, info = env.step(env.action_space.sample())
            rewards.append(r)
            raw.append(info["log_prob"])
            n += 1
            done = terminated or truncated
        lengths.append(n)
    assert min(lengths) < 1000, lengths  # random actions fall over
    assert min(rewards) >= 0.0, min(rewards)  # a step alive is never worth less than falling
    assert min(raw) < 0.0  # the raw log-probabilities would have paid for falling


def _with_reference_flow(path: Path) -> None:
    """Make the artifact at ``path`` what ``reward train --reference`` wrote until the research forms left:
    a reference flow's tensors under ``reference.`` and its config under ``reference``."""
    rng = np.random.default_rng(5)
    s = rng.normal(size=(100, DIM))
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(3)
        ref = NoiseConditionedFlow(FlowConfig(state_flow=False), DIM,
                                   dataset_statistics(s, s + rng.normal(size=s.shape), increment=True))
    tensors = load_file(str(path / MODEL_FILE))
    tensors.update({"reference." + k: v.contiguous() for k, v in ref.state_dict().items()})
    save_file(tensors, str(path / MODEL_FILE), metadata={"format": "ilflow-flow-reward"})
    config = json.loads((path / CONFIG_FILE).read_text())
    config["reference"] = {"flow": ref.config.to_dict(), "data": {"behaviour": "uniform-random actions"},
                           "training": {"seconds": float("nan")}}
    config["calibration"] = {"expert": {"conditional_h0": 1.0, "state_h0": 0.0, "ratio_h0": 2.5}}
    (path / CONFIG_FILE).write_text(json.dumps(config))


def test_an_older_reward_with_the_reference_flow_loads_without_it(saved, tmp_path):
    """The reference flow only the research forms read: its tensors are checked like any other, then left out,
    so the reward scores as it did and saves again as a reward of today's forms."""
    original = FlowRewardModel.from_pretrained(saved)
    _with_reference_flow(saved)
    assert any(k.startswith("reference.") for k in load_file(str(saved / MODEL_FILE)))
    loaded = FlowRewardModel.from_pretrained(saved)
    assert not hasattr(loaded, "reference") and "reference" not in loaded.config
    s, s_next = _states(16)
    torch.testing.assert_close(loaded.reward(s, s_next, 0.3, state_weight=1.0),
                               original.reward(s, s_next, 0.3, state_weight=1.0), rtol=0, atol=0)
    loaded.save_pretrained(tmp_path / "again")
    assert not any(k.startswith("reference.") for k in load_file(str(tmp_path / "again" / MODEL_FILE)))
    FlowRewardModel.from_pretrained(tmp_path / "again")
    # a reference tensor missing is still refused like any other
    tensors = load_file(str(saved / MODEL_FILE))
    key = next(k for k in tensors if k.startswith("reference."))
    save_file({k: v for k, v in tensors.items() if k != key}, str(saved / MODEL_FILE))
    assert "weights do not match" in _load_error(saved)


def test_the_product_forms_are_contrast_and_paper_and_a_research_form_is_refused_by_name():
    from ilflow_hub.reward.shaping import FORMS, RESEARCH_FORMS, RewardShaping

    assert list(FORMS) == ["contrast", "paper"]
    model = _reward()
    model.config["calibration"] = {"expert": {"conditional_h0": 1.0, "state_h0": 0.0},
                                   "random": {"conditional_hmax": -3.0, "state_hmax": -5.0}}
    for name in RESEARCH_FORMS:
        with pytest.raises(IlflowError) as info:
            RewardShaping.for_model(model, form=name)
        assert str(info.value) == (f"reward form {name!r}: a research form, no longer part of ilflow-hub (research/ "
                                   "keeps its numbers); choose one of contrast, paper")
    paper = RewardShaping.for_model(model, form="paper")
    assert (paper.floor, paper.scale, paper.cap, paper.h_action) == (-3.0, 4.0, None, True)
    weighted = RewardShaping.for_model(model, 1.0, form="paper")
    assert (weighted.form, weighted.floor, weighted.scale) == ("paper", -8.0, 9.0)  # the paper's knob keeps its name


def test_a_recorded_shaping_of_a_research_form_is_refused_and_an_older_product_one_reads():
    from ilflow_hub.reward.shaping import RewardShaping

    # a contrast run's shaping as runs recorded it while the research forms existed
    old = {"floor": -38.2, "scale": 123.5, "state_weight": 1.0, "conditional_weight": 0.0, "reference_weight": 0.0,
           "cap": 85.3, "zero_level": "random-contrast", "h_action": False, "fixed_horizon": False,
           "form": "contrast", "state_hinge": None, "contrast_weight": 1.0}
    shaping = RewardShaping.from_dict(old)
    assert shaping.form == "contrast" and RewardShaping.from_dict(shaping.to_dict()) == shaping
    assert "reference_weight" not in shaping.to_dict()
    with pytest.raises(IlflowError, match="reward form 'guarded': a research form.*choose one of contrast, paper"):
        RewardShaping.from_dict({**old, "form": "guarded", "zero_level": "reference", "reference_weight": 1.0})
    with pytest.raises(IlflowError, match="fixed_horizon belong to the research forms"):
        RewardShaping.from_dict({**old, "form": "custom", "fixed_horizon": True})
    with pytest.raises(IlflowError, match="zero level 'zero-action' is not one of"):
        RewardShaping.from_dict({**old, "form": "custom", "zero_level": "zero-action"})
    # the veto is added after the cap: a shaping with one and no cap is refused when it is read, not at its first reward
    with pytest.raises(IlflowError, match="a support veto \\(support_level\\) needs a cap"):
        RewardShaping.from_dict({**old, "cap": None, "support_level": -13.0, "support_slope": 7.0})


def test_trained_reward_carries_the_trap_audit_in_config_and_card(tmp_path):
    """`reward train` audits the reward; the card's model-index is what huggingface_hub reads as results."""
    from huggingface_hub import ModelCard

    from ilflow_hub.demos.collect import collect
    from ilflow_hub.reward.audit import DO_LITTLE
    from ilflow_hub.reward.fit import train_reward

    collect("Pendulum-v1", 3, tmp_path / "demos", seed=0)
    summary = train_reward(str(tmp_path / "demos"), tmp_path / "reward", epochs=2, calibrate_expert="none")
    config = json.loads((tmp_path / "reward" / "ilflow_reward.json").read_text())
    audit = config["audit"]
    assert {"expert (held out)", "random", "zero action", "small random (0.1)"} <= set(audit["behaviours"])
    # the product forms (the paper's also with its state term), and the flows they read: no reference flow
    assert list(audit["forms"]) == ["paper", "paper, w=1", "contrast"]
    assert "reference" not in config and "contrast" in config and "zero_action" not in config["calibration"]
    assert audit["expert_source"] == "demo episodes (none held out: the last, trained on)"  # 3 demos: none held out
    assert summary["trap_margin_basis"] == "1 demo episode (none held out: the last, trained on)"
    assert list(summary["stage_seconds"]) == ["load demos", "main flow", "contrast data", "contrast flow",
                                              "shaping numbers", "trap audit", "write"]  # no expert: no figure
    for name, form in audit["forms"].items():
        learned = form["learned_return"]
        worst = max(learned[k] for k in DO_LITTLE if k in learned)
        expected = (learned["expert (held out)"] - worst) / (learned["expert (held out)"] - learned["random"])
        assert form["trap_margin"] == pytest.approx(expected) and summary["trap_margin"][name] == form["trap_margin"]
        assert len(form["per_step_median_by_h"]["random"]) == len(audit["h_grid"])
    card = ModelCard.load(tmp_path / "reward" / "README.md")
    results = {r.metric_name: r.metric_value for r in card.data.eval_results}
    assert results["Trap margin, form paper"] == pytest.approx(audit["forms"]["paper"]["trap_margin"], abs=1e-4)
    assert "## Trap audit" in card.text
    # the suggested budget is the one this project measured (the quickstart's on Pendulum), not a guess
    assert "--env Pendulum-v1 --steps 10000 " in card.text
    _check_training_log(tmp_path / "reward", summary)
    _check_contrast_form(tmp_path / "reward", config)


def _check_training_log(reward_dir, summary):
    """`reward train` logs every epoch of each fit and each stage's time in the artifact's metrics.jsonl, draws
    the curves, and both go with the artifact: the loader takes the folder, a push carries them."""
    from ilflow_hub.hub.upload import known_files
    from ilflow_hub.runlog import read_metrics

    events = read_metrics(reward_dir / "metrics.jsonl")
    assert summary["metrics"] == str(reward_dir / "metrics.jsonl")
    assert {e["kind"] for e in events} == {"epoch", "stage"}
    main = [e for e in events if e["kind"] == "epoch" and e["stage"] == "main flow"]
    assert [e["epoch"] for e in main] == [1, 2] and all(e["total"] == 2 for e in main)
    assert main[-1]["train_ll"] == pytest.approx(summary["train_ll"])
    assert all(isinstance(e[k], float) for e in main for k in ("train_ll", "state_train_ll"))
    assert all(e["val_ll"] is None for e in main)  # 3 demos: none held out
    contrast = [e for e in events if e["kind"] == "epoch" and e["stage"] == "contrast flow"]
    config = json.loads((reward_dir / "ilflow_reward.json").read_text())
    assert len(contrast) == config["contrast"]["training"]["epochs_run"] and "state_train_ll" not in contrast[0]
    stages = {e["stage"]: e["seconds"] for e in events if e["kind"] == "stage"}
    assert stages == summary["stage_seconds"] and all(v >= 0 for v in stages.values())
    assert (reward_dir / "curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    uploaded, skipped = known_files(sorted(p.name for p in reward_dir.iterdir()))
    assert {"metrics.jsonl", "curves.png"} <= set(uploaded) and not skipped
    FlowRewardModel.from_pretrained(reward_dir)  # the extra files do not stand in the loader's way


def _check_contrast_form(reward_dir, config):
    """`reward train` fits the flow of degenerate behaviour; the `contrast` form is its log ratio, calibrated and
    vetoed off the expert's states."""
    from ilflow_hub.demos import load_demos
    from ilflow_hub.reward.shaping import SUPPORT_NATS, LearnedReward, RewardShaping

    assert "contrast" in config["audit"]["forms"] and "contrast" in config["shaping"]
    assert set(config["contrast"]["data"]["behaviour"]) == {"uniform random", "zero actions", "0.1 x uniform random"}
    model = FlowRewardModel.from_pretrained(reward_dir)
    assert model.has_contrast
    # only its state density is read, so only the state flow is fitted and shipped (format 3)
    assert config["format_version"] == 3 and config["contrast"]["flow"]["transition_flow"] is False
    assert model.contrast.flows.flows == 1 and not model.contrast.has_transition_flow
    shaping = RewardShaping.for_model(model, form="contrast")
    cal = config["calibration"]
    assert shaping.floor == cal["random"]["contrast_h0"] and shaping.cap == cal["expert"]["contrast_h0"]
    assert shaping.scale == pytest.approx(shaping.cap - shaping.floor) and not shaping.h_action
    assert RewardShaping.from_dict(config["shaping"]["contrast"]) == shaping
    # the veto's level: the 1% quantile of log p(s') over the expert transitions the medians are of (3 demos:
    # all of them); its slope: a whole step (cap − floor) per SUPPORT_NATS nats below it
    _, demo_next = load_demos(str(reward_dir.parent / "demos")).transitions([0, 1, 2])
    demo_next = torch.from_numpy(demo_next)
    demo_log_p = model.state_log_prob(demo_next, torch.zeros(len(demo_next)))
    level = cal["expert"]["state_q01_h0"]
    assert level == pytest.approx(float(np.quantile(demo_log_p.double().numpy(), 0.01)), abs=1e-4)
    assert shaping.support_level == level and shaping.support_slope == pytest.approx(shaping.scale / SUPPORT_NATS)
    assert f"max({level:.1f} − log p(s'|h), 0)" in LearnedReward(model, shaping, "contrast").formula()
    s, s_next = _states(64)
    s_next = torch.cat([s_next, demo_next[:64]])  # some off the demos, some on them
    s, h = torch.cat([s, s]), torch.zeros(len(s_next))
    log_p, log_p_d = model.state_log_prob(s_next, h), model.contrast_log_prob(s_next, h)
    ratio = log_p - log_p_d
    ell = shaping.log_prob(model, s, s_next, h)
    above = log_p >= level
    assert above.sum() >= 32 and (~above).sum() >= 10
    # where the expert's density supports the state, the capped ratio; below, the veto on top of it
    assert torch.allclose(ell[above], ratio[above].clamp(max=shaping.cap), atol=1e-4)
    assert torch.allclose(ell[~above], ratio[~above].clamp(max=shaping.cap)
                          - shaping.support_slope * (level - log_p[~above]), atol=1e-3)
    # a state the ratio pays in full earns nothing SUPPORT_NATS nats below the level: the veto comes after the cap
    vetoed = shaping(torch.tensor([shaping.cap]) - shaping.support_slope * SUPPORT_NATS)
    assert float(vetoed) == 0.0
    expected = (ell.clamp(shaping.floor, shaping.cap) - shaping.floor) / shaping.scale
    assert torch.allclose(shaping.reward(model, s, s_next, h), expected)
    audit_path = shaping.combine(np.zeros(len(s)), log_p.numpy(), log_p_d.numpy())  # what the audit scores
    assert torch.allclose(shaping.reward(model, s, s_next, h), shaping(torch.from_numpy(audit_path).float()),
                          atol=1e-5)
    with pytest.raises(IlflowError, match="state_weight 2: the state weight is a knob of the form paper .* and the "
                                          "form here is contrast"):
        RewardShaping.for_model(model, 2.0, form="contrast")
    # the default form: contrast where the reward has it; a state weight never chooses the form
    assert config["default_form"] == "contrast" and RewardShaping.for_model(model).form == "contrast"
    with pytest.raises(IlflowError, match="state_weight 1: .* no form is chosen"):
        RewardShaping.for_model(model, 1.0)
    paper_w1 = RewardShaping.for_model(model, 1.0, form="paper")
    assert paper_w1.h_action and (paper_w1.conditional_weight, paper_w1.state_weight) == (1.0, 1.0)
    assert paper_w1.form == "paper"
    from ilflow_hub.reward.shaping import default_form

    assert default_form(_reward()) == "paper"  # no contrast flow
    plain = _reward()
    with pytest.raises(IlflowError, match="degenerate behaviour"):
        RewardShaping.for_model(plain, form="contrast")
    # a reward fitted before the veto pays what it paid: the ratio alone, and its card says so
    old = json.loads((reward_dir / "ilflow_reward.json").read_text())
    del old["calibration"]["expert"]["state_q01_h0"]
    (reward_dir / "ilflow_reward.json").write_text(json.dumps(old))
    before = FlowRewardModel.from_pretrained(reward_dir)
    unvetoed = RewardShaping.for_model(before, form="contrast")
    assert unvetoed.support_level is None and unvetoed.support_slope is None and unvetoed.floor == shaping.floor
    # ... capped, as ℓ is with the veto: raw consumers read one convention whatever the reward's age
    assert torch.allclose(unvetoed.log_prob(before, s, s_next, h), ratio.clamp(max=unvetoed.cap))
    from ilflow_hub.reward.card import card_text

    assert "fitted before the support veto" in card_text(before) and f"below {level:.1f}" in card_text(model)
    # a contrast tensor missing is refused like any other
    tensors = load_file(str(reward_dir / MODEL_FILE))
    save_file({k: v for k, v in tensors.items() if not k.startswith("contrast.")}, str(reward_dir / MODEL_FILE))
    assert "weights do not match" in _load_error(reward_dir)


def test_side_flows_get_the_expert_flows_optimizer_steps_not_its_epochs():
    from ilflow_hub.reward.fit import MIN_SIDE_EPOCHS, side_epochs

    # HalfCheetah: 90k degenerate states against 9k demo transitions train 10x fewer epochs
    assert side_epochs(1000, 9_000, 90_000) == 100
    assert side_epochs(1000, 9_000, 4_500) == 1000  # never more epochs than the expert flow
    assert side_epochs(1000, 1_000, 10**7) == MIN_SIDE_EPOCHS
    assert side_epochs(2, 900, 90_000) == 2
    assert side_epochs(1000, 9_000, 4_525, share=0.25) == 498  # the contrast flow on Hopper-v5's 10 demos


def test_a_format_2_reward_loads_with_its_contrast_form():
    """A reward the release before format 3 wrote (tests/data: a reference flow, a contrast transition
    flow nothing reads, the audit of forms no longer offered) loads and trains with `contrast`."""
    from ilflow_hub.reward.shaping import RewardShaping, default_form, shapings

    path = Path(__file__).parent / "data" / "reward-format2-hopper"
    assert any(k.startswith("reference.") for k in load_file(str(path / MODEL_FILE)))  # fitted with --reference
    model = FlowRewardModel.from_pretrained(path)
    assert model.config["format_version"] == 2 and model.config["env_id"] == "Hopper-v5"
    assert model.has_contrast and default_form(model) == "contrast"
    assert model.config["audit"]["forms"]["contrast"]["trap_margin"] > 0.9
    # the reference flow is left out, and the product forms' shapings are the ones recorded at training
    assert not hasattr(model, "reference") and "reference" not in model.config
    recorded = json.loads((path / CONFIG_FILE).read_text())["shaping"]
    assert set(recorded) > set(shapings(model)) == {"contrast", "paper"}
    for name, shaping in shapings(model).items():
        assert shaping == RewardShaping.from_dict(recorded[name])


@pytest.mark.slow
def test_a_push_carries_the_training_log_and_a_pull_brings_it_back(hub_server, hub_env, tmp_path):
    """`reward train`'s metrics.jsonl and curves.png are part of the artifact: pushed, pulled, and the pulled
    folder loads (the loader reads only the safetensors and the JSON configs)."""
    import shutil
    import subprocess
    import sys

    reward = tmp_path / "reward"
    shutil.copytree(Path(__file__).parent / "data" / "reward-format2-hopper", reward)
    log = '{"kind": "epoch", "stage": "main flow", "epoch": 1, "total": 1, "train_ll": -1.5, "val_ll": null}\n'
    (reward / "metrics.jsonl").write_text(log)

    def ilflow(*args):
        proc = subprocess.run([sys.executable, "-m", "ilflow_hub.cli.main", *args], cwd=tmp_path, env=hub_env,
                              capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr[-2000:]
        return proc

    pushed = ilflow("reward", "push", "alice/flow-log", "reward", "--json")
    assert "not pushed" not in pushed.stderr
    ilflow("reward", "pull", "alice/flow-log", "--local-dir", "pulled", "--json")
    assert (tmp_path / "pulled" / "metrics.jsonl").read_text() == log
    FlowRewardModel.from_pretrained(tmp_path / "pulled")


def test_reward_train_says_when_the_contrast_form_falls_back_to_the_papers(tmp_path, monkeypatch):
    """A reward whose contrast calibration fails (a short fit can rank the expert below random) defaults
    to the paper's form, which policy train trains with another discount and the h-action: said, not silent."""
    from inprocess import run_ilflow

    from ilflow_hub.demos.collect import collect
    from ilflow_hub.reward import shaping

    collect("Pendulum-v1", 3, tmp_path / "demos", seed=0)
    real = shaping.shapings
    monkeypatch.setattr(shaping, "shapings", lambda model: {k: v for k, v in real(model).items() if k != "contrast"})
    proc = run_ilflow(["reward", "train", "--dataset", tmp_path / "demos", "--out", tmp_path / "reward",
                       "--epochs", "2", "--calibrate-expert", "none", "--json"])
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert json.loads(proc.stdout)["default_form"] == "paper"
    assert "the contrast form's calibration failed" in proc.stderr and "default form is paper" in proc.stderr
    assert json.loads((tmp_path / "reward" / "ilflow_reward.json").read_text())["default_form"] == "paper"


def test_a_nan_log_prob_pays_what_being_dead_pays():
    import numpy as np

    from ilflow_hub.reward.shaping import RewardShaping

    shaping = RewardShaping(floor=-10.0, scale=5.0, cap=20.0)
    got = shaping(torch.tensor([float("nan"), float("-inf"), 30.0, 0.0]))
    assert got.tolist() == [0.0, 0.0, 6.0, 2.0]  # NaN and -inf at the floor, +30 at the cap
    assert shaping(np.array([np.nan, 5.0])).tolist() == [0.0, 3.0] and shaping(float("nan")) == 0.0
