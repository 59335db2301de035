"""Stable-Baselines3 experts, read from a ``model.save()`` ``.zip`` without unpickling anything.

An SB3 ``.zip`` holds ``data`` (JSON; the values JSON cannot hold are base64 cloudpickles,
never decoded here), ``policy.pth`` (the policy's ``state_dict``, a ``torch.save`` file),
``pytorch_variables.pth``, the optimizers' states, ``_stable_baselines3_version`` and
``system_info.txt``. :func:`load_sb3_policy` reads only ``data``'s plain JSON and
``policy.pth`` (through :func:`~ilflow_hub.pickles.load_weights_only`), tells the
algorithm from the state dict's names and the network from its shapes:

- SAC: ``actor.latent_pi.*`` → ``actor.mu``; acts ``tanh(mu)`` mapped from [-1, 1] to the
  action bounds (SB3's ``unscale_action``);
- TD3/DDPG: ``actor.mu.*`` ending in tanh, mapped likewise;
- PPO/A2C: ``mlp_extractor.policy_net.*`` → ``action_net``; acts the Gaussian's mean
  clipped to the bounds,

as ``model.predict(obs, deterministic=True)`` does. The activation is the
``policy_kwargs.activation_fn`` that SB3 writes into ``data`` as the class's name in plain
text; without it, the algorithm's default (ReLU for SAC and TD3/DDPG, Tanh for PPO/A2C).
Anything else is one :class:`~ilflow_hub.errors.IlflowError` line naming the file: a
CNN or custom features extractor, gSDE, a custom or sb3-contrib policy class, dict or
image observations, spaces other than the env's, and VecNormalize statistics (a separate
pickle: the expert must act on raw observations).
"""

from __future__ import annotations

import re
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from ilflow_hub.errors import IlflowError
from ilflow_hub.jsonfile import MAX_BYTES as MAX_JSON_BYTES
from ilflow_hub.jsonfile import parse_json
from ilflow_hub.pickles import load_weights_only
from ilflow_hub.safeload import check_finite

MAX_WEIGHTS_BYTES = 1 << 30  # the largest policy.pth read (an SB3 MlpPolicy is a few MB)
LOG_STD_MIN, LOG_STD_MAX = -20, 2  # SB3's SAC clamp (stable_baselines3/sac/policies.py)
# torch.nn activations SB3 builds with no arguments (``activation_fn()``), by class name
ACTIVATIONS = {"ReLU": nn.ReLU, "Tanh": nn.Tanh, "ELU": nn.ELU, "LeakyReLU": nn.LeakyReLU, "SiLU": nn.SiLU,
               "GELU": nn.GELU}
_ACTIVATION_TEXT = re.compile(r"<class 'torch\.nn\.modules\.activation\.(\w+)'>")
FLATTEN_EXTRACTOR = "<class 'stable_baselines3.common.torch_layers.FlattenExtractor'>"


@dataclass(frozen=True)
class Family:
    """SB3 algorithms that share one policy network layout."""

    name: str
    module: str  # the module of the policy class, as ``data`` records it
    default_activation: str  # the policy's default ``activation_fn``
    squashed: bool  # tanh, then mapped to the bounds (else: clipped to them)
    ignored: tuple[str, ...]  # state-dict prefixes acting never uses (critics, targets)


SAC = Family("SAC", "stable_baselines3.sac.policies", "ReLU", True, ("critic.", "critic_target."))
TD3 = Family("TD3/DDPG", "stable_baselines3.td3.policies", "ReLU", True,
             ("critic.", "critic_target.", "actor_target."))
PPO = Family("PPO/A2C", "stable_baselines3.common.policies", "Tanh", False,
             ("mlp_extractor.value_net.", "value_net."))


