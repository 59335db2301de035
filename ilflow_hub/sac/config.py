"""SAC hyperparameters: one dataclass whose defaults are the paper's, and named presets.

The defaults reproduce the IL-flOw paper's SAC table (appendix "Hyperparameters"):
α = 0.1 fixed, τ = 5e-4, actor [512, 512] tanh, critic [1024, 1024] ReLU, Adam 3e-4 for
both, a uniform-random warm-up, and the finite-horizon mode of section 3.3 (undiscounted,
no bootstrap past the horizon). ``classic()`` switches the same engine to discounted,
infinite-horizon SAC on the env reward, which is how experts are trained.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from ilflow_hub.errors import IlflowError

ACTIVATIONS = ("relu", "tanh")


@dataclass(frozen=True)
class SACConfig:
    """Everything that defines a SAC run except the env, the reward and the seed.

    Args:
        actor_hidden: hidden layer widths of the policy network.
        actor_activation: ``"tanh"`` (paper) or ``"relu"``.
        critic_hidden: hidden layer widths of each of the twin Q networks.
        critic_activation: ``"relu"`` (paper) or ``"tanh"``.
        actor_lr, critic_lr, alpha_lr: Adam learning rates.
        alpha: entropy coefficient (the initial one when ``autotune_alpha``).
        autotune_alpha: learn α towards ``target_entropy`` (default ``-action_dim``).
        tau: Polyak rate of the target critics.
        finite_horizon: finite-horizon mode (IL-flOw): truncation by the horizon is a
            terminal; the env must end every episode at its horizon T.
        gamma: discount. The paper's finite-horizon SAC is undiscounted (1.0); a discount
            below 1 inside the horizon (time feature kept, no bootstrap past T) is an
            option of policy training, not the paper.
        batch_size: transitions per gradient step.
        buffer_size: replay capacity in transitions.
        learning_starts: env steps of uniform-random actions before the first update.
        updates_per_step: gradient steps per env transition (UTD ratio).
        label_every: with a reward function, label new transitions in chunks of this many
            env transitions (the reward is stationary, so labeling late changes nothing).
        num_threads: torch intra-op threads (1 is fastest for these sizes on a shared CPU).
        critic_layer_norm: LayerNorm (no gain or bias) on every hidden pre-activation of the
            critics, a common cure for unstable value learning; off in the paper and the presets.
        actor_ema: Polyak rates of averaged copies of the actor, each moved towards the trained
            actor by its rate after every actor step (an exponential moving average of its
            weights, starting at the initial actor). They are evaluated beside it and never act
            in training, so tracking them changes nothing the run learns; () tracks none.
    """

    actor_hidden: tuple[int, ...] = (512, 512)
    actor_activation: str = "tanh"
    critic_hidden: tuple[int, ...] = (1024, 1024)
    critic_activation: str = "relu"
    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    alpha_lr: float = 3e-4
    alpha: float = 0.1
    autotune_alpha: bool = False
    target_entropy: float | None = None
    tau: float = 5e-4
    finite_horizon: bool = True
    gamma: float = 1.0
    batch_size: int = 256
    buffer_size: int = 1_000_000
    learning_starts: int = 5_000
    updates_per_step: int = 1
    label_every: int = 1_000
    num_threads: int = 1
    actor_ema: tuple[float, ...] = ()
    critic_layer_norm: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "actor_hidden", tuple(int(h) for h in self.actor_hidden))
        object.__setattr__(self, "actor_ema", tuple(float(r) for r in self.actor_ema))
        for rate in self.actor_ema:
            if not 0.0 < rate < 1.0:
                raise IlflowError(f"SACConfig.actor_ema: {rate} is outside (0, 1)")
        object.__setattr__(self, "critic_hidden", tuple(int(h) for h in self.critic_hidden))
        for name in ("actor_activation", "critic_activation"):
            if getattr(self, name) not in ACTIVATIONS:
                raise IlflowError(f"SACConfig.{name}: {getattr(self, name)!r} is not one of {', '.join(ACTIVATIONS)}")
        if not 0.0 < self.gamma <= 1.0:
            raise IlflowError(f"SACConfig.gamma: {self.gamma} is outside (0, 1]")
        if not 0.0 < self.tau <= 1.0:
            raise IlflowError(f"SACConfig.tau: {self.tau} is outside (0, 1]")
        for name in ("batch_size", "buffer_size", "updates_per_step", "label_every", "num_threads"):
            if getattr(self, name) < 1:
                raise IlflowError(f"SACConfig.{name}: must be at least 1, got {getattr(self, name)}")
        if self.learning_starts < 0:
            raise IlflowError(f"SACConfig.learning_starts: must be >= 0, got {self.learning_starts}")

    def classic(self, gamma: float = 0.99) -> SACConfig:
        """The same networks and optimizers as discounted, infinite-horizon SAC (experts)."""
        return dataclasses.replace(self, finite_horizon=False, gamma=gamma)

    def replace(self, **changes) -> SACConfig:
        """A copy with ``changes`` applied (validated like the constructor)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        """JSON-ready fields."""
        d = dataclasses.asdict(self)
        d["actor_hidden"] = list(self.actor_hidden)
        d["critic_hidden"] = list(self.critic_hidden)
        d["actor_ema"] = list(self.actor_ema)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> SACConfig:
        """Inverse of :meth:`to_dict`; unknown keys are an error (a newer file), a missing one is
        its default (an older file)."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise IlflowError(f"SAC config: unknown fields {unknown}; written by a newer ilflow-hub?")
        return cls(**d)


PAPER = SACConfig()
"""The paper's table, finite-horizon (IL-flOw)."""

CPU = SACConfig(
    actor_hidden=(256, 256),
    actor_activation="relu",
    critic_hidden=(256, 256),
    autotune_alpha=True,
    tau=5e-3,
)
"""Nets small enough for a CPU core, learned α, faster target tracking; finite-horizon."""

PRESETS: dict[str, SACConfig] = {"paper": PAPER, "cpu": CPU}


def preset(name: str) -> SACConfig:
    """Look a preset up by name (``paper`` or ``cpu``)."""
    try:
        return PRESETS[name.lower()]
    except KeyError:
        raise IlflowError(f"SAC preset {name!r}: unknown; choose one of {', '.join(PRESETS)}") from None
