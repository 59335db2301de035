"""LeRobot's own reward-model factory loads an ilflow reward and scores exactly as ilflow does: the
training reward of the config's form (the artifact's default unless it names one)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from ilflow_hub.errors import IlflowError

from ilflow_hub.reward.shaping import LearnedReward

torch.set_num_threads(1)
ENV = "Pendulum-v1"


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> tuple[Path, Path]:
    """A tiny Pendulum reward (with the state flow) and the demos it was fitted on."""
    from ilflow_hub.demos.collect import collect
    from ilflow_hub.reward.fit import train_reward

    work = tmp_path_factory.mktemp("lerobot_plugin")
    collect(ENV, 4, work / "demos", seed=0)
    train_reward(str(work / "demos"), work / "reward", epochs=15, state_flow=True, calibrate_expert="none")
    return work / "reward", work / "demos"


def _lerobot_reward(path, **knobs):
    from lerobot.rewards import make_reward_model, make_reward_model_config

    from ilflow_hub.lerobot_plugin import IlflowFlowConfig  # noqa: F401  (registers "ilflow_flow")

    return make_reward_model(make_reward_model_config("ilflow_flow", pretrained_path=str(path), **knobs))


def _transitions(demos: Path) -> tuple[torch.Tensor, torch.Tensor]:
    from ilflow_hub.demos import load_demos

    s, s_next = load_demos(demos).transitions()
    return torch.from_numpy(s), torch.from_numpy(s_next)


@pytest.mark.slow
def test_make_reward_model_scores_like_flow_reward(trained):
    from lerobot.rewards import PreTrainedRewardModel

    from ilflow_hub.reward import FlowRewardModel

    reward_dir, demos = trained
    s, s_next = _transitions(demos)
    ours = FlowRewardModel.from_pretrained(reward_dir)
    model = _lerobot_reward(reward_dir, form="paper", h=0.3, state_weight=1.0)
    assert isinstance(model, PreTrainedRewardModel) and not model.training and not model.is_trainable
    assert model.config.type == "ilflow_flow" and model.config.input_features["observation.state"].shape == (3,)
    got = model.compute_reward({"observation.state": torch.stack([s, s_next], dim=1)})
    assert got.shape == (len(s),)
    torch.testing.assert_close(got, LearnedReward.of(ours, "paper", state_weight=1.0)(s, s_next, 0.3), rtol=0, atol=0)
    # the knobs reach the flow: without them, the artifact's default form (contrast) at h = 0
    default = _lerobot_reward(reward_dir).compute_reward({"observation.state": torch.stack([s, s_next], dim=1)})
    assert LearnedReward.of(ours).form == "contrast"
    torch.testing.assert_close(default, LearnedReward.of(ours)(s, s_next), rtol=0, atol=0)
    assert not torch.allclose(default, got)
    # LeRobot's train() and forward passes in that mode leave the reward as it was (the flows'
    # spectral norm never iterates), and its state_dict holds both flows
    model = _lerobot_reward(reward_dir)
    model.train()
    for _ in range(3):
        again = model.compute_reward({"observation.state": torch.stack([s, s_next], dim=1)})
    torch.testing.assert_close(again, default, rtol=0, atol=0)
    assert any(k.startswith("contrast.") for k in model.state_dict()) and any(k.startswith("flow.")
                                                                               for k in model.state_dict())


def test_lerobot_dataset_batch_through_lerobot_processors(trained):
    from lerobot.datasets import LeRobotDataset, LeRobotDatasetMetadata
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.rewards import make_reward_pre_post_processors

    from ilflow_hub.demos import load_demos
    from ilflow_hub.reward import FlowRewardModel

    reward_dir, demos = trained
    model = _lerobot_reward(reward_dir, form="paper", h=0.3)
    delta = resolve_delta_timestamps(model.config, LeRobotDatasetMetadata("local/demos", root=demos))
    dataset = LeRobotDataset("local/demos", root=demos, delta_timestamps=delta, video_backend="pyav")
    frames = torch.utils.data.Subset(dataset, range(150, 260))  # across the end of episode 0
    batch = next(iter(torch.utils.data.DataLoader(frames, batch_size=len(frames), shuffle=False)))
    pre, post = make_reward_pre_post_processors(model.config)  # found by LeRobot's naming convention
    got = post(model.compute_reward(pre(batch)))

    episodes = load_demos(demos).episodes
    rows = list(zip(batch["episode_index"].tolist(), batch["frame_index"].tolist(), strict=True))
    last = torch.tensor([k == len(episodes[e].states) - 1 for e, k in rows])  # no transition from there
    assert last.sum() == 1 and torch.equal(batch["observation.state_is_pad"][:, 1], last)
    assert torch.isfinite(got).all() and got[last].item() == 0.0  # pad_reward, 0 by default
    padded = _lerobot_reward(reward_dir, form="paper", h=0.3, pad_reward=-7.5).compute_reward(pre(batch))
    assert padded[last].item() == -7.5 and torch.equal(padded[~last], got[~last])
    s = torch.from_numpy(np.stack([episodes[e].states[k] for e, k in rows if k < len(episodes[e].states) - 1]))
    s_next = torch.from_numpy(np.stack([episodes[e].states[k + 1] for e, k in rows
                                        if k < len(episodes[e].states) - 1]))
    paper = LearnedReward.of(FlowRewardModel.from_pretrained(reward_dir), "paper")
    torch.testing.assert_close(got[~last], paper(s, s_next, 0.3), rtol=0, atol=0)


def test_save_pretrained_writes_an_ilflow_artifact(trained, tmp_path):
    from ilflow_hub.reward import FlowRewardModel

    reward_dir, demos = trained
    s, s_next = _transitions(demos)
    batch = {"observation.state": torch.stack([s, s_next], dim=1)}
    model = _lerobot_reward(reward_dir, form="paper", h=0.3)
    model.save_pretrained(tmp_path / "copy")
    assert json.loads((tmp_path / "copy" / "ilflow_reward.json").read_text())["format"] == "ilflow-flow-reward"
    saved = json.loads((tmp_path / "copy" / "config.json").read_text())  # LeRobot's, with the knobs used
    assert saved["type"] == "ilflow_flow" and saved["h"] == 0.3 and saved["form"] == "paper"
    paper = LearnedReward.of(FlowRewardModel.from_pretrained(tmp_path / "copy"), "paper")
    torch.testing.assert_close(paper(s, s_next, 0.3), model.compute_reward(batch), rtol=0, atol=0)
    torch.testing.assert_close(_lerobot_reward(tmp_path / "copy", form="paper", h=0.3).compute_reward(batch),
                               model.compute_reward(batch), rtol=0, atol=0)


def test_lerobot_config_from_pretrained_reads_the_reward_directory(trained, tmp_path):
    """LeRobot's own config path: RewardModelConfig.from_pretrained(dir), then make_reward_model."""
    from lerobot.configs.rewards import RewardModelConfig
    from lerobot.rewards import make_reward_model

    from ilflow_hub.lerobot_plugin import IlflowFlowConfig, IlflowFlowRewardModel
    from ilflow_hub.reward import FlowRewardModel

    reward_dir, demos = trained
    s, s_next = _transitions(demos)
    batch = {"observation.state": torch.stack([s, s_next], dim=1)}
    ours = FlowRewardModel.from_pretrained(reward_dir)
    for loader in (RewardModelConfig, IlflowFlowConfig):
        config = loader.from_pretrained(reward_dir)
        assert isinstance(config, IlflowFlowConfig) and config.type == "ilflow_flow"
        # the file ilflow writes names the artifact's default form, the one policy train uses
        assert config.input_features["observation.state"].shape == (3,) and config.h == 0.0
        assert config.form == "contrast" == ours.config["default_form"]
        config.pretrained_path = str(reward_dir)
        torch.testing.assert_close(make_reward_model(config).compute_reward(batch), LearnedReward.of(ours)(s, s_next),
                                   rtol=0, atol=0)
    # a directory LeRobot saved keeps its knobs: the model's from_pretrained reads them back
    _lerobot_reward(reward_dir, form="paper", h=0.3, state_weight=1.0).save_pretrained(tmp_path / "knobs")
    again = IlflowFlowRewardModel.from_pretrained(tmp_path / "knobs")
    assert (again.form, again.config.h, again.learned.shaping.state_weight) == ("paper", 0.3, 1.0)
    torch.testing.assert_close(again.compute_reward(batch),
                               LearnedReward.of(ours, "paper", state_weight=1.0)(s, s_next, 0.3), rtol=0, atol=0)