@dataclass
class SB3Policy:
    """An SB3 MlpPolicy's actor: ``act`` maps env observations to env actions (numpy in and out).

    Attributes:
        family: SAC, TD3/DDPG or PPO/A2C.
        body: observations ``(N, d)`` → latent ``(N, k)`` (SAC, PPO) or → tanh action (TD3).
        mean: latent → the Gaussian's mean ``(N, a)``; ``None`` for TD3/DDPG.
        log_std: SAC: latent → log-std; PPO: the state-independent ``(a,)``; ``None`` for TD3/DDPG.
        observation_space, action_space: the env's, which are the policy's.
        activation: the hidden layers' activation, e.g. ``"ReLU"``.
        hidden: the hidden widths, e.g. ``[256, 256]``.
        path: the ``.zip``.
        version: the SB3 version that saved it.
    """

    family: Family
    body: nn.Sequential
    mean: nn.Linear | None
    log_std: nn.Linear | torch.Tensor | None
    observation_space: gym.spaces.Box
    action_space: gym.spaces.Box
    activation: str
    hidden: list[int]
    path: Path
    version: str

    @property
    def name(self) -> str:
        """How a dataset's metadata names it: by the file's name (a pushed dataset names no path)."""
        return f"{self.path.name} (Stable-Baselines3 {self.version} {self.family.name})"

    @property
    def deterministic_only(self) -> bool:
        """TD3/DDPG have no action distribution: they cannot act ``--stochastic``."""
        return self.mean is None

    @torch.no_grad()
    def act(self, obs: np.ndarray, deterministic: bool = True, rng: np.random.Generator | None = None) -> np.ndarray:
        """Action(s) for ``obs`` ``(d,)`` or ``(N, d)``: ``model.predict(obs, deterministic)``'s;
        a stochastic action draws its Gaussian noise from ``rng`` (numpy)."""
        if not deterministic and self.deterministic_only:
            raise IlflowError(f"{self.path}: a {self.family.name} policy is deterministic; drop --stochastic")
        x = torch.as_tensor(np.asarray(obs, dtype=np.float32))
        single = x.dim() == len(self.observation_space.shape)
        latent = self.body(x.reshape(-1, int(np.prod(self.observation_space.shape))))
        if self.mean is None:
            a = latent
        else:
            a = self.mean(latent)
            if not deterministic:
                log_std = self.log_std(latent).clamp(LOG_STD_MIN, LOG_STD_MAX) if self.family is SAC else self.log_std
                rng = rng if rng is not None else np.random.default_rng()
                noise = torch.from_numpy(rng.standard_normal(tuple(a.shape)).astype(np.float32))
                a = a + log_std.exp() * noise
            if self.family.squashed:
                a = torch.tanh(a)
        a = a.numpy().reshape((-1, *self.action_space.shape))
        low, high = self.action_space.low, self.action_space.high  # SB3's unscale_action, or its clip
        a = low + (0.5 * (a + 1.0) * (high - low)) if self.family.squashed else np.clip(a, low, high)
        return a[0] if single else a


def is_sb3_zip(path: str | Path) -> bool:
    """Whether ``path`` names an existing file ending in ``.zip`` (what :func:`load_sb3_policy` reads)."""
    return Path(path).suffix.lower() == ".zip" and Path(path).is_file()


