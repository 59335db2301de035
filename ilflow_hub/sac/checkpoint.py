"""The SAC trainer's checkpoint: everything a run needs to continue bit-for-bit.

A checkpoint directory holds ``state.safetensors`` (networks, optimizer moments, the
replay buffer, the ``torch.Generator`` every random draw comes from) and ``state.json``
(the config, counters, per-env episode bookkeeping, timers, the device it was written
from). No pickle. On resume each env's unfinished episode is replayed from its reset seed
with the actions stored in the buffer, which puts a deterministic simulator back in exactly
the state it had.

The tensors are written from the CPU and loaded onto the resumed trainer's device, so a run
may move between CPU and GPU. The generator's state is the one thing that cannot move: a
CPU generator (Mersenne Twister) and a CUDA one (Philox) have different states and streams.
A resume onto the other kind of device starts a new stream, seeded from the checkpoint
(:func:`reseed_after_device_change`), and says so; on the same kind of device it continues
the saved stream bit for bit.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load_file

from ilflow_hub.atomic import atomic_dir
from ilflow_hub.errors import IlflowError
from ilflow_hub.jsonfile import check, read_json
from ilflow_hub.sac.buffer import RewardFn
from ilflow_hub.sac.config import SACConfig
from ilflow_hub.sac.episodes import episode_seed
from ilflow_hub.tensorfile import save_safetensors

CHECKPOINT_FORMAT = "ilflow-sac-checkpoint"
CHECKPOINT_VERSION = 1
_LEARNER = "reward_learner"  # the prefix of a reward learner's tensors, and its key in state.json
_COUNT = {"type": "integer", "minimum": 0}
# state.json as resuming reads it (what save_checkpoint writes)
STATE_SCHEMA = {
    "type": "object",
    "required": ["env_id", "config", "seed", "num_envs", "eval_seed", "reward", "vec_steps", "env_steps", "updates",
                 "episodes", "ep_index", "ep_start", "ep_return", "timers", "agent", "buffer"],
    "properties": {
        "env_id": {"type": "string"},
        "config": {"type": "object", "properties": {"buffer_size": {"type": "integer", "minimum": 1}}},
        "seed": _COUNT, "eval_seed": _COUNT, "num_envs": {"type": "integer", "minimum": 1},
        "reward": {"enum": ["env", "reward_fn"]},
        **{k: _COUNT for k in ("vec_steps", "env_steps", "updates", "episodes")},
        "ep_index": {"type": "array", "items": _COUNT},
        "ep_start": {"type": "array", "items": _COUNT},
        "ep_return": {"type": "array", "items": {"type": "number"}},
        "timers": {"type": "object", "additionalProperties": {"type": "number"}},
        "log_interval": {"type": "object", "required": ["updates", "env_steps", "step_s"],
                         "properties": {"updates": _COUNT, "env_steps": _COUNT, "step_s": {"type": "number"}}},
        "agent": {"type": "object"},
        "buffer": {"type": "object"},
        "device": {"type": "string", "minLength": 1},  # absent before devices: the CPU
    },
}


def save_checkpoint(trainer, directory: str | Path) -> Path:
    """Write ``trainer``'s state to ``directory`` (replaced atomically)."""
    tensors, agent_meta = trainer.agent.state_dict()
    buffer_tensors, buffer_meta = trainer.buffer.state_dict()
    tensors.update(buffer_tensors)
    tensors["rng.generator"] = trainer.generator.get_state()  # a CPU tensor for either kind of generator
    # the open log interval: a resumed run's next "train" event averages what an uninterrupted one's does
    tensors["log.update_sums"] = trainer._update_sums.detach().cpu()
    meta = {
        "format": CHECKPOINT_FORMAT,
        "format_version": CHECKPOINT_VERSION,
        "env_id": trainer.env_id,
        "config": trainer.config.to_dict(),
        "seed": trainer.seed,
        "num_envs": trainer.num_envs,
        "eval_seed": trainer.eval_seed,
        "reward": "env" if trainer.reward_fn is None else "reward_fn",
        "vec_steps": trainer.vec_steps,
        "env_steps": trainer.env_steps,
        "updates": trainer.updates,
        "episodes": trainer.episodes,
        "ep_index": trainer.ep_index.tolist(),
        "ep_start": trainer.ep_start.tolist(),
        "ep_return": trainer.ep_return.tolist(),
        "timers": trainer.timers,
        "log_interval": dict(trainer._interval),
        "agent": agent_meta,
        "buffer": buffer_meta,
        "device": str(trainer.device),
    }
    if trainer.reward_learner is not None:
        learner_tensors, meta["reward_learner"] = trainer.reward_learner.state_dict()
        tensors.update({f"{_LEARNER}.{k}": v for k, v in learner_tensors.items()})
    with atomic_dir(directory, overwrite=True, what="checkpoint") as tmp:
        save_safetensors(tensors, tmp / "state.safetensors")
        (tmp / "state.json").write_text(json.dumps(meta))
    return Path(directory)


def reseed_after_device_change(trainer) -> None:
    """Seed ``trainer.generator`` after a resume onto the other kind of device than the checkpoint's.

    The new seed is a function of the run's seed and how far it got, so two resumes of the same
    checkpoint on the same device still draw the same numbers; the stream differs from the one
    the run would have drawn without the change.
    """
    state = np.random.SeedSequence([trainer.seed, trainer.vec_steps, trainer.updates, trainer.episodes])
    trainer.generator.manual_seed(int(state.generate_state(1, dtype=np.uint64)[0]))
    trainer.reseeded = True


