"""Policy artifacts: a directory with ``model.safetensors`` and ``config.json``.

``config.json`` says everything needed to use the weights without this run: the env id,
observation and action spaces (shapes, dtypes, bounds), the network (a tanh-squashed
Gaussian MLP whose [-1, 1] output is mapped affinely to the action bounds), observation
normalization (none), how it was trained and how it scored (deterministic return mean ±
std over fixed-seed episodes). ``model.safetensors`` holds ``actor.{i}.weight`` ``(out,
in)`` and ``actor.{i}.bias`` per layer, as ``torch.nn.Linear`` stores them. Loading never
unpickles: a pickle or torch file is refused.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

import ilflow_hub
from ilflow_hub.atomic import atomic_dir
from ilflow_hub.errors import IlflowError
from ilflow_hub.safeload import CONFIG_FILE, MODEL_FILE, check_tensors, load_tensors, open_artifact
from ilflow_hub.sac.networks import LOG_STD_MAX, LOG_STD_MIN, Actor
from ilflow_hub.tensorfile import save_safetensors

FORMAT = "ilflow-policy"
FORMAT_VERSION = 1
MAX_SIZE = 1 << 20  # the largest observation, action or hidden width a config may ask for

_WIDTH = {"type": "integer", "minimum": 1, "maximum": MAX_SIZE}
_BOUND = {"anyOf": [{"type": "number"}, {"enum": ["inf", "-inf"]}]}
_SPACE = {"type": "object", "required": ["shape", "dtype", "low", "high"], "properties": {
    "shape": {"type": "array", "maxItems": 8, "items": _WIDTH}, "dtype": {"type": "string"},
    "low": {"type": "array", "items": _BOUND}, "high": {"type": "array", "items": _BOUND}}}
# config.json as loading reads it: the network and the spaces (types and sizes)
CONFIG_SCHEMA = {
    "type": "object",
    "required": ["env_id", "network", "observation_space", "action_space"],
    "properties": {
        "env_id": {"type": "string"},
        "wrappers": {"type": "array", "maxItems": 2, "items": {"type": "object", "required": ["name"], "properties": {
            "name": {"enum": ["NoiseLevelAction", "TimeToHorizon"]},
            "h_max": {"type": "number", "exclusiveMinimum": 0},
            "horizon": {"type": "integer", "minimum": 1}}}},
        "network": {"type": "object", "required": ["obs_dim", "act_dim", "hidden", "activation"], "properties": {
            "obs_dim": _WIDTH, "act_dim": _WIDTH, "hidden": {"type": "array", "maxItems": 64, "items": _WIDTH},
            "activation": {"type": "string"}}},
        "observation_space": _SPACE,
        "action_space": _SPACE,
        "evaluation": {"type": ["object", "null"]},
        "training": {"type": "object"},
    },
}


def space_to_json(space: gym.spaces.Box) -> dict:
    """Shape, dtype and bounds of a Box; infinite bounds are written as "inf"/"-inf"."""
    def bounds(a: np.ndarray) -> list:
        return [float(v) if math.isfinite(v) else ("inf" if v > 0 else "-inf") for v in a.ravel()]

    return {"type": "Box", "shape": list(space.shape), "dtype": str(space.dtype),
            "low": bounds(space.low), "high": bounds(space.high)}


def space_from_json(d: dict) -> gym.spaces.Box:
    """Inverse of :func:`space_to_json`."""
    shape, dtype = tuple(d["shape"]), np.dtype(d["dtype"])
    low = np.array([float(v) for v in d["low"]], dtype=dtype).reshape(shape)
    high = np.array([float(v) for v in d["high"]], dtype=dtype).reshape(shape)
    return gym.spaces.Box(low=low, high=high, shape=shape, dtype=dtype)


@dataclass
class Policy:
    """A loaded policy: ``act`` maps env observations to env actions (numpy in, numpy out).

    Attributes:
        actor: the network; outputs in [-1, 1] before the affine map to the bounds.
        config: the artifact's ``config.json``.
        path: where it was loaded from (``None`` if built in memory).
    """

    actor: Actor
    config: dict
    path: Path | None = None

    def __post_init__(self) -> None:
        self.actor.eval().requires_grad_(False)
        self.action_space = space_from_json(self.config["action_space"])
        self.observation_space = space_from_json(self.config["observation_space"])
        self._low = self.action_space.low.astype(np.float32)
        self._scale = ((self.action_space.high - self.action_space.low) / 2).astype(np.float32)

    @property
    def env_id(self) -> str:
        return self.config["env_id"]

    @torch.no_grad()
    def act(self, obs: np.ndarray, deterministic: bool = True, rng: np.random.Generator | None = None) -> np.ndarray:
        """Action(s) for ``obs`` ``(d,)`` or ``(N, d)``; stochastic draws use ``rng`` (numpy)."""
        x = torch.as_tensor(np.asarray(obs, dtype=np.float32))
        single = x.dim() == 1
        x = x[None] if single else x
        if deterministic:
            a = self.actor.mode(x)
        else:
            rng = rng if rng is not None else np.random.default_rng()
            noise = torch.from_numpy(rng.standard_normal((len(x), self.actor.act_dim)).astype(np.float32))
            a = self.actor.sample(x, noise)[0]
        out = self._low + (a.numpy() + 1.0) * self._scale
        return out[0] if single else out

    def check_env(self, env: gym.Env) -> None:
        """Raise an IlflowError unless ``env``'s spaces are the ones this policy was trained on."""
        where = self.path or "policy"
        for name, mine, theirs in (("observation", self.observation_space, env.observation_space),
                                   ("action", self.action_space, env.action_space)):
            if not isinstance(theirs, gym.spaces.Box) or theirs.shape != mine.shape:
                raise IlflowError(f"{where}: {name} space {mine.shape} does not match the env's {theirs}; "
                                  f"this policy is for {self.env_id}")
            if name == "action" and not (np.allclose(theirs.low, mine.low) and np.allclose(theirs.high, mine.high)):
                raise IlflowError(f"{where}: action bounds do not match the env's {theirs}; this policy is for {self.env_id}")


