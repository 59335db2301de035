"""``ilflow policy train``: finite-horizon SAC against a pulled flow reward, in a run directory.

The directory's layout is :mod:`ilflow_hub.imitation.run`'s. A run is never overwritten:
an existing directory is continued with ``resume=True`` (from its last checkpoint, as if
uninterrupted, refusing options that would change it) or refused; one that died before
its first checkpoint is started over.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from ilflow_hub import __version__
from ilflow_hub.atomic import atomic_write_text
from ilflow_hub.devices import resolve_device
from ilflow_hub.errors import IlflowError
from ilflow_hub.imitation.evaluate import EVAL_SEED, evaluate, normalized, random_returns
from ilflow_hub.imitation.run import RUN_FORMAT, RunFiles, RunSetup, load_run, run_shaping
from ilflow_hub.reward.model import load_reward
from ilflow_hub.reward.shaping import RewardShaping, check_paper_knob, default_gamma, form_named
from ilflow_hub.runlog import RunLock, read_metrics
from ilflow_hub.threads import torch_threads

def _refuse_conflicts(files: RunFiles, run: dict, **given) -> None:
    """A resume continues the run as it was started: refuse options that would change it."""
    shaping = run_shaping(files, run)
    files.refuse_conflicts([
        ("--env", given.get("env_id"), run["env_id"]),
        ("--seed", given.get("seed"), run.get("seed")),
        ("--preset", given.get("preset"), run.get("preset")),
        ("--gamma", given.get("gamma"), run.get("gamma", 1.0)),
        ("--state-weight", given.get("state_weight"), shaping.state_weight),
        ("--form", given.get("form"), shaping.form),
    ])
    root = files.root
    reward = given.get("reward")
    same_path = reward is not None and Path(reward).exists() and Path(run["reward"]["ref"]).exists() and \
        Path(reward).resolve() == Path(run["reward"]["ref"]).resolve()
    if reward is not None and not same_path and reward not in (run["reward"]["ref"], run["reward"].get("repo_id")):
        raise IlflowError(f"{root}: --reward {reward} is not the run's reward ({run['reward']['ref']}); a resume "
                          "keeps its pinned reward (leave --reward out, or start a new --out)")
    if given.get("shaping") is not None and given["shaping"] != shaping:
        raise IlflowError(f"{root}: the given shaping differs from the run's ({shaping}); start a new --out")
    if given.get("config") is not None:
        raise IlflowError(f"{root}: a resume keeps the run's SAC config; do not pass config")


def train_policy(
    reward: str | None,
    env_id: str | None,
    steps: int,
    out: str | Path,
    *,
    seed: int | None = None,
    preset: str | None = None,
    resume: bool = False,
    eval_every: int | None = None,
    record_every: int | None = None,
    eval_episodes: int = 10,
    state_weight: float | None = None,
    form: str | None = None,
    shaping: RewardShaping | None = None,
    learning_starts: int | None = None,
    buffer_size: int | None = None,
    gamma: float | None = None,
    config=None,
    progress: Callable[[dict], None] | None = None,
    tensorboard: bool | None = None,
    device: str = "auto",
) -> dict:
    """Train (or resume) an IL-flOw policy for ``steps`` env steps; return the summary.

    Args:
        reward: reward model path or Hub id (pinned at its commit in ``run.json``); on
            resume it may be None (the pinned one is used).
        env_id: the gymnasium env; must match the reward's.
        steps: total env steps (a resumed run continues to this total).
        out: the run directory.
        seed: run seed (networks, resets, warm-up); default 0.
        preset: SAC preset, ``cpu`` (default) or ``paper`` (finite-horizon either way).
        resume: continue the run in ``out`` from its last checkpoint.
        eval_every: env steps between evaluations (default ``steps // 10``; a resumed run
            keeps the one it started with, recorded in run.json).
        record_every: env steps between recorded snapshots (default ``steps // 5``; kept
            on resume likewise).
        eval_episodes: deterministic evaluation episodes (fixed seeds).
        state_weight: w of the state-density term, the knob of ``form="paper"`` (refused with
            another form or none: a weight never chooses the form).
        form: the reward form, ``contrast`` or ``paper`` (:data:`~ilflow_hub.reward.shaping.FORMS`;
            None: the reward's default, ``contrast`` where it has the flows).
        shaping: a full :class:`~ilflow_hub.reward.shaping.RewardShaping` instead of
            ``form`` and ``state_weight``.
        learning_starts: uniform-random warm-up steps (default: 10% of ``steps``, ≤ 5000).
        buffer_size: replay capacity in transitions (default: ``steps``, at most the
            preset's 1M), recorded in run.json; a resume may grow it.
        gamma: discount inside the horizon (default: the form's measured design, 0.99 for
            ``contrast``, 1 (the paper's undiscounted objective) for the others; the horizon
            still ends every bootstrap).
        config: a full :class:`~ilflow_hub.sac.SACConfig` instead of the preset.
        progress: called with each event dict (episodes and evaluations, and once per session
            a ``kind="device"`` event whose ``message`` says where it trains), as logged.
        tensorboard: also write TensorBoard event files to ``out/tensorboard`` (None: when
            the ``tensorboard`` package is installed).
        device: where to train: ``auto`` (CUDA when available), ``cpu`` or ``cuda[:N]``
            (:func:`~ilflow_hub.devices.resolve_device`). The agent, the replay buffer and the
            reward that labels it live there (evaluation scores on the CPU); recorded in
            ``run.json``. A resume may train on another device than the run did.
    """
    from ilflow_hub.checks import at_least, finite, seed as check_seed, state_weight as check_state_weight
    from ilflow_hub.sac.config import preset as sac_preset

    files = RunFiles(Path(out), tensorboard=tensorboard)
    at_least("--steps", steps)
    check_seed("--seed", seed)
    at_least("--eval-every", eval_every)
    at_least("--record-every", record_every)
    at_least("--eval-episodes", eval_episodes)
    at_least("--buffer-size", buffer_size)
    at_least("learning_starts", learning_starts, 0)
    check_state_weight("--state-weight", state_weight)
    check_paper_knob(state_weight, form, "--state-weight")
    if form is not None:
        form_named(form)  # an unknown or research form fails here, before anything is written
    device = resolve_device(device)
    if gamma is not None and not (finite("--gamma", gamma) > 0 and gamma <= 1):
        raise IlflowError(f"--gamma must be in (0, 1], got {gamma}")
    if preset is not None and config is None:
        sac_preset(preset)  # an unknown preset fails here, before anything is written
    from ilflow_hub.atomic import refuse_overlap

    refuse_overlap(files.root, [reward], what="run directory")  # a run inside its reward would be pushed with it
    lock = files.lock
    new_root = not files.root.exists()
    if not new_root:
        lock.acquire()  # before anything in it is read or changed
    new_run = not files.run_json.is_file()
    try:
        return _train_policy(files, lock, reward, env_id, steps, seed=seed, preset=preset, resume=resume,
                             eval_every=eval_every, record_every=record_every, eval_episodes=eval_episodes,
                             state_weight=state_weight, form=form, shaping=shaping, learning_starts=learning_starts,
                             buffer_size=buffer_size, gamma=gamma, config=config, progress=progress, device=device)
    except BaseException:
        files.close()
        if new_run:  # failed before its first checkpoint: nothing was trained, so nothing is left
            files.discard_if_unstarted(new_root)
        raise
    finally:
        files.close()
        lock.release()


def _train_policy(files: RunFiles, lock: RunLock, reward, env_id, steps, *, seed, preset, resume, eval_every,
                  record_every, eval_episodes, state_weight, form, shaping, learning_starts, buffer_size, gamma,
                  config, progress, device) -> dict:
    """Create or resume the run, build the trainer, train with periodic evaluation, summarize."""
    resume = _create_or_resume(files, reward, env_id, steps, seed=seed, preset=preset, resume=resume,
                               eval_every=eval_every, record_every=record_every, eval_episodes=eval_episodes,
                               state_weight=state_weight, form=form, shaping=shaping, buffer_size=buffer_size,
                               gamma=gamma, config=config, device=device)
    setup = load_run(files)
    trainer = _build_trainer(setup, resume, steps, config=config, learning_starts=learning_starts, device=device)
    session = files.record_device(setup.run, trainer.device, step=trainer.env_steps,
                                  resumed_from=trainer.resumed_from, reseeded=trainer.reseeded)
    if resume:  # a new run's run.json holds its device already
        files.write(setup.run)
    # run.json holds the cadence a run started with (runs from before it did: the old defaults)
    eval_every = eval_every or setup.run.get("eval_every") or max(steps // 10, 1)
    record_every = record_every or setup.run.get("record_every") or max(steps // 5, eval_every)
    started = time.perf_counter()
    selection = _Selection(setup, trainer, steps, record_every, progress)
    selection.log({**session, "total": steps})  # where this session trains, in the log beside run.json's record

    def on_trainer_event(event: dict) -> None:
        if event["kind"] in ("episode", "train"):
            selection.log({**event, "total": steps})

    if trainer.env_steps > 0 and not selection.evaluated_at(trainer.env_steps):
        selection.evaluate()  # killed after the checkpoint, before its evaluation was logged
    next_point = (trainer.env_steps // eval_every + 1) * eval_every
    while trainer.env_steps < steps:
        trainer.train(min(next_point, steps), checkpoint_dir=files.checkpoint, callback=on_trainer_event)
        selection.evaluate()
        next_point += eval_every
    return _summarize(setup, trainer, time.perf_counter() - started)


def _create_or_resume(files: RunFiles, reward, env_id, steps, *, seed, preset, resume, eval_every, record_every,
                      eval_episodes, state_weight, form, shaping, buffer_size, gamma, config, device) -> bool:
    """Write (or update) ``run.json``; whether the trainer resumes from the checkpoint."""
    from ilflow_hub.sac.buffer import check_buffer_fits
    from ilflow_hub.sac.config import preset as sac_preset

    files.refuse_unresumable()  # no checkpoint, but policies or results: kept, never restarted
    dead = files.is_dead()  # died before its first checkpoint: started again, once the inputs are checked
    if resume and dead and reward is None:
        # start it again with the settings it was created with
        old = files.read()
        reward, env_id = old["reward"]["ref"], env_id or old["env_id"]
        seed = old.get("seed") if seed is None else seed
        preset = old.get("preset") if preset is None and old.get("preset") != "custom" else preset
        if shaping is None and form is None and state_weight is None:
            shaping = run_shaping(files, old)
        eval_every, record_every = eval_every or old.get("eval_every"), record_every or old.get("record_every")
        buffer_size = buffer_size or old.get("buffer_size")
        gamma = old.get("gamma") if gamma is None else gamma
    if dead:
        # Nothing was trained yet (run.json is written before the first checkpoint), e.g. a
        # kill or a full disk in that window: start over instead of dead-ending.
        resume = False
    if resume:
        if not files.started:
            raise IlflowError(f"{files.root}: nothing to resume (no checkpoint/); start it without --resume")
        run = files.read()
        files.refuse_fewer_steps(steps)
        _refuse_conflicts(files, run, env_id=env_id, reward=reward, seed=seed, preset=preset,
                          state_weight=state_weight, form=form, shaping=shaping, config=config, gamma=gamma)
        run["steps"] = steps
        files.grow_buffer(run, buffer_size)
        if buffer_size is not None or str(device) != run.get("device", "cpu"):
            # the env alone tells the widths: the reward is loaded once, later
            widths = RunSetup(files, run, None, run_shaping(files, run))
            check_buffer_fits(run["buffer_size"], widths.make_env, device=device)
        files.write(run)
        return True
    if not dead:
        files.refuse_existing()  # before the reward is loaded
    if reward is None or env_id is None:
        raise IlflowError("--reward and --env are required for a new run")
    model, pin = load_reward(reward)
    from ilflow_hub.envs.registry import make_env

    probe = make_env(env_id)
    try:
        model.check_env(env_id, int(np.prod(probe.observation_space.shape)))
    finally:
        probe.close()
    if shaping is None:
        shaping = RewardShaping.for_model(model, state_weight, form=form, option="--state-weight")
    run = {
        "format": RUN_FORMAT,
        "format_version": 1,
        "tool": f"ilflow-hub {__version__}",
        "env_id": env_id,
        "reward": pin,
        "h_max": float(model.config["h_max"]) if shaping.h_action else None,
        "shaping": shaping.to_dict(),
        "preset": (preset or "cpu") if config is None else "custom",
        "seed": seed or 0,
        "steps": steps,
        "eval_episodes": eval_episodes,
        "eval_seed": EVAL_SEED,
        # the cadence, kept by a resume unless given again
        "eval_every": eval_every or max(steps // 10, 1),
        "expert_return": model.config.get("dataset", {}).get("return_mean"),
    }
    run["record_every"] = record_every or max(steps // 5, run["eval_every"])
    base_size = (config if config is not None else sac_preset(preset or "cpu")).buffer_size
    run["buffer_size"] = int(buffer_size or min(base_size, steps))
    # a given SACConfig keeps its own discount; else the form's measured design (contrast: 0.99)
    run["gamma"] = float(gamma if gamma is not None else (config.gamma if config is not None
                                                          else default_gamma(shaping.form)))
    # how the replay buffer is labelled (runs before this key ignored the cap; see RewardShaping.reward)
    run["training_reward"] = {"function": "RewardShaping.reward", "cap": True}
    files.record_device(run, device)
    setup = RunSetup(files, run, model, shaping)
    check_buffer_fits(run["buffer_size"], setup.make_env, device=device)
    run["random"] = random_returns(setup.make_env, episodes=eval_episodes)
    if dead:
        files.clear_dead()  # every input is checked by now
    files.create(run)
    return False


def _build_trainer(setup: RunSetup, resume: bool, steps: int, *, config, learning_starts, device):
    """The SAC trainer of the run on ``device``: resumed from its checkpoint, or new from the preset."""
    from ilflow_hub.sac.config import preset as sac_preset
    from ilflow_hub.sac.trainer import Trainer

    probe = setup.make_env()
    reward_fn = setup.training_reward(probe, device=device)
    probe.close()
    if resume:
        return Trainer.resume(setup.files.checkpoint, setup.make_env, reward_fn=reward_fn,
                              buffer_size=setup.run.get("buffer_size"), device=device)
    base = config if config is not None else sac_preset(setup.run["preset"])
    if not base.finite_horizon:
        raise IlflowError("policy training is finite-horizon SAC; the given SAC config is in classic mode")
    base = base.replace(
        learning_starts=min(5_000, max(steps // 10, 256)) if learning_starts is None else learning_starts,
        buffer_size=setup.run["buffer_size"],
        gamma=setup.run.get("gamma", 1.0),
    )
    return Trainer(setup.make_env, base, seed=setup.run["seed"], reward_fn=reward_fn, eval_seed=EVAL_SEED,
                   device=device)


class _Selection:
    """Periodic evaluation, the policy slots it fills (latest, best by learned return,
    snapshots at the recording points) and the log it writes."""

    def __init__(self, setup: RunSetup, trainer, steps: int, record_every: int, progress):
        self.setup, self.trainer, self.steps, self.record_every, self.progress = \
            setup, trainer, steps, record_every, progress
        files = setup.files
        # What was logged after the checkpoint is redone; snapshots past it are stale too.
        self.logged = files.resume_to(trainer.env_steps)
        self.last_recorded = max(files.snapshot_steps(), default=-1)
        self.best_learned = max((e["learned_return_mean"] for e in self.logged if e.get("kind") == "eval"),
                                default=-math.inf)

    def log(self, event: dict) -> None:
        self.setup.files.log(event)
        if self.progress is not None:
            self.progress(event)

    def evaluated_at(self, step: int) -> bool:
        return any(e.get("kind") == "eval" and e["step"] == step for e in self.logged)

    def act(self, obs: np.ndarray) -> np.ndarray:
        trainer = self.trainer
        with torch.no_grad():
            a = trainer.agent.act(trainer.to_agent(obs)[None], deterministic=True)
        return trainer.to_env_action(a.cpu().numpy())[0]

    def save(self, where: Path, evaluation: dict) -> None:
        from ilflow_hub.policy import policy_config, save_policy

        setup, trainer = self.setup, self.trainer
        actor = trainer.agent.cpu_actor()
        env = setup.make_env()
        try:
            cfg = policy_config(env, actor, env_id=setup.env_id, evaluation=evaluation,
                                training={"algorithm": "IL-flOw: finite-horizon SAC on a flow reward",
                                          "reward": setup.run["reward"], "shaping": setup.shaping.to_dict(),
                                          "steps": trainer.env_steps, "config": trainer.config.to_dict()})
        finally:
            env.close()
        save_policy(where, actor, cfg, overwrite=True)

    def evaluate(self) -> None:
        setup, trainer, files = self.setup, self.trainer, self.setup.files
        with torch_threads(trainer.config.num_threads):
            result = evaluate(setup.make_env, self.act, setup.model, setup.shaping,
                              episodes=setup.run["eval_episodes"])
        result["normalized_return"] = normalized(result["return_mean"], setup.run["random"]["return_mean"],
                                                 setup.run.get("expert_return"))
        step = trainer.env_steps
        evaluation = {k: result[k] for k in ("episodes", "return_mean", "return_std", "returns", "seeds")}
        self.save(files.policy, evaluation)
        # Model selection an imitation learner may do: by the learned return, never the env's.
        result["best"] = result["learned_return_mean"] > self.best_learned
        if result["best"]:
            self.best_learned = result["learned_return_mean"]
            self.save(files.best, evaluation)
        if step >= self.steps or self.last_recorded < 0 or step - self.last_recorded >= self.record_every:
            self.save(files.slot(step), {"return_mean": result["return_mean"]})
            self.last_recorded = step
        timers = trainer.timers
        self.log({"kind": "eval", "step": step, "total": self.steps, **result,
                  "reward_share": timers["reward_s"] / max(timers["wall_s"], 1e-9), "wall_s": timers["wall_s"]})


def _summarize(setup: RunSetup, trainer, session_s: float) -> dict:
    """Rebuild the recording, draw the curves, write ``summary.json``; return the summary."""
    from ilflow_hub.viz.curves import write_curves

    files, shaping = setup.files, setup.shaping
    random_mean, expert_mean = setup.run["random"]["return_mean"], setup.run.get("expert_return")
    recording = setup.build_recording()
    evals = [m for m in read_metrics(files.metrics) if m.get("kind") == "eval"]
    final = evals[-1]
    best = max(evals, key=lambda m: m["learned_return_mean"])
    timers = trainer.timers
    summary = {
        "run": str(files.root),
        "env_id": setup.env_id,
        "reward": setup.run["reward"],
        "steps": trainer.env_steps,
        "state_weight": shaping.state_weight,
        "shaping": shaping.to_dict(),
        "return_mean": final["return_mean"],
        "return_std": final["return_std"],
        "learned_return_mean": final["learned_return_mean"],
        "h_mean": final["h_mean"],
        "random_return": random_mean,
        "expert_return": expert_mean,
        "normalized_return": final["normalized_return"],
        "best": {"policy": str(files.best), "step": best["step"], "learned_return_mean": best["learned_return_mean"],
                 "return_mean": best["return_mean"], "normalized_return": best["normalized_return"]},
        "wall_s": timers["wall_s"],
        "this_session_s": session_s,
        "time_shares": {k: v / max(timers["wall_s"], 1e-9) for k, v in timers.items() if k != "wall_s"},
        "recording": str(recording),
    }
    curves = write_curves(files.metrics, files.curves, random=random_mean, expert=expert_mean,
                          title=f"IL-flOw on {setup.env_id} (form {shaping.form})")
    summary["curves"] = str(curves) if curves else None
    atomic_write_text(files.summary, json.dumps(summary, indent=2) + "\n")
    return summary
