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


@pytest.mark.slow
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


@pytest.mark.slow
@pytest.mark.parametrize("env_id", ["Ant-v5", "Hopper-v5"])
def test_a_bundled_locomotion_expert_earns_its_recorded_return(env_id):
    """Its first evaluation episode, replayed from the recorded seed, earns the return the manifest's figures
    come from (MuJoCo and the policy are deterministic), and that is far above random."""
    from ilflow_hub.policy.artifact import evaluate_policy

    env = make_env(env_id)
    policy = load_policy(builtin_expert(env_id), env)
    recorded = policy.config["evaluation"]
    replay = evaluate_policy(policy, env, episodes=1, seed=recorded["seeds"][0])
    env.close()
    assert replay["returns"][0] == pytest.approx(recorded["returns"][0], rel=1e-4)
    assert replay["lengths"][0] == recorded["lengths"][0]
    assert manifest()["experts"][env_id]["return_mean"] > 10 * abs(manifest()["experts"][env_id]["random_return_mean"])


@pytest.mark.slow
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


@pytest.mark.slow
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


# ── Stable-Baselines3 experts: a model.save() .zip, read without unpickling ──

def _sb3(algo: str, **kwargs):
    import stable_baselines3

    return getattr(stable_baselines3, algo)("MlpPolicy", "Pendulum-v1", seed=0, device="cpu", **kwargs)


@pytest.fixture(scope="module")
def sb3_zips(tmp_path_factory):
    """SB3 SAC and PPO (default MlpPolicy) trained a few hundred steps on Pendulum-v1, saved by model.save()."""
    out = tmp_path_factory.mktemp("sb3")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        _sb3("SAC", learning_starts=100).learn(300).save(out / "sac.zip")
        _sb3("PPO", n_steps=128, batch_size=64, n_epochs=2).learn(256).save(out / "ppo.zip")
    finally:
        torch.set_num_threads(threads)
    return {"SAC": out / "sac.zip", "PPO": out / "ppo.zip"}


def _collect_cli(cwd, *args):
    from inprocess import run_ilflow

    return run_ilflow(["demos", "collect", *args], cwd=cwd, timeout=600)


@pytest.mark.parametrize("algo", ["SAC", "PPO"])
@pytest.mark.slow
def test_demos_collected_from_an_sb3_zip_act_as_sb3_predicts(algo, sb3_zips, tmp_path):
    """The check a user relies on: each recorded action is SB3's model.predict(obs, deterministic=True)."""
    import stable_baselines3

    from ilflow_hub.demos.dataset import read_local

    proc = _collect_cli(tmp_path, "--env", "Pendulum-v1", "--episodes", "2", "--expert", str(sb3_zips[algo]),
                        "--out", "demos", "--json")
    assert proc.returncode == 0, proc.stderr
    demos = read_local(tmp_path / "demos")
    assert f"Stable-Baselines3 {stable_baselines3.__version__}" in demos.meta["collection"]["policy"]
    model = getattr(stable_baselines3, algo).load(sb3_zips[algo], device="cpu")
    for ep in demos.episodes:
        expected = np.stack([model.predict(obs, deterministic=True)[0] for obs in ep.states[:-1]])
        np.testing.assert_array_equal(ep.actions.reshape(expected.shape), expected)


@pytest.mark.parametrize("algo, kwargs", [
    ("TD3", {"learning_starts": 50, "policy_kwargs": {"net_arch": [32, 32]}}),
    ("DDPG", {"learning_starts": 50, "policy_kwargs": {"net_arch": [16]}}),
    ("A2C", {"n_steps": 16}),
    ("PPO", {"n_steps": 64, "batch_size": 32, "n_epochs": 1,
             "policy_kwargs": {"net_arch": [24], "activation_fn": torch.nn.ReLU}}),
    ("SAC", {"learning_starts": 50, "policy_kwargs": {"net_arch": [], "activation_fn": torch.nn.Tanh}}),
])
def test_sb3_policies_act_as_predict_for_one_observation_and_for_a_batch(algo, kwargs, tmp_path):
    from ilflow_hub.experts import load_sb3_policy

    model = _sb3(algo, **kwargs).learn(100)
    model.save(tmp_path / "model.zip")
    env = make_env("Pendulum-v1")
    policy = load_sb3_policy(tmp_path / "model.zip", env)
    activation = kwargs.get("policy_kwargs", {}).get("activation_fn")
    assert policy.activation == (activation.__name__ if activation else "Tanh" if algo in ("A2C", "PPO") else "ReLU")
    obs = np.stack([env.observation_space.sample() for _ in range(64)]) * 3  # also beyond the bounds PPO clips to
    np.testing.assert_allclose(policy.act(obs), model.predict(obs, deterministic=True)[0], rtol=0, atol=1e-6)
    for o in obs[:8]:
        np.testing.assert_array_equal(policy.act(o), model.predict(o, deterministic=True)[0])