def load_sb3_policy(path: str | Path, env: gym.Env) -> SB3Policy:
    """The actor of the SB3 ``model.save()`` file ``path``, checked against ``env``'s spaces.

    Nothing is unpickled: ``data`` is parsed as JSON (its pickled values stay undecoded) and
    ``policy.pth`` is loaded with ``torch.load(weights_only=True)``.
    """
    path = Path(path)
    _refuse_vecnormalize(path)
    members = _read_members(path)
    data = parse_json(members["data"], f"{path}:data", nonfinite_ok=("$",))
    if not isinstance(data, dict):
        raise IlflowError(f"{path}:data: not a JSON object; not a Stable-Baselines3 save")
    where = f"{path}:policy.pth"
    state = load_weights_only(members["policy.pth"], where)
    if not isinstance(state, dict) or not all(isinstance(k, str) and isinstance(v, torch.Tensor)
                                              for k, v in state.items()):
        raise IlflowError(f"{where}: not a state dict (names → tensors); not a Stable-Baselines3 policy")
    check_finite(state, where)
    family = _family(state, where)
    activation = _activation(data, family, path)
    obs_space, act_space = _check_spaces(data, env, path)
    obs_dim, act_dim = int(np.prod(obs_space.shape)), int(np.prod(act_space.shape))
    used: set[str] = set()

    def chain(prefix: str, fan_in: int, *, last: nn.Module | None = None) -> tuple[nn.Sequential, list[int]]:
        layers = _linear_chain(state, prefix, where, used)
        modules, widths = [], []
        for i, (w, b) in enumerate(layers):
            linear = _linear(w, b, fan_in, f"{prefix}.{2 * i}", where)
            fan_in = linear.out_features
            widths.append(fan_in)
            is_last = i == len(layers) - 1
            modules += [linear, last if is_last and last is not None else ACTIVATIONS[activation]()]
        return nn.Sequential(*modules), widths

    if family is TD3:
        body, widths = chain("actor.mu", obs_dim, last=nn.Tanh())
        if not widths:
            raise IlflowError(f"{where}: actor.mu has no layers")
        mean, log_std, hidden, out_dim = None, None, widths[:-1], widths[-1]
    else:
        prefix, head = ("actor.latent_pi", "actor.mu") if family is SAC else ("mlp_extractor.policy_net", "action_net")
        body, hidden = chain(prefix, obs_dim)
        latent = hidden[-1] if hidden else obs_dim
        mean = _linear(state[f"{head}.weight"], state[f"{head}.bias"], latent, head, where)
        used |= {f"{head}.weight", f"{head}.bias"}
        if family is SAC:
            log_std = _linear(state["actor.log_std.weight"], state["actor.log_std.bias"], latent, "actor.log_std",
                              where)
            used |= {"actor.log_std.weight", "actor.log_std.bias"}
        else:
            log_std = state["log_std"].float()
            used.add("log_std")
            if tuple(log_std.shape) != (mean.out_features,):
                raise IlflowError(f"{where}: log_std has shape {tuple(log_std.shape)}, expected "
                                  f"({mean.out_features},) (gSDE policies are not supported)")
        out_dim = mean.out_features
    unexpected = sorted(k for k in state if k not in used and not k.startswith(family.ignored))
    if unexpected:
        raise IlflowError(f"{where}: unexpected tensors {unexpected[:3]} for an SB3 {family.name} MlpPolicy; "
                          "only the stock MlpPolicy is supported")
    if out_dim != act_dim:
        raise IlflowError(f"{path}: the policy acts in {out_dim} dims, the env's action space is {act_space.shape}; "
                          "this expert is for another env")
    body.eval().requires_grad_(False)
    for module in (mean, log_std):
        if isinstance(module, nn.Module):
            module.eval().requires_grad_(False)
    version = members["_stable_baselines3_version"].decode("utf-8", "replace").strip()[:40] or "unknown"
    return SB3Policy(family, body, mean, log_std, obs_space, act_space, activation, hidden, path, version)


def _refuse_vecnormalize(path: Path) -> None:
    """Refuse an expert saved beside VecNormalize statistics (SB3's and rl-zoo's layouts)."""
    for stats in (path.parent / "vecnormalize.pkl", path.parent / path.stem / "vecnormalize.pkl"):
        if stats.exists():
            raise IlflowError(f"{stats}: VecNormalize statistics beside {path.name} are a pickle and are not "
                              "supported; ilflow feeds the expert raw observations (train it without VecNormalize)")


def _read_members(path: Path) -> dict[str, bytes]:
    """``data``, ``policy.pth`` and ``_stable_baselines3_version`` (empty if absent) of the zip."""
    try:
        with zipfile.ZipFile(path) as zf:
            names = set(zf.namelist())
            for name in ("data", "policy.pth"):
                if name not in names:
                    raise IlflowError(f"{path}: no {name} inside; not a Stable-Baselines3 model.save() file")
            out = {}
            for name, cap in (("data", MAX_JSON_BYTES), ("policy.pth", MAX_WEIGHTS_BYTES),
                              ("_stable_baselines3_version", 1024)):
                if name not in names:
                    out[name] = b""
                    continue
                with zf.open(name) as f:  # reads at most cap + 1 bytes, whatever the header claims
                    out[name] = f.read(cap + 1)
                if len(out[name]) > cap:
                    raise IlflowError(f"{path}: {name} is over the {cap}-byte limit")
            return out
    except (zipfile.BadZipFile, zlib.error, EOFError) as e:
        raise IlflowError(f"{path}: not a readable zip archive ({e}); an SB3 expert is the .zip of model.save()") \
            from e
    except (NotImplementedError, RuntimeError) as e:  # unsupported compression, encryption
        raise IlflowError(f"{path}: cannot read the zip archive ({e})") from e
    except OSError as e:
        raise IlflowError(f"{path}: cannot be read ({e.strerror or e})") from e