def test_format_1_reward_directory_still_loads(trained, tmp_path):
    """Rewards saved before the split (ilflow's config in config.json) load as before."""
    import shutil

    from ilflow_hub.reward import FlowRewardModel

    reward_dir, demos = trained
    old = tmp_path / "format1"
    shutil.copytree(reward_dir, old)
    config = json.loads((old / "ilflow_reward.json").read_text())
    (old / "config.json").write_text(json.dumps({**config, "format_version": 1}))
    (old / "ilflow_reward.json").unlink()
    s, s_next = _transitions(demos)
    torch.testing.assert_close(FlowRewardModel.from_pretrained(old).log_prob(s, s_next, 0.0),
                               FlowRewardModel.from_pretrained(reward_dir).log_prob(s, s_next, 0.0), rtol=0, atol=0)
    torch.testing.assert_close(_lerobot_reward(old).compute_reward({"observation.state": torch.stack([s, s_next], 1)}),
                               LearnedReward.of(FlowRewardModel.from_pretrained(reward_dir))(s, s_next), rtol=0, atol=0)
    (old / "config.json").write_text(json.dumps({**config, "format_version": 2}))
    with pytest.raises(IlflowError, match="missing ilflow_reward.json"):
        FlowRewardModel.from_pretrained(old)


def test_bad_use_gives_one_line_errors(trained, tmp_path):
    from lerobot.rewards import make_reward_model, make_reward_model_config

    from ilflow_hub.flow import FlowConfig, NoiseConditionedFlow, dataset_statistics
    from ilflow_hub.reward import FlowRewardModel

    reward_dir, _ = trained
    with pytest.raises(IlflowError, match="set pretrained_path"):
        make_reward_model(make_reward_model_config("ilflow_flow"))
    with pytest.raises(IlflowError, match="no such"):
        _lerobot_reward(tmp_path / "missing")
    with pytest.raises(IlflowError, match="above the h_max"):
        _lerobot_reward(reward_dir, h=100.0)
    with pytest.raises(IlflowError, match=r"expected \(B, 2, 3\)"):
        _lerobot_reward(reward_dir).compute_reward({"observation.state": torch.zeros(4, 3)})

    rng = np.random.default_rng(0)
    s = rng.normal(size=(50, 3))
    flow = NoiseConditionedFlow(FlowConfig(state_flow=False), 3, dataset_statistics(s, s, increment=True))
    FlowRewardModel(flow, env_id=ENV, state_names=["a", "b", "c"]).save_pretrained(tmp_path / "no_state_flow")
    with pytest.raises(IlflowError, match="ilflow_flow: .*no state-density flow"):
        _lerobot_reward(tmp_path / "no_state_flow", form="paper", state_weight=1.0)
    # a knob of the paper's form without it: refused, never a switch of the form (even where the default is paper)
    with pytest.raises(IlflowError, match="ilflow_flow: state_weight 1: .*no form is chosen"):
        _lerobot_reward(tmp_path / "no_state_flow", state_weight=1.0)
    with pytest.raises(IlflowError, match="ilflow_flow: state_weight 1: .*form here is contrast"):
        _lerobot_reward(reward_dir, form="contrast", state_weight=1.0)
    with pytest.raises(IlflowError, match="ilflow_flow: h 0.3: the form contrast is scored at h = 0"):
        _lerobot_reward(reward_dir, h=0.3)