@pytest.mark.slow
def test_a_pickle_bomb_zip_is_refused_and_its_payload_never_runs(sb3_zips, tmp_path):
    import io
    import os
    import zipfile

    marker = tmp_path / "payload-ran"

    class Bomb:
        def __reduce__(self):
            return os.mkdir, (str(marker),)

    buf = io.BytesIO()
    torch.save({"actor.mu.weight": Bomb()}, buf)
    _rewrite_zip(sb3_zips["SAC"], tmp_path / "bomb.zip", {"policy.pth": buf.getvalue()})
    proc = _collect_cli(tmp_path, "--env", "Pendulum-v1", "--episodes", "1", "--expert", "bomb.zip", "--out", "demos")
    assert proc.returncode == 1 and proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert "bomb.zip:policy.pth: holds pickled objects other than tensors" in proc.stderr
    assert not marker.exists() and not (tmp_path / "demos").exists()
    torch.load(io.BytesIO(buf.getvalue()), weights_only=False)  # the control: unpickled, the payload runs
    assert marker.is_dir()


@pytest.mark.slow
def test_an_sb3_expert_for_another_env_is_refused_in_one_line(sb3_zips, tmp_path):
    proc = _collect_cli(tmp_path, "--env", "InvertedPendulum-v5", "--episodes", "1", "--expert",
                        str(sb3_zips["SAC"]), "--out", "demos")
    assert proc.returncode == 1 and proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert f"{sb3_zips['SAC']}: trained on observations of shape (3,), the env's are (4,); this expert is for " \
           "another env" in proc.stderr
    assert not (tmp_path / "demos").exists()


def _rewrite_zip(src, dst, replace=None, drop=()):
    """A copy of the zip ``src`` with members replaced (name → bytes) or dropped."""
    import zipfile

    replace = replace or {}
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for name in zin.namelist():
            if name not in drop:
                zout.writestr(name, replace.get(name, zin.read(name)))
    return dst


def _saved(state: dict) -> bytes:
    import io

    buf = io.BytesIO()
    torch.save(state, buf)
    return buf.getvalue()


def _edited_data(src, edit) -> bytes:
    import zipfile

    data = json.loads(zipfile.ZipFile(src).read("data"))
    edit(data)
    return json.dumps(data).encode()


def _sac_state(src) -> dict:
    import io
    import zipfile

    return torch.load(io.BytesIO(zipfile.ZipFile(src).read("policy.pth")), weights_only=True)