def _family(state: dict, where: str) -> Family:
    """SAC, TD3/DDPG or PPO/A2C from the state dict's names; anything else is refused."""
    extractor = next((k for k in state if "features_extractor." in k), None)
    if extractor is not None:
        raise IlflowError(f"{where}: has a CNN or custom features extractor ({extractor}); only MlpPolicy "
                          "(flat Box observations) is supported")
    if "actor.log_std" in state:
        raise IlflowError(f"{where}: a gSDE policy (use_sde=True; actor.log_std is a matrix); not supported")
    if "actor.mu.weight" in state:
        missing = [k for k in ("actor.mu.bias", "actor.log_std.weight", "actor.log_std.bias") if k not in state]
        if missing:
            raise IlflowError(f"{where}: an SAC actor without {missing[0]}")
        return SAC
    if "actor.mu.0.weight" in state:
        return TD3
    if "action_net.weight" in state:
        missing = [k for k in ("action_net.bias", "log_std") if k not in state]
        if missing:
            raise IlflowError(f"{where}: an actor-critic policy without {missing[0]} (a discrete-action policy?); "
                              "only Box actions are supported")
        return PPO
    raise IlflowError(f"{where}: not the weights of an SB3 MlpPolicy of SAC, TD3/DDPG or PPO/A2C "
                      f"(tensors {sorted(state)[:4]})")


def _activation(data: dict, family: Family, path: Path) -> str:
    """The activation SB3 built, from ``data``'s plain JSON; checks what else would change acting."""
    if data.get("use_sde") is True:
        raise IlflowError(f"{path}: trained with gSDE (use_sde=True); not supported")
    policy_class = data.get("policy_class")
    module = policy_class.get("__module__") if isinstance(policy_class, dict) else None
    if module is not None and module != family.module:
        raise IlflowError(f"{path}: its policy class is from {module}, not SB3's {family.name} MlpPolicy "
                          f"({family.module}); custom and sb3-contrib policies are not supported")
    kwargs = data.get("policy_kwargs")
    kwargs = kwargs if isinstance(kwargs, dict) else {}
    extractor = kwargs.get("features_extractor_class")
    if extractor is not None and extractor != FLATTEN_EXTRACTOR:
        raise IlflowError(f"{path}: features_extractor_class {extractor}; only MlpPolicy's FlattenExtractor "
                          "is supported")
    text = kwargs.get("activation_fn")
    if text is None:
        return family.default_activation
    match = _ACTIVATION_TEXT.fullmatch(str(text))
    if match is None or match.group(1) not in ACTIVATIONS:
        raise IlflowError(f"{path}: activation_fn {text} is not supported (supported: {', '.join(ACTIVATIONS)})")
    return match.group(1)


def _linear_chain(state: dict, prefix: str, where: str, used: set[str]) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """``(weight, bias)`` of the Linear layers of the ``nn.Sequential`` at ``prefix``, as SB3's
    ``create_mlp`` lays them out: Linear at even indices, a parameter-free activation between."""
    layers: dict[int, dict[str, torch.Tensor]] = {}
    for key in state:
        if not key.startswith(prefix + "."):
            continue
        index, _, param = key[len(prefix) + 1:].partition(".")
        if not index.isdigit() or param not in ("weight", "bias"):
            raise IlflowError(f"{where}: {key} is not a Linear layer's weight or bias; only MLPs of Linear layers "
                              "and activations are supported")
        layers.setdefault(int(index), {})[param] = state[key]
        used.add(key)
    indices = sorted(layers)
    if indices != list(range(0, 2 * len(indices), 2)) or any(len(p) != 2 for p in layers.values()):
        raise IlflowError(f"{where}: {prefix} is not a chain of Linear layers with activations between "
                          f"(layers at {indices})")
    return [(layers[i]["weight"], layers[i]["bias"]) for i in indices]


