"""Bench protocols beyond the defaults: a [sac] table's learner variant, and every shipped protocol."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from ilflow_hub.errors import IlflowError

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_a_protocols_sac_table_changes_every_trials_learner(tmp_path):
    """[sac] changes the preset of every method's trainer (here LayerNorm in the critics); each keeps
    its own discount, and IL-flOw trials still evaluate the averaged actors."""
    from ilflow_hub.bench import load_protocol, plan
    from ilflow_hub.bench.runner import run_cell, run_trial
    from ilflow_hub.imitation.config import ACTOR_EMA

    path = tmp_path / "p.toml"
    path.write_text('envs = "Pendulum-v1"\nmethods = ["contrast", "gaifo", "sac-env"]\ndemos = 2\nseeds = 0\n'
                    'steps = 300\neval_every = 300\neval_episodes = 1\nreward_epochs = 2\n'
                    '[sac]\ncritic_layer_norm = true\ncritic_hidden = [32, 32]\n')
    protocol = load_protocol(path)
    assert protocol.settings.sac == {"critic_layer_norm": True, "critic_hidden": [32, 32]}
    out = tmp_path / "bench"
    trials = plan(protocol)
    cell = run_cell(trials[0].data, protocol.settings, out)
    # an unfinished trial (killed at 150 steps) resumes without its config given again
    from ilflow_hub.experts.train import train_expert
    from ilflow_hub.sac.config import CPU

    sac_env = trials[-1]
    train_expert("Pendulum-v1", 150, sac_env.root(out), seed=0, config=CPU.replace(critic_layer_norm=True,
                 critic_hidden=(32, 32)), eval_every=300, eval_episodes=1, learning_starts=30, tensorboard=False,
                 device="cpu")
    gammas = {}
    for trial in trials:
        record = run_trial(trial, protocol.settings, out, cell)
        config = json.loads((trial.root(out) / "checkpoint" / "state.json").read_text())["config"]
        assert config["critic_layer_norm"] is True and config["critic_hidden"] == [32, 32], trial.method
        gammas[trial.method] = config["gamma"]
        assert record["final"]["normalized"] is not None
        if trial.method == "contrast":
            assert [a["rate"] for a in record["averaged_actors"]] == list(ACTOR_EMA)
    assert gammas == {"contrast": 0.99, "gaifo": 0.99, "sac-env": 0.99}
    # a rerun of a finished trial trains nothing and reports the same (its config is never passed again)
    last = trials[-1]
    assert run_trial(last, protocol.settings, out, cell) == record
    # a trial killed between run.json and its first checkpoint (what kill -9 leaves) starts again with
    # the protocol's [sac], not the bare preset
    for trial in trials:
        root = trial.root(out)
        run_json = (root / "run.json").read_bytes()
        shutil.rmtree(root)
        root.mkdir()
        (root / "run.json").write_bytes(run_json)
        run_trial(trial, protocol.settings, out, cell)
        config = json.loads((root / "checkpoint" / "state.json").read_text())["config"]
        assert config["critic_layer_norm"] is True and config["critic_hidden"] == [32, 32], trial.method


@pytest.mark.parametrize("table, message", [
    ("gamma = 0.9", "sac.gamma: is set by each method's trainer"),
    ("critic_widths = [8]", "sac.critic_widths: unknown SAC config field"),
    ("tau = 2.0", "sac.tau: 2.0 is not a valid value"),
])
def test_a_bad_sac_table_is_one_line_naming_the_key(tmp_path, table, message):
    from ilflow_hub.bench import load_protocol

    path = tmp_path / "p.toml"
    path.write_text(f'envs = "Pendulum-v1"\nmethods = ["contrast"]\ndemos = 2\nseeds = 0\nsteps = 300\n[sac]\n{table}\n')
    with pytest.raises(IlflowError, match=message):
        load_protocol(path)


@pytest.mark.parametrize("name", sorted(p.name for p in (REPO / "benchmarks" / "protocols").glob("*.toml")))
def test_every_shipped_protocol_reads_and_plans(name):
    from ilflow_hub.bench import load_protocol, plan

    protocol = load_protocol(REPO / "benchmarks" / "protocols" / name)
    assert plan(protocol) and protocol.name == name.removesuffix(".toml")
    for source in protocol.data:  # a shipped protocol's local data is in the repository
        for given in (source.dataset, source.reward):
            if given is not None and given.startswith("benchmarks/"):
                assert (REPO / given / "model.safetensors").is_file() or (REPO / given / "meta").is_dir(), given


def test_the_readmes_results_table_is_the_committed_benchs():
    """README's results section is generated from benchmarks/results/table1-cpu/bench.json, never edited."""
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, str(REPO / "benchmarks" / "readme_results.py"), "--check"],
                          capture_output=True, text=True, cwd=REPO)
    assert proc.returncode == 0, proc.stderr