@pytest.mark.parametrize("case, message", [
    ("not a zip", "not a readable zip archive"),
    ("no policy.pth", "no policy.pth inside; not a Stable-Baselines3 model.save() file"),
    ("cnn", "policy.pth: has a CNN or custom features extractor (actor.features_extractor.cnn.0.weight)"),
    ("dqn", "policy.pth: not the weights of an SB3 MlpPolicy of SAC, TD3/DDPG or PPO/A2C"),
    ("extra layer", "policy.pth: unexpected tensors ['actor.extra.weight']"),
    ("layer norm", "policy.pth: actor.latent_pi is not a chain of Linear layers with activations between "
                   "(layers at [0, 1, 2])"),
    ("nan", "policy.pth: tensors ['actor.mu.weight'] hold NaN or inf"),
    ("gsde", "trained with gSDE (use_sde=True); not supported"),
    ("activation", "activation_fn <class 'mymodule.Swish'> is not supported"),
    ("contrib", "its policy class is from sb3_contrib.tqc.policies"),
    ("dict obs", "its observation_space is <class 'gymnasium.spaces.dict.Dict'>; only flat Box spaces"),
    ("bounds", "trained with action bounds low=[-1.], the env's are [-2.]"),
    ("weights only", "policy.pth: actor.latent_pi.0 takes 3 inputs where 4 arrive"),
    ("vecnormalize", "vecnormalize.pkl: VecNormalize statistics beside model.zip are a pickle and are not supported"),
])
@pytest.mark.slow
def test_what_is_not_an_sb3_mlp_policy_is_refused_in_one_line(case, message, sb3_zips, tmp_path):
    from ilflow_hub.experts import load_sb3_policy

    src, path, env = sb3_zips["SAC"], tmp_path / "model.zip", make_env("Pendulum-v1")
    state = _sac_state(src)

    def data_edit(edit):
        return _rewrite_zip(src, path, {"data": _edited_data(src, edit)})

    if case == "not a zip":
        path.write_text("hello")
    elif case == "no policy.pth":
        _rewrite_zip(src, path, drop=("policy.pth",))
    elif case == "cnn":
        _rewrite_zip(src, path, {"policy.pth": _saved({**state, "actor.features_extractor.cnn.0.weight":
                                                       torch.zeros(32, 3, 8, 8)})})
    elif case == "dqn":
        _rewrite_zip(src, path, {"policy.pth": _saved({"q_net.q_net.0.weight": torch.zeros(64, 3)})})
    elif case == "extra layer":
        _rewrite_zip(src, path, {"policy.pth": _saved({**state, "actor.extra.weight": torch.zeros(1)})})
    elif case == "layer norm":
        _rewrite_zip(src, path, {"policy.pth": _saved({**state, "actor.latent_pi.1.weight": torch.ones(256),
                                                       "actor.latent_pi.1.bias": torch.zeros(256)})})
    elif case == "nan":
        _rewrite_zip(src, path, {"policy.pth": _saved({**state, "actor.mu.weight": state["actor.mu.weight"] * np.nan})})
    elif case == "gsde":
        data_edit(lambda d: d.update(use_sde=True))
    elif case == "activation":
        data_edit(lambda d: d.update(policy_kwargs={":type:": "<class 'dict'>", ":serialized:": "gAR9lC4=",
                                                    "activation_fn": "<class 'mymodule.Swish'>"}))
    elif case == "contrib":
        data_edit(lambda d: d["policy_class"].update(__module__="sb3_contrib.tqc.policies"))
    elif case == "dict obs":
        data_edit(lambda d: d["observation_space"].update({":type:": "<class 'gymnasium.spaces.dict.Dict'>"}))
    elif case == "bounds":
        data_edit(lambda d: d["action_space"].update(low="[-1.]", high="[1.]"))
    elif case == "weights only":  # no spaces in data: the weights' shapes still say which env
        data_edit(lambda d: [d.pop(k) for k in ("observation_space", "action_space")])
        env = make_env("InvertedPendulum-v5")
    elif case == "vecnormalize":
        _rewrite_zip(src, path)
        (tmp_path / "vecnormalize.pkl").write_bytes(b"\x80\x04N.")
    with pytest.raises(IlflowError) as e:
        load_sb3_policy(path, env)
    assert message in str(e.value) and "\n" not in str(e.value)
    assert str(path if case != "vecnormalize" else tmp_path / "vecnormalize.pkl") in str(e.value)


def test_a_td3_expert_cannot_act_stochastically(tmp_path):
    from ilflow_hub.demos.collect import resolve_expert

    _sb3("TD3", learning_starts=50, policy_kwargs={"net_arch": [8]}).learn(60).save(tmp_path / "td3.zip")
    with pytest.raises(IlflowError, match="td3.zip: a TD3/DDPG policy is deterministic; drop --stochastic"):
        resolve_expert(str(tmp_path / "td3.zip"), "Pendulum-v1", make_env("Pendulum-v1"), deterministic=False)


@pytest.mark.slow
def test_a_stochastic_sb3_expert_draws_within_the_bounds(sb3_zips):
    from ilflow_hub.experts import load_sb3_policy

    env = make_env("Pendulum-v1")
    obs = np.stack([env.observation_space.sample() for _ in range(32)])
    for path in sb3_zips.values():
        policy = load_sb3_policy(path, env)
        a = policy.act(obs, deterministic=False, rng=np.random.default_rng(0))
        assert a.shape == (32, 1) and np.all(np.abs(a) <= 2.0) and not np.allclose(a, policy.act(obs))
        np.testing.assert_array_equal(a, policy.act(obs, deterministic=False, rng=np.random.default_rng(0)))
