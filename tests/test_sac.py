"""SAC engine: the horizon rule, the buffer, learning, determinism and kill/resume."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from ilflow_hub.envs import TimeToHorizon
from ilflow_hub.errors import IlflowError
from ilflow_hub.sac import CPU, PAPER, SAC, Batch, ReplayBuffer, SACConfig, Trainer, bootstrap_mask, preset, td_target

REPO = Path(__file__).resolve().parents[1]
TINY = CPU.classic().replace(
    actor_hidden=(32, 32), critic_hidden=(32, 32), batch_size=32, buffer_size=2_000, learning_starts=50
)


def pendulum() -> gym.Env:
    return gym.make("Pendulum-v1")


# -- config -------------------------------------------------------------------------


def test_paper_preset_is_the_paper_table():
    assert (PAPER.alpha, PAPER.autotune_alpha, PAPER.tau) == (0.1, False, 5e-4)
    assert (PAPER.actor_hidden, PAPER.actor_activation) == ((512, 512), "tanh")
    assert (PAPER.critic_hidden, PAPER.critic_activation) == ((1024, 1024), "relu")
    assert PAPER.actor_lr == PAPER.critic_lr == 3e-4
    assert PAPER.finite_horizon and PAPER.gamma == 1.0
    assert preset("CPU") is CPU and CPU.actor_hidden == (256, 256)


def test_config_rejects_bad_gamma_and_unknown_preset():
    for bad in (0.0, 1.5):
        with pytest.raises(IlflowError, match="gamma"):
            SACConfig(gamma=bad)
    assert SACConfig(gamma=0.99).finite_horizon  # discounted inside the horizon: still no bootstrap past T
    with pytest.raises(IlflowError, match="unknown"):
        preset("fast")
    assert SACConfig.from_dict(CPU.classic().to_dict()) == CPU.classic()


# -- the horizon rule ---------------------------------------------------------------


def test_bootstrap_mask_rule_per_mode():
    terminated = np.array([False, True, False, True])
    truncated = np.array([False, False, True, True])
    assert bootstrap_mask(terminated, truncated, finite_horizon=False).tolist() == [1, 0, 1, 0]
    assert bootstrap_mask(terminated, truncated, finite_horizon=True).tolist() == [1, 0, 0, 0]


def test_td_target_never_bootstraps_past_the_horizon():
    rewards = torch.tensor([1.0, 2.0, 3.0])
    next_value = torch.tensor([100.0, 100.0, 100.0])
    target = td_target(rewards, torch.tensor([1.0, 0.0, 0.0]), 1.0, next_value)
    assert target.tolist() == [101.0, 2.0, 3.0]


def _fill(config: SACConfig, horizon: int, steps: int) -> Trainer:
    trainer = Trainer(lambda: TimeToHorizon(pendulum(), horizon), config.replace(learning_starts=steps), seed=0)
    for _ in range(steps):
        trainer.step()
    return trainer


def test_finite_horizon_stores_the_horizon_as_terminal_and_classic_does_not():
    horizon, steps = 7, 30
    finite = _fill(TINY.replace(finite_horizon=True, gamma=1.0), horizon, steps)
    n = finite.buffer.size
    time_left = finite.buffer.next_obs[:n, -1]
    at_horizon = time_left == 0
    assert at_horizon.sum() == steps // horizon
    assert torch.all(finite.buffer.bootstrap[:n][at_horizon] == 0)
    assert torch.all(finite.buffer.bootstrap[:n][~at_horizon] == 1)
    # time left decreases by 1/T along an episode and restarts at 1 after the horizon
    assert torch.allclose(finite.buffer.obs[:horizon, -1], 1 - torch.arange(horizon) / horizon)

    classic = _fill(TINY, horizon, steps)
    assert torch.all(classic.buffer.bootstrap[:n] == 1)  # a time limit is not a terminal there


@pytest.mark.slow
def test_update_target_uses_reward_only_where_bootstrap_is_zero():
    """Through the real update: with zero bootstrap the critic regresses on r alone."""

    def fitted_error(bootstrap: float) -> float:
        torch.manual_seed(0)
        config = TINY.replace(finite_horizon=True, gamma=1.0, critic_lr=1e-2, tau=1.0)
        agent = SAC(3, 1, config, torch.Generator().manual_seed(0))
        obs, actions = torch.randn(64, 3), torch.rand(64, 1) * 2 - 1
        rewards = torch.linspace(-1, 1, 64)
        batch = Batch(obs, actions, rewards, torch.randn(64, 3), torch.full((64,), bootstrap))
        for _ in range(500):
            agent.update(batch)
        return (agent.critic.q(obs, actions).detach() - rewards).abs().mean().item()

    assert fitted_error(0.0) < 0.05
    assert fitted_error(1.0) > 0.3  # bootstrapping adds V(s') and the entropy bonus


# -- buffer -------------------------------------------------------------------------


def test_buffer_labels_in_chunks_and_samples_only_labeled_rows():
    buf = ReplayBuffer(10, 2, 1)
    calls = []

    def reward_fn(s, a, s_next):
        calls.append(len(s))
        return s_next[:, 0] * 10

    for i in range(13):  # wraps around the ring
        obs = np.full((1, 2), i, dtype=np.float64)
        buf.add(obs, torch.zeros(1, 1), None, obs + 0.5, np.ones(1, dtype=np.float32))
    with pytest.raises(ValueError, match="no labeled"):
        buf.sample(4, torch.Generator())
    assert buf.label(reward_fn, chunk=4) == 10
    assert calls == [4, 4, 2]
    assert torch.equal(buf.rewards, buf.next_obs[:, 0] * 10)
    buf.add(np.full((1, 2), 99.0), torch.zeros(1, 1), None, np.full((1, 2), 99.5), np.ones(1, dtype=np.float32))
    batch = buf.sample(500, torch.Generator().manual_seed(0))
    assert 99.0 not in batch.obs  # the new row has no reward yet
    assert set(batch.obs[:, 0].tolist()) == set(range(4, 13))


def test_reward_fn_labels_transitions_and_the_agent_trains_on_them():
    seen = []

    def reward_fn(s, a, s_next):
        seen.append(len(s))
        return -s_next[:, 0]

    config = TINY.replace(label_every=25, learning_starts=40)
    trainer = Trainer(pendulum, config, seed=0, reward_fn=reward_fn)
    trainer.train(120)
    assert sum(seen) == trainer.buffer.added - trainer.buffer.unlabeled
    assert max(seen) <= 40 and trainer.buffer.unlabeled < 25
    n = trainer.buffer.labeled
    assert torch.equal(trainer.buffer.rewards[:n], -trainer.buffer.next_obs[:n, 0])
    assert trainer.updates == 120 - 40 + 1


# -- learning and determinism ---------------------------------------------------------


@pytest.mark.slow
def test_sac_learns_pendulum():
    """From random behaviour (about -1200) to clearly better within a few thousand steps."""
    config = CPU.classic().replace(
        actor_hidden=(64, 64), critic_hidden=(64, 64), learning_starts=500, buffer_size=5_000, critic_lr=1e-3, actor_lr=1e-3
    )
    trainer = Trainer(pendulum, config, seed=0)
    before = trainer.evaluate(5).mean
    trainer.train(3_500)
    after = trainer.evaluate(5).mean
    assert after > before + 400, (before, after)
    assert after > -800, after


def _all_tensors(directory: Path) -> dict[str, torch.Tensor]:
    return load_file(str(directory / "state.safetensors"))


def test_same_seed_same_run(tmp_path):
    for name in ("a", "b"):
        Trainer(pendulum, TINY, seed=3, num_envs=2).train(150, checkpoint_dir=tmp_path / name)
    a, b = _all_tensors(tmp_path / "a"), _all_tensors(tmp_path / "b")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    other = Trainer(pendulum, TINY, seed=4)
    other.train(150)
    assert not torch.equal(other.agent.actor.flat.detach(), a["actor"])


RESUME = """
import json, sys, gymnasium as gym
from ilflow_hub.sac import SACConfig, Trainer
ckpt, total = sys.argv[1], int(sys.argv[2])
make = lambda: gym.make("Pendulum-v1")
if len(sys.argv) > 3:  # a fresh run with periodic checkpoints, to be killed
    config = SACConfig.from_dict(json.loads(sys.argv[4]))
    Trainer(make, config, seed=5, num_envs=2).train(total, checkpoint_dir=ckpt, checkpoint_every=int(sys.argv[3]))
