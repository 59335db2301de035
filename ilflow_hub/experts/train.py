"""Train an expert: classic SAC on the env reward, periodic evaluation, checkpoint/resume.

A run directory holds ``checkpoint/`` (replaced atomically, resumed automatically),
``policy/`` (the artifact: the best evaluation so far, always usable while training
runs) and ``metrics.jsonl`` (episodes, evaluations, checkpoints). At the end the chosen
policy is re-evaluated on seeds it was not selected on, and those numbers go in its
``config.json`` ``evaluation``; the selection numbers stay under ``training``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path

from ilflow_hub.envs.registry import make_env
from ilflow_hub.errors import IlflowError
from ilflow_hub.policy.artifact import evaluate_policy, load_policy, policy_config, save_policy
from ilflow_hub.runlog import LOCK_NAME, RunLock, trim_metrics
from ilflow_hub.sac.config import SACConfig
from ilflow_hub.sac.config import preset as sac_preset
from ilflow_hub.sac.trainer import Trainer

# Warm-up lengths that work per env family: short tasks start learning early.
LEARNING_STARTS = {"Pendulum-v1": 1_000, "InvertedPendulum-v5": 1_000, "InvertedDoublePendulum-v5": 1_000}
DEFAULT_LEARNING_STARTS = 10_000
SELECTION_SEED, FINAL_SEED = 10_000, 20_000


def train_expert(
    env_id: str,
    steps: int,
    out: str | Path,
    *,
    seed: int = 0,
    preset: str = "cpu",
    config: SACConfig | None = None,
    progress: Callable[[dict], None] | None = None,
    eval_every: int | None = None,
    eval_episodes: int = 10,
    checkpoint_every: int | None = None,
    learning_starts: int | None = None,
    buffer_size: int | None = None,
    num_envs: int = 1,
) -> Path:
    """Train (or resume) an expert for ``env_id`` up to ``steps`` env steps; return the artifact path.

    Args:
        env_id: gymnasium id, e.g. ``Hopper-v5``.
        steps: total env steps (a resumed run continues to the same total).
        out: run directory; if it holds a checkpoint, training resumes from it.
        seed: run seed.
        preset: SAC preset name (``cpu`` or ``paper``), used in classic mode.
        config: a full configuration instead of the preset (switched to classic mode).
        progress: called with every event dict (``kind`` = episode/eval/checkpoint/final,
            ``step``, ``total``, returns).
        eval_every: env steps between evaluations (default ``steps // 20``).
        eval_episodes: deterministic episodes per evaluation (≥ 10 recommended).
        checkpoint_every: env steps between checkpoints (default ``steps // 10``).
        learning_starts: uniform-random warm-up steps (default per env).
        buffer_size: replay capacity (default: the preset's, capped at ``steps``).
        num_envs: envs stepped together.
    """
    from ilflow_hub.checks import at_least

    for name, value in (("--steps", steps), ("--eval-every", eval_every), ("eval_episodes", eval_episodes),
                        ("checkpoint_every", checkpoint_every), ("buffer_size", buffer_size), ("num_envs", num_envs)):
        at_least(name, value)
    at_least("learning_starts", learning_starts, 0)
    out = Path(out)
    make_env(env_id).close()  # fail fast, with a one-line error, on an unknown id
    if preset is not None and config is None:
        sac_preset(preset)  # an unknown preset fails before anything is written
    lock = RunLock(out)
    if out.is_dir():
        lock.acquire()
    try:
        return _train_expert(out, lock, env_id, steps, seed=seed, preset=preset, config=config, progress=progress,
                             eval_every=eval_every, eval_episodes=eval_episodes, checkpoint_every=checkpoint_every,
                             learning_starts=learning_starts, buffer_size=buffer_size, num_envs=num_envs)
    finally:
        lock.release()


def _train_expert(out: Path, lock: RunLock, env_id, steps, *, seed, preset, config, progress, eval_every,
                  eval_episodes, checkpoint_every, learning_starts, buffer_size, num_envs) -> Path:
    ckpt, policy_dir, metrics = out / "checkpoint", out / "policy", out / "metrics.jsonl"
    make = lambda: make_env(env_id)  # noqa: E731
    if ckpt.is_dir():
        trainer = Trainer.resume(ckpt, make)
        trim_metrics(metrics, trainer.env_steps)  # what came after the checkpoint is redone
    else:
        if out.exists() and any(p.name != LOCK_NAME for p in out.iterdir()):
            raise IlflowError(f"{out}: exists and holds no checkpoint to resume; choose an empty or new directory")
        base = (config if config is not None else sac_preset(preset)).classic(
            gamma=config.gamma if config is not None and not config.finite_horizon else 0.99
        )
        base = base.replace(
            learning_starts=LEARNING_STARTS.get(env_id, DEFAULT_LEARNING_STARTS) if learning_starts is None else learning_starts,
            buffer_size=min(base.buffer_size, steps) if buffer_size is None else buffer_size,
        )
        trainer = Trainer(make, base, seed=seed, num_envs=num_envs, eval_seed=SELECTION_SEED)
    out.mkdir(parents=True, exist_ok=True)
    lock.acquire()

    best = -math.inf
    if (policy_dir / "config.json").is_file():
        best = json.loads((policy_dir / "config.json").read_text())["training"]["selection"]["return_mean"]

    def training_info(selection: dict) -> dict:
        return {"algorithm": "SAC (ilflow_hub.sac, classic mode: discounted, env reward)",
                "preset": preset if config is None else "custom",
                "config": trainer.config.to_dict(), "seed": trainer.seed, "steps": trainer.env_steps,
                "total_steps": steps, "wall_time_s": round(trainer.timers["wall_s"], 1),
                "selection": selection}

    def save_current(evaluation: dict) -> None:
        nonlocal best
        best = evaluation["return_mean"]
        artifact = policy_config(trainer.envs.envs[0], trainer.agent.actor, env_id=env_id,
                                 evaluation=evaluation, training=training_info(evaluation))
        save_policy(policy_dir, trainer.agent.actor, artifact, overwrite=True)

    def on_event(event: dict) -> None:
        event = dict(event, total=steps)
        if event["kind"] == "eval" and event["return_mean"] > best:
            save_current({k: event[k] for k in ("episodes", "return_mean", "return_std", "returns", "seeds")})
            event["saved"] = True
        with open(metrics, "a") as f:
            f.write(json.dumps(event) + "\n")
        if progress is not None:
            progress(event)

    trainer.train(
        steps,
        checkpoint_dir=ckpt,
        checkpoint_every=checkpoint_every or max(steps // 10, 1),
        eval_every=eval_every or max(steps // 20, 1),
        eval_episodes=eval_episodes,
        callback=on_event,
    )
    last = trainer.evaluate(eval_episodes).to_dict()
    if last["return_mean"] > best:
        save_current({k: last[k] for k in ("episodes", "return_mean", "return_std", "returns", "seeds")})

    env = make_env(env_id)
    policy = load_policy(policy_dir, env)
    final = evaluate_policy(policy, env, max(eval_episodes, 10), seed=FINAL_SEED)
    env.close()
    save_policy(policy_dir, policy.actor, dict(policy.config, evaluation=final), overwrite=True)
    on_event({"kind": "final", "step": trainer.env_steps, **final})
    from ilflow_hub.viz.curves import write_curves

    write_curves(metrics, out / "curves.png", title=f"SAC on the env reward, {env_id}")
    return policy_dir
