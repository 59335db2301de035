"""f-IRL with the forward KL: a state-only reward ``r(s)`` moved along the analytic gradient of
``KL(ρ_E ‖ ρ_θ)`` between the expert's and the agent's state marginals, SAC inside.

Ni et al., "f-IRL: Inverse Reinforcement Learning via State Marginal Matching" (arXiv:2011.04709;
the authors' code, twni2016/f-IRL, ``firl/irl_samples.py`` and ``firl/divs/f_div_disc.py``, is what
this follows). Every iteration (``iteration_episodes`` horizons of env steps, SAC training on the
current reward meanwhile):

1. a state discriminator is trained on the demo states against the agent's, from the replay
   buffer's latest ``agent_episodes`` episodes (the authors sample fresh ones from the policy;
   these are the policy's own latest episodes, with the env steps counted in the budget); its
   logit estimates ``log ρ_E(s)/ρ_θ(s)``;
2. one Adam step on the reward along the paper's Theorem 4.1, ``∇_θ L = (1/αT) cov_τ(Σ_t
   h_f(ρ_E/ρ_θ)(s_t), Σ_t ∇_θ r_θ(s_t))`` with ``h_f(u) = −u`` for the forward KL; as in the
   authors' code the loss is that sample covariance over the agent's episodes and as many demo
   episodes resampled with replacement, divided by T.

SAC is trained on ``r(s')`` under our termination rule, ``(max(r, floor) − floor) / scale`` and 0
after a termination (:func:`~ilflow_hub.envs.absorbing.absorbing_reward`), with the reward
clamped to ``[−10, 10]`` as the authors clamp it and ``floor = −10``: a fall is worth the lowest
reward for each step left, so falling is never rewarded. (The authors' MuJoCo envs are
fixed-horizon, without falls: ``HopperFH-v0``.) Over an episode that falls, the covariance sums
run over the states it reached; the absorbing state's density ratio is 0 (the demos never
fall) and its reward a constant, so it adds nothing to either sum.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import Tensor, nn

from ilflow_hub.baselines.demo_data import DemoTensors
from ilflow_hub.baselines.discriminator import Discriminator, DiscriminatorConfig, mlp
from ilflow_hub.envs.absorbing import absorbing_reward
from ilflow_hub.sac.agent import load_optimizer_state, optimizer_state
from ilflow_hub.sac.buffer import Batch


@dataclass(frozen=True)
class FIRLConfig:
    """f-IRL's settings: the authors' Hopper config (``configs/samples/agents/hopper.yml``) where it applies.

    Args:
        reward_hidden: the reward network's ReLU layers (64, 64).
        reward_clamp: ``r`` is clamped to ``[−c, c]`` (10).
        reward_lr, reward_weight_decay: its Adam (1e-4, 1e-3).
        reward_steps: reward gradient steps per iteration (1).
        discriminator: the state discriminator (tanh 128², Adam 3e-4, batch 800, no penalty).
        disc_steps: its steps per iteration (the authors': 1200, continuing from the last iteration's weights).
        iteration_episodes: horizons of env steps per iteration (5: the authors' 5 SAC epochs of T steps).
        agent_episodes: the agent's latest episodes the discriminator and the covariance read (10).
        logit_clamp: the discriminator's logit is clamped to this magnitude before ``exp`` (10, as the authors').
    """

    reward_hidden: tuple[int, ...] = (64, 64)
    reward_clamp: float = 10.0
    reward_lr: float = 1e-4
    reward_weight_decay: float = 1e-3
    reward_steps: int = 1
    discriminator: DiscriminatorConfig = DiscriminatorConfig(hidden=(128, 128), lr=3e-4, gp_weight=0.0,
                                                             batch_size=800)
    disc_steps: int = 1200
    iteration_episodes: int = 5
    agent_episodes: int = 10
    logit_clamp: float = 10.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "reward_hidden", tuple(int(h) for h in self.reward_hidden))

    def to_dict(self) -> dict:
        return {**asdict(self), "reward_hidden": list(self.reward_hidden),
                "discriminator": self.discriminator.to_dict()}

    @classmethod
    def from_dict(cls, d: dict) -> FIRLConfig:
        """Inverse of :meth:`to_dict` (``run.json``'s ``learner``)."""
        return cls(**{**d, "discriminator": DiscriminatorConfig(**d["discriminator"])})


# f-IRL's named paces (``baseline train --pace``, a bench protocol's ``firl_pace``): how often its
# reward moves. "authors": their Hopper config, one reward step per 5 horizons (60 steps in 300k
# env steps of Hopper). "short": a reward step burst every horizon, for budgets a hundred times
# smaller, what learned Pendulum-v1 in 10k steps (research/baselines.md); which of the two suits
# 300k-step MuJoCo runs is measured on Hopper-v5 before a bench number is published.
PACES = {
    "authors": FIRLConfig(),
    "short": FIRLConfig(iteration_episodes=1, disc_steps=200, reward_lr=1e-3, reward_steps=5),
}


def pace_name(config: FIRLConfig) -> str:
    """The name of the pace ``config`` is (:data:`PACES`), or ``custom``."""
    return next((name for name, pace in PACES.items() if pace == config), "custom")


class FIRLReward:
    """The trainer's ``reward_learner`` for f-IRL, forward KL (:class:`~ilflow_hub.sac.buffer.RewardLearner`).

    Args:
        demos: the demo transitions on the training device (and their episodes' lengths).
        horizon: the env's horizon T.
        config: the settings.
        seed: the reward's and the discriminator's initial weights.
    """

    name = "firl-fkl"
    config_type = FIRLConfig

    def __init__(self, demos: DemoTensors, horizon: int, config: FIRLConfig = FIRLConfig(), *, seed: int = 0):
        self.demos, self.horizon, self.config = demos, int(horizon), config
        device = demos.states.device
        self.mean = demos.next_states.mean(0)
        self.std = demos.next_states.std(0).clamp(min=1e-3)
        self.disc = Discriminator(self.mean, self.std, config.discriminator, seed + 1, device)
        self.reward_net = mlp(demos.state_dim, config.reward_hidden, nn.ReLU, seed).to(device)
        self.optimizer = torch.optim.Adam(self.reward_net.parameters(), lr=config.reward_lr,
                                          weight_decay=config.reward_weight_decay)
        self.iterations = 0
        self.last: dict[str, Tensor] = {}

    def r(self, states: Tensor) -> Tensor:
        """``(N,)`` the reward of raw states ``(N, d)``, clamped."""
        c = self.config.reward_clamp
        return self.reward_net((states - self.mean) / self.std).squeeze(-1).clamp(-c, c)

    @torch.no_grad()
    def rewards(self, obs: Tensor, next_obs: Tensor) -> Tensor:
        """``(N,)`` SAC's rewards of transitions on the agent's view: ``r(s')``, the termination rule applied."""
        c = self.config.reward_clamp
        return absorbing_reward(self.r(next_obs[:, :self.demos.state_dim]), -c, c)

    def batch_rewards(self, batch: Batch) -> Tensor:
        return self.rewards(batch.obs, batch.next_obs)

    def _agent_episodes(self, trainer) -> tuple[Tensor, Tensor] | None:
        """The states reached ``(M, d)`` in the buffer's latest complete episodes, and each one's episode index."""
        buffer, want = trainer.buffer, self.config.agent_episodes
        window = min(buffer.size, (want + 1) * self.horizon)
        rows = buffer.rows_of(buffer.added - window, window).to(buffer.device)
        ends = torch.nonzero(buffer.bootstrap[rows] == 0).squeeze(-1)  # the last row of every episode
        if buffer.added == window:  # the window starts at the run's first row, where an episode starts
            ends = torch.cat([ends.new_full((1,), -1), ends])
        if len(ends) < 2:
            return None
        ends = ends[-(want + 1):]  # the episodes after the first of these ends are complete
        first, last = int(ends[0]) + 1, int(ends[-1]) + 1
        episode = torch.cumsum((buffer.bootstrap[rows[first:last]] == 0).long(), 0)
        episode = torch.cat([episode.new_zeros(1), episode[:-1]])  # a row belongs to the episode its end closes
        return buffer.next_obs[rows[first:last], :self.demos.state_dim], episode

    def update(self, trainer) -> None:
        """At the end of every iteration: the discriminator's steps, then the reward's."""
        period = self.config.iteration_episodes * self.horizon
        if trainer.env_steps % period >= trainer.num_envs:
            return
        agent = self._agent_episodes(trainer)
        if agent is None:
            return
        states, episode = agent
        gen, cfg = trainer.generator, self.config
        expert_states = self.demos.next_states
        n = cfg.discriminator.batch_size
        for _ in range(cfg.disc_steps):
            i = torch.randint(0, len(expert_states), (n,), generator=gen, device=expert_states.device)
            j = torch.randint(0, len(states), (n,), generator=gen, device=states.device)
            self.last = self.disc.update(expert_states[i], states[j], gen)
        # the demo episodes, resampled with replacement: as many as the agent's
        count = int(episode[-1]) + 1
        picks = torch.randint(0, len(self.demos.episode_starts), (count,), generator=gen, device=states.device)
        demo_rows, demo_episode = self.demos.episode_rows(picks)
        all_states = torch.cat([states, expert_states[demo_rows]])
        all_episode = torch.cat([episode, demo_episode + count])
        with torch.no_grad():
            ratio = self.disc.logit(all_states).clamp(max=cfg.logit_clamp).exp()
        h_f = torch.zeros(2 * count, device=states.device).index_add_(0, all_episode, -ratio)  # Σ_t h_f(ρ_E/ρ_θ)
        for _ in range(cfg.reward_steps):
            returns = torch.zeros(2 * count, device=states.device).index_add(0, all_episode, self.r(all_states))
            loss = ((h_f * returns).mean() - h_f.mean() * returns.mean()) / self.horizon
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            self.optimizer.step()
        self.last = {**self.last, "reward_loss": loss.detach()}
        self.iterations += 1

    def state_dict(self) -> tuple[dict[str, Tensor], dict]:
        tensors, disc_meta = self.disc.state_dict("disc")
        tensors.update({f"reward.{k}": v.detach().cpu().clone().contiguous()
                        for k, v in self.reward_net.state_dict().items()})
        opt_tensors, opt_meta = optimizer_state(self.optimizer, "reward_optimizer")
        tensors.update(opt_tensors)
        return tensors, {"method": self.name, "disc": disc_meta, "reward_optimizer": opt_meta,
                         "iterations": self.iterations, "config": self.config.to_dict()}

    def load_state_dict(self, tensors: dict[str, Tensor], meta: dict) -> None:
        self.disc.load_state_dict(tensors, meta["disc"], "disc")
        self.reward_net.load_state_dict({k[len("reward."):]: v for k, v in tensors.items() if k.startswith("reward.")})
        load_optimizer_state(self.optimizer, "reward_optimizer", tensors, meta["reward_optimizer"])
        self.iterations = int(meta["iterations"])