def _linear(weight: torch.Tensor, bias: torch.Tensor, fan_in: int, name: str, where: str) -> nn.Linear:
    """An ``nn.Linear`` holding ``weight`` ``(out, fan_in)`` and ``bias`` ``(out,)``; other shapes are refused."""
    if weight.dim() != 2 or tuple(bias.shape) != (weight.shape[0],):
        raise IlflowError(f"{where}: {name} has weight {tuple(weight.shape)} and bias {tuple(bias.shape)}; "
                          "not a Linear layer")
    if weight.shape[1] != fan_in:
        raise IlflowError(f"{where}: {name} takes {weight.shape[1]} inputs where {fan_in} arrive (the env's "
                          "observation size or the layer before); this expert is for another env or network")
    linear = nn.Linear(weight.shape[1], weight.shape[0])
    with torch.no_grad():
        linear.weight.copy_(weight)
        linear.bias.copy_(bias)
    return linear


def _saved_box(data: dict, key: str, path: Path) -> dict | None:
    """The plain fields of ``data[key]`` (a space), refusing a space that is not a Box."""
    saved = data.get(key)
    if not isinstance(saved, dict):
        return None
    kind = str(saved.get(":type:", ""))
    if kind and not kind.endswith(".spaces.box.Box'>"):
        raise IlflowError(f"{path}: its {key} is {kind}; only flat Box spaces are supported")
    return saved


def _parse_bounds(text) -> np.ndarray | None:
    """A numpy array printed by ``str(array)`` (``"[-1. -1. -8.]"``), or ``None`` if it cannot be read back."""
    if not isinstance(text, str) or "..." in text:
        return None
    try:
        return np.array([float(v) for v in text.replace("[", " ").replace("]", " ").split()], dtype=np.float64)
    except ValueError:
        return None


def _check_spaces(data: dict, env: gym.Env, path: Path) -> tuple[gym.spaces.Box, gym.spaces.Box]:
    """The env's spaces, refused unless they are Boxes and those the policy was saved with."""
    spaces = []
    for key, space in (("observation_space", env.observation_space), ("action_space", env.action_space)):
        name = key.split("_")[0]
        if not isinstance(space, gym.spaces.Box):
            raise IlflowError(f"{path}: the env's {name} space is {space}; only Box spaces are supported")
        saved = _saved_box(data, key, path)
        if saved is not None:
            shape = saved.get("_shape")
            if isinstance(shape, list) and tuple(shape) != space.shape:
                raise IlflowError(f"{path}: trained on {name}s of shape {tuple(shape)}, the env's are {space.shape}; "
                                  "this expert is for another env")
            dtype = saved.get("dtype")
            if key == "observation_space" and isinstance(dtype, str) and not dtype.startswith("float"):
                raise IlflowError(f"{path}: trained on {dtype} observations (images?); only float vectors are "
                                  "supported")
            if key == "action_space":
                for bound, theirs in (("low", space.low), ("high", space.high)):
                    mine = _parse_bounds(saved.get(bound))
                    if mine is not None and mine.size in (1, theirs.size) and not np.allclose(
                            mine, theirs.astype(np.float64).ravel(), rtol=1e-6):
                        raise IlflowError(f"{path}: trained with action bounds {bound}={saved[bound]}, the env's are "
                                          f"{theirs}; this expert is for another env")
        spaces.append(space)
    if not np.all(np.isfinite(env.action_space.low)) or not np.all(np.isfinite(env.action_space.high)):
        raise IlflowError(f"{path}: the env's action bounds are not finite; SB3 experts need bounded actions")
    return spaces[0], spaces[1]