else:
    Trainer.resume(ckpt, make).train(total, checkpoint_dir=ckpt)
"""


def _python(*args: str, **kwargs) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.Popen([sys.executable, "-c", RESUME, *args], cwd=REPO, env=env, **kwargs)


def _speed_reward(s, a, s_next):
    return -s_next[:, 2].abs()


@pytest.mark.parametrize("reward_fn", [None, _speed_reward], ids=["env_reward", "reward_fn"])
def test_resume_mid_episode_continues_bit_exactly(tmp_path, reward_fn):
    """Checkpoint mid-episode, rebuild from the files alone, finish: same bits as one run."""
    total, k = 260, 137
    config = TINY.replace(label_every=30)
    events = {"reference": [], "resumed": []}

    def logged(into):  # the "train" events' averages (not their wall-clock rates)
        return lambda e: e.get("kind") == "train" and into.append({k: v for k, v in e.items()
                                                                   if k != "env_steps_per_s"})

    reference = Trainer(pendulum, config, seed=7, num_envs=2, reward_fn=reward_fn, log_every=50)
    reference.train(total, checkpoint_dir=tmp_path / "reference", callback=logged(events["reference"]))
    first = Trainer(pendulum, config, seed=7, num_envs=2, reward_fn=reward_fn, log_every=50)
    first.train(k, checkpoint_dir=tmp_path / "resumed", callback=logged(events["resumed"]))
    del first
    resumed = Trainer.resume(tmp_path / "resumed", pendulum, reward_fn=reward_fn)
    resumed.log_every = 50
    assert resumed.env_steps == k + 1 and resumed.ep_start.tolist() != [k + 1] * 2
    resumed.train(total, checkpoint_dir=tmp_path / "resumed", callback=logged(events["resumed"]))
    ref, got = _all_tensors(tmp_path / "reference"), _all_tensors(tmp_path / "resumed")
    assert ref.keys() == got.keys()
    assert [k for k in ref if not torch.equal(ref[k], got[k])] == []
    # the checkpoint (at 138, between two log points) carried the open interval: the same averages
    assert events["resumed"] == events["reference"] and len(events["reference"]) >= 4


@pytest.mark.slow
def test_killed_run_resumes_bit_exactly(tmp_path):
    """Kill a run at an arbitrary moment, resume its last checkpoint in a fresh process, compare."""
    total = 400
    reference = tmp_path / "reference"
    Trainer(pendulum, TINY, seed=5, num_envs=2).train(total, checkpoint_dir=reference)

    ckpt = tmp_path / "killed"
    proc = _python(str(ckpt), str(total), "46", json.dumps(TINY.to_dict()))  # 46 steps: checkpoints fall mid-episode
    deadline = time.time() + 60
    while not (ckpt / "state.json").exists() and time.time() < deadline:
        time.sleep(0.05)
    time.sleep(0.3)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    killed_at = json.loads((ckpt / "state.json").read_text())["env_steps"]
    assert 0 < killed_at < total, "the run must be killed before it finished"
    assert _python(str(ckpt), str(total)).wait() == 0

    ref, got = _all_tensors(reference), _all_tensors(ckpt)
    assert ref.keys() == got.keys()
    different = [k for k in ref if not torch.equal(ref[k], got[k])]
    assert not different, f"resumed from step {killed_at}, differs in {different}"


def test_resume_refuses_a_different_env_and_a_corrupt_checkpoint(tmp_path):
    Trainer(pendulum, TINY, seed=0).train(60, checkpoint_dir=tmp_path / "c")
    with pytest.raises(IlflowError, match="trained on Pendulum-v1"):
        Trainer.resume(tmp_path / "c", lambda: gym.make("MountainCarContinuous-v0"))
    (tmp_path / "c" / "state.safetensors").write_bytes(b"garbage")
    with pytest.raises(IlflowError, match="corrupt"):
        Trainer.resume(tmp_path / "c", pendulum)


def test_evaluation_scores_env_and_learned_reward_and_reports_h():
    from ilflow_hub.envs import imitation_reward_fn, make_imitation_env

    make = lambda: make_imitation_env("Pendulum-v1", h_max=4.5, horizon=20)  # noqa: E731
    reward_fn = imitation_reward_fn(make(), lambda s, h, s_next: -h)
    config = TINY.replace(finite_horizon=True, gamma=1.0)
    trainer = Trainer(make, config, seed=0, reward_fn=reward_fn)
    trainer.train(80)
    result = trainer.evaluate(2)
    assert result.lengths == [20, 20]
    assert result.mean_h is not None and 0.0 <= result.mean_h <= 4.5
    assert sum(result.learned_returns) == pytest.approx(-40 * result.mean_h, rel=1e-4)  # reward = -h per step


def test_alpha_gradient_in_closed_form_matches_autograd_and_moves_alpha_towards_the_target():
    config = TINY.replace(autotune_alpha=True, alpha_lr=1e-2)
    agent = SAC(3, 2, config, torch.Generator().manual_seed(0))
    log_pi = torch.randn(64)
    log_alpha = agent.log_alpha.detach().clone().requires_grad_(True)
    (-(log_alpha.exp() * (log_pi + agent.target_entropy)).mean()).backward()
    closed = -log_alpha.detach().exp() * (log_pi + agent.target_entropy).mean()
    assert torch.allclose(log_alpha.grad, closed)

    batch = Batch(torch.randn(64, 3), torch.rand(64, 2) * 2 - 1, torch.zeros(64), torch.randn(64, 3), torch.ones(64))
    before = agent.log_alpha.item()
    agent.update(batch)  # a fresh policy's entropy is far above the target -2, so α must shrink
    assert agent.log_alpha.item() < before


def test_buffer_grows_on_load_keeping_every_row_in_write_order():
    gen = torch.Generator().manual_seed(0)
    for added in (5, 8, 13):  # not full, exactly full, wrapped
        small = ReplayBuffer(8, 2, 1)
        for g in range(added):
            small.add(np.full((1, 2), g, np.float32), torch.full((1, 1), float(g)), np.array([float(g)]),
                      np.full((1, 2), g + 1, np.float32), np.ones(1))
        tensors, meta = small.state_dict()
        big = ReplayBuffer(20, 2, 1)
        big.load_state_dict(tensors, meta)
        kept = list(range(max(0, added - 8), added))
        assert big.size == len(kept) and big.added == added
        assert big.rewards[big.rows_of(kept[0], len(kept))].tolist() == [float(g) for g in kept]
        assert set(big.sample(256, gen).rewards.tolist()) == {float(g) for g in kept}
        with pytest.raises(IndexError):
            big.rows_of(kept[0] - 1, 1) if kept[0] else big.rows_of(added, 1)
        with pytest.raises(ValueError, match="can grow, not shrink"):
            ReplayBuffer(4, 2, 1).load_state_dict(tensors, meta)


def test_trainer_leaves_the_callers_torch_state_alone(tmp_path):
    """Constructors, training and resuming change neither torch's thread count nor its global RNG."""
    tiny = CPU.replace(actor_hidden=(8, 8), critic_hidden=(8, 8), batch_size=16, learning_starts=20, num_threads=1)
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        torch.manual_seed(123)
        rng = torch.get_rng_state()
        trainer = Trainer(lambda: gym.make("Pendulum-v1"), tiny, seed=0)
        trainer.train(40, checkpoint_dir=tmp_path / "ckpt")
        Trainer.resume(tmp_path / "ckpt", lambda: gym.make("Pendulum-v1"))
        assert torch.get_num_threads() == 2
        assert torch.equal(torch.get_rng_state(), rng)
        # and the init is still a function of the seed alone
        again = Trainer(lambda: gym.make("Pendulum-v1"), tiny, seed=0)
        fresh = Trainer(lambda: gym.make("Pendulum-v1"), tiny, seed=0)
        assert torch.equal(again.agent.actor.flat, fresh.agent.actor.flat)
    finally:
        torch.set_num_threads(threads)


