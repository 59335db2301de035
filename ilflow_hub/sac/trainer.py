"""The SAC loop over (vectorized) gymnasium envs, with evaluation, checkpoints and resume.

The trainer owns the env loop and the replay buffer; the agent owns the update. Rewards
come from the env or, for imitation, from a batched ``reward_fn`` that labels new
transitions in chunks; the agent cannot tell which.

Determinism: every episode is reset with a seed derived from ``(seed, env index, episode
number)``, every random draw of the trainer and the agent comes from one
``torch.Generator``, and a checkpoint stores that generator, the networks, the optimizers
and the buffer (:mod:`ilflow_hub.sac.checkpoint`). On resume, each env's unfinished episode is replayed from its seed with
the actions stored in the buffer, which puts a deterministic simulator back in exactly
the state it had, so a resumed run continues bit-for-bit as if it had never stopped.

Device: the agent, the replay buffer and the generator live on ``device``; the env loop
hands observations to it and takes actions back as numpy. A checkpoint holds CPU tensors
and loads onto whatever device the resumed trainer is given; only a change between CPU
and CUDA breaks the bit-for-bit rule (see :func:`~ilflow_hub.sac.checkpoint.resume_trainer`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

from ilflow_hub.devices import resolve_device
from ilflow_hub.errors import IlflowError
from ilflow_hub.sac.agent import SAC, UPDATE_SCALARS, bootstrap_mask
from ilflow_hub.sac.buffer import ReplayBuffer, RewardFn, RewardLearner
from ilflow_hub.sac.checkpoint import resume_trainer, save_checkpoint
from ilflow_hub.sac.config import CPU, SACConfig
from ilflow_hub.sac.episodes import episode_seed, to_env_action
from ilflow_hub.threads import torch_threads

Callback = Callable[[dict], None]


@dataclass
class EvalResult:
    """Returns and lengths of deterministic evaluation episodes from fixed seeds."""

    returns: list[float]
    lengths: list[int]
    seeds: list[int]
    learned_returns: list[float] | None = None  # episode sums of reward_fn, when there is one
    mean_h: float | None = None  # mean of info["h"] (NoiseLevelAction) over all steps, if reported

    @property
    def mean(self) -> float:
        return float(np.mean(self.returns))

    @property
    def std(self) -> float:
        return float(np.std(self.returns))

    def to_dict(self) -> dict:
        d = {"episodes": len(self.returns), "return_mean": self.mean, "return_std": self.std,
             "returns": self.returns, "lengths": self.lengths, "seeds": self.seeds}
        if self.learned_returns is not None:
            d.update(learned_return_mean=float(np.mean(self.learned_returns)), learned_returns=self.learned_returns)
        if self.mean_h is not None:
            d["mean_h"] = self.mean_h
        return d


def box_spaces(env: gym.Env) -> tuple[gym.spaces.Box, gym.spaces.Box]:
    """The env's observation and action spaces, checked to be flat, bounded-action Boxes."""
    obs_space, act_space = env.observation_space, env.action_space
    spec = env.spec.id if env.spec else type(env.unwrapped).__name__
    if not isinstance(obs_space, gym.spaces.Box) or len(obs_space.shape) != 1:
        raise IlflowError(f"env {spec}: SAC needs a flat Box observation space, got {obs_space}")
    if not isinstance(act_space, gym.spaces.Box) or len(act_space.shape) != 1:
        raise IlflowError(f"env {spec}: SAC needs a flat Box action space, got {act_space}")
    if not (np.all(np.isfinite(act_space.low)) and np.all(np.isfinite(act_space.high))):
        raise IlflowError(f"env {spec}: SAC needs finite action bounds, got {act_space}")
    return obs_space, act_space


