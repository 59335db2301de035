"""``--device auto|cpu|cuda[:N]``: resolution, one-line refusals, run.json's record, resume on another device.

Everything here runs on the CPU. Where CUDA is named, it is either refused (this machine has
none) or simulated at the one place that asks torch what the machine has (``resolve_device``
with ``torch.cuda`` patched) or at the one record that says where a checkpoint was written
(``state.json``'s ``device``); no CUDA kernel runs in these tests.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from inprocess import run_ilflow

from ilflow_hub.devices import check_device_name, resolve_device
from ilflow_hub.errors import IlflowError

ENV = "Pendulum-v1"
no_cuda = pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without CUDA")


def ilflow(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return run_ilflow(args, cwd=cwd, timeout=600)


def one_line_error(proc: subprocess.CompletedProcess, *names: str) -> str:
    assert proc.returncode != 0 and "Traceback" not in proc.stderr, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    assert all(name in lines[0] for name in names), proc.stderr
    return lines[0]


# -- resolve_device -----------------------------------------------------------------


@pytest.fixture
def cuda_machine(monkeypatch):
    """torch reports one CUDA device (nothing is allocated on it)."""
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)
    monkeypatch.setattr(torch.cuda, "current_device", lambda: 0)


def test_resolve_device_names_what_this_machine_has():
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device(torch.device("cpu")) == torch.device("cpu")
    assert resolve_device("auto") == (torch.device("cuda", torch.cuda.current_device()) if torch.cuda.is_available()
                                      else torch.device("cpu"))


def test_auto_picks_the_gpu_where_torch_sees_one(cuda_machine):
    assert resolve_device("auto") == torch.device("cuda", 0)
    assert resolve_device("cuda") == torch.device("cuda", 0)
    assert resolve_device("cuda:0") == torch.device("cuda", 0)


def test_a_cuda_index_beyond_the_gpus_is_one_line(cuda_machine):
    with pytest.raises(IlflowError, match=r"^--device cuda:7: this machine has 1 CUDA device \(cuda:0 to cuda:0\)$"):
        resolve_device("cuda:7")


@pytest.mark.parametrize("name", ["cuda", "cuda:0", "cuda:7"])
def test_cuda_without_cuda_is_one_line(name, monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(IlflowError, match=rf"^--device {name}: CUDA is not available on this machine") as e:
        resolve_device(name)
    assert "\n" not in str(e.value)
    assert resolve_device("auto") == torch.device("cpu")


@pytest.mark.parametrize("name", ["tpu", "nonsense", "CPU", "cuda:", "cuda:x", "cuda:-1", " cpu", "", 3])
def test_misspelled_devices_are_refused_naming_the_value(name):
    for check in (lambda: resolve_device(name), lambda: check_device_name("--device", name)):
        with pytest.raises(IlflowError, match=r"^--device must be one of auto, cpu, cuda or cuda:N, got ") as e:
            check()
        assert repr(name) in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(IlflowError, match="^device must be one of"):
        resolve_device(name, option="device")  # the library's spelling of the setting


# -- the CLI ------------------------------------------------------------------------


@pytest.mark.slow
def test_expert_train_records_its_device_and_resumes_with_auto(tmp_path):
    """A run on --device cpu resumed with --device auto: the CPU here (the GPU on a CUDA machine)."""
    new = ilflow("expert", "train", "--env", ENV, "--steps", "200", "--eval-every", "200", "--out", "run",
                 "--device", "cpu", "--json", cwd=tmp_path)
    assert new.returncode == 0, new.stderr[-2000:]
    assert "training on cpu" in new.stderr.splitlines()
    run_json, state = tmp_path / "run" / "run.json", tmp_path / "run" / "checkpoint" / "state.json"
    assert json.loads(run_json.read_text())["device"] == "cpu" and json.loads(state.read_text())["device"] == "cpu"

    auto = str(resolve_device("auto"))
    resumed = ilflow("expert", "train", "--env", ENV, "--steps", "250", "--out", "run", "--resume",
                     "--device", "auto", "--json", cwd=tmp_path)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    run = json.loads(run_json.read_text())
    checkpoint = json.loads(state.read_text())
    assert run["device"] == auto and checkpoint["device"] == auto and checkpoint["env_steps"] == 250
    if auto == "cpu":
        assert "resuming on cpu" in resumed.stderr.splitlines() and "device_changes" not in run
    else:  # a CUDA machine: the run moved from the CPU to the GPU
        assert run["device_changes"] == [{"step": 200, "from": "cpu", "to": auto, "random_stream": "reseeded"}]


@pytest.mark.slow
def test_a_resume_from_another_kind_of_device_says_the_random_stream_changed(tmp_path):
    """No GPU here: the checkpoint is told it was written on one (state.json's device), which is
    all a resume reads of where it came from."""
    from ilflow_hub.experts import train_expert
    from ilflow_hub.sac import CPU

    events = []
    tiny = CPU.replace(actor_hidden=(16, 16), critic_hidden=(16, 16), batch_size=32)
    kwargs = dict(config=tiny, eval_every=100, eval_episodes=2, learning_starts=50, progress=events.append)
    train_expert(ENV, 100, tmp_path / "run", device="cpu", **kwargs)
    state = tmp_path / "run" / "checkpoint" / "state.json"
    state.write_text(json.dumps(dict(json.loads(state.read_text()), device="cuda:0")))
    train_expert(ENV, 150, tmp_path / "run", resume=True, device="cpu", **kwargs)
    said = [e for e in events if e["kind"] == "device"]
    assert [e["message"] for e in said][0] == "training on cpu"
    assert said[1]["resumed_from"] == "cuda:0" and said[1]["reseeded"] and said[1]["step"] == 100
    assert said[1]["message"].startswith("resuming on cpu (the checkpoint was written on cuda:0; the random stream "
                                         "changed: a cuda:0 generator's state cannot continue on cpu")
    run = json.loads((tmp_path / "run" / "run.json").read_text())
    assert run["device"] == "cpu"
    assert run["device_changes"] == [{"step": 100, "from": "cuda:0", "to": "cpu", "random_stream": "reseeded"}]
    logged = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").open()]
    assert [e["message"] for e in logged if e["kind"] == "device"] == [e["message"] for e in said]


@no_cuda
@pytest.mark.parametrize("command", [
    ("expert", "train", "--env", ENV, "--steps", "100", "--out", "run"),
    ("policy", "train", "--reward", "no-such-reward", "--env", ENV, "--steps", "100", "--out", "run"),
])
def test_cuda_on_a_machine_without_it_is_one_line_and_writes_nothing(command, tmp_path):
    line = one_line_error(ilflow(*command, "--device", "cuda", cwd=tmp_path), "--device cuda", "CUDA is not available")
    assert "--device cpu" in line  # the fix
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("command", [
    ("expert", "train", "--env", ENV, "--steps", "100", "--out", "run"),
    ("policy", "train", "--reward", "no-such-reward", "--env", ENV, "--steps", "100", "--out", "run"),
])
def test_a_misspelled_device_is_a_usage_error_and_writes_nothing(command, tmp_path):
    proc = ilflow(*command, "--device", "nonsense", cwd=tmp_path)
    one_line_error(proc, "--device", "'nonsense'", "auto, cpu, cuda or cuda:N")
    assert proc.returncode == 2 and not (tmp_path / "run").exists()


# -- the library --------------------------------------------------------------------


@pytest.fixture(scope="module")
def reward_dir(tmp_path_factory) -> Path:
    from ilflow_hub.demos.collect import collect
    from ilflow_hub.reward.fit import train_reward

    work = tmp_path_factory.mktemp("device")
    collect(ENV, 3, work / "demos", seed=0)
    train_reward(str(work / "demos"), work / "reward", epochs=2, contrast=False, calibrate_expert="none")
    return work / "reward"


@pytest.mark.slow
def test_policy_train_labels_on_its_device_records_it_and_resumes(reward_dir, tmp_path):
    from ilflow_hub.imitation import train_policy
    from ilflow_hub.sac import CPU

    events = []
    small = CPU.replace(actor_hidden=(32, 32), critic_hidden=(32, 32), batch_size=64)
    run = tmp_path / "run"
    train_policy(str(reward_dir), ENV, 200, run, config=small, learning_starts=100, eval_every=200, eval_episodes=2,
                 device="auto", progress=events.append)
    auto = str(resolve_device("auto"))
    assert json.loads((run / "run.json").read_text())["device"] == auto
    assert [e["message"] for e in events if e["kind"] == "device"] == [f"training on {auto}"]
    evals = [e for e in events if e["kind"] == "eval"]
    assert evals and np.isfinite(evals[-1]["learned_return_mean"]) and evals[-1]["reward_share"] > 0

    train_policy(None, None, 250, run, resume=True, device="cpu", progress=events.append)
    assert json.loads((run / "run.json").read_text())["device"] == "cpu"
    resumed = [e for e in events if e["kind"] == "device"][-1]
    assert resumed["resumed_from"] == auto and resumed["step"] == 200
    assert resumed["message"].startswith("resuming on cpu") and resumed["reseeded"] == (auto != "cpu")
    assert json.loads((run / "checkpoint" / "state.json").read_text())["env_steps"] == 250


def test_a_bad_device_leaves_no_run_behind(tmp_path):
    from ilflow_hub.experts import train_expert
    from ilflow_hub.imitation import train_policy

    with pytest.raises(IlflowError, match="^--device must be one of auto, cpu, cuda or cuda:N, got 'tpu'$"):
        train_policy("no-such-reward", ENV, 100, tmp_path / "policy", device="tpu")
    with pytest.raises(IlflowError, match="^--device must be one of auto, cpu, cuda or cuda:N, got 'tpu'$"):
        train_expert(ENV, 100, tmp_path / "expert", device="tpu")
    assert not (tmp_path / "policy").exists() and not (tmp_path / "expert").exists()


def test_a_resume_onto_the_other_kind_of_device_reseeds_deterministically(tmp_path):
    """The saved generator continues on the same kind of device; across CPU and CUDA (here: a
    checkpoint that says it was written on cuda:0) the stream is reseeded from the checkpoint."""
    from ilflow_hub.sac import CPU, Trainer

    tiny = CPU.classic().replace(actor_hidden=(16, 16), critic_hidden=(16, 16), batch_size=16, learning_starts=20)
    make = lambda: gym.make(ENV)  # noqa: E731
    Trainer(make, tiny, seed=1, device="cpu").train(60, checkpoint_dir=tmp_path / "c")
    same = Trainer.resume(tmp_path / "c", make, device="cpu")
    assert same.resumed_from == torch.device("cpu") and not same.reseeded
    saved = same.generator.get_state()

    state = tmp_path / "c" / "state.json"
    state.write_text(json.dumps(dict(json.loads(state.read_text()), device="cuda:0")))
    moved, again = (Trainer.resume(tmp_path / "c", make, device="cpu") for _ in range(2))
    assert moved.resumed_from == torch.device("cuda", 0) and moved.reseeded
    assert not torch.equal(moved.generator.get_state(), saved)
    assert torch.equal(moved.generator.get_state(), again.generator.get_state())
    for trainer in (moved, again):
        trainer.train(100)
    assert torch.equal(moved.agent.actor.flat, again.agent.actor.flat)


def test_checkpoints_hold_cpu_tensors_and_a_trainer_lives_on_its_device(tmp_path):
    from safetensors.torch import load_file

    from ilflow_hub.sac import CPU, Trainer

    tiny = CPU.classic().replace(actor_hidden=(16, 16), critic_hidden=(16, 16), batch_size=16, learning_starts=20)
    trainer = Trainer(lambda: gym.make(ENV), tiny, seed=0, device="auto")
    trainer.train(40, checkpoint_dir=tmp_path / "c")
    device = resolve_device("auto")
    assert trainer.device == device == trainer.generator.device == trainer.buffer.obs.device
    assert trainer.agent.actor.flat.device == trainer.agent.critic_target.device == trainer.agent.log_alpha.device
    assert trainer.agent.actor.flat.device.type == device.type
    assert {t.device.type for t in load_file(str(tmp_path / "c" / "state.safetensors")).values()} == {"cpu"}
    assert trainer.agent.cpu_actor().flat.device.type == "cpu"


def test_train_flow_on_the_cpu_is_the_default():
    from ilflow_hub.flow import FlowConfig, train_flow

    rng = np.random.default_rng(0)
    s = rng.standard_normal((200, 3)).astype(np.float32)
    s_next = s + 0.1 * rng.standard_normal((200, 3)).astype(np.float32)
    config = FlowConfig(epochs=2, batch_size=64, hidden=(16, 16))
    default, history = train_flow(s, s_next, config, val=(s[:50], s_next[:50]), seed=3)
    on_cpu, history_cpu = train_flow(s, s_next, config, val=(s[:50], s_next[:50]), seed=3, device="cpu")
    assert default.state_dict().keys() == on_cpu.state_dict().keys()
    assert all(torch.equal(v, on_cpu.state_dict()[k]) for k, v in default.state_dict().items())
    assert history["train_ll"] == history_cpu["train_ll"] and history["val_ll"] == history_cpu["val_ll"]
    auto, _ = train_flow(s, s_next, config, seed=3, device="auto")
    # back on the CPU, where artifacts are written from
    assert {t.device.type for t in auto.state_dict().values()} == {"cpu"}
    with pytest.raises(IlflowError, match="^device must be one of auto, cpu, cuda or cuda:N, got 'tpu'$"):
        train_flow(s, s_next, config, device="tpu")


def test_reward_train_takes_the_device_records_it_and_refuses_a_missing_one(tmp_path):
    """`reward train --device`: cpu fits and is recorded; cuda on a CUDA-less machine is one line, nothing written."""
    import torch

    from ilflow_hub.demos.collect import collect

    collect("Pendulum-v1", 3, tmp_path / "demos", seed=0)
    base = ["reward", "train", "--dataset", str(tmp_path / "demos"), "--epochs", "2", "--no-contrast",
            "--calibrate-expert", "none"]
    proc = run_ilflow(base + ["--out", str(tmp_path / "r"), "--device", "cpu"], timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    config = json.loads((tmp_path / "r" / "ilflow_reward.json").read_text())
    assert config["training"]["device"] == "cpu"
    if not torch.cuda.is_available():
        proc = run_ilflow(base + ["--out", str(tmp_path / "g"), "--device", "cuda"], timeout=600)
        assert proc.returncode == 1 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
        assert "--device cuda: CUDA is not available" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
        assert not (tmp_path / "g").exists()