@pytest.mark.parametrize("actor_activation, critic_activation, autotune, layer_norm",
                         [("relu", "relu", True, False), ("tanh", "relu", False, False), ("tanh", "tanh", True, False),
                          ("relu", "relu", True, True), ("tanh", "tanh", False, True)])
def test_hand_written_update_equals_autograd_in_float64(actor_activation, critic_activation, autotune, layer_norm):
    """SAC.update (the networks' own backward) against SAC.update_autograd: same gradients,
    hence the same parameters, optimizer states, α and target after several steps."""
    previous = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    try:
        config = SACConfig(actor_hidden=(32, 24), critic_hidden=(40, 16), actor_activation=actor_activation,
                           critic_activation=critic_activation, autotune_alpha=autotune, alpha=0.2,
                           critic_layer_norm=layer_norm)
        agents = []
        for _ in range(2):
            torch.manual_seed(0)
            agents.append(SAC(5, 3, config, torch.Generator().manual_seed(1)))
        manual, reference = agents
        data = torch.Generator().manual_seed(2)
        for _ in range(4):
            b = Batch(torch.randn(64, 5, generator=data), torch.rand(64, 3, generator=data) * 2 - 1,
                      torch.randn(64, generator=data), torch.randn(64, 5, generator=data),
                      (torch.rand(64, generator=data) > 0.2).double())
            got, want = manual.update(b), reference.update_autograd(b)
            for key in want:
                torch.testing.assert_close(got[key], want[key], rtol=1e-10, atol=1e-12)
        for name in ("actor", "critic"):
            a, r = getattr(manual, name).flat, getattr(reference, name).flat
            assert a.dtype == torch.float64
            torch.testing.assert_close(a, r, rtol=1e-10, atol=1e-12)
        torch.testing.assert_close(manual.critic_target, reference.critic_target, rtol=1e-10, atol=1e-12)
        torch.testing.assert_close(manual.log_alpha, reference.log_alpha, rtol=1e-10, atol=1e-12)
        for opt in ("actor_optimizer", "critic_optimizer"):
            sa, sr = getattr(manual, opt).state_dict()["state"][0], getattr(reference, opt).state_dict()["state"][0]
            torch.testing.assert_close(sa["exp_avg_sq"], sr["exp_avg_sq"], rtol=1e-9, atol=1e-14)
    finally:
        torch.set_default_dtype(previous)


