"""issue 17, items 5, 8, 13: configs are checked against the weights' header before anything is built,
and every JSON file ilflow reads back goes through one reader (regular files only, bounded depth,
finite numbers, a schema per file), so a bad file is one line naming it and the JSON path of the
bad value — never a hang, a huge allocation or a traceback.

Artifacts (a 3-episode Pendulum demo set, a 2-epoch reward, an untrained policy) are built once;
every case but the hang is an in-process library call.
"""

from __future__ import annotations

import contextlib
import json
import os
import resource
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from inprocess import run_ilflow

from ilflow_hub.errors import IlflowError

DEEP = "[" * 100_000 + "]" * 100_000


@pytest.fixture(scope="module")
def work(tmp_path_factory, pendulum_reward) -> Path:
    import gymnasium as gym

    from ilflow_hub.policy.artifact import policy_config, save_policy
    from ilflow_hub.sac.networks import Actor

    torch.set_num_threads(1)
    w = tmp_path_factory.mktemp("json")
    shutil.copytree(pendulum_reward / "demos", w / "demos")
    shutil.copytree(pendulum_reward / "reward", w / "reward")
    env = gym.make("Pendulum-v1")
    actor = Actor(3, 1, (8, 8), "relu")
    save_policy(w / "policy", actor, policy_config(env, actor, env_id="Pendulum-v1", evaluation=None, training={}))
    env.close()
    return w


def _copy(work: Path, name: str, tmp_path: Path) -> Path:
    shutil.copytree(work / name, tmp_path / name, symlinks=True)
    return tmp_path / name


def _write(path: Path, value, raw: str | None = None) -> None:
    """Write ``value`` as JSON; the string ``"RAW"`` in it becomes ``raw`` verbatim (``1e999``, ``NaN``, deep)."""
    text = json.dumps(value)
    path.write_text(text.replace('"RAW"', raw) if raw is not None else text)


def _one_line(call) -> str:
    with pytest.raises(IlflowError) as info:
        call()
    message = str(info.value)
    assert "\n" not in message and len(message) < 500, message
    return message