def policy_config(
    env: gym.Env,
    actor: Actor,
    *,
    env_id: str,
    evaluation: dict | None,
    training: dict,
    wrappers: list[dict] | None = None,
) -> dict:
    """The ``config.json`` of a policy artifact.

    Args:
        env: the env as the policy sees it (wrappers included): its spaces are recorded.
        actor: the trained network.
        env_id: the gymnasium id of the inner env.
        evaluation: deterministic return statistics, or ``None`` if not evaluated yet.
        training: how it was trained (algorithm, config, steps, seed, wall time).
        wrappers: the wrappers between ``gymnasium.make(env_id)`` and ``env``, innermost
            first, e.g. ``[{"name": "NoiseLevelAction", "h_max": 4.5}, {"name":
            "TimeToHorizon", "horizon": 1000}]``; empty for plain experts.
    """
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "env_id": env_id,
        "wrappers": list(wrappers or []),
        "observation_space": space_to_json(env.observation_space),
        "action_space": space_to_json(env.action_space),
        "network": {
            "kind": "tanh_gaussian_mlp",
            "obs_dim": actor.obs_dim,
            "act_dim": actor.act_dim,
            "hidden": actor.sizes[1:-1],
            "activation": actor.activation,
            "log_std_bounds": [LOG_STD_MIN, LOG_STD_MAX],
            "dtype": "float32",
        },
        "obs_normalization": None,
        "evaluation": evaluation,
        "training": training,
        "library": {"name": "ilflow-hub", "version": ilflow_hub.__version__, "torch": torch.__version__.split("+")[0]},
    }


def save_policy(out: str | Path, actor: Actor, config: dict, *, overwrite: bool = False) -> Path:
    """Write ``actor`` and ``config`` (from :func:`policy_config`) as an artifact directory, atomically."""
    tensors = {}
    for i, (w, b) in enumerate(actor.layers(actor.flat.detach())):
        tensors[f"actor.{i}.weight"] = w.contiguous().float()
        tensors[f"actor.{i}.bias"] = b.contiguous().float()
    with atomic_dir(out, overwrite=overwrite, what="policy") as tmp:
        save_safetensors(tensors, tmp / MODEL_FILE, metadata={"format": FORMAT})
        (tmp / CONFIG_FILE).write_text(json.dumps(config, indent=2) + "\n")
        from ilflow_hub.policy.card import policy_card_text

        (tmp / "README.md").write_text(policy_card_text(config))
    return Path(out)


def network_shapes(obs_dim: int, act_dim: int, hidden) -> dict[str, tuple[int, int] | tuple[int]]:
    """The tensor shapes of an :class:`Actor` with these sizes (``torch.nn.Linear``'s ``(out, in)``)."""
    sizes = [obs_dim, *hidden, 2 * act_dim]
    shapes = {}
    for i, (fan_in, fan_out) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        shapes[f"actor.{i}.weight"], shapes[f"actor.{i}.bias"] = (fan_out, fan_in), (fan_out,)
    return shapes


def load_policy(path: str | Path, env: gym.Env | None = None) -> Policy:
    """Load an artifact directory; with ``env``, also check that the spaces match it.

    The network's shapes are computed from ``config.json`` and compared with the
    safetensors header before the network is built.
    """
    path, config, header = open_artifact(path, what="policy", fmt=FORMAT, version=FORMAT_VERSION,
                                         schema=CONFIG_SCHEMA)
    model, net = path / MODEL_FILE, config["network"]
    check_tensors(model, header, network_shapes(net["obs_dim"], net["act_dim"], net["hidden"]))
    tensors = load_tensors(model)
    try:
        actor = Actor(net["obs_dim"], net["act_dim"], tuple(net["hidden"]), net["activation"])
    except (KeyError, TypeError, ValueError) as e:
        raise IlflowError(f"{path / CONFIG_FILE}: bad network section ({e})") from e
    with torch.no_grad():
        for i, (w, b) in enumerate(actor.layers(actor.flat.data)):
            w.copy_(tensors[f"actor.{i}.weight"])
            b.copy_(tensors[f"actor.{i}.bias"])
    try:
        policy = Policy(actor, config, path)
    except (KeyError, TypeError, ValueError) as e:
        raise IlflowError(f"{path / CONFIG_FILE}: bad space description ({e})") from e
    if (policy.observation_space.shape != (actor.obs_dim,)) or (policy.action_space.shape != (actor.act_dim,)):
        raise IlflowError(f"{path / CONFIG_FILE}: spaces {policy.observation_space.shape}/{policy.action_space.shape} "
                          f"do not match the network ({actor.obs_dim} → {actor.act_dim})")
    if env is not None:
        policy.check_env(env)
    return policy


def evaluate_policy(policy: Policy, env: gym.Env, episodes: int = 10, seed: int = 0) -> dict:
    """Deterministic returns over ``episodes`` resets from seeds ``seed + i``."""
    from ilflow_hub.envs.rollout import rollout

    runs = [rollout(env, policy.act, seed + i) for i in range(episodes)]
    returns = [ep.env_return for ep in runs]
    return {"episodes": episodes, "return_mean": float(np.mean(returns)), "return_std": float(np.std(returns)),
            "returns": returns, "lengths": [ep.transitions for ep in runs], "seeds": [seed + i for i in range(episodes)],
            "deterministic": True}
