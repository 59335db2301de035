"""Wrappers for finite-horizon imitation: time to horizon, h-action, the termination rule."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from ilflow_hub.envs import (
    AbsorbingTermination,
    NoiseLevelAction,
    TimeToHorizon,
    absorbing_reward,
    imitation_reward_fn,
    make_env,
    make_imitation_env,
)
from ilflow_hub.errors import IlflowError


class Scripted(gym.Env):
    """A 2-d state env that records actions, pays scripted rewards and falls at ``fall_at``."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float64)
    action_space = gym.spaces.Box(-2.0, 2.0, (1,), np.float32)

    def __init__(self, rewards=None, fall_at=None):
        self.rewards, self.fall_at = rewards, fall_at
        self.actions, self.t = [], 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.array([0.0, 0.0]), {}

    def step(self, action):
        self.actions.append(np.array(action))
        self.t += 1
        reward = 0.0 if self.rewards is None else float(self.rewards[self.t - 1])
        return np.array([float(self.t), 0.0]), reward, self.t == self.fall_at, False, {}


def test_time_to_horizon_counts_down_and_ends_the_episode_at_the_horizon():
    env = TimeToHorizon(make_env("Pendulum-v1"), horizon=5)
    assert env.observation_space.shape == (4,)
    obs, _ = env.reset(seed=0)
    left = [obs[-1]]
    for t in range(5):
        obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
        left.append(obs[-1])
        assert truncated == (t == 4) and not terminated
    assert np.allclose(left, [1.0, 0.8, 0.6, 0.4, 0.2, 0.0])
    assert TimeToHorizon(make_env("Pendulum-v1")).horizon == 200  # the env's own time limit
    state, time_left = TimeToHorizon.split(obs)
    assert state.shape == (3,) and time_left == 0.0


def test_noise_level_action_strips_h_and_reports_it():
    inner = Scripted()
    env = NoiseLevelAction(inner, h_max=4.5)
    assert env.action_space.shape == (2,)
    assert env.action_space.low.tolist() == [-2.0, -1.0] and env.action_space.high.tolist() == [2.0, 1.0]
    env.reset()
    hs = [env.step(np.array([0.7, u], dtype=np.float32))[4]["h"] for u in (-1.0, 0.0, 1.0)]
    assert hs == [0.0, 2.25, 4.5]
    assert all(a.shape == (1,) and a[0] == np.float32(0.7) for a in inner.actions)
    assert torch.allclose(NoiseLevelAction.h_of(torch.tensor([-1.0, 1.0]), 3.0), torch.tensor([0.0, 3.0]))


def _episode_return(rewards, fall_at, horizon, floor):
    env = TimeToHorizon(AbsorbingTermination(Scripted(rewards, fall_at), floor=floor), horizon)
    env.reset()
    total, done = 0.0, False
    while not done:
        _, r, terminated, truncated, _ = env.step(np.zeros(1, dtype=np.float32))
        total += r
        done = terminated or truncated
    return total


@pytest.mark.parametrize("seed", range(20))
def test_falling_early_never_beats_surviving_for_rewards_above_the_floor(seed):
    rng = np.random.default_rng(seed)
    horizon, floor = 30, -8.0
    log_probs = rng.uniform(floor, 1.0, horizon)  # mostly negative, like log p far from data
    survive = _episode_return(log_probs, None, horizon, floor)
    for fall_at in range(1, horizon):
        assert _episode_return(log_probs, fall_at, horizon, floor) <= survive + 1e-9
    # without the rule the same rewards make falling at once the best policy: the test can fail
    assert log_probs[:1].sum() > log_probs.sum()


def test_the_shift_equals_the_absorbing_state_charge():
    """Σ shifted = Σ_{t<k} max(r, floor) + floor·(T-k) - floor·T: same ranking as the absorbing state."""
    rng = np.random.default_rng(0)
    horizon, floor, scale = 25, -5.0, 2.0
    for _ in range(50):
        rewards = rng.normal(-3.0, 3.0, horizon)  # also below the floor: those get clipped
        k = int(rng.integers(1, horizon + 1))
        shifted = absorbing_reward(rewards[:k], floor, scale).sum()
        absorbing = np.maximum(rewards[:k], floor).sum() + floor * (horizon - k)
        assert np.isclose(shifted, (absorbing - floor * horizon) / scale)
    assert absorbing_reward(torch.tensor([-9.0, -5.0, 1.0]), -5.0).tolist() == [0.0, 0.0, 6.0]
    assert absorbing_reward(-7.0, -5.0) == 0.0


def test_absorbing_wrapper_keeps_the_raw_reward():
    env = AbsorbingTermination(Scripted([-2.0]), floor=-5.0)
    env.reset()
    _, r, _, _, info = env.step(np.zeros(1, dtype=np.float32))
    assert (r, info["raw_reward"]) == (3.0, -2.0)


def test_imitation_reward_fn_sees_raw_states_and_h():
    env = make_imitation_env("Pendulum-v1", h_max=4.0)
    assert env.observation_space.shape == (4,) and env.action_space.shape == (2,)
    got = {}

    def state_reward(s, h, s_next):
        got.update(s=s, h=h, s_next=s_next)
        return -h

    reward_fn = imitation_reward_fn(env, state_reward, floor=-3.0)
    obs = torch.arange(8.0).view(2, 4)
    action = torch.tensor([[0.1, -1.0], [0.1, 1.0]])
    r = reward_fn(obs, action, obs + 1)
    assert torch.equal(got["s"], obs[:, :3]) and torch.equal(got["s_next"], obs[:, :3] + 1)
    assert got["h"].tolist() == [0.0, 4.0]
    assert r.tolist() == [3.0, 0.0]  # -h shifted by the floor -3, clipped at 0


def test_unknown_env_id_is_one_line_error():
    with pytest.raises(IlflowError, match="NoSuchEnv-v0") as e:
        make_env("NoSuchEnv-v0")
    assert "\n" not in str(e.value)


def test_gymnasium_model_noise_is_silenced_and_no_mujoco_log_is_written(tmp_path, monkeypatch, capfd):
    """HalfCheetah-v5's XML triggers a MuJoCo deprecation warning on every env creation."""
    import warnings

    from ilflow_hub.envs.registry import make_env

    monkeypatch.chdir(tmp_path)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        env = make_env("HalfCheetah-v5")
        env.reset(seed=0)
        env.close()
    assert "settotalmass" not in capfd.readouterr().err
    assert not [w for w in caught if "settotalmass" in str(w.message)]
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()
