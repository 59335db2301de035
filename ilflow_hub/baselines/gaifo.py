"""GAIfO, off-policy: a discriminator on state transitions ``(s, s')`` against the demos, SAC on its logit.

Torabi et al., "Generative Adversarial Imitation from Observation" (arXiv:1807.06158), trained
off-policy as DAC trains GAIL (Kostrikov et al., "Discriminator-Actor-Critic", arXiv:1809.02925;
as DACfO in Zhu et al., "Off-Policy Imitation Learning from Observations", arXiv:2102.13185):
before the agent's update of every env step past the warm-up, one discriminator step on a
batch of demo transitions against a batch of the replay buffer's, with a gradient penalty;
every SAC batch is labelled with the current discriminator as it is drawn.

The reward is the discriminator's logit ``ℓ = log D − log(1 − D)`` (the estimated log density
ratio of expert to agent transitions), under our termination rule instead of DAC's learned
absorbing state: ``r = (max(ℓ, floor) − floor) / scale`` and 0 after a termination
(:func:`~ilflow_hub.envs.absorbing.absorbing_reward`), so a fall is worth ``floor`` for each
step left in the horizon, no more than the worst-scored surviving step: falling is never
rewarded. ``floor = −5`` (D ≈ 0.007) and ``scale = 5`` put a transition the discriminator cannot
tell from the expert's (ℓ = 0) at 1 per step, as the contrast form's expert level is.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import Tensor

from ilflow_hub.baselines.demo_data import DemoTensors
from ilflow_hub.baselines.discriminator import Discriminator, DiscriminatorConfig
from ilflow_hub.envs.absorbing import absorbing_reward
from ilflow_hub.sac.buffer import Batch


@dataclass(frozen=True)
class GAIfOConfig:
    """GAIfO's settings (the defaults are the ones every bench run uses).

    Args:
        discriminator: network, optimizer, penalty and batch size of D.
        update_every: env steps between discriminator steps.
        floor: the logit worth as much as being dead (the termination rule's zero level).
        scale: divisor of the shifted logit.
    """

    discriminator: DiscriminatorConfig = DiscriminatorConfig()
    update_every: int = 1
    floor: float = -5.0
    scale: float = 5.0

    def to_dict(self) -> dict:
        return {**asdict(self), "discriminator": self.discriminator.to_dict()}

    @classmethod
    def from_dict(cls, d: dict) -> GAIfOConfig:
        """Inverse of :meth:`to_dict` (``run.json``'s ``learner``)."""
        return cls(**{**d, "discriminator": DiscriminatorConfig(**d["discriminator"])})


class GAIfOReward:
    """The trainer's ``reward_learner`` for GAIfO (:class:`~ilflow_hub.sac.buffer.RewardLearner`).

    Args:
        demos: the demo transitions on the training device.
        config: the settings.
        seed: the discriminator's initial weights.
    """

    name = "gaifo"

    config_type = GAIfOConfig

    def __init__(self, demos: DemoTensors, config: GAIfOConfig = GAIfOConfig(), *, seed: int = 0):
        self.demos, self.config = demos, config
        both = torch.cat([demos.states, demos.next_states])
        mean, std = both.mean(0), both.std(0).clamp(min=1e-3)
        self.disc = Discriminator(torch.cat([mean, mean]), torch.cat([std, std]), config.discriminator, seed,
                                  demos.states.device)
        self.updates = 0
        self.last: dict[str, Tensor] = {}

    def _pairs(self, obs: Tensor, next_obs: Tensor) -> Tensor:
        d = self.demos.state_dim  # the agent's view ends with the time feature
        return torch.cat([obs[:, :d], next_obs[:, :d]], dim=1)

    def update(self, trainer) -> None:
        """One discriminator step every ``update_every`` env steps: demo pairs against the buffer's."""
        if trainer.env_steps % self.config.update_every >= trainer.num_envs:
            return
        n = self.config.discriminator.batch_size
        i = torch.randint(0, len(self.demos.states), (n,), generator=trainer.generator, device=trainer.device)
        expert = torch.cat([self.demos.states[i], self.demos.next_states[i]], dim=1)
        batch = trainer.buffer.sample(n, trainer.generator)
        self.last = self.disc.update(expert, self._pairs(batch.obs, batch.next_obs), trainer.generator)
        self.updates += 1

    @torch.no_grad()
    def rewards(self, obs: Tensor, next_obs: Tensor) -> Tensor:
        """``(N,)`` rewards of transitions on the agent's view (the termination rule applied)."""
        return absorbing_reward(self.disc.logit(self._pairs(obs, next_obs)), self.config.floor, self.config.scale)

    def batch_rewards(self, batch: Batch) -> Tensor:
        return self.rewards(batch.obs, batch.next_obs)

    def state_dict(self) -> tuple[dict[str, Tensor], dict]:
        tensors, meta = self.disc.state_dict("disc")
        return tensors, {**meta, "method": self.name, "updates": self.updates}

    def load_state_dict(self, tensors: dict[str, Tensor], meta: dict) -> None:
        self.disc.load_state_dict(tensors, meta, "disc")
        self.updates = int(meta["updates"])
