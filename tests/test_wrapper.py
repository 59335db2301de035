"""The gymnasium and Stable-Baselines3 wrappers (issue 23 item 2): LearnedReward's reward, batched over envs.

``FlowReward`` (one env), ``FlowRewardVector`` (``gymnasium.vector``, every autoreset mode)
and ``FlowRewardVecEnv`` (an SB3 ``VecEnv``) pay, per transition, exactly what
:class:`~ilflow_hub.reward.shaping.LearnedReward` computes for the same states, across
episode ends, for the reward's default form and for ``paper`` at a nonzero h; they score
on their own thread count and leave the caller's alone.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from ilflow_hub.errors import IlflowError

ENV = "Pendulum-v1"
EPISODE = 7  # transitions per replayed episode of env 0 (env j: EPISODE + j): episode ends at different steps
STEPS = 20  # vector steps
N_ENVS = 3
CASES = {"default": (None, 0.0), "paper": ("paper", 0.45)}  # (form, h)


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    from ilflow_hub.demos.collect import collect
    from ilflow_hub.reward import FlowRewardModel
    from ilflow_hub.reward.fit import train_reward

    work = tmp_path_factory.mktemp("wrapper")
    collect(ENV, 2, work / "demos", seed=0)
    train_reward(str(work / "demos"), work / "reward", epochs=2, calibrate_expert="none")
    return FlowRewardModel.from_pretrained(work / "reward")


@pytest.fixture(scope="module")
def states() -> np.ndarray:
    """Recorded Pendulum states ``(T, 3)`` that the replay envs step through."""
    env = gym.make(ENV)
    obs, _ = env.reset(seed=0)
    rows = [obs]
    for _ in range(200):
        obs, *_ = env.step(env.action_space.sample())
        rows.append(obs)
    env.close()
    return np.asarray(rows, dtype=np.float32)


class Replay(gym.Env):
    """Steps through recorded states whatever the action: episode k of env j (``offset``) is rows
    ``11·j + k·(L + 1) ...`` (so envs and episodes differ), truncated after L = EPISODE + j steps."""

    def __init__(self, states: np.ndarray, offset: int):
        self.states, self.offset, self.episode = states, offset, -1
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, states.shape[1:], np.float32)
        self.action_space = gym.spaces.Box(-2.0, 2.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.episode += 1
        self.t = 0
        return self._obs(), {}

    def _obs(self) -> np.ndarray:
        return self.states[self.offset * 11 + self.episode * (length(self.offset) + 1) + self.t].copy()

    def step(self, action):
        self.t += 1
        return self._obs(), 0.0, False, self.t == length(self.offset), {"h": 0.0}


def length(j: int) -> int:
    return EPISODE + j


def transitions_of(j: int, states: np.ndarray, count: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """The first ``count`` real transitions (s, s') of env ``j``, as its replay env plays them."""
    out = []
    for k in range(count // length(j) + 1):
        start = j * 11 + k * (length(j) + 1)
        out += [(states[start + t], states[start + t + 1]) for t in range(length(j))]
    return out[:count]


def expected(model, form, h, pairs) -> np.ndarray:
    from ilflow_hub.reward.shaping import LearnedReward

    s = torch.from_numpy(np.stack([p[0] for p in pairs]))
    s_next = torch.from_numpy(np.stack([p[1] for p in pairs]))
    return LearnedReward.of(model, form)(s, s_next, h).numpy()


class Counting:
    """A wrapper's scorer that records the batch size of every flow call."""

    def __init__(self, inner):
        self.inner, self.calls = inner, []

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def __call__(self, s, s_next, h):
        self.calls.append(len(s))
        return self.inner(s, s_next, h)


def per_env(pairs_by_env: list[list[float]]) -> np.ndarray:
    return np.concatenate([np.asarray(r, np.float32) for r in pairs_by_env])


@pytest.mark.parametrize("case", CASES)
@pytest.mark.slow
def test_flow_reward_pays_learned_rewards_reward_across_episodes(model, states, case):
    from ilflow_hub.reward.wrapper import FlowReward

    form, h = CASES[case]
    env = FlowReward(Replay(states, 0), model, form=form, h=h)
    got = []
    for _ in range(3):
        env.reset()
        done = False
        while not done:
            _, r, term, trunc, info = env.step(env.action_space.sample())
            assert info["flow_h"] == h
            got.append(r)
            done = term or trunc
    want = expected(model, form, h, transitions_of(0, states, 3 * EPISODE))
    np.testing.assert_allclose(np.asarray(got, np.float32), want, rtol=1.3e-6, atol=1e-5)


@pytest.mark.parametrize("mode", ["NEXT_STEP", "SAME_STEP"])
@pytest.mark.parametrize("case", CASES)
def test_the_gymnasium_vector_wrapper_pays_learned_rewards_reward_in_one_call(model, states, case, mode):
    from ilflow_hub.reward.wrapper import FlowRewardVector

    form, h = CASES[case]
    vec = gym.vector.SyncVectorEnv([lambda j=j: Replay(states, j) for j in range(N_ENVS)],
                                   autoreset_mode=getattr(gym.vector.AutoresetMode, mode))
    env = FlowRewardVector(vec, model, form=form, h=h)
    env.scorer = counting = Counting(env.scorer)
    env.reset(seed=0)
    got: list[list[float]] = [[] for _ in range(N_ENVS)]
    resets = 0
    for _ in range(STEPS):
        _, r, term, trunc, info = env.step(env.action_space.sample())
        for j in range(N_ENVS):
            if np.isnan(info["log_prob"][j]):  # NEXT_STEP: a step that only reset env j
                assert r[j] == 0.0
                resets += 1
            else:
                got[j].append(float(r[j]))
    want = [expected(model, form, h, transitions_of(j, states, len(got[j]))) for j in range(N_ENVS)]
    np.testing.assert_allclose(per_env(got), np.concatenate(want), rtol=1.3e-6, atol=1e-5)
    # one flow call per vector step, for the envs with a transition (NEXT_STEP: not those it only reset)
    assert len(counting.calls) == STEPS and sum(counting.calls) == sum(map(len, got))
    assert resets == (sum(STEPS // (length(j) + 1) for j in range(N_ENVS)) if mode == "NEXT_STEP" else 0)


@pytest.mark.parametrize("case", CASES)
def test_the_sb3_vec_env_wrapper_pays_learned_rewards_reward_in_one_call(model, states, case):
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.vec_env import DummyVecEnv

    from ilflow_hub.reward.wrapper import FlowRewardVecEnv

    form, h = CASES[case]
    venv = FlowRewardVecEnv(DummyVecEnv([lambda j=j: Replay(states, j) for j in range(N_ENVS)]), model, form=form,
                            h=h)
    venv.reset()
    got: list[list[float]] = [[] for _ in range(N_ENVS)]
    dones = 0
    for _ in range(STEPS):
        _, r, done, infos = venv.step(np.zeros((N_ENVS, 1), np.float32))
        assert r.shape == (N_ENVS,)
        for j in range(N_ENVS):
            got[j].append(float(r[j]))
            assert infos[j]["flow_h"] == h and np.isfinite(infos[j]["log_prob"])
        dones += int(done.sum())
    want = [expected(model, form, h, transitions_of(j, states, STEPS)) for j in range(N_ENVS)]
    np.testing.assert_allclose(per_env(got), np.concatenate(want), rtol=1.3e-6, atol=1e-5)
    # the episode ends were crossed (their last transitions scored to terminal_observation)
    assert dones == sum(STEPS // length(j) for j in range(N_ENVS))


def test_wrappers_score_on_their_own_thread_and_leave_the_callers_alone(model, states, monkeypatch):
    from ilflow_hub.reward.wrapper import FlowReward, FlowRewardVector

    seen = []

    def spying(original):
        def spy(*args, **kwargs):
            seen.append(torch.get_num_threads())
            return original(*args, **kwargs)
        return spy

    for name in ("reward", "state_log_prob", "contrast_log_prob"):  # whichever the form's ℓ reads
        monkeypatch.setattr(model, name, spying(getattr(model, name)))
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        by_wrapper = []
        for env in (FlowReward(Replay(states, 0), model), FlowReward(Replay(states, 0), model, num_threads=None),
                    FlowRewardVector(gym.vector.SyncVectorEnv([lambda: Replay(states, 0)] * 2), model)):
            env.reset(seed=0)
            env.step(env.action_space.sample())
            by_wrapper.append(set(seen))
            seen.clear()
        assert by_wrapper == [{1}, {2}, {1}] and torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


def test_wrappers_refuse_bad_arguments_in_one_line(model, states):
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.vec_env import DummyVecEnv

    from ilflow_hub.reward.wrapper import FlowReward, FlowRewardVecEnv, FlowRewardVector

    with pytest.raises(IlflowError, match="FlowReward: num_threads must be a positive integer"):
        FlowReward(Replay(states, 0), model, num_threads=0)
    with pytest.raises(IlflowError, match="FlowRewardVector: h 0.3: the form contrast is scored at h = 0"):
        FlowRewardVector(gym.vector.SyncVectorEnv([lambda: Replay(states, 0)]), model, h=0.3)
    with pytest.raises(IlflowError, match=r"FlowRewardVecEnv: env observations \(4,\) do not match"):
        FlowRewardVecEnv(DummyVecEnv([lambda: gym.make("CartPole-v1")]), model)
    with pytest.raises(IlflowError, match="step\\(\\) before reset\\(\\)"):
        FlowReward(Replay(states, 0), model).step(np.zeros(1, np.float32))
    # h as training reads it: a form without the h-action only at 0, the paper's within the flow's range
    with pytest.raises(IlflowError, match="FlowReward: h='info' reads the h-action's noise level, and the form "
                                          "contrast has none"):
        FlowReward(Replay(states, 0), model, h="info")
    with pytest.raises(IlflowError, match=r"FlowReward: h = 9 is outside \[0, 4.5\]"):
        FlowReward(Replay(states, 0), model, form="paper", h=9.0)
    FlowReward(Replay(states, 0), model, form="paper", h="info")  # the h-action's form reads info["h"]


def test_importing_the_wrapper_module_does_not_import_stable_baselines3():
    import subprocess
    import sys

    code = ("import sys, ilflow_hub.reward.wrapper as w; assert 'stable_baselines3' not in sys.modules; "
            "w.FlowRewardVector; assert 'stable_baselines3' not in sys.modules; print('ok')")
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout == "ok\n"