def test_the_artifacts_config_names_its_default_form_and_a_research_form_is_refused(trained, tmp_path):
    """LeRobot's config.json carries the form compute_reward scores with; one naming a research form (or an
    unknown one) is refused in one line naming the file, the form and the forms there are."""
    import shutil

    from ilflow_hub.lerobot_plugin import IlflowFlowConfig, IlflowFlowRewardModel

    reward_dir, _ = trained
    saved = json.loads((reward_dir / "config.json").read_text())
    assert saved["form"] == "contrast" == _lerobot_reward(reward_dir).form
    for name, says in (("ratio", "a research form, no longer part of ilflow-hub"), ("bogus", "unknown")):
        copy = tmp_path / name
        shutil.copytree(reward_dir, copy)
        (copy / "config.json").write_text(json.dumps({**saved, "form": name}))
        with pytest.raises(IlflowError) as info:
            IlflowFlowRewardModel.from_pretrained(copy)
        message = str(info.value)
        assert "\n" not in message and message.startswith(f"{copy / 'config.json'}: ")
        assert f"ilflow_flow: reward form {name!r}: {says}" in message and "choose one of contrast, paper" in message
    with pytest.raises(IlflowError, match="ilflow_flow: reward form 'guarded': a research form"):
        IlflowFlowConfig(form="guarded")


@pytest.mark.slow
def test_importing_the_plugin_registers_it_and_only_the_plugin_imports_lerobot():
    """``import ilflow_hub.lerobot_plugin`` alone is what a LeRobot user writes (the README's snippet):
    it must register the type; ``import ilflow_hub`` and the other subpackages must not import LeRobot."""
    lazy = ("import sys, ilflow_hub, ilflow_hub.reward, ilflow_hub.hub, ilflow_hub.policy, ilflow_hub.demos; "
            "assert 'lerobot' not in sys.modules, sorted(m for m in sys.modules if 'lerobot' in m)")
    proc = subprocess.run([sys.executable, "-c", lazy], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr[-2000:]
    registers = ("import ilflow_hub.lerobot_plugin\n"
                 "from lerobot.configs.rewards import RewardModelConfig\n"
                 "assert 'ilflow_flow' in RewardModelConfig.get_known_choices(), RewardModelConfig.get_known_choices()")
    proc = subprocess.run([sys.executable, "-c", registers], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]

    from lerobot.configs.parser import load_plugin
    from lerobot.rewards import get_reward_model_class

    load_plugin("ilflow_hub.lerobot_plugin")  # what LeRobot's --*.discover_packages_path=... does
    from ilflow_hub.lerobot_plugin import IlflowFlowRewardModel

    assert get_reward_model_class("ilflow_flow") is IlflowFlowRewardModel
