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


def _readme_snippet() -> str:
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    section = readme.split("### Using a pulled reward from any RL library", 1)[1]
    return section.split("```python\n", 1)[1].split("```", 1)[0]


def test_readme_rl_library_snippet_runs_and_never_rewards_falling(tmp_path, hub_server, hub_env):
    """The README's snippet, as written (a short SB3 run), against a Hopper reward on the local Hub."""
    import subprocess
    import sys

    from ilflow_hub.demos.collect import collect
    from ilflow_hub.reward.fit import train_reward

    collect("Hopper-v5", 2, tmp_path / "demos", seed=0)
    train_reward(str(tmp_path / "demos"), tmp_path / "reward", epochs=3, calibrate_expert="none")
    config = json.loads((tmp_path / "reward" / "ilflow_reward.json").read_text())
    assert {"floor", "scale", "state_weight", "zero_level", "h_action"} <= set(config["shaping"]["paper"])
    snippet = _readme_snippet()
    assert 'pull_model("user/hopper-flow")' in snippet and ".learn(300_000)" in snippet
    check = '''
import numpy as np
rewards, raw, lengths = [], [], []
for seed in range(5):
    obs, _ = env.reset(seed=seed)
    done, n = False, 0
    while not done:
        obs, r, terminated, truncated, info = env.step(env.action_space.sample())
        rewards.append(r); raw.append(info["log_prob"]); n += 1
        done = terminated or truncated
    lengths.append(n)
assert min(lengths) < 1000, lengths  # random actions fall over
assert min(rewards) >= 0.0, min(rewards)  # a step alive is never worth less than falling
assert min(raw) < 0.0  # the raw log-probabilities would have paid for falling
print("ok", min(rewards), np.mean(raw))
'''
    code = snippet.replace(".learn(300_000)", ".learn(300)") + check
    push = subprocess.run([sys.executable, "-m", "ilflow_hub.cli.main", "reward", "push", str(tmp_path / "reward"),
                           "user/hopper-flow"], capture_output=True, text=True, env=hub_env, timeout=300)
    assert push.returncode == 0, push.stderr
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=hub_env, cwd=tmp_path,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.startswith("ok")


def _reward_with_reference() -> FlowRewardModel:
    model = _reward()
    rng = np.random.default_rng(5)
    s = rng.normal(size=(100, DIM))
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(3)
        ref = NoiseConditionedFlow(FlowConfig(state_flow=False), DIM,
                                   dataset_statistics(s, s + rng.normal(size=s.shape), increment=True))
        with torch.no_grad():
            for p in [*ref.flows.out_weights, *ref.flows.out_biases]:
                p.normal_(0, 0.05)
    return FlowRewardModel(model.flow, env_id="Pendulum-v1", state_names=["cos", "sin", "omega"], reference=ref,
                           reference_info={"data": {"behaviour": "uniform-random actions"}})


def test_reference_flow_round_trips_and_the_ratio_is_expert_minus_reference(tmp_path):
    model = _reward_with_reference()
    model.save_pretrained(tmp_path / "r")
    loaded = FlowRewardModel.from_pretrained(tmp_path / "r")
    assert loaded.has_reference and loaded.config["reference"]["data"]["behaviour"] == "uniform-random actions"
    s, s_next = _states(16)
    h = torch.zeros(16)
    ratio = loaded.reward(s, s_next, h, reference_weight=1.0)
    assert torch.equal(ratio, model.reward(s, s_next, h, reference_weight=1.0))
    assert torch.allclose(ratio, loaded.log_prob(s, s_next, h) - loaded.reference_log_prob(s, s_next, h))
    # a reference tensor missing or of the wrong shape is refused like any other
    tensors = load_file(str(tmp_path / "r" / MODEL_FILE))
    key = next(k for k in tensors if k.startswith("reference."))
    save_file({k: v for k, v in tensors.items() if k != key}, str(tmp_path / "r" / MODEL_FILE))
    assert "weights do not match" in _load_error(tmp_path / "r")


def test_ratio_form_needs_a_reference_and_its_calibration():
    from ilflow_hub.reward.shaping import RewardShaping, usable_forms

    plain = _reward()
    assert "ratio" not in usable_forms(plain)
    with pytest.raises(IlflowError, match="needs a reference flow"):
        RewardShaping.for_model(plain, form="ratio")
    model = _reward_with_reference()
    with pytest.raises(IlflowError, match="density-ratio calibration"):
        RewardShaping.for_model(model, form="ratio")
    model.config["calibration"] = {"expert": {"conditional_h0": 1.0, "state_h0": 0.0, "ratio_h0": 2.5}}
    shaping = RewardShaping.for_model(model, form="ratio")
    assert (shaping.floor, shaping.scale, shaping.cap) == (0.0, 2.5, 2.5) and not shaping.h_action
    assert shaping(np.array([-3.0, 1.25, 9.0])).tolist() == [0.0, 0.5, 1.0]  # clipped to [0, expert median]


