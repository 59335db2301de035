"""`ilflow demos collect`: rollouts become spec-conforming demo sets."""

from __future__ import annotations

import json

import numpy as np
import pytest
from inprocess import run_ilflow

from ilflow_hub.demos.collect import ResolvedPolicy, collect, collect_episodes
from ilflow_hub.demos.dataset import read_local
from ilflow_hub.demos.spec import dataset_violations
from ilflow_hub.errors import IlflowError


def test_random_policy_dataset_conforms_and_records_returns(tmp_path):
    out = collect("Pendulum-v1", 2, tmp_path / "rnd", random_policy=True, seed=3)
    assert dataset_violations(out) == []
    demos = read_local(out)
    meta = demos.meta
    assert meta["collection"]["method"] == "random" and meta["collection"]["seed"] == 3
    assert [ep.transitions for ep in demos.episodes] == [200, 200]
    for ep in demos.episodes:
        assert ep.env_return == pytest.approx(float(ep.rewards.sum()), rel=1e-5)
    assert meta["return_stats"]["count"] == 2


def test_same_seed_same_states(tmp_path):
    a = collect_episodes("InvertedPendulum-v5", 2, ResolvedPolicy(None, "random"), seed=7)
    b = collect_episodes("InvertedPendulum-v5", 2, ResolvedPolicy(None, "random"), seed=7)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.states, y.states)


def test_noise_range_draws_one_level_per_episode():
    def zero(obs, rng):
        return np.zeros(1, np.float32)

    eps = collect_episodes("Pendulum-v1", 4, ResolvedPolicy(zero, "zero"), noise_range=(0.0, 1.5), seed=0)
    levels = [ep.action_noise for ep in eps]
    assert len(set(levels)) == 4 and all(0.0 <= lv <= 1.5 for lv in levels)
    # noise reaches the actions (clipped to the bounds [-2, 2])
    assert np.abs(eps[0].actions).max() > 0 and np.abs(np.concatenate([e.actions for e in eps])).max() <= 2.0


def test_bad_arguments_write_nothing(tmp_path):
    with pytest.raises(IlflowError, match="not both"):
        collect("Pendulum-v1", 1, tmp_path / "o", action_noise=0.1, noise_range=(0, 1))
    with pytest.raises(IlflowError, match="NoSuchEnv"):
        collect("NoSuchEnv-v3", 1, tmp_path / "o", random_policy=True)
    with pytest.raises(IlflowError, match="missing-policy: no such file or directory"):
        collect("Pendulum-v1", 1, tmp_path / "o", expert=str(tmp_path / "missing-policy"))
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_builtin_inverted_pendulum_expert_returns_at_least_950_random_far_less(tmp_path):
    def cli(*args):
        proc = run_ilflow(["demos", "collect", *args, "--json"], cwd=tmp_path, timeout=600)
        assert proc.returncode == 0, proc.stderr
        return json.loads(proc.stdout)

    expert = cli("--env", "InvertedPendulum-v5", "--episodes", "10", "--out", "expert")
    random = cli("--env", "InvertedPendulum-v5", "--episodes", "10", "--out", "random", "--policy", "random")
    assert expert["return_stats"]["min"] >= 950, expert["return_stats"]
    assert random["return_stats"]["mean"] < 100, random["return_stats"]
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("local/expert", root=tmp_path / "expert", video_backend="pyav")
    assert ds.num_episodes == 10 and len(ds) == expert["frames"]


def test_progress_without_a_terminal_prints_milestone_lines(tmp_path):
    """Under nohup or a batch scheduler (stderr is a file) a run still reports how far it got."""
    proc = run_ilflow(["demos", "collect", "--env", "Pendulum-v1", "--episodes", "4", "--policy", "random", "--out", "d"],
                      cwd=tmp_path, timeout=300)
    assert proc.returncode == 0, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if "/4 (" in line]
    assert lines and lines[-1].split(": ", 1)[1].startswith("4/4 (100%)"), proc.stderr
    assert "return" in lines[-1]


def test_batched_rollouts_do_not_depend_on_how_many_run_at_once():
    """The audit's and calibration's rollouts run batched; an episode is the same at any width."""
    from ilflow_hub.demos.collect import collect_episodes_batched, resolve_expert
    from ilflow_hub.envs.registry import make_env
    from ilflow_hub.reward.audit import zero_policy

    env = make_env("Pendulum-v1")
    expert = resolve_expert("builtin", "Pendulum-v1", env)
    env.close()
    calls = []
    batch_act = expert.act_batch
    expert.act_batch = lambda obs: calls.append(len(obs)) or batch_act(obs)
    for policy, kwargs in ((ResolvedPolicy(None, "random"), {}), (expert, {"noise_range": (0.0, 1.5)}),
                           (zero_policy(1), {"action_noise": 0.5})):
        one = collect_episodes_batched("Pendulum-v1", 5, policy, seed=7, width=1, **kwargs)
        many = collect_episodes_batched("Pendulum-v1", 5, policy, seed=7, width=5, **kwargs)
        assert [ep.seed for ep in many] == [7, 8, 9, 10, 11]
        for a, b in zip(one, many):
            assert a.action_noise == b.action_noise and len(a.states) == 201
            if policy is expert:  # a batched matmul rounds differently from a one-row call; chaos grows it
                np.testing.assert_allclose(a.states[:10], b.states[:10], atol=1e-4)
            else:
                np.testing.assert_array_equal(a.states, b.states)
        if "noise_range" in kwargs:
            levels = [ep.action_noise for ep in many]
            assert len(set(levels)) == 5 and all(0.0 <= lv <= 1.5 for lv in levels)
    assert calls == [1] * 1000 + [5] * 200  # one policy call per step, all running episodes in it
    # a different seed is different data
    other = collect_episodes_batched("Pendulum-v1", 5, ResolvedPolicy(None, "random"), seed=8, width=5)
    assert not np.allclose(other[0].states, collect_episodes_batched(
        "Pendulum-v1", 5, ResolvedPolicy(None, "random"), seed=7, width=5)[0].states)
