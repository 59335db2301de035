"""``ilflow policy train``: finite-horizon SAC against a pulled flow reward, in a run directory.

The directory's layout is :mod:`ilflow_hub.imitation.run`'s. A run is never overwritten:
an existing directory is continued with ``resume=True`` (from its last checkpoint, as if
uninterrupted, refusing options that would change it) or refused; one that died before
its first checkpoint is started over.

A session's settings are one :class:`~ilflow_hub.imitation.config.PolicyRunConfig`
(:func:`run_policy`; :func:`train_policy` is its keyword form), what the run resolved is
its typed ``run.json`` (:class:`~ilflow_hub.imitation.run.PolicyRun`), and the loop
(evaluate, select ``best/`` by the learned return, checkpoint, log) is the one every run
follows, :class:`~ilflow_hub.runloop.RunLoop`.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ilflow_hub import __version__
from ilflow_hub.atomic import atomic_write_text, refuse_overlap
from ilflow_hub.errors import IlflowError
from ilflow_hub.imitation.config import ACTOR_EMA, DEFAULT_ACT_WITH, PolicyRunConfig, actor_rate, warmup_steps
from ilflow_hub.imitation.evaluate import EVAL_SEED, evaluate, normalized, random_returns
from ilflow_hub.imitation.run import PolicyRun, RewardPin, RunFiles, RunSetup, load_run
from ilflow_hub.reward.model import load_reward
from ilflow_hub.reward.shaping import RewardShaping, default_gamma
from ilflow_hub.runlog import device_session, grown_buffer, read_metrics
from ilflow_hub.runloop import RunLoop, best_logged
from ilflow_hub.threads import torch_threads


def train_policy(reward: str | None, env_id: str | None, steps: int, out: str | Path, *, resume: bool = False,
                 config=None, progress: Callable[[dict], None] | None = None, tensorboard: bool | None = None,
                 **settings) -> dict:
    """Train (or resume) an IL-flOw policy for ``steps`` env steps; return the summary.

    The keyword form of :func:`run_policy`: ``reward``, ``env_id``, ``steps``, ``config`` (a
    :class:`~ilflow_hub.sac.SACConfig`, the settings' ``sac``) and ``settings`` (``seed``,
    ``preset``, ``form``, ``state_weight``, ``shaping``, ``eval_every``, ``record_every``,
    ``eval_episodes``, ``learning_starts``, ``buffer_size``, ``gamma``, ``device``) are the
    fields of :class:`~ilflow_hub.imitation.config.PolicyRunConfig`, checked there.

    Example (not run here: it trains):
        train_policy("rewards/pendulum", "Pendulum-v1", 10_000, "runs/pendulum")
    """
    return run_policy(PolicyRunConfig(steps=steps, reward=reward, env_id=env_id, sac=config, **settings), out,
                      resume=resume, progress=progress, tensorboard=tensorboard)


def run_policy(config: PolicyRunConfig, out: str | Path, *, resume: bool = False,
               progress: Callable[[dict], None] | None = None, tensorboard: bool | None = None) -> dict:
    """Train (or, with ``resume``, continue) the IL-flOw run ``config`` describes in ``out``; return the summary.

    Args:
        config: the session's settings (None fields: the defaults, or on a resume the run's own).
        out: the run directory.
        resume: continue the run in ``out`` from its last checkpoint.
        progress: called with each event dict (episodes, training scalars and evaluations, and
            once per session a ``kind="device"`` event whose ``message`` says where it trains), as logged.
        tensorboard: also write TensorBoard event files to ``out/tensorboard`` (None: when
            the ``tensorboard`` package is installed).
    """
    files = RunFiles(Path(out), tensorboard=tensorboard)
    refuse_overlap(files.root, [config.reward], what="run directory")  # a run inside its reward would be pushed with it
    with files.training():
        return _run_policy(files, config, resume, progress)


def _run_policy(files: RunFiles, config: PolicyRunConfig, resume: bool, progress) -> dict:
    """Create or resume the run, build the trainer, run the loop, summarize."""
    resume, resumed_run = _create_or_resume(files, config, resume)
    setup = load_run(files)  # the reward is checked against its pin here: a refusal leaves run.json as it was
    if resumed_run is not None:  # the session's steps and buffer, recorded once everything checked out
        setup.run = resumed_run
        files.write_run(resumed_run)
    trainer = _build_trainer(setup, resume, config)
    session, change = device_session(trainer.device, step=trainer.env_steps, resumed_from=trainer.resumed_from,
                                     reseeded=trainer.reseeded)
    setup.run = setup.run.on_device(session["device"], change)
    if resume:  # a new run's run.json holds its device already
        files.write_run(setup.run)
    steps = config.steps
    # run.json holds the cadence a run started with (runs from before it did: the old defaults)
    eval_every = config.eval_every or setup.run.eval_every or max(steps // 10, 1)
    record_every = config.record_every or setup.run.record_every or max(steps // 5, eval_every)
    started = time.perf_counter()
    logged = files.resume_to(trainer.env_steps)  # what was logged after the checkpoint is redone
    policy = _Policy(setup, trainer)
    # Model selection an imitation learner may do: by the learned return, never the env's.
    RunLoop(files, trainer, steps, eval_every=eval_every, evaluate=policy.evaluate, save=policy.save,
            score="learned_return_mean", flag="best", best=best_logged(logged, "learned_return_mean"),
            logged=logged, progress=progress, record_every=record_every).run(session)
    return _summarize(setup, trainer, time.perf_counter() - started)


def _refuse_conflicts(files: RunFiles, run: PolicyRun, config: PolicyRunConfig) -> None:
    """A resume continues the run as it was started: refuse settings that would change it."""
    shaping = run.shaping
    files.refuse_conflicts([
        ("--env", config.env_id, run.env_id),
        ("--seed", config.seed, run.seed),
        ("--preset", config.preset, run.preset),
        ("--gamma", config.gamma, run.gamma),
        ("--state-weight", config.state_weight, shaping.state_weight),
        ("--form", config.form, shaping.form),
        ("--act-with", config.act_with, run.act_with),
    ])
    root, reward, pinned = files.root, config.reward, run.reward.ref
    same_path = reward is not None and Path(reward).exists() and Path(pinned).exists() and \
        Path(reward).resolve() == Path(pinned).resolve()
    if reward is not None and not same_path and reward not in (pinned, run.reward.repo_id):
        raise IlflowError(f"{root}: --reward {reward} is not the run's reward ({pinned}); a resume "
                          "keeps its pinned reward (leave --reward out, or start a new --out)")
    if config.shaping is not None and config.shaping != shaping:
        raise IlflowError(f"{root}: the given shaping differs from the run's ({shaping}); start a new --out")
    if config.sac is not None:
        raise IlflowError(f"{root}: a resume keeps the run's SAC config; do not pass config")


def _restart_settings(config: PolicyRunConfig, old: PolicyRun) -> PolicyRunConfig:
    """The settings to start a dead run (one that died before its first checkpoint) again with: the
    ones it was created with, where the session gives none."""
    keep_shaping = config.shaping is None and config.form is None and config.state_weight is None
    return config.replace(
        reward=old.reward.ref, env_id=config.env_id or old.env_id,
        seed=old.seed if config.seed is None else config.seed,
        preset=old.preset if config.preset is None and old.preset != "custom" else config.preset,
        shaping=old.shaping if keep_shaping else config.shaping,
        eval_every=config.eval_every or old.eval_every, record_every=config.record_every or old.record_every,
        buffer_size=config.buffer_size or old.buffer_size,
        gamma=old.gamma if config.gamma is None else config.gamma,
        act_with=config.act_with or old.act_with,
    )


def _create_or_resume(files: RunFiles, config: PolicyRunConfig, resume: bool) -> tuple[bool, PolicyRun | None]:
    """Write a new run's ``run.json``; whether the trainer resumes from the checkpoint, and for a
    resume the run as this session extends it (written by the caller once the reward is checked)."""
    from ilflow_hub.sac.buffer import check_buffer_fits

    files.refuse_unresumable()  # no checkpoint, but policies or results: kept, never restarted
    dead = files.is_dead()  # died before its first checkpoint: started again, once the inputs are checked
    if resume and dead and config.reward is None:
        config = _restart_settings(config, files.read_run())
    if dead:
        # Nothing was trained yet (run.json is written before the first checkpoint), e.g. a
        # kill or a full disk in that window: start over instead of dead-ending.
        resume = False
    if resume:
        if not files.started:
            raise IlflowError(f"{files.root}: nothing to resume (no checkpoint/); start it without --resume")
        run = files.read_run()
        files.refuse_fewer_steps(config.steps)
        _refuse_conflicts(files, run, config)
        if run.training_reward is None and run.shaping.cap is not None:
            raise IlflowError(f"{files.root}: its replay buffer was labelled before the reward's cap (by an earlier "
                              "version); a resume would label new transitions capped beside old ones uncapped: start "
                              "a new --out")
        run = run.replace(steps=config.steps, buffer_size=grown_buffer(run.buffer_size, config.buffer_size))
        if run.buffer_size is not None and (config.buffer_size is not None or config.device != run.device):
            # the env alone tells the widths: the reward is loaded once, later
            check_buffer_fits(run.buffer_size, RunSetup(files, run, None).make_env, device=config.device)
        return True, run
    if not dead:
        files.refuse_existing()  # before the reward is loaded
    run = _new_run(config)
    run = run.replace(reward=run.reward.located(files.root))  # found from any working directory
    if dead:
        files.clear_dead()  # every input is checked by now
    files.create_run(run)
    return False, None


def _new_run(config: PolicyRunConfig) -> PolicyRun:
    """What a new run resolves from ``config``: the pinned reward, its shaping, the SAC sizes, the baselines."""
    from ilflow_hub.envs.registry import make_env
    from ilflow_hub.sac.buffer import check_buffer_fits
    from ilflow_hub.sac.config import preset as sac_preset

    if config.reward is None or config.env_id is None:
        raise IlflowError("--reward and --env are required for a new run")
    model, pin = load_reward(config.reward)
    probe = make_env(config.env_id)
    try:
        model.check_env(config.env_id, int(np.prod(probe.observation_space.shape)))
    finally:
        probe.close()
    shaping = config.shaping if config.shaping is not None else RewardShaping.for_model(
        model, config.state_weight, form=config.form, option="--state-weight")
    if shaping.contrast_weight and shaping.support_level is None:
        import sys

        print(f"note: reward {config.reward} was fitted before the contrast's support veto: off the expert's states "
              "its ratio is two flows' extrapolations, which can pay them (research/steadiness.md); retrain it with "
              "`ilflow reward train`", file=sys.stderr)
    sac, steps = config.sac, config.steps
    tracked = ACTOR_EMA if sac is None else sac.actor_ema
    act_with = config.act_with or (DEFAULT_ACT_WITH if actor_rate(DEFAULT_ACT_WITH) in tracked else "trained")
    rate = actor_rate(act_with)
    if rate is not None and rate not in tracked:
        raise IlflowError(f"--act-with {config.act_with}: this run tracks no average at rate {rate:g} (the given SAC "
                          f"config averages at {list(tracked)}); add it to its actor_ema, or act with trained")
    eval_every = config.eval_every or max(steps // 10, 1)
    run = PolicyRun(
        format_version=1,
        tool=f"ilflow-hub {__version__}",
        env_id=config.env_id,
        reward=RewardPin.from_dict(pin),
        h_max=float(model.config["h_max"]) if shaping.h_action else None,
        shaping=shaping,
        preset=(config.preset or "cpu") if sac is None else "custom",
        seed=config.seed or 0,
        steps=steps,
        eval_episodes=config.eval_episodes,
        eval_seed=EVAL_SEED,
        eval_every=eval_every,  # the cadence, kept by a resume unless given again
        expert_return=model.config.get("dataset", {}).get("return_mean"),
        record_every=config.record_every or max(steps // 5, eval_every),
        buffer_size=int(config.buffer_size or min((sac if sac is not None else sac_preset(config.preset or "cpu"))
                                                  .buffer_size, steps)),
        # a given SACConfig keeps its own discount; else the form's measured design (contrast: 0.99)
        gamma=float(config.gamma if config.gamma is not None else (sac.gamma if sac is not None
                                                                   else default_gamma(shaping.form))),
        # how the replay buffer is labelled (runs before this key ignored the cap; see RewardShaping.reward)
        training_reward={"function": "RewardShaping.reward", "cap": True},
        device=config.device,
        act_with=act_with,
        random={},
    )
    setup = RunSetup(None, run, model)
    check_buffer_fits(run.buffer_size, setup.make_env, device=config.device)
    return run.replace(random=random_returns(setup.make_env, episodes=config.eval_episodes))


def _build_trainer(setup: RunSetup, resume: bool, config: PolicyRunConfig):
    """The SAC trainer of the run on its device: resumed from its checkpoint, or new from the preset."""
    from ilflow_hub.sac.config import preset as sac_preset
    from ilflow_hub.sac.trainer import Trainer

    probe = setup.make_env()
    reward_fn = setup.training_reward(probe, device=config.device)
    probe.close()
    run = setup.run
    if resume:
        return Trainer.resume(setup.files.checkpoint, setup.make_env, reward_fn=reward_fn,
                              buffer_size=run.buffer_size, device=config.device)
    base = config.sac if config.sac is not None else sac_preset(run.preset)
    if not base.finite_horizon:
        raise IlflowError("policy training is finite-horizon SAC; the given SAC config is in classic mode")
    base = base.replace(
        learning_starts=warmup_steps(config.steps) if config.learning_starts is None else config.learning_starts,
        buffer_size=run.buffer_size,
        gamma=run.gamma,
        actor_ema=ACTOR_EMA if config.sac is None else base.actor_ema,  # a given SACConfig keeps its own
    )
    return Trainer(setup.make_env, base, seed=run.seed, reward_fn=reward_fn, eval_seed=EVAL_SEED,
                   device=config.device)


class _Policy:
    """The run loop's ``evaluate`` and ``save`` for an IL-flOw run: the true and learned returns of
    the deterministic policy the run acts with (``run.json``'s ``act_with``: the trainer's actor or
    one of its averages), and its artifact."""

    def __init__(self, setup: RunSetup, trainer):
        self.setup, self.trainer = setup, trainer
        rate = actor_rate(setup.run.act_with)
        rates = trainer.config.actor_ema
        if rate is not None and rate not in rates:
            raise IlflowError(f"{setup.files.root}: --act-with {setup.run.act_with}: this run tracks no average at "
                              f"rate {rate:g} (its SAC config averages at {list(rates)}); act with trained")
        # the acting actor's weights (None: the trained ones)
        self.params = None if rate is None else trainer.agent.actor_emas[rates.index(rate)]

    def save(self, where: Path, evaluation: dict) -> None:
        from ilflow_hub.envs.imitation import wrapper_specs
        from ilflow_hub.hub.ref import published
        from ilflow_hub.policy import policy_config, save_policy

        setup, trainer = self.setup, self.trainer
        actor = trainer.agent.cpu_actor(self.params)
        env = setup.make_env()
        try:
            cfg = policy_config(env, actor, env_id=setup.env_id, evaluation=evaluation, wrappers=wrapper_specs(env),
                                training={"algorithm": "IL-flOw: finite-horizon SAC on a flow reward",
                                          "reward": published(setup.run.reward.to_dict()),
                                          "shaping": setup.shaping.to_dict(),
                                          "steps": trainer.env_steps, "config": trainer.config.to_dict(),
                                          "actor": setup.run.act_with})
        finally:
            env.close()
        save_policy(where, actor, cfg, overwrite=True)

    def evaluate(self) -> dict:
        setup, trainer = self.setup, self.trainer
        with torch_threads(trainer.config.num_threads):
            result = evaluate(setup.make_env, lambda obs: trainer.act(obs, params=self.params), setup.model,
                              setup.shaping, episodes=setup.run.eval_episodes)
            result["normalized_return"] = normalized(result["return_mean"], setup.run.random_return,
                                                     setup.run.expert_return)
            ema = [_side(rate, result) if params is self.params else self._evaluate_average(rate, params)
                   for rate, params in zip(trainer.config.actor_ema, trainer.agent.actor_emas, strict=True)]
            if self.params is not None:  # acting with an average: the trained actor beside it
                result["trained"] = {k: v for k, v in self._evaluate_average(None, None).items() if k != "rate"}
        if ema:
            result["ema"] = ema
        timers = trainer.timers
        return {**result, "reward_share": timers["reward_s"] / max(timers["wall_s"], 1e-9), "wall_s": timers["wall_s"]}

    def _evaluate_average(self, rate: float | None, params) -> dict:
        """The same evaluation of an averaged actor (``SACConfig.actor_ema``; ``params`` None: the
        trained one), after the acting actor's."""
        setup = self.setup
        result = evaluate(setup.make_env, lambda obs: self.trainer.act(obs, params=params), setup.model,
                          setup.shaping, episodes=setup.run.eval_episodes)
        result["normalized_return"] = normalized(result["return_mean"], setup.run.random_return,
                                                 setup.run.expert_return)
        return _side(rate, result)


def _side(rate: float | None, result: dict) -> dict:
    """What an eval event keeps of a side actor's evaluation."""
    return {"rate": rate, **{k: result[k] for k in ("return_mean", "return_std", "returns", "learned_return_mean",
                                                     "terminated", "normalized_return")}}


def _summarize(setup: RunSetup, trainer, session_s: float) -> dict:
    """Rebuild the recording, draw the curves, write ``summary.json``; return the summary."""
    from ilflow_hub.viz.curves import write_curves

    files, shaping = setup.files, setup.shaping
    random_mean, expert_mean = setup.run.random_return, setup.run.expert_return
    recording = setup.build_recording()
    evals = [m for m in read_metrics(files.metrics) if m.get("kind") == "eval"]
    final = evals[-1]
    best = max(evals, key=lambda m: m["learned_return_mean"])
    timers = trainer.timers
    summary = {
        "run": str(files.root),
        "env_id": setup.env_id,
        "reward": setup.run.reward.to_dict(),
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