# -- averaged actors (SACConfig.actor_ema) --------------------------------------------


def test_averaged_actors_change_nothing_the_run_learns(tmp_path):
    """Tracking averages of the actor leaves every trained tensor and the random stream as they
    were: the averages are evaluated, never trained or acted with in training."""
    plain = Trainer(pendulum, TINY, seed=3, num_envs=2)
    plain.train(180, checkpoint_dir=tmp_path / "plain")
    averaged = Trainer(pendulum, TINY.replace(actor_ema=(0.05, 0.5)), seed=3, num_envs=2)
    averaged.train(180, checkpoint_dir=tmp_path / "averaged")
    a, b = _all_tensors(tmp_path / "plain"), _all_tensors(tmp_path / "averaged")
    assert sorted(set(b) - set(a)) == ["actor_ema.0", "actor_ema.1"]
    assert [k for k in a if not torch.equal(a[k], b[k])] == []
    # each average has moved off the initial actor towards the trained one, the faster rate closer
    initial = Trainer(pendulum, TINY, seed=3, num_envs=2).agent.actor_params
    trained = a["actor"]
    slow, fast = b["actor_ema.0"], b["actor_ema.1"]
    assert not torch.equal(slow, initial) and not torch.equal(slow, trained)
    assert (fast - trained).norm() < (slow - trained).norm() < (initial - trained).norm()
    obs = np.zeros(plain.obs_dim, dtype=np.float32)
    assert not np.array_equal(averaged.act(obs, params=averaged.agent.actor_emas[0]), averaged.act(obs))


