"""Train an expert: classic SAC on the env reward, periodic evaluation, checkpoint/resume.

The run directory is :class:`~ilflow_hub.runlog.RunDir`'s layout, as for IL-flOw runs:
``run.json`` (what was asked), ``checkpoint/`` (replaced atomically; continued only with
``resume=True``), ``policy/`` (slot ``latest``: the latest evaluation's policy), ``best/``
(slot ``best``: the best evaluation's policy by env return, always usable while training
runs) and ``metrics.jsonl``. At the end the best policy is re-evaluated on seeds it was not
selected on, and those numbers go in its ``config.json`` ``evaluation``; the selection
numbers stay under ``training``. ``best/`` is the expert.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

from ilflow_hub import __version__
from ilflow_hub.devices import resolve_device
from ilflow_hub.envs.registry import make_env
from ilflow_hub.envs.rollout import EVAL_SEED
from ilflow_hub.errors import IlflowError
from ilflow_hub.jsonfile import read_json
from ilflow_hub.policy.artifact import evaluate_policy, load_policy, policy_config, save_policy
from ilflow_hub.runlog import RunDir
from ilflow_hub.runloop import RunLoop
from ilflow_hub.sac.buffer import check_buffer_fits
from ilflow_hub.sac.config import SACConfig
from ilflow_hub.sac.config import preset as sac_preset
from ilflow_hub.sac.trainer import Trainer
from ilflow_hub.threads import torch_threads

# Warm-up lengths that work per env family: short tasks start learning early.
LEARNING_STARTS = {"Pendulum-v1": 1_000, "InvertedPendulum-v5": 1_000, "InvertedDoublePendulum-v5": 1_000}
DEFAULT_LEARNING_STARTS = 10_000
# Selection on the evaluation seeds every run uses; the final numbers on seeds never selected on.
SELECTION_SEED, FINAL_SEED = EVAL_SEED, 2 * EVAL_SEED
EXPERT_RUN_FORMAT = "ilflow-expert-run"
# What a resume reads of best/config.json: the return the best policy was selected with.
_SELECTION_SCHEMA = {"type": "object", "required": ["training"], "properties": {"training": {
    "type": "object", "required": ["selection"], "properties": {"selection": {
        "type": "object", "required": ["return_mean"], "properties": {"return_mean": {"type": "number"}}}}}}}


def expert_run(out: str | Path, *, tensorboard: bool | None = None) -> RunDir:
    """The run directory of an expert run at ``out``."""
    return RunDir(out, EXPERT_RUN_FORMAT, what="expert run", tensorboard=tensorboard)


def train_expert(
    env_id: str,
    steps: int,
    out: str | Path,
    *,
    seed: int | None = None,
    preset: str | None = None,
    resume: bool = False,
    config: SACConfig | None = None,
    progress: Callable[[dict], None] | None = None,
    eval_every: int | None = None,
    eval_episodes: int = 10,
    checkpoint_every: int | None = None,
    learning_starts: int | None = None,
    buffer_size: int | None = None,
    num_envs: int = 1,
    tensorboard: bool | None = None,
    device: str = "auto",
) -> Path:
    """Train (or, with ``resume``, continue) an expert for ``env_id`` up to ``steps`` env steps.

    Args:
        env_id: gymnasium id, e.g. ``Hopper-v5``.
        steps: total env steps (a resumed run continues to this total).
        out: run directory: new (or empty), or an expert run to continue with ``resume``.
        seed: run seed (default 0).
        preset: SAC preset name (``cpu``, the default, or ``paper``), used in classic mode.
        resume: continue the run in ``out`` from its checkpoint; options that differ from
            its ``run.json`` are refused.
        config: a full configuration instead of the preset (switched to classic mode).
        progress: called with every event dict (``kind`` = episode/eval/checkpoint/final,
            ``step``, ``total``, returns).
        eval_every: env steps between evaluations (default ``steps // 20``; kept on resume).
        eval_episodes: deterministic episodes per evaluation (≥ 10 recommended).
        checkpoint_every: env steps between checkpoints (default ``steps // 10``).
        learning_starts: uniform-random warm-up steps (default per env).
        buffer_size: replay capacity (default: the preset's, capped at ``steps``); a resume
            may grow it.
        num_envs: envs stepped together.
        tensorboard: also write TensorBoard event files to ``out/tensorboard`` (None: when
            the ``tensorboard`` package is installed).
        device: where to train: ``auto`` (CUDA when available), ``cpu`` or ``cuda[:N]``
            (:func:`~ilflow_hub.devices.resolve_device`); recorded in ``run.json``. A resume may
            train on another device than the run did. Every session logs a ``kind="device"``
            event (also to ``progress``) whose ``message`` says where it trains and, on a
            resume that changed device, what that did to the random stream.

    Returns:
        The expert: ``out/best``.
    """
    from ilflow_hub.checks import at_least, seed as check_seed

    for name, value in (("--steps", steps), ("--eval-every", eval_every), ("eval_episodes", eval_episodes),
                        ("checkpoint_every", checkpoint_every), ("buffer_size", buffer_size), ("num_envs", num_envs)):
        at_least(name, value)
    at_least("learning_starts", learning_starts, 0)
    check_seed("--seed", seed)
    device = resolve_device(device)
    run_dir = expert_run(out, tensorboard=tensorboard)
    make_env(env_id).close()  # fail fast, with a one-line error, on an unknown id
    if preset is not None and config is None:
        sac_preset(preset)  # an unknown preset fails before anything is written
    with run_dir.training():
        return _train_expert(run_dir, env_id, steps, seed=seed, preset=preset, resume=resume, config=config,
                             progress=progress, eval_every=eval_every, eval_episodes=eval_episodes,
                             checkpoint_every=checkpoint_every, learning_starts=learning_starts,
                             buffer_size=buffer_size, num_envs=num_envs, device=device)


def _train_expert(run_dir: RunDir, env_id, steps, *, seed, preset, resume, config, progress, eval_every,
                  eval_episodes, checkpoint_every, learning_starts, buffer_size, num_envs, device) -> Path:
    make = lambda: make_env(env_id)  # noqa: E731
    run_dir.refuse_unresumable()  # no checkpoint, but policies or results: kept, never restarted
    dead = run_dir.is_dead()  # died before its first checkpoint: started again, once the inputs are checked
    if resume and dead:
        # start again with the settings it was created with
        old = run_dir.read()
        run_dir.refuse_conflicts([("--env", env_id, old["env_id"])])
        seed = old["seed"] if seed is None else seed
        preset = old["preset"] if preset is None and old["preset"] != "custom" else preset
        eval_every = eval_every or old["eval_every"]
    if dead:
        resume = False
    if resume:
        if not run_dir.started:
            run_dir.read()  # names a directory that is not a run
            raise IlflowError(f"{run_dir.root}: nothing to resume (no checkpoint/); start it without --resume")
        run = run_dir.read()
        run_dir.refuse_fewer_steps(steps)
        run_dir.refuse_conflicts([("--env", env_id, run["env_id"]), ("--seed", seed, run["seed"]),
                                  ("--preset", preset if config is None else "custom", run["preset"])])
        run_dir.grow_buffer(run, buffer_size, option="buffer_size")
        run.update(steps=steps, eval_every=eval_every or run["eval_every"])
        if buffer_size is not None or str(device) != run.get("device", "cpu"):
            check_buffer_fits(run["buffer_size"], make, option="buffer_size", device=device)
        trainer = Trainer.resume(run_dir.checkpoint, make, buffer_size=run["buffer_size"], device=device)
        logged = run_dir.resume_to(trainer.env_steps)  # what came after the checkpoint is redone
        session = run_dir.record_device(run, trainer.device, step=trainer.env_steps, resumed_from=trainer.resumed_from,
                                        reseeded=trainer.reseeded)
        run_dir.write(run)
    else:
        if not dead:
            run_dir.refuse_existing()
        base = (config if config is not None else sac_preset(preset or "cpu")).classic(
            gamma=config.gamma if config is not None and not config.finite_horizon else 0.99
        )
        base = base.replace(
            learning_starts=LEARNING_STARTS.get(env_id, DEFAULT_LEARNING_STARTS) if learning_starts is None else learning_starts,
            buffer_size=min(base.buffer_size, steps) if buffer_size is None else buffer_size,
        )
        run = {"format_version": 1, "tool": f"ilflow-hub {__version__}", "env_id": env_id, "seed": seed or 0,
               "preset": (preset or "cpu") if config is None else "custom", "steps": steps,
               "eval_every": eval_every or max(steps // 20, 1), "eval_episodes": eval_episodes,
               "selection_seed": SELECTION_SEED, "final_seed": FINAL_SEED, "buffer_size": base.buffer_size,
               "num_envs": num_envs}
        session = run_dir.record_device(run, device)
        check_buffer_fits(base.buffer_size, make, option="buffer_size", device=device)
        trainer = Trainer(make, base, seed=seed or 0, num_envs=num_envs, eval_seed=SELECTION_SEED, device=device)
        if dead:
            run_dir.clear_dead()  # every input is checked by now
        run_dir.create(run)
        logged = []
    best_dir = run_dir.best
    best = -math.inf
    if (best_dir / "config.json").is_file():
        best = read_json(best_dir / "config.json", _SELECTION_SCHEMA)["training"]["selection"]["return_mean"]

    def save(where: Path, evaluation: dict) -> None:
        actor = trainer.agent.cpu_actor()
        training = {"algorithm": "SAC (ilflow_hub.sac, classic mode: discounted, env reward)",
                    "preset": run["preset"], "config": trainer.config.to_dict(), "seed": trainer.seed,
                    "steps": trainer.env_steps, "total_steps": steps,
                    "wall_time_s": round(trainer.timers["wall_s"], 1), "selection": evaluation}
        artifact = policy_config(trainer.envs.envs[0], actor, env_id=env_id, evaluation=evaluation, training=training)
        save_policy(where, actor, artifact, overwrite=True)

    # An expert is selected by its env return (what it is trained on).
    loop = RunLoop(run_dir, trainer, steps, eval_every=run["eval_every"],
                   evaluate=lambda: trainer.evaluate(eval_episodes).to_dict(), save=save, score="return_mean",
                   flag="saved", best=best, logged=logged, progress=progress,
                   checkpoint_every=checkpoint_every or max(steps // 10, 1), evaluate_at_end=False)
    loop.run(session)
    # The policy as training ended (also after a resume that had nothing left to train);
    # not logged, as it may repeat the last evaluation.
    loop.save_slots(trainer.evaluate(eval_episodes).to_dict())

    env = make_env(env_id)
    policy = load_policy(best_dir, env)
    with torch_threads(trainer.config.num_threads):
        final = evaluate_policy(policy, env, max(eval_episodes, 10), seed=FINAL_SEED)
    env.close()
    save_policy(best_dir, policy.actor, dict(policy.config, evaluation=final), overwrite=True)
    loop.log({"kind": "final", "step": trainer.env_steps, **final, "total": steps})
    from ilflow_hub.viz.curves import write_curves

    write_curves(run_dir.metrics, run_dir.curves, title=f"SAC on the env reward, {env_id}")
    return best_dir