class Trainer:
    """SAC on ``num_envs`` copies of ``make_env()``.

    Args:
        make_env: builds one env (wrappers included); called ``num_envs`` times plus
            once per evaluation.
        config: hyperparameters (a preset, e.g. ``CPU.classic()`` for experts).
        seed: seeds the networks (through torch's global RNG), every episode reset and
            every random draw.
        num_envs: envs stepped together in a ``gymnasium.vector.SyncVectorEnv``.
        reward_fn: batched ``(obs, action, next_obs) -> reward`` on the agent's view;
            ``None`` trains on the env reward.
        eval_seed: first reset seed of evaluation episodes (seeds ``eval_seed + i``).
        device: where the agent, the buffer and the generator live (``auto``, ``cpu``,
            ``cuda[:N]`` or a ``torch.device``; :func:`~ilflow_hub.devices.resolve_device`).
            ``reward_fn`` is called with tensors there.
        log_every: env steps between ``kind="train"`` events to :meth:`train`'s callback
            (:meth:`training_event`: the update's scalars averaged since the last one, and
            env steps/s); 0: none.
        reward_learner: a reward that learns while the agent does (the adversarial baselines,
            :mod:`ilflow_hub.baselines`), instead of ``reward_fn``: its ``update(trainer)`` runs
            before the agent's updates of every step past the warm-up, and every sampled
            batch is labelled by its ``batch_rewards(batch)`` as it is drawn (the stored
            rewards are never read); its ``state_dict()`` goes into the checkpoint. A learner whose
            ``trains_actor`` is true (BCO) trains the actor itself in ``update``, and the trainer
            then runs no SAC update.
    """

    def __init__(
        self,
        make_env: Callable[[], gym.Env],
        config: SACConfig = CPU,
        *,
        seed: int = 0,
        num_envs: int = 1,
        reward_fn: RewardFn | None = None,
        eval_seed: int = 10_000,
        device: str | torch.device = "cpu",
        log_every: int = 1_000,
        reward_learner: RewardLearner | None = None,
    ):
        if reward_learner is not None and reward_fn is not None:
            raise ValueError("Trainer: give a reward_fn or a reward_learner, not both")
        self.reward_learner = reward_learner
        self.config, self.seed, self.num_envs = config, int(seed), int(num_envs)
        self.log_every = int(log_every)
        self.device = resolve_device(device, option="device")
        self.make_env, self.reward_fn, self.eval_seed = make_env, reward_fn, int(eval_seed)
        self.envs = gym.vector.SyncVectorEnv(
            [make_env] * self.num_envs, autoreset_mode=gym.vector.AutoresetMode.DISABLED
        )
        obs_space, act_space = box_spaces(self.envs.envs[0])
        self.obs_dim, self.act_dim = obs_space.shape[0], act_space.shape[0]
        self.action_low = act_space.low.astype(np.float32)
        self.action_scale = (act_space.high - act_space.low).astype(np.float32) / 2
        self.env_id = self.envs.envs[0].spec.id if self.envs.envs[0].spec else None

        self.generator = torch.Generator(device=self.device).manual_seed(self.seed)
        with torch.random.fork_rng(devices=[]):  # the networks' init, without touching the caller's RNG
            torch.default_generator.manual_seed(self.seed)  # the CPU's alone: the init runs there on any device
            self.agent = SAC(self.obs_dim, self.act_dim, config, self.generator)
        self.buffer = ReplayBuffer(config.buffer_size, self.obs_dim, self.act_dim, self.device)

        self.vec_steps = 0
        self.updates = 0
        self.episodes = 0
        self.ep_index = np.zeros(self.num_envs, dtype=np.int64)  # episode number per env
        self.ep_start = np.zeros(self.num_envs, dtype=np.int64)  # vec step where it began
        self.ep_return = np.zeros(self.num_envs, dtype=np.float64)
        self.timers = {"reward_s": 0.0, "update_s": 0.0, "env_s": 0.0, "wall_s": 0.0}
        self.obs, _ = self.envs.reset(seed=[episode_seed(self.seed, j, 0) for j in range(self.num_envs)])
        self.last_losses: dict[str, torch.Tensor] = {}  # the latest update's scalars (SAC.update)
        # Since the last training event: the updates' scalars summed on the device (no sync per
        # update), how many, and the env steps and seconds spent in step().
        self._update_sums = torch.zeros(len(UPDATE_SCALARS), device=self.device)
        self._interval = {"updates": 0, "env_steps": 0, "step_s": 0.0}
        self.resumed_from: torch.device | None = None  # the checkpoint's device, on a resume
        self.reseeded = False  # whether that resume had to start a new random stream (CPU <-> CUDA)

    @property
    def env_steps(self) -> int:
        """Env transitions collected so far (all envs together)."""
        return self.vec_steps * self.num_envs

    def to_agent(self, obs: np.ndarray) -> torch.Tensor:
        """Env observations as float32 on the agent's device (on the CPU: numpy's memory, no copy)."""
        return torch.as_tensor(np.asarray(obs, dtype=np.float32), device=self.device)

    def to_env_action(self, action: np.ndarray) -> np.ndarray:
        """Map agent actions in [-1, 1] to the env's bounds (:func:`~ilflow_hub.sac.episodes.to_env_action`)."""
        return to_env_action(action, self.action_low, self.action_scale)

    def act(self, obs: np.ndarray, params: torch.Tensor | None = None) -> np.ndarray:
        """The current policy's deterministic env action for one env observation (what evaluation
        runs); ``params``: an averaged actor's weights (``agent.actor_emas``) instead."""
        with torch.no_grad():
            a = self.agent.act(self.to_agent(obs)[None], deterministic=True, params=params)
        return self.to_env_action(a.cpu().numpy())[0]

    def step(self, callback: Callback | None = None) -> None:
        """One vector step: act, store, reset finished envs, label, update."""
        cfg, n = self.config, self.num_envs
        if self.env_steps < cfg.learning_starts:
            actions = torch.rand((n, self.act_dim), generator=self.generator, device=self.device) * 2.0 - 1.0
        else:
            actions = self.agent.act(self.to_agent(self.obs))
        t0 = time.perf_counter()
        next_obs, rewards, terminated, truncated, _ = self.envs.step(self.to_env_action(actions.cpu().numpy()))
        self.timers["env_s"] += time.perf_counter() - t0
        bootstrap = bootstrap_mask(terminated, truncated, cfg.finite_horizon)
        self.buffer.add(self.obs, actions, None if self.reward_fn is not None else rewards, next_obs, bootstrap)
        self.vec_steps += 1
        self.ep_return += rewards
        done = terminated | truncated
        if done.any():
            self._finish_episodes(done, callback)
            next_obs, _ = self.envs.reset(
                seed=[int(episode_seed(self.seed, j, self.ep_index[j])) for j in range(n)],
                options={"reset_mask": done},
            )
        self.obs = next_obs

        if self.env_steps >= cfg.learning_starts:
            trains_actor = getattr(self.reward_learner, "trains_actor", False)
            if self.reward_learner is not None:
                t0 = time.perf_counter()
                self.reward_learner.update(self)  # BCO's update is its policy's: it learns no reward
                self.timers["update_s" if trains_actor else "reward_s"] += time.perf_counter() - t0
            elif self.reward_fn is not None and (
                self.buffer.unlabeled >= cfg.label_every or self.buffer.labeled < cfg.batch_size
            ):
                t0 = time.perf_counter()
                self.buffer.label(self.reward_fn)
                self.timers["reward_s"] += time.perf_counter() - t0
            if trains_actor:
                return  # it trained the actor itself (BCO): no critic, no SAC update
            t0 = time.perf_counter()
            for _ in range(n * cfg.updates_per_step):
                batch = self.buffer.sample(cfg.batch_size, self.generator)
                if self.reward_learner is not None:
                    batch = batch._replace(rewards=self.reward_learner.batch_rewards(batch))
                self.last_losses = self.agent.update(batch)
                self._update_sums += torch.stack([self.last_losses[k] for k in UPDATE_SCALARS])
            self.updates += n * cfg.updates_per_step
            self._interval["updates"] += n * cfg.updates_per_step
            self.timers["update_s"] += time.perf_counter() - t0

    def training_event(self) -> dict:
        """The ``kind="train"`` event: what SB3 and CleanRL log, since the last one; starts the next interval.

        ``qf_loss``, ``actor_loss``, ``alpha``, ``alpha_loss``, ``entropy``, ``qf1_value`` and
        ``qf2_value`` (:data:`~ilflow_hub.sac.agent.UPDATE_SCALARS`) are means over the
        interval's updates (absent before learning starts); ``env_steps_per_s`` counts the
        interval's env steps over the time spent in :meth:`step` (acting, the envs, labelling,
        updates; evaluations and checkpoints left out); ``updates`` is the total so far. One
        device sync per event, none per update.
        """
        interval, event = self._interval, {"kind": "train", "step": self.env_steps, "updates": self.updates}
        if interval["updates"]:
            means = (self._update_sums / interval["updates"]).tolist()
            event.update(zip(UPDATE_SCALARS, means, strict=True))
        if interval["step_s"] > 0:
            event["env_steps_per_s"] = interval["env_steps"] / interval["step_s"]
        self._update_sums.zero_()
        self._interval = {"updates": 0, "env_steps": 0, "step_s": 0.0}
        return event

    def _finish_episodes(self, done: np.ndarray, callback: Callback | None) -> None:
        for j in np.flatnonzero(done):
            length = int(self.vec_steps - self.ep_start[j])
            if callback is not None:
                callback({"kind": "episode", "step": self.env_steps, "env": int(j),
                          "return": float(self.ep_return[j]), "length": length})
            self.episodes += 1
            self.ep_index[j] += 1
            self.ep_start[j] = self.vec_steps
            self.ep_return[j] = 0.0

    def train(
        self,
        total_steps: int,
        *,
        checkpoint_dir: str | Path | None = None,
        checkpoint_every: int = 0,
        eval_every: int = 0,
        eval_episodes: int = 10,
        callback: Callback | None = None,
    ) -> None:
        """Step until ``total_steps`` env transitions (a resumed run continues to the same total).

        Every ``eval_every`` transitions a deterministic evaluation is reported to
        ``callback`` (``kind="eval"``); every ``checkpoint_every`` the state is saved to
        ``checkpoint_dir`` (replaced atomically), and once more at the end; every
        ``log_every`` a ``kind="train"`` event (:meth:`training_event`). Torch runs on
        ``config.num_threads`` threads meanwhile (the caller's setting is restored after).
        """
        with torch_threads(self.config.num_threads):
            self._train(total_steps, checkpoint_dir, checkpoint_every, eval_every, eval_episodes, callback)

    def _train(self, total_steps, checkpoint_dir, checkpoint_every, eval_every, eval_episodes, callback) -> None:
        last = time.perf_counter()

        def tick() -> None:  # keep timers["wall_s"] current for callbacks and checkpoints
            nonlocal last
            now = time.perf_counter()
            self.timers["wall_s"] += now - last
            last = now

        def save() -> None:
            tick()
            self.save_checkpoint(checkpoint_dir)

        while self.env_steps < total_steps:
            t0 = time.perf_counter()
            self.step(callback)
            self._interval["step_s"] += time.perf_counter() - t0
            self._interval["env_steps"] += self.num_envs
            if self.log_every and self.env_steps % self.log_every < self.num_envs and callback is not None:
                callback(self.training_event())
            if eval_every and self.env_steps % eval_every < self.num_envs:
                result = self.evaluate(eval_episodes)
                tick()
                if callback is not None:
                    callback({"kind": "eval", "step": self.env_steps, **result.to_dict()})
            if checkpoint_dir is not None and checkpoint_every and self.env_steps % checkpoint_every < self.num_envs:
                save()
                if callback is not None:
                    callback({"kind": "checkpoint", "step": self.env_steps, "path": str(checkpoint_dir)})
        if checkpoint_dir is not None:
            save()
        else:
            tick()

    def evaluate(self, episodes: int = 10, seed: int | None = None) -> EvalResult:
        """Deterministic (mean-action) episodes on a fresh env from seeds ``seed + i``.

        Scored with the env's reward and, when the trainer has a ``reward_fn``, with it too
        (one batched call per episode); ``info["h"]`` is averaged when the env reports it.
        """
        with torch_threads(self.config.num_threads):
            return self._evaluate(episodes, self.eval_seed if seed is None else seed)

    def _evaluate(self, episodes: int, first: int) -> EvalResult:
        from ilflow_hub.envs.rollout import rollout

        env = self.make_env()
        returns, lengths, seeds, learned, hs = [], [], [], [], []
        try:
            for i in range(episodes):
                rows = []  # (obs, agent action, next obs) on the agent's view, for reward_fn

                def act(obs, rows=rows):
                    x = self.to_agent(obs)[None]
                    action = self.agent.act(x, deterministic=True)
                    rows.append([x[0], action[0]])
                    return self.to_env_action(action.cpu().numpy())[0]

                def on_step(_t, _obs, _action, _r, next_obs, _info, rows=rows):
                    rows[-1].append(self.to_agent(next_obs))

                episode = rollout(env, act, first + i, on_step=on_step)
                if episode.h is not None:
                    hs.extend(episode.h.tolist())
                if self.reward_fn is not None:
                    s, a, s_next = (torch.stack(column) for column in zip(*rows))
                    learned.append(float(self.reward_fn(s, a, s_next).sum()))
                returns.append(episode.env_return)
                lengths.append(episode.transitions)
                seeds.append(first + i)
        finally:
            env.close()
        return EvalResult(returns, lengths, seeds, learned if self.reward_fn is not None else None,
                          float(np.mean(hs)) if hs else None)

    # -- checkpoints (ilflow_hub.sac.checkpoint holds the format) ------------------------

    def save_checkpoint(self, directory: str | Path) -> Path:
        """Write networks, optimizers, buffer, the generator's state and counters to ``directory`` atomically."""
        return save_checkpoint(self, directory)

    @classmethod
    def resume(
        cls,
        directory: str | Path,
        make_env: Callable[[], gym.Env],
        *,
        reward_fn: RewardFn | None = None,
        buffer_size: int | None = None,
        device: str | torch.device = "cpu",
        reward_learner: RewardLearner | None = None,
    ) -> Trainer:
        """Rebuild a trainer from :meth:`save_checkpoint`'s ``directory`` and replay unfinished episodes.

        ``buffer_size`` larger than the checkpoint's grows the replay buffer (every stored
        transition is kept); the run then continues as if it had started with that size.
        ``device`` may differ from the checkpoint's: the trainer's ``resumed_from`` names the
        checkpoint's device and ``reseeded`` says whether the random stream had to change
        (between CPU and CUDA; :func:`~ilflow_hub.sac.checkpoint.resume_trainer`). A run
        trained with a ``reward_learner`` resumes only with one, whose state is restored.
        """
        return resume_trainer(cls, directory, make_env, reward_fn=reward_fn, buffer_size=buffer_size, device=device,
                              reward_learner=reward_learner)