@contextlib.contextmanager
def _memory_cap(extra_bytes: int = 3 << 30):
    """Fail an allocation beyond ``extra_bytes`` more address space instead of taking the machine's memory."""
    size = next(int(line.split()[1]) * 1024 for line in open("/proc/self/status") if line.startswith("VmSize:"))
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    resource.setrlimit(resource.RLIMIT_AS, (size + extra_bytes, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


def _load_reward(directory: Path):
    from ilflow_hub.reward.model import FlowRewardModel

    return FlowRewardModel.from_pretrained(directory)


def _load_policy(directory: Path):
    from ilflow_hub.policy.artifact import load_policy

    return load_policy(directory)


# ── item 5: sizes the config asks for are compared with the header before anything is built ──

REWARD_SIZES = [
    # (edit of ilflow_reward.json's flow, what the message names)
    ({"hidden": [200000, 200000]}, "$.flow.hidden[0] must be <= 65536"),  # over the bound
    ({"bins": 100_000_000, "min_bin_size": 1e-9}, "$.flow.bins must be <= 1024"),
    ({"hidden": [60000, 60000]}, "weights do not match ilflow_reward.json"),  # in bounds: 115 GB the file lacks
]


@pytest.mark.parametrize("edit, culprit", REWARD_SIZES, ids=[str(e) for e, _ in REWARD_SIZES])
def test_reward_sizes_are_checked_before_building(work, tmp_path, edit, culprit):
    reward = _copy(work, "reward", tmp_path)
    config = json.loads((reward / "ilflow_reward.json").read_text())
    config["flow"].update(edit)
    _write(reward / "ilflow_reward.json", config)
    with _memory_cap():
        message = _one_line(lambda: _load_reward(reward))
    assert culprit in message and "ilflow_reward.json" in message, message


def test_policy_sizes_are_checked_before_building(work, tmp_path):
    policy = _copy(work, "policy", tmp_path)
    config = json.loads((policy / "config.json").read_text())
    config["network"]["hidden"] = [200000, 200000]  # 160 GB the file lacks
    _write(policy / "config.json", config)
    with _memory_cap():
        message = _one_line(lambda: _load_policy(policy))
    assert "weights do not match config.json" in message, message


def test_ten_million_transforms_is_refused_at_once(work, tmp_path):
    """It used to build 10M coupling layers (``reward info`` hung): a subprocess, so it cannot hang the suite."""
    reward = _copy(work, "reward", tmp_path)
    config = json.loads((reward / "ilflow_reward.json").read_text())
    config["flow"]["transforms"] = 10_000_000
    _write(reward / "ilflow_reward.json", config)
    proc = run_ilflow(["reward", "info", reward], timeout=120)
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 1 and len(lines) == 1, proc.stderr
    assert lines[0].startswith("error: ") and "ilflow_reward.json: $.flow.transforms must be <= 1024" in lines[0]


def test_shapes_from_the_config_are_the_built_flows(work):
    """The shapes compared with the header are those the flow would have (without building it)."""
    from ilflow_hub.flow import FlowConfig, NoiseConditionedFlow
    from ilflow_hub.flow.model import STAT_NAMES

    for dim in (1, 2, 3):
        for config in (FlowConfig(), FlowConfig(transforms=2, bins=5, hidden=(4, 6, 3), spectral_norm=False),
                       FlowConfig(state_flow=False), FlowConfig(transition_flow=False, transforms=1)):
            flow = NoiseConditionedFlow(config, dim, {k: np.ones(dim) for k in STAT_NAMES})
            assert NoiseConditionedFlow.tensor_shapes(config, dim) == \
                {k: tuple(v.shape) for k, v in flow.state_dict().items()}


# ── item 13: the weights' dtype is named, from the header ──

@pytest.mark.parametrize("dtype, name", [(torch.int32, "I32"), (torch.float16, "F16"), (torch.bool, "BOOL")])
def test_weights_in_another_dtype_are_named(work, tmp_path, dtype, name):
    from safetensors.torch import load_file, save_file

    reward = _copy(work, "reward", tmp_path)
    tensors = load_file(reward / "model.safetensors")
    save_file({k: v.to(dtype) for k, v in tensors.items()}, reward / "model.safetensors")
    message = _one_line(lambda: _load_reward(reward))
    assert f"are {name}, expected F32" in message and "model.safetensors" in message, message


# ── item 13: a non-regular ilflow_reward.json is named, and never read ──

@pytest.mark.parametrize("kind", ["fifo", "dev-zero", "directory"])
def test_reward_config_that_is_not_a_file(work, tmp_path, kind):
    reward = _copy(work, "reward", tmp_path)
    target = reward / "ilflow_reward.json"
    target.unlink()
    {"fifo": lambda: os.mkfifo(target), "dev-zero": lambda: target.symlink_to("/dev/zero"),
     "directory": target.mkdir}[kind]()
    message = _one_line(lambda: _load_reward(reward))  # a FIFO without a writer: returns at once
    assert f"{target}: is " in message and "not a JSON file" in message, message


# ── item 8 (and 13's NaN calibration): every value a loader reads is checked, naming the file and path ──

REWARD_VALUES = [
    # (where in ilflow_reward.json, raw JSON written there, what the message names)
    (("dataset", "notes"), DEEP, "nested deeper than 64 levels"),
    (("state_dim",), "1e999", "$.state_dim is inf"),
    (("flow", "hidden"), "[1e999, 8]", "$.flow.hidden[0] is inf"),
    (("normalization", "state_mean"), '"abc"', "$.normalization.state_mean must be array, got string"),
    (("calibration", "expert", "conditional_h0"), "NaN", "$.calibration.expert.conditional_h0 is nan"),
]


@pytest.mark.parametrize("where, raw, culprit", REWARD_VALUES, ids=[".".join(w) for w, _, _ in REWARD_VALUES])
def test_reward_config_values(work, tmp_path, where, raw, culprit):
    reward = _copy(work, "reward", tmp_path)
    config = json.loads((reward / "ilflow_reward.json").read_text())
    node = config
    for key in where[:-1]:
        node = node.setdefault(key, {})
    node[where[-1]] = "RAW"
    _write(reward / "ilflow_reward.json", config, raw)
    message = _one_line(lambda: _load_reward(reward))
    assert f"{reward / 'ilflow_reward.json'}: " in message and culprit in message, message


@pytest.mark.parametrize("raw, culprit", [("1e999", "$.network.obs_dim is inf"),
                                          (DEEP, "nested deeper than 64 levels")], ids=["overflow", "deep"])
def test_policy_config_values(work, tmp_path, raw, culprit):
    policy = _copy(work, "policy", tmp_path)
    config = json.loads((policy / "config.json").read_text())
    config["network"]["obs_dim"] = "RAW"
    _write(policy / "config.json", config, raw)
    message = _one_line(lambda: _load_policy(policy))
    assert "config.json: " in message and culprit in message, message


DEMO_FILES = [
    # (file, edit of its JSON -> (value, raw), what the message names)
    ("meta/info.json", lambda d: (dict(d, notes="RAW"), DEEP), "meta/info.json: JSON nested deeper than 64 levels"),
    ("meta/info.json", lambda d: ([d], None), "meta/info.json: $ must be object, got array"),
    ("meta/info.json", lambda d: ({**d, "features": {**d["features"], "observation.state": {
        **d["features"]["observation.state"], "shape": "RAW"}}}, "[1e999]"),
     'meta/info.json: $.features["observation.state"].shape[0] is inf'),
    ("meta/ilflow.json", lambda d: (dict(d, collection=dict(d["collection"], notes="RAW")), DEEP),
     "meta/ilflow.json: JSON nested deeper than 64 levels"),
]


@pytest.mark.parametrize("name, edit, culprit", DEMO_FILES, ids=["info-deep", "info-list", "info-overflow", "ilflow-deep"])
def test_demo_metadata(work, tmp_path, name, edit, culprit):
    from ilflow_hub.demos.dataset import read_local
    from ilflow_hub.demos.spec import check_dataset

    demos = _copy(work, "demos", tmp_path)
    value, raw = edit(json.loads((demos / name).read_text()))
    _write(demos / name, value, raw)
    assert culprit in _one_line(lambda: check_dataset(demos))
    assert culprit.split(": ", 1)[1] in _one_line(lambda: read_local(demos, check=False))


def _run_json(**changes) -> dict:
    run = {"format": "ilflow-imitation-run", "format_version": 1, "env_id": "Pendulum-v1",
           "reward": {"ref": "reward", "commit": None}, "shaping": {"floor": -5.0, "scale": 5.0}, "seed": 0,
           "steps": 400, "buffer_size": 400, "random": {"return_mean": -1200.0}}
    return {**run, **changes}


@pytest.mark.parametrize("changes, raw, culprit", [
    ({}, None, None),  # the reference: a good run.json reads
    ({"notes": "RAW"}, DEEP, "nested deeper than 64 levels"),
    ({"reward": 5}, None, "$.reward must be object, got integer"),
    ({"env_id": ["x"]}, None, "$.env_id must be string, got array"),
    ({"steps": "RAW"}, "1e999", "$.steps is inf"),
], ids=["good", "deep", "reward-int", "env-list", "steps-overflow"])
def test_run_json(tmp_path, changes, raw, culprit):
    from ilflow_hub.imitation.run import RunFiles

    (tmp_path / "run").mkdir()
    _write(tmp_path / "run" / "run.json", _run_json(**changes), raw)
    files = RunFiles(tmp_path / "run")
    if culprit is None:
        assert files.read()["env_id"] == "Pendulum-v1"
        return
    message = _one_line(files.read)
    assert f"{files.run_json}: " in message and culprit in message, message


def test_checkpoint_state_json_deep(tmp_path):
    from ilflow_hub.runlog import RunDir
    from ilflow_hub.sac.checkpoint import read_checkpoint

    checkpoint = tmp_path / "run" / "checkpoint"
    checkpoint.mkdir(parents=True)
    (checkpoint / "state.json").write_text('{"format": "ilflow-sac-checkpoint", "format_version": 1, '
                                           f'"env_steps": {DEEP}}}')
    (checkpoint / "state.safetensors").write_bytes(b"")
    RunDir(tmp_path / "run", "ilflow-expert-run").refuse_fewer_steps(100)  # left to the trainer's own load:
    message = _one_line(lambda: read_checkpoint(checkpoint))
    assert f"{checkpoint / 'state.json'}: JSON nested deeper than 64 levels" in message, message


def test_a_run_log_line_nested_too_deep_is_one_line_naming_it(tmp_path):
    from ilflow_hub.runlog import read_metrics

    log = tmp_path / "metrics.jsonl"
    log.write_text('{"kind": "eval", "step": 1, "learned_return_mean": NaN}\n' + "[" * 100_000 + "]" * 100_000
                   + '\n{"kind": "eval", "step": 2}\n')
    with pytest.raises(IlflowError, match=r"metrics.jsonl: line 2: JSON nested deeper than 64 levels"):
        read_metrics(log)
    log.write_text('{"kind": "eval", "step": 1, "learned_return_mean": NaN}\n{"kind": "ev')  # cut by a kill
    assert [e["step"] for e in read_metrics(log)] == [1]


def test_a_run_json_seed_outside_the_seed_rule_is_named(tmp_path):
    from ilflow_hub.runlog import RunDir

    (tmp_path / "run.json").write_text(json.dumps({"format": "ilflow-expert-run", "env_id": "Pendulum-v1",
                                                   "seed": 2**70}))
    with pytest.raises(IlflowError, match=r"run.json: \$\.seed"):
        RunDir(tmp_path, "ilflow-expert-run").read()


# ── values that parse but make no reward, policy or dataset (a review's crafted inputs) ──

@pytest.mark.parametrize("key, value, culprit", [
    ("state_std", 0.0, "state_std must be > 0 everywhere"),
    ("target_var", -1.0, "target_var must be > 0 everywhere"),
    ("contrast.state_target_var", 0.0, "contrast.state_target_var must be > 0 everywhere"),
])
def test_a_reward_whose_scales_are_not_positive_is_refused(work, tmp_path, key, value, culprit):
    """Loaded, it scored NaN (a division by a zero std, the log of a negative variance): `reward
    score` printed NaN and exited 0, and policy training paid 0 everywhere."""
    from safetensors.torch import load_file, save_file

    reward = _copy(work, "reward", tmp_path)
    tensors = load_file(reward / "model.safetensors")
    assert key in tensors
    tensors[key] = torch.full_like(tensors[key], value)
    save_file(tensors, reward / "model.safetensors", metadata={"format": "pt"})
    config = json.loads((reward / "ilflow_reward.json").read_text())
    config.pop("normalization", None)  # else the edited std disagrees with it first
    _write(reward / "ilflow_reward.json", config)
    assert culprit in _one_line(lambda: _load_reward(reward))


@pytest.mark.parametrize("edit, culprit", [
    (lambda c: c.pop("env_id"), "$: 'env_id' is a required property"),
    (lambda c: c.pop("h_max"), "$: 'h_max' is a required property"),
    (lambda c: c.update(h_max=c["h_max"] * 20), "disagrees with the flow config's"),
    (lambda c: c["flow"].update(spline_bound=1e308), "$.flow.spline_bound must be <= 10000"),
], ids=["no-env-id", "no-h-max", "h-max-beside-the-flows", "spline-bound"])
def test_reward_config_fields_the_consumers_read_are_checked(work, tmp_path, edit, culprit):
    """Missing, they were KeyError tracebacks in `reward calibrate` and `reward score`; a top-level
    h_max other than the flow's let --h run far outside the range the flow was trained on."""
    reward = _copy(work, "reward", tmp_path)
    config = json.loads((reward / "ilflow_reward.json").read_text())
    edit(config)
    _write(reward / "ilflow_reward.json", config)
    assert culprit in _one_line(lambda: _load_reward(reward))


@pytest.mark.parametrize("wrappers, culprit", [
    ([{"name": "TimeToHorizon", "horizon": "abc"}], "horizon must be integer"),
    ([{"name": "TimeToHorizon", "horizon": -3}], "horizon must be >= 1"),
    ([{"name": "NoiseLevelAction", "h_max": "x"}, {"name": "TimeToHorizon", "horizon": 200}], "h_max must be number"),
])
def test_a_policys_wrapper_settings_are_checked(work, tmp_path, wrappers, culprit):
    policy = _copy(work, "policy", tmp_path)
    config = json.loads((policy / "config.json").read_text())
    config["wrappers"] = wrappers
    _write(policy / "config.json", config)
    assert culprit in _one_line(lambda: _load_policy(policy))


def _rewrite_data(demos: Path, change) -> None:
    import pyarrow.parquet as pq

    [data] = sorted((demos / "data").glob("chunk-*/file-*.parquet"))
    pq.write_table(change(pq.read_table(data)), data)


@pytest.mark.parametrize("change, culprit", [
    # episode 1's frames first: readers split episodes in file order and gave it episode 0's metadata
    (lambda t: t.take(np.concatenate([np.flatnonzero(t.column("episode_index").to_numpy() == 1),
                                      np.flatnonzero(t.column("episode_index").to_numpy() != 1)])),
     "episode_index goes back from 1 to 0"),
    # a declared column gone: its values loaded as NaN
    (lambda t: t.drop_columns(["next.reward"]), "columns ['next.reward'] are missing"),
], ids=["episodes-out-of-order", "declared-column-missing"])
def test_a_dataset_whose_rows_disagree_with_its_meta_is_refused(work, tmp_path, change, culprit):
    from ilflow_hub.demos.dataset import read_local
    from ilflow_hub.demos.spec import check_dataset

    demos = _copy(work, "demos", tmp_path)
    _rewrite_data(demos, change)
    assert culprit in _one_line(lambda: check_dataset(demos))
    assert culprit in _one_line(lambda: read_local(demos))


def test_ragged_state_rows_are_refused(work, tmp_path):
    """Rows of 2 and 4 values sum to the right size: only the total was checked, and LeRobot's own
    loader then failed with "An error occurred while generating the dataset"."""
    import pyarrow as pa

    from ilflow_hub.demos.spec import check_dataset

    def ragged(t):
        rows = t.column("observation.state").to_pylist()
        rows[0], rows[1] = rows[0][:2], rows[1] + rows[0][2:]
        i = t.column_names.index("observation.state")
        return t.set_column(i, "observation.state", pa.array(rows, type=pa.list_(pa.float32())))

    demos = _copy(work, "demos", tmp_path)
    _rewrite_data(demos, ragged)
    assert "observation.state is not a list of 3 float32 values per frame" in _one_line(lambda: check_dataset(demos))


def test_a_lerobot_config_that_does_not_parse_is_refused_not_read_as_defaults(work, tmp_path):
    """A torn config.json, or one with h NaN, loaded with the default knobs (h = 0) as if absent."""
    from ilflow_hub.lerobot_plugin.modeling_ilflow import IlflowFlowRewardModel

    reward = _copy(work, "reward", tmp_path)
    config = json.loads((reward / "config.json").read_text())
    assert config["type"] == "ilflow_flow"
    _write(reward / "config.json", dict(config, h="RAW"), "NaN")
    assert "config.json: $.h is nan" in _one_line(lambda: IlflowFlowRewardModel.from_pretrained(reward))
    (reward / "config.json").write_text(json.dumps(config)[:-5])
    assert "config.json: not valid JSON" in _one_line(lambda: IlflowFlowRewardModel.from_pretrained(reward))


def test_demos_of_an_env_with_discrete_actions_are_one_line(tmp_path):
    from ilflow_hub.demos.collect import collect

    message = _one_line(lambda: collect("CartPole-v1", 1, tmp_path / "demos", random_policy=True))
    assert message.startswith("--env CartPole-v1: its actions are Discrete, not continuous")
    assert not (tmp_path / "demos").exists()


def test_reward_train_refuses_demos_whose_states_are_not_their_envs(work, monkeypatch):
    """Caught only after every epoch of the flows, by a message naming neither the data nor the env."""
    import types

    from ilflow_hub.demos import load_demos
    from ilflow_hub.demos import envinfo
    from ilflow_hub.reward import fit

    demos = load_demos(work / "demos")
    fit._check_env_states(demos, work / "demos")  # Pendulum-v1's 3 dimensions: fine
    monkeypatch.setattr(envinfo, "env_info", lambda env_id: types.SimpleNamespace(state_dim=4))
    message = _one_line(lambda: fit._check_env_states(demos, work / "demos"))
    assert message == f"{work / 'demos'}: its states have 3 dimensions, but Pendulum-v1's observations have 4"
