"""A binary classifier of expert against agent inputs, with a gradient penalty: the baselines' discriminator.

Its logit estimates the log density ratio ``log ρ_E(x) − log ρ_π(x)`` (at the optimum of the
logistic loss, ``D = ρ_E / (ρ_E + ρ_π)``). Inputs are standardized with the demos' statistics
before the network sees them. The penalty is WGAN-GP's on points interpolated between expert
and agent inputs, ``λ · (‖∇_x logit‖ − 1)²`` (Gulrajani et al., "Improved Training of
Wasserstein GANs", arXiv:1704.00028), which DAC uses to keep the adversarial reward smooth
(Kostrikov et al., "Discriminator-Actor-Critic", arXiv:1809.02925).

Every random draw comes from the ``torch.Generator`` passed in (the trainer's, which its
checkpoint stores); the network's weights and the optimizer's moments are
:meth:`Discriminator.state_dict`'s safetensors-ready tensors, so a resumed run trains on as an
uninterrupted one does.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import Tensor, nn

from ilflow_hub.sac.agent import load_optimizer_state, optimizer_state


@dataclass(frozen=True)
class DiscriminatorConfig:
    """The discriminator's network and optimizer (DAC's: two tanh layers of 100, Adam 1e-3, λ = 10).

    Args:
        hidden: hidden layer widths.
        lr: Adam's learning rate.
        gp_weight: λ of the gradient penalty (0: none).
        batch_size: expert and agent inputs per update (each).
    """

    hidden: tuple[int, ...] = (100, 100)
    lr: float = 1e-3
    gp_weight: float = 10.0
    batch_size: int = 256

    def __post_init__(self) -> None:
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))

    def to_dict(self) -> dict:
        return {**asdict(self), "hidden": list(self.hidden)}


def mlp(width: int, hidden: tuple[int, ...], activation: type[nn.Module], seed: int) -> nn.Sequential:
    """``width → hidden… → 1`` with ``activation`` between, its weights drawn from ``seed`` on the CPU
    (through a forked RNG: the caller's stream is untouched)."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        layers = []
        for h in hidden:
            layers += [nn.Linear(width, h), activation()]
            width = h
        return nn.Sequential(*layers, nn.Linear(width, 1))


class Discriminator:
    """``logit(x)`` for inputs ``x (N, d)``: positive where the expert's inputs are denser.

    Args:
        mean, std: ``(d,)`` the standardization (the demos' statistics).
        config: network and optimizer.
        seed: the initial weights' seed (drawn on the CPU through a forked RNG, the caller's untouched).
        device: where the network and its optimizer live.
    """

    def __init__(self, mean: Tensor, std: Tensor, config: DiscriminatorConfig, seed: int,
                 device: torch.device | str = "cpu"):
        self.config, self.device = config, torch.device(device)
        self.mean, self.std = mean.to(self.device), std.to(self.device)
        self.net = mlp(len(mean), config.hidden, nn.Tanh, seed).to(self.device)
        self.optimizer = torch.optim.Adam(self.net.parameters(), lr=config.lr)

    def logit(self, x: Tensor) -> Tensor:
        """``(N,)`` logits of inputs ``(N, d)`` (raw, standardized here)."""
        return self.net((x - self.mean) / self.std).squeeze(-1)

    def update(self, expert: Tensor, agent: Tensor, generator: torch.Generator) -> dict[str, Tensor]:
        """One Adam step of the logistic loss (expert 1, agent 0) plus the gradient penalty; its scalars, detached."""
        loss_expert = nn.functional.softplus(-self.logit(expert)).mean()
        loss_agent = nn.functional.softplus(self.logit(agent)).mean()
        loss = loss_expert + loss_agent
        penalty = torch.zeros((), device=self.device)
        if self.config.gp_weight:
            eps = torch.rand((len(expert), 1), generator=generator, device=self.device)
            mixed = ((expert - self.mean) / self.std * eps + (agent - self.mean) / self.std * (1 - eps))
            mixed.requires_grad_(True)
            out = self.net(mixed).sum()
            (grad,) = torch.autograd.grad(out, mixed, create_graph=True)
            penalty = self.config.gp_weight * (grad.norm(dim=1) - 1).pow(2).mean()
        self.optimizer.zero_grad(set_to_none=True)
        (loss + penalty).backward()
        self.optimizer.step()
        return {"disc_loss": loss.detach(), "disc_penalty": penalty.detach()}

    def state_dict(self, prefix: str) -> tuple[dict[str, Tensor], dict]:
        """CPU tensors (weights and Adam's moments under ``prefix``) and JSON scalars."""
        tensors = {f"{prefix}.{k}": v.detach().cpu().clone().contiguous() for k, v in self.net.state_dict().items()}
        opt_tensors, opt_meta = optimizer_state(self.optimizer, f"{prefix}_optimizer")
        return {**tensors, **opt_tensors}, {"optimizer": opt_meta, "config": self.config.to_dict()}

    def load_state_dict(self, tensors: dict[str, Tensor], meta: dict, prefix: str) -> None:
        """Restore what :meth:`state_dict` wrote (bit-exact), onto this discriminator's device."""
        weights = {k[len(prefix) + 1:]: v for k, v in tensors.items() if k.startswith(prefix + ".")}
        self.net.load_state_dict(weights)
        load_optimizer_state(self.optimizer, f"{prefix}_optimizer", tensors, meta["optimizer"])
