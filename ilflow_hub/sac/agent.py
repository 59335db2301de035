"""The SAC update, in the paper's order: target, critic loss, actor loss, α, Polyak.

Haarnoja et al., "Soft Actor-Critic Algorithms and Applications" (arXiv:1812.05905).
The agent sees only batches of ``(s, a, r, s', bootstrap)``: where rewards come from and
why a transition stops bootstrapping is decided before the buffer (see ``bootstrap_mask``).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from ilflow_hub.errors import IlflowError
from ilflow_hub.sac.buffer import Batch
from ilflow_hub.sac.config import SACConfig
from ilflow_hub.sac.networks import Actor, TwinCritic

# What one update reports (:meth:`SAC.update`), in the names CleanRL logs them under: the twin
# critics' summed TD loss, the actor's loss, α, α's loss (−α · (mean log π + target entropy),
# reported with a fixed α too), the policy's entropy estimate −mean log π on the batch, and each
# critic's mean Q on the batch's (s, a).
UPDATE_SCALARS = ("qf_loss", "actor_loss", "alpha", "alpha_loss", "entropy", "qf1_value", "qf2_value")


def bootstrap_mask(terminated: np.ndarray, truncated: np.ndarray, finite_horizon: bool) -> np.ndarray:
    """1.0 where the TD target may bootstrap from ``s'``, 0.0 where it must not.

    The rule, per mode:

    * classic (infinite horizon, discounted): only a termination stops the bootstrap; a
      time-limit truncation is an artefact of data collection, so ``s'`` still has value.
    * finite horizon (IL-flOw, undiscounted): the episode is the whole MDP. Reaching the
      horizon T is its terminal, so a truncation stops the bootstrap exactly like a
      termination: ``Q(s_{T-1}, a) = r_{T-1}``, and nothing past T is ever added. The
      time-to-horizon feature in the state makes this target consistent.
    """
    stop = terminated | truncated if finite_horizon else terminated
    return 1.0 - stop.astype(np.float32)


def td_target(rewards: Tensor, bootstrap: Tensor, gamma: float, next_value: Tensor) -> Tensor:
    """``r + γ · bootstrap · V(s')`` ``(B,)``; ``next_value`` already holds the entropy term."""
    return rewards + gamma * bootstrap * next_value


class SAC:
    """Actor, twin critics, target critics, α and their optimizers.

    Args:
        obs_dim, act_dim: widths of the agent's observation and action (actions in [-1, 1]).
        config: hyperparameters.
        generator: source of the policy noise (its state is part of a checkpoint). The agent
            lives on its device: networks, optimizer state, target critic and α are there,
            and :meth:`act` and :meth:`update` take tensors there.
    """

    def __init__(self, obs_dim: int, act_dim: int, config: SACConfig, generator: torch.Generator):
        self.config = config
        self.generator = generator
        self.device = generator.device
        # Initialised on the CPU (torch's CPU generator, seeded by the caller), then moved: the
        # same seed gives the same initial weights on every device.
        self.actor = Actor(obs_dim, act_dim, config.actor_hidden, config.actor_activation).to(self.device)
        self.critic = TwinCritic(obs_dim, act_dim, config.critic_hidden, config.critic_activation,
                                 layer_norm=config.critic_layer_norm).to(self.device)
        self.critic_target = self.critic.flat.detach().clone()
        # A grad-free view of the actor for acting: shares storage with the trained
        # parameters, so it is always current and never needs a copy.
        self.actor_params = self.actor.flat.detach()
        # The averaged actors of config.actor_ema (flat weights, one per rate): evaluated, never trained
        self.actor_emas = [self.actor_params.clone() for _ in config.actor_ema]
        self.actor_optimizer = torch.optim.Adam([self.actor.flat], lr=config.actor_lr, fused=True)
        self.critic_optimizer = torch.optim.Adam([self.critic.flat], lr=config.critic_lr, fused=True)
        self.log_alpha = torch.tensor(float(np.log(config.alpha)), device=self.device,
                                      requires_grad=config.autotune_alpha)
        self.target_entropy = float(-act_dim if config.target_entropy is None else config.target_entropy)
        self.alpha_optimizer = (
            torch.optim.Adam([self.log_alpha], lr=config.alpha_lr, fused=True) if config.autotune_alpha else None
        )
        self.act_dim = act_dim

    def _noise(self, n: int) -> Tensor:
        return torch.randn((n, self.act_dim), generator=self.generator, device=self.device)

    @torch.no_grad()
    def act(self, obs: Tensor, deterministic: bool = False, params: Tensor | None = None) -> Tensor:
        """Actions ``(B, A)`` in [-1, 1] for observations ``(B, d)``; ``params``: flat actor
        weights to act with instead of the trained ones (one of :attr:`actor_emas`)."""
        params = self.actor_params if params is None else params
        if deterministic:
            return self.actor.mode(obs, params)
        return self.actor.sample(obs, self._noise(len(obs)), params)[0]

    def update(self, batch: Batch) -> dict[str, Tensor]:
        """One gradient step on critics, actor and α; returns its :data:`UPDATE_SCALARS` as
        detached 0-dim tensors (no sync: the trainer averages them on its log interval).

        The gradients are written by the networks' own backward (:meth:`FlatMLP.backward`),
        not autograd: the same numbers (:meth:`update_autograd` is the oracle the tests compare
        with, in float64), without autograd's bookkeeping around a dozen small matmuls.
        """
        alpha = self.log_alpha.detach().exp()
        n = len(batch.obs)
        with torch.no_grad():
            next_q_value = self._next_q_value(batch, alpha)
            critic = self.critic.flat.detach()
            qf_values, saved = self.critic.q_saving(batch.obs, batch.actions, critic)
            qf_error = qf_values - next_q_value  # (2, B)
            qf_loss = qf_error.pow(2).mean(dim=1).sum()
            # d qf_loss / d q = 2 (q - y) / B, into both heads' (2, B, 1) outputs
            self.critic.flat.grad = self._grad(self.critic.flat)
            self.critic.backward(saved, (qf_error * (2.0 / n)).unsqueeze(-1), critic,
                                 grad_flat=self.critic.flat.grad)
        self.critic_optimizer.step()

        with torch.no_grad():
            actor = self.actor_params
            pi, log_pi, cache = self.actor.sample_saving(batch.obs, self._noise(n), actor)
            qf_pi, saved = self.critic.q_saving(batch.obs, pi, critic)
            min_qf_pi, chosen = qf_pi.min(dim=0)
            actor_loss = (alpha * log_pi - min_qf_pi).mean()
            # -min Q / B reaches the critic that gave the minimum; dQ/da through the critic's input only
            grad_q = torch.zeros_like(qf_pi).scatter_(0, chosen.unsqueeze(0), -1.0 / n).unsqueeze(-1)
            obs_dim = batch.obs.shape[1]
            grad_pi = self.critic.backward(saved, grad_q, critic, input_columns=slice(obs_dim, None))
            self.actor.flat.grad = self._grad(self.actor.flat)
            self.actor.sample_backward(cache, grad_pi, (alpha / n).expand(n), actor, self.actor.flat.grad)
        self.actor_optimizer.step()
        return self._finish(alpha, qf_values, qf_loss, actor_loss, log_pi)

    @torch.no_grad()
    def _next_q_value(self, batch: Batch, alpha: Tensor) -> Tensor:
        """The TD target: twin-min of the target critics at the policy's next action, with its entropy term."""
        next_action, next_log_pi = self.actor.sample(batch.next_obs, self._noise(len(batch.obs)), self.actor_params)
        qf_next_target = self.critic.q(batch.next_obs, next_action, self.critic_target)
        min_qf_next_target = qf_next_target.min(dim=0).values - alpha * next_log_pi
        return td_target(batch.rewards, batch.bootstrap, self.config.gamma, min_qf_next_target)

    def _grad(self, param: Tensor) -> Tensor:
        """The parameter's gradient buffer, reused from step to step (every entry is overwritten)."""
        return param.grad if param.grad is not None else torch.empty_like(param)

    def _finish(self, alpha: Tensor, qf_values: Tensor, qf_loss: Tensor, actor_loss: Tensor,
                log_pi: Tensor) -> dict[str, Tensor]:
        """α's step and Polyak averaging, after the critic and actor steps; the update's scalars."""
        log_pi = log_pi.detach()
        qf1_value, qf2_value = qf_values.detach().mean(dim=1).unbind()
        # alpha_loss = -(exp(log_alpha) * (log_pi + target_entropy)).mean(); with a fixed α it is
        # reported all the same (its value, not a step), so every run logs the same scalars.
        alpha_loss = -alpha * (log_pi + self.target_entropy).mean()
        if self.alpha_optimizer is not None:
            # its gradient in closed form (it equals the loss), which spares an autograd pass for one scalar
            self.log_alpha.grad = alpha_loss.clone()
            self.alpha_optimizer.step()

        self.critic_target.lerp_(self.critic.flat.detach(), self.config.tau)
        for ema, rate in zip(self.actor_emas, self.config.actor_ema, strict=True):
            ema.lerp_(self.actor_params, rate)
        return {"qf_loss": qf_loss.detach(), "actor_loss": actor_loss.detach(), "alpha": alpha,
                "alpha_loss": alpha_loss, "entropy": -log_pi.mean(), "qf1_value": qf1_value, "qf2_value": qf2_value}

    def update_autograd(self, batch: Batch) -> dict[str, Tensor]:
        """:meth:`update` with autograd's gradients: the reference its tests compare with."""
        alpha = self.log_alpha.detach().exp()
        n = len(batch.obs)
        next_q_value = self._next_q_value(batch, alpha)

        qf_values = self.critic.q(batch.obs, batch.actions)
        qf_loss = (qf_values - next_q_value).pow(2).mean(dim=1).sum()
        self.critic_optimizer.zero_grad(set_to_none=True)
        qf_loss.backward()
        self.critic_optimizer.step()

        pi, log_pi = self.actor.sample(batch.obs, self._noise(n))
        # Detached critic weights: the actor loss needs dQ/da only, not critic weight grads.
        min_qf_pi = self.critic.q(batch.obs, pi, self.critic.flat.detach()).min(dim=0).values
        actor_loss = (alpha * log_pi - min_qf_pi).mean()
        self.actor_optimizer.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_optimizer.step()
        return self._finish(alpha, qf_values, qf_loss, actor_loss, log_pi)

    def cpu_actor(self, params: Tensor | None = None) -> Actor:
        """The actor on the CPU, for a policy artifact: the trained module itself on the CPU, else a
        copy; with ``params`` (one of :attr:`actor_emas`), a copy holding those weights."""
        import copy

        if params is not None:
            actor = copy.deepcopy(self.actor).cpu()
            with torch.no_grad():
                actor.flat.copy_(params)
            return actor
        if self.device.type == "cpu":
            return self.actor
        return copy.deepcopy(self.actor).cpu()

    def state_dict(self) -> tuple[dict[str, Tensor], dict]:
        """CPU tensors and JSON scalars for a checkpoint."""
        tensors = {
            "actor": self.actor.flat.detach().cpu().clone(),
            "critic": self.critic.flat.detach().cpu().clone(),
            "critic_target": self.critic_target.cpu().clone(),
            "log_alpha": self.log_alpha.detach().cpu().clone(),
            **{f"actor_ema.{i}": ema.cpu().clone() for i, ema in enumerate(self.actor_emas)},
        }
        meta = {}
        for name, opt in self._optimizers().items():
            t, m = optimizer_state(opt, name)
            tensors.update(t)
            meta[name] = m
        return tensors, meta

    def load_state_dict(self, tensors: dict[str, Tensor], meta: dict) -> None:
        """Restore what :meth:`state_dict` wrote (bit-exact), onto this agent's device."""
        with torch.no_grad():
            self.actor.flat.copy_(tensors["actor"])
            self.critic.flat.copy_(tensors["critic"])
            self.critic_target.copy_(tensors["critic_target"])
            self.log_alpha.copy_(tensors["log_alpha"])
            for i, ema in enumerate(self.actor_emas):
                if f"actor_ema.{i}" not in tensors:
                    raise IlflowError(f"checkpoint: its config averages the actor at {self.config.actor_ema}, "
                                      f"but it holds no actor_ema.{i}; it is damaged")
                ema.copy_(tensors[f"actor_ema.{i}"])
        for name, opt in self._optimizers().items():
            load_optimizer_state(opt, name, tensors, meta[name])

    def _optimizers(self) -> dict[str, torch.optim.Optimizer]:
        opts = {"actor_optimizer": self.actor_optimizer, "critic_optimizer": self.critic_optimizer}
        if self.alpha_optimizer is not None:
            opts["alpha_optimizer"] = self.alpha_optimizer
        return opts


def optimizer_state(opt: torch.optim.Optimizer, prefix: str) -> tuple[dict[str, Tensor], dict]:
    """Split an optimizer's state dict into safetensors-ready tensors and JSON scalars."""
    sd = opt.state_dict()
    tensors, scalars = {}, {}
    for pid, state in sd["state"].items():
        for key, value in state.items():
            if isinstance(value, Tensor):
                tensors[f"{prefix}.{pid}.{key}"] = value.detach().cpu().clone().contiguous()
            else:
                scalars[f"{pid}.{key}"] = value
    groups = [{k: (list(v) if isinstance(v, tuple) else v) for k, v in g.items()} for g in sd["param_groups"]]
    return tensors, {"param_groups": groups, "scalars": scalars, "params": [str(p) for p in sd["state"]]}


def load_optimizer_state(opt: torch.optim.Optimizer, prefix: str, tensors: dict[str, Tensor], meta: dict) -> None:
    """Inverse of :func:`optimizer_state` (``Optimizer.load_state_dict`` moves the state to the parameters' device)."""
    state: dict[int, dict] = {}
    for pid in meta["params"]:
        state[int(pid)] = {}
    for name, value in tensors.items():
        if name.startswith(prefix + "."):
            pid, key = name[len(prefix) + 1 :].split(".", 1)
            state[int(pid)][key] = value.clone()
    for name, value in meta["scalars"].items():
        pid, key = name.split(".", 1)
        state[int(pid)][key] = value
    groups = [{k: (tuple(v) if k == "betas" else v) for k, v in g.items()} for g in meta["param_groups"]]
    opt.load_state_dict({"state": state, "param_groups": groups})