def resume_trainer(cls, directory: str | Path, make_env: Callable[[], gym.Env], *, reward_fn: RewardFn | None = None,
                   buffer_size: int | None = None, device: str | torch.device = "cpu", reward_learner=None):
    """A ``cls`` (:class:`~ilflow_hub.sac.trainer.Trainer`) rebuilt from ``directory`` on ``device``."""
    directory = Path(directory)
    meta, tensors = read_checkpoint(directory)
    if buffer_size is not None and buffer_size != meta["config"]["buffer_size"]:
        if buffer_size < meta["config"]["buffer_size"]:
            raise IlflowError(f"checkpoint {directory}: buffer size {buffer_size} is below the run's "
                              f"{meta['config']['buffer_size']}; a resume can only grow it")
        meta["config"] = dict(meta["config"], buffer_size=int(buffer_size))
    if (meta["reward"] == "env") != (reward_fn is None):
        raise IlflowError(
            f"checkpoint {directory}: it was trained with reward={meta['reward']}; pass the same kind of reward to resume"
        )
    if (_LEARNER in meta) != (reward_learner is not None):
        trained = "with" if _LEARNER in meta else "without"
        raise IlflowError(f"checkpoint {directory}: it was trained {trained} a reward learner; resume it the same way")
    trainer = cls(make_env, SACConfig.from_dict(meta["config"]), seed=meta["seed"], num_envs=meta["num_envs"],
                  reward_fn=reward_fn, eval_seed=meta["eval_seed"], device=device, reward_learner=reward_learner)
    if meta["env_id"] != trainer.env_id:
        raise IlflowError(f"checkpoint {directory}: trained on {meta['env_id']}, resumed on {trainer.env_id}")
    trainer.agent.load_state_dict(tensors, meta["agent"])
    trainer.buffer.load_state_dict(tensors, meta["buffer"])
    if reward_learner is not None:
        prefix = _LEARNER + "."
        reward_learner.load_state_dict({k[len(prefix):]: v for k, v in tensors.items() if k.startswith(prefix)},
                                       meta[_LEARNER])
    trainer.vec_steps, trainer.updates, trainer.episodes = meta["vec_steps"], meta["updates"], meta["episodes"]
    trainer.resumed_from = torch.device(meta.get("device", "cpu"))
    if trainer.resumed_from.type == trainer.device.type:
        trainer.generator.set_state(tensors["rng.generator"])
    else:
        reseed_after_device_change(trainer)  # the saved state is another generator's (see the module docstring)
    trainer.ep_index = np.array(meta["ep_index"], dtype=np.int64)
    trainer.ep_start = np.array(meta["ep_start"], dtype=np.int64)
    trainer.ep_return = np.array(meta["ep_return"], dtype=np.float64)
    trainer.timers = dict(meta["timers"])
    sums = tensors.get("log.update_sums")
    if sums is not None and sums.shape == trainer._update_sums.shape and "log_interval" in meta:
        # (absent in checkpoints from before it was kept: the first interval after the resume starts empty)
        trainer._update_sums = sums.to(trainer.device)
        trainer._interval = {"updates": int(meta["log_interval"]["updates"]),
                             "env_steps": int(meta["log_interval"]["env_steps"]),
                             "step_s": float(meta["log_interval"]["step_s"])}
    trainer.obs = np.stack([_replay_episode(trainer, j) for j in range(trainer.num_envs)]).astype(trainer.obs.dtype)
    return trainer


def _replay_episode(trainer, j: int) -> np.ndarray:
    """Put env ``j`` back mid-episode: reset with its seed, re-apply the stored actions."""
    env = trainer.envs.envs[j]
    obs, _ = env.reset(seed=int(episode_seed(trainer.seed, j, trainer.ep_index[j])))
    length = int(trainer.vec_steps - trainer.ep_start[j])
    if length == 0:
        return obs
    try:
        rows = trainer.buffer.rows_of(int(trainer.ep_start[j]) * trainer.num_envs + j, length, stride=trainer.num_envs)
    except IndexError as e:
        raise IlflowError("checkpoint: the unfinished episode is longer than the replay buffer; cannot resume it") from e
    for action in trainer.to_env_action(trainer.buffer.actions[rows].cpu().numpy()):
        obs, *_ = env.step(action)
    if not np.array_equal(np.asarray(obs, dtype=np.float32), trainer.buffer.next_obs[rows[-1]].cpu().numpy()):
        raise IlflowError(
            f"checkpoint: env {trainer.env_id} did not reproduce its episode from seed and actions "
            "(non-deterministic env); cannot resume mid-episode"
        )
    return obs


def read_checkpoint(directory: Path) -> tuple[dict, dict[str, torch.Tensor]]:
    """Load ``state.json`` and ``state.safetensors`` from a checkpoint directory, checked."""
    for name in ("state.json", "state.safetensors"):
        if not os.path.lexists(directory / name):
            raise IlflowError(f"checkpoint {directory}: missing {name}; is this a SAC checkpoint directory?")
    meta = read_json(directory / "state.json")
    if not isinstance(meta, dict) or meta.get("format") != CHECKPOINT_FORMAT \
            or meta.get("format_version") != CHECKPOINT_VERSION:
        raise IlflowError(f"checkpoint {directory}: not a version-{CHECKPOINT_VERSION} {CHECKPOINT_FORMAT}")
    check(meta, STATE_SCHEMA, directory / "state.json")
    try:
        tensors = load_file(str(directory / "state.safetensors"))
    except (SafetensorError, ValueError, OSError) as e:
        raise IlflowError(f"checkpoint {directory}: unreadable ({e}); it may be corrupt") from e
    return meta, tensors