def test_averaged_actor_is_the_polyak_recursion_of_the_actor_steps():
    """After each update, average ← average + rate · (actor − average), from the initial actor."""
    config = TINY.replace(actor_ema=(0.1,))
    agent = SAC(3, 1, config, torch.Generator().manual_seed(0))
    expected = agent.actor_params.clone()
    rng = torch.Generator().manual_seed(1)
    for _ in range(5):
        batch = Batch(torch.randn(32, 3, generator=rng), torch.rand(32, 1, generator=rng) * 2 - 1,
                      torch.randn(32, generator=rng), torch.randn(32, 3, generator=rng), torch.ones(32))
        agent.update(batch)
        expected = expected + 0.1 * (agent.actor_params - expected)
    torch.testing.assert_close(agent.actor_emas[0], expected)
    exported = agent.cpu_actor(agent.actor_emas[0])
    assert exported is not agent.actor and torch.equal(exported.flat.detach(), agent.actor_emas[0])
    assert not torch.equal(agent.actor.flat.detach(), agent.actor_emas[0])  # the trained actor is untouched


def test_averaged_actors_resume_bit_exactly_and_old_configs_track_none(tmp_path):
    config = TINY.replace(actor_ema=(0.01,))
    reference = Trainer(pendulum, config, seed=2)
    reference.train(200, checkpoint_dir=tmp_path / "reference")
    Trainer(pendulum, config, seed=2).train(90, checkpoint_dir=tmp_path / "resumed")
    Trainer.resume(tmp_path / "resumed", pendulum).train(200, checkpoint_dir=tmp_path / "resumed")
    ref, got = _all_tensors(tmp_path / "reference"), _all_tensors(tmp_path / "resumed")
    assert torch.equal(ref["actor_ema.0"], got["actor_ema.0"])
    old = {k: v for k, v in TINY.to_dict().items() if k != "actor_ema"}  # a config written before averages
    assert SACConfig.from_dict(old).actor_ema == ()
    with pytest.raises(IlflowError, match="actor_ema: 1.0 is outside"):
        TINY.replace(actor_ema=(1.0,))