def test_guarded_form_is_the_ratio_inside_the_expert_states_and_falls_below_them(tmp_path):
    from ilflow_hub.reward.shaping import RewardShaping

    model = _reward_with_reference()
    model.config["calibration"] = {"expert": {"conditional_h0": 1.0, "state_h0": 3.0, "ratio_h0": 0.25}}
    guarded = RewardShaping.for_model(model, form="guarded")
    ratio = RewardShaping.for_model(model, form="ratio")
    assert guarded.state_hinge == 3.0 - 10.0 and guarded.cap == ratio.cap == 0.25
    assert RewardShaping.from_dict(guarded.to_dict()) == guarded
    s, s_next = _states(64)
    h = torch.zeros(64)
    state = model.state_log_prob(s_next, h)
    lp_ratio, lp_guarded = ratio.log_prob(model, s, s_next, h), guarded.log_prob(model, s, s_next, h)
    inside = state >= guarded.state_hinge
    assert inside.any() and (~inside).any() and (lp_ratio > ratio.cap).any()  # every branch is exercised
    assert torch.allclose(lp_guarded[inside], lp_ratio[inside])  # no penalty above the hinge
    assert torch.allclose(lp_guarded[~inside], lp_ratio[~inside] + state[~inside] - guarded.state_hinge)
    # the audit's combination of the three log-probs is the same number
    cond, ref = model.log_prob(s, s_next, h), model.reference_log_prob(s, s_next, h)
    assert torch.allclose(guarded.combine(cond, state, ref), lp_guarded, atol=1e-5)
    # the training reward is capped and floored like every other use of the shaping
    r = guarded.reward(model, s, s_next, h)
    assert float(r.min()) >= 0.0 and float(r.max()) <= 1.0
    # ... and policy training labels its replay buffer with exactly that reward (cap included)
    from ilflow_hub.imitation.run import RunFiles, RunSetup

    for shaping in (ratio, guarded):
        setup = RunSetup(RunFiles(tmp_path), {"env_id": "Pendulum-v1", "h_max": None}, model, shaping)
        env = setup.make_env()
        reward_fn = setup.training_reward(env)
        env.close()
        t = torch.zeros(64, 1)  # the time-to-horizon feature the agent sees
        labels = reward_fn(torch.cat([s, t], 1), torch.zeros(64, 1), torch.cat([s_next, t], 1))
        assert torch.allclose(labels, shaping.reward(model, s, s_next, h)) and float(labels.max()) <= 1.0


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
    # the flows a product form reads, and no reference flow unless asked (--reference)
    assert {"paper", "paper, w=1", "state", "strict", "contrast"} <= set(audit["forms"])
    assert "ratio" not in audit["forms"] and "reference" not in config and "contrast" in config
    assert set(summary["stage_seconds"]) == {"main flow", "contrast flow", "shaping numbers", "trap audit"}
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
    assert "--env Pendulum-v1 --steps 20000 " in card.text
    _check_contrast_form(tmp_path / "reward", config)


def _check_contrast_form(reward_dir, config):
    """`reward train` fits the flow of degenerate behaviour; the `contrast` form is its log ratio, calibrated."""
    from ilflow_hub.reward.shaping import RewardShaping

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
    s, s_next = _states(64)
    h = torch.zeros(64)
    ratio = model.state_log_prob(s_next, h) - model.contrast_log_prob(s_next, h)
    assert torch.allclose(shaping.log_prob(model, s, s_next, h), ratio)
    expected = (ratio.clamp(shaping.floor, shaping.cap) - shaping.floor) / shaping.scale
    assert torch.allclose(shaping.reward(model, s, s_next, h), expected)
    with pytest.raises(IlflowError, match="overrides do not apply"):
        RewardShaping.for_model(model, 2.0, form="contrast")
    # the default form: contrast where the reward has it, the paper's with a state weight or without it
    assert config["default_form"] == "contrast" and RewardShaping.for_model(model).form == "contrast"
    paper_w1 = RewardShaping.for_model(model, 1.0)
    assert paper_w1.h_action and (paper_w1.conditional_weight, paper_w1.state_weight) == (1.0, 1.0)
    from ilflow_hub.reward.shaping import default_form

    assert default_form(_reward()) == "paper"  # no contrast flow
    plain = _reward()
    with pytest.raises(IlflowError, match="degenerate behaviour"):
        RewardShaping.for_model(plain, form="contrast")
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
    from ilflow_hub.reward.shaping import default_form

    model = FlowRewardModel.from_pretrained(Path(__file__).parent / "data" / "reward-format2-hopper")
    assert model.config["format_version"] == 2 and model.config["env_id"] == "Hopper-v5"
    assert model.has_contrast and default_form(model) == "contrast"
    assert model.config["audit"]["forms"]["contrast"]["trap_margin"] > 0.9