def test_critic_layer_norm_is_torchs_layer_norm_before_each_hidden_activation():
    from ilflow_hub.sac.networks import TwinCritic

    torch.manual_seed(0)
    critic = TwinCritic(4, 2, (16, 8), "relu", layer_norm=True)
    obs, act = torch.randn(10, 4), torch.rand(10, 2) * 2 - 1
    x = torch.cat([obs, act], -1)
    expected = []
    for k in range(2):  # each critic as nn.Linear / nn.LayerNorm(elementwise_affine=False) / ReLU
        h = x
        layers = critic.layers(critic.flat.detach())
        for i, (w, b) in enumerate(layers):
            h = torch.nn.functional.linear(h, w[k], b[k, 0])
            if i < len(layers) - 1:
                h = torch.relu(torch.nn.LayerNorm(h.shape[-1], elementwise_affine=False)(h))
        expected.append(h.squeeze(-1))
    with torch.no_grad():
        torch.testing.assert_close(critic.q(obs, act), torch.stack(expected))
        saving, _ = critic.q_saving(obs, act, critic.flat.detach())
    torch.testing.assert_close(saving, torch.stack(expected))
    plain = TwinCritic(4, 2, (16, 8), "relu")
    with torch.no_grad():
        plain.flat.copy_(critic.flat)
        assert not torch.allclose(plain.q(obs, act), critic.q(obs, act))
