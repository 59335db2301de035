"""``ilflow baseline train``: a baseline imitation learner on the demos, with IL-flOw's SAC and run loop.

A baseline learns its reward while the agent trains (the trainer's ``reward_learner``), from the
demos alone: no flow reward. BCO learns no reward: its learner clones the demos into the same actor,
with actions inferred by an inverse dynamics model, and the trainer runs no SAC update
(:mod:`ilflow_hub.baselines.bco`); its ``best/`` is its latest policy. Everything else is what
``policy train`` gives IL-flOw, so a bench compares rewards, not learners: the same env view
(time-to-horizon, no h-action), the same finite-horizon SAC and preset, γ = 0.99 inside the horizon
(the contrast form's), the same warm-up rule, evaluation seeds and normalization (uniform random 0,
the demos' mean return 1), and the same loop (:class:`~ilflow_hub.runloop.RunLoop`): ``best/`` is
picked by the learned return, the episode sum of the reward the learner gives at that evaluation,
never by the env's.

The run directory is :class:`~ilflow_hub.runlog.RunDir`'s layout; ``run.json`` records the
method, its settings and the demos (pinned to their commit when pulled from the Hub). The
learner's weights and optimizer are part of ``checkpoint/`` (safetensors), so a resumed run
continues as an uninterrupted one.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ilflow_hub import __version__
from ilflow_hub.atomic import atomic_write_text, refuse_overlap
from ilflow_hub.demos.dataset import states_sha256
from ilflow_hub.errors import IlflowError
from ilflow_hub.imitation.config import warmup_steps
from ilflow_hub.runlog import RunDir, found_from_run, read_metrics, relative_to_run
from ilflow_hub.runloop import RunLoop, best_logged

BASELINE_RUN_FORMAT = "ilflow-baseline-run"
METHODS = ("gaifo", "firl-fkl", "bco")
GAMMA = 0.99  # the contrast form's discount inside the horizon: the learner IL-flOw is benched with
ALGORITHMS = {"gaifo": "baseline gaifo: finite-horizon SAC on a learned reward",
              "firl-fkl": "baseline firl-fkl: finite-horizon SAC on a learned reward",
              "bco": "baseline bco: behavioural cloning of the actor on actions inferred by an inverse dynamics model"}


def _relative_path(demos_ref, commit: str | None, run_root: Path) -> dict:
    """``{"path": the local demos relative to the run}`` (so a moved or copied run, or bench, finds
    them where they moved with it); {} for Hub demos."""
    if commit is not None or not Path(demos_ref).exists():
        return {}
    return {"path": relative_to_run(demos_ref, run_root)}


def _demos_source(pin: dict, run_root: Path) -> str:
    """What a resume loads: the demos at their recorded place relative to the run, if there, else ``ref``."""
    return found_from_run(pin.get("path"), pin["ref"], run_root)


def learner_type(method: str):
    """The ``reward_learner`` class of ``method``."""
    if method == "gaifo":
        from ilflow_hub.baselines.gaifo import GAIfOReward

        return GAIfOReward
    if method == "firl-fkl":
        from ilflow_hub.baselines.firl import FIRLReward

        return FIRLReward
    if method == "bco":
        from ilflow_hub.baselines.bco import BCOLearner

        return BCOLearner
    raise IlflowError(f"--method {method!r}: unknown; choose one of {', '.join(METHODS)}")


def make_learner(method: str, demos, seed: int, device, horizon: int, config=None):
    """The ``reward_learner`` of ``method`` on ``demos`` (a DemoSet), for an env of horizon ``horizon``;
    ``config``: its settings (None: the method's defaults)."""
    from ilflow_hub.baselines.demo_data import DemoTensors

    kind = learner_type(method)
    config = kind.config_type() if config is None else config
    if not isinstance(config, kind.config_type):
        raise IlflowError(f"learner: {method} takes a {kind.config_type.__name__}, got {type(config).__name__}")
    data = DemoTensors.from_demos(demos, device)
    if method == "gaifo":
        return kind(data, config, seed=seed)
    return kind(data, horizon, config, seed=seed)


def train_baseline(method: str | None, demos: str | None, env_id: str | None, steps: int, out: str | Path, *,
                   seed: int | None = None, preset: str | None = None, resume: bool = False, sac=None, learner=None,
                   eval_every: int | None = None, eval_episodes: int = 10, learning_starts: int | None = None,
                   buffer_size: int | None = None, demo_episodes: int | None = None, device: str = "auto",
                   tensorboard: bool | None = None, progress: Callable[[dict], None] | None = None,
                   pace: str | None = None) -> dict:
    """Train (or, with ``resume``, continue) the baseline ``method`` on ``demos`` for ``steps`` env steps.

    Args:
        method: ``gaifo``, ``firl-fkl`` or ``bco`` (:data:`METHODS`); on resume None (the run's).
        demos: a demo set, path or Hub id (:func:`~ilflow_hub.demos.load_demos`); on resume None.
        env_id: the gymnasium env (default: the demos'; must match them).
        steps: total env steps (a resumed run continues to this total).
        out: the run directory.
        seed: run seed (networks, resets, warm-up, the learner); default 0.
        preset: SAC preset, ``cpu`` (default) or ``paper``.
        sac: a full :class:`~ilflow_hub.sac.SACConfig` instead of the preset (finite-horizon).
        learner: the method's settings, a :class:`~ilflow_hub.baselines.gaifo.GAIfOConfig`,
            :class:`~ilflow_hub.baselines.firl.FIRLConfig` or :class:`~ilflow_hub.baselines.bco.BCOConfig`
            (None: its defaults); recorded in
            ``run.json`` (``learner``) and kept by a resume.
        pace: f-IRL's settings by name instead (:data:`~ilflow_hub.baselines.firl.PACES`:
            ``authors``, the default, or ``short``); recorded in ``run.json`` (``pace``); a resume
            may repeat the run's and refuses another.
        eval_every: env steps between evaluations (default ``steps // 10``; kept on resume).
        eval_episodes: deterministic evaluation episodes (fixed seeds).
        learning_starts: warm-up steps (default: policy train's rule, 10% of ``steps`` in [256, 5000]).
        buffer_size: replay capacity (default: ``steps``, at most the preset's).
        demo_episodes: learn from the demo set's first this many episodes (default: all of them).
        device: ``auto``, ``cpu`` or ``cuda[:N]``.
        tensorboard: also write TensorBoard event files (None: when installed).
        progress: called with every event as it is logged.

    Returns:
        The summary (also ``out/summary.json``): the last evaluation, ``best``, the
        normalized return (random 0, the demos' mean return 1) and the wall time.

    Example (not run here: it trains):
        train_baseline("gaifo", "demos/pendulum", "Pendulum-v1", 10_000, "runs/pendulum-gaifo")
    """
    from ilflow_hub.checks import at_least, seed as check_seed
    from ilflow_hub.devices import resolve_device
    from ilflow_hub.sac.config import preset as sac_preset

    at_least("--steps", steps)
    at_least("--eval-every", eval_every)
    at_least("--eval-episodes", eval_episodes)
    at_least("--buffer-size", buffer_size)
    at_least("--demo-episodes", demo_episodes)
    at_least("learning_starts", learning_starts, 0)
    check_seed("--seed", seed)
    if method is not None and method not in METHODS:
        raise IlflowError(f"--method {method!r}: unknown; choose one of {', '.join(METHODS)}")
    if preset is not None and sac is None:
        sac_preset(preset)
    _check_pace(pace, method, learner)
    device = str(resolve_device(device))
    run_dir = RunDir(out, BASELINE_RUN_FORMAT, what="baseline run", tensorboard=tensorboard)
    with run_dir.training():
        return _train(run_dir, method, demos, env_id, steps, seed=seed, preset=preset, resume=resume, sac=sac,
                      learner=learner, pace=pace,
                      eval_every=eval_every, eval_episodes=eval_episodes, learning_starts=learning_starts,
                      buffer_size=buffer_size, demo_episodes=demo_episodes, device=device, progress=progress)


def _check_pace(pace: str | None, method: str | None, learner) -> None:
    """A pace is one of f-IRL's names, given instead of a learner config, for f-IRL only."""
    if pace is None:
        return
    from ilflow_hub.baselines.firl import PACES

    if pace not in PACES:
        raise IlflowError(f"--pace {pace!r}: unknown; choose one of {', '.join(PACES)}")
    if method is not None and method != "firl-fkl":
        raise IlflowError(f"--pace: only firl-fkl has a pace, not {method}")
    if learner is not None:
        raise IlflowError("--pace: give a pace or a learner config, not both")


def _pace_of(run: dict) -> str | None:
    """The pace a run recorded (runs from before paces: the name of its f-IRL config); None for GAIfO."""
    if run["method"] != "firl-fkl":
        return None
    from ilflow_hub.baselines.firl import FIRLConfig, pace_name

    return run.get("pace") or pace_name(FIRLConfig.from_dict(run["learner"]))


def _make_env(env_id: str):
    from ilflow_hub.envs.imitation import make_imitation_env

    return make_imitation_env(env_id, h_max=None)


def _horizon(make) -> int:
    env = make()
    try:
        return env.horizon  # TimeToHorizon's
    finally:
        env.close()


def _first_episodes(demos, count: int | None, ref):
    """``demos`` cut to its first ``count`` episodes (all of them for None)."""
    if count is None:
        return demos
    if count > len(demos.episodes):
        raise IlflowError(f"--demo-episodes {count}: the demos {ref} hold only {len(demos.episodes)} episodes")
    demos.episodes = demos.episodes[:count]
    return demos


def _train(run_dir: RunDir, method, demos_ref, env_id, steps, *, seed, preset, resume, sac, learner, pace, eval_every,
           eval_episodes,
           learning_starts, buffer_size, demo_episodes, device, progress) -> dict:
    from ilflow_hub.demos import load_demos
    from ilflow_hub.envs.rollout import EVAL_SEED, random_returns
    from ilflow_hub.runlog import grown_buffer
    from ilflow_hub.sac.buffer import check_buffer_fits
    from ilflow_hub.sac.config import preset as sac_preset
    from ilflow_hub.sac.trainer import Trainer

    run_dir.refuse_unresumable()
    dead = run_dir.is_dead()
    if resume and dead:
        old = run_dir.read()
        method, demos_ref = method or old["method"], demos_ref or _demos_source(old["demos"], run_dir.root)
        env_id, seed = env_id or old["env_id"], old["seed"] if seed is None else seed
        preset = preset or (old["preset"] if old["preset"] != "custom" else None)
        if learner is None and pace is None and "learner" in old:
            learner = learner_type(method).config_type.from_dict(old["learner"])
    if dead:
        resume = False
    if resume:
        if not run_dir.started:
            run_dir.read()
            raise IlflowError(f"{run_dir.root}: nothing to resume (no checkpoint/); start it without --resume")
        run = run_dir.read()
        run_dir.refuse_fewer_steps(steps)
        run_dir.refuse_conflicts([("--method", method, run["method"]), ("--env", env_id, run["env_id"]),
                                  ("--seed", seed, run["seed"]), ("--preset", preset, run["preset"])])
        if pace is not None and run["method"] != "firl-fkl":
            raise IlflowError(f"--pace: only firl-fkl has a pace, and {run_dir.root} is a {run['method']} run")
        run_dir.refuse_conflicts([("--pace", pace, _pace_of(run))])
        # the run's demos: a local path (by its place relative to the run where that was recorded and
        # is there: a moved or copied bench directory), or a Hub id at its pinned commit
        ref = _demos_source(run["demos"], run_dir.root) if run["demos"].get("repo_id") is None else \
            f"{run['demos']['repo_id']}@{run['demos']['commit']}"
        if demos_ref is not None and demos_ref not in (run["demos"]["ref"], run["demos"].get("repo_id"), ref):
            raise IlflowError(f"{run_dir.root}: --dataset {demos_ref} is not the run's demos ({run['demos']['ref']}); "
                              "a resume keeps them (leave --dataset out, or start a new --out)")
        if sac is not None or learner is not None:
            raise IlflowError(f"{run_dir.root}: a resume keeps the run's SAC and learner configs; do not pass one")
        run.update(steps=steps, buffer_size=grown_buffer(run["buffer_size"], buffer_size),
                   eval_every=eval_every or run["eval_every"])
        demos = _first_episodes(load_demos(ref), run["demos"]["episodes"], ref)
        pinned = run["demos"].get("states_sha256")  # older runs: not recorded
        if pinned is not None and states_sha256(demos.episodes) != pinned:
            raise IlflowError(f"{run_dir.root}: the demos at {ref} changed since the run started (their states' "
                              "SHA-256 differs); a resume trains on the demos it began with: restore them, or "
                              "start a new --out")
        make = lambda: _make_env(run["env_id"])  # noqa: E731
        config = learner_type(run["method"]).config_type.from_dict(run["learner"])
        learner = make_learner(run["method"], demos, run["seed"], device, _horizon(make), config)
        if buffer_size is not None or device != run.get("device", "cpu"):
            check_buffer_fits(run["buffer_size"], make, device=device)
        trainer = Trainer.resume(run_dir.checkpoint, make, buffer_size=run["buffer_size"], device=device,
                                 reward_learner=learner)
        logged = run_dir.resume_to(trainer.env_steps)
        session = run_dir.record_device(run, trainer.device, step=trainer.env_steps,
                                        resumed_from=trainer.resumed_from, reseeded=trainer.reseeded)
        run_dir.write(run)
    else:
        if method is None or demos_ref is None:
            raise IlflowError("--method and --dataset are required for a new run")
        if not dead:
            run_dir.refuse_existing()
        refuse_overlap(run_dir.root, [demos_ref], what="run directory")  # rewriting the demos would wipe the run
        demos = _first_episodes(load_demos(demos_ref), demo_episodes, demos_ref)
        env_id = env_id or demos.env_id
        if env_id != demos.env_id:
            raise IlflowError(f"--env {env_id}: the demos {demos_ref} are of {demos.env_id}")
        make = lambda: _make_env(env_id)  # noqa: E731
        probe = make()
        try:
            if probe.observation_space.shape[0] - 1 != demos.state_dim:
                raise IlflowError(f"--dataset {demos_ref}: states of width {demos.state_dim}, but {env_id}'s "
                                  f"are {probe.observation_space.shape[0] - 1} wide")
        finally:
            probe.close()
        base = sac if sac is not None else sac_preset(preset or "cpu")
        if not base.finite_horizon:
            raise IlflowError("baselines train finite-horizon SAC; the given SAC config is in classic mode")
        capacity = int(buffer_size or min(base.buffer_size, steps))
        base = base.replace(learning_starts=warmup_steps(steps) if learning_starts is None else learning_starts,
                            buffer_size=capacity, gamma=base.gamma if sac is not None else GAMMA)
        check_buffer_fits(capacity, make, device=device)
        returns = [r for r in demos.returns().tolist() if r == r]
        if pace is not None:
            from ilflow_hub.baselines.firl import PACES

            learner = PACES[pace]
        learner = make_learner(method, demos, seed or 0, device, _horizon(make), learner)
        run = {"format_version": 1, "tool": f"ilflow-hub {__version__}", "method": method, "env_id": env_id,
               "demos": {"ref": str(demos_ref), "repo_id": demos.source if demos.commit else None,
                         "commit": demos.commit, "episodes": len(demos.episodes),
                         "states_sha256": states_sha256(demos.episodes),
                         **_relative_path(demos_ref, demos.commit, run_dir.root)},
               "learner": learner.config.to_dict(), "preset": (preset or "cpu") if sac is None else "custom",
               "seed": seed or 0, "steps": steps, "eval_every": eval_every or max(steps // 10, 1),
               "eval_episodes": eval_episodes, "eval_seed": EVAL_SEED, "buffer_size": capacity,
               "gamma": base.gamma, "expert_return": float(np.mean(returns)) if returns else None,
               "random": random_returns(make, episodes=eval_episodes)}
        if method == "firl-fkl":
            from ilflow_hub.baselines.firl import pace_name

            run["pace"] = pace_name(learner.config)
        session = run_dir.record_device(run, device)
        trainer = Trainer(make, base, seed=seed or 0, eval_seed=EVAL_SEED, device=device, reward_learner=learner)
        if dead:
            run_dir.clear_dead()
        run_dir.create(run)
        logged = []
    started = time.perf_counter()
    policy = _Policy(run, trainer, learner)
    score = selection_score(run["method"])
    RunLoop(run_dir, trainer, steps, eval_every=run["eval_every"], evaluate=policy.evaluate, save=policy.save,
            score=score, flag="best", best=best_logged(logged, score), logged=logged, progress=progress).run(session)
    return _summarize(run_dir, run, trainer, time.perf_counter() - started)


def selection_score(method: str) -> str:
    """The evaluation field that picks ``best/``: the learned return, or for BCO, which learns no
    reward, the step (its ``best/`` is its latest policy)."""
    return "step_score" if method == "bco" else "learned_return_mean"


class _Policy:
    """The run loop's ``evaluate`` and ``save`` for a baseline run."""

    def __init__(self, run: dict, trainer, learner):
        self.run, self.trainer, self.learner = run, trainer, learner

    def evaluate(self) -> dict:
        from ilflow_hub.envs.rollout import rollout
        from ilflow_hub.imitation.evaluate import normalized
        from ilflow_hub.threads import torch_threads

        trainer, run = self.trainer, self.run
        env = trainer.make_env()
        episodes = []
        try:
            with torch_threads(trainer.config.num_threads):
                for i in range(run["eval_episodes"]):
                    episodes.append(rollout(env, trainer.act, run["eval_seed"] + i))
                rewards = [self.learner.rewards(trainer.to_agent(ep.states[:-1]), trainer.to_agent(ep.states[1:]))
                           for ep in episodes]
                learned = None if rewards[0] is None else [float(r.sum()) for r in rewards]  # BCO has no reward
        finally:
            env.close()
        true = np.array([ep.env_return for ep in episodes])
        timers = trainer.timers
        return {"episodes": len(episodes), "seeds": [run["eval_seed"] + i for i in range(len(episodes))],
                "return_mean": float(true.mean()), "return_std": float(true.std()), "returns": true.tolist(),
                **({"step_score": float(trainer.env_steps)} if learned is None else  # BCO: no learned return
                   {"learned_return_mean": float(np.mean(learned)), "learned_returns": learned}),
                "lengths": [ep.transitions for ep in episodes], "terminated": sum(ep.terminated for ep in episodes),
                "normalized_return": normalized(float(true.mean()), run["random"]["return_mean"],
                                                run["expert_return"]),
                "reward_share": timers["reward_s"] / max(timers["wall_s"], 1e-9), "wall_s": timers["wall_s"]}

    def save(self, where: Path, evaluation: dict) -> None:
        from ilflow_hub.envs.imitation import wrapper_specs
        from ilflow_hub.hub.ref import published
        from ilflow_hub.policy import policy_config, save_policy

        trainer, run = self.trainer, self.run
        actor = trainer.agent.cpu_actor()
        env = trainer.make_env()
        try:
            cfg = policy_config(env, actor, env_id=run["env_id"], evaluation=evaluation, wrappers=wrapper_specs(env),
                                training={"algorithm": ALGORITHMS[run["method"]], "method": run["method"],
                                          "demos": published(run["demos"]),
                                          "learner": run["learner"], "steps": trainer.env_steps,
                                          "config": trainer.config.to_dict()})
        finally:
            env.close()
        save_policy(where, actor, cfg, overwrite=True)


def _summarize(run_dir: RunDir, run: dict, trainer, session_s: float) -> dict:
    evals = [m for m in read_metrics(run_dir.metrics) if m.get("kind") == "eval"]
    final = evals[-1]
    score = selection_score(run["method"])
    best = max(evals, key=lambda m: m[score])
    summary = {
        "run": str(run_dir.root), "method": run["method"], "env_id": run["env_id"], "demos": run["demos"],
        "steps": trainer.env_steps, "return_mean": final["return_mean"], "return_std": final["return_std"],
        "learned_return_mean": final.get("learned_return_mean"), "random_return": run["random"]["return_mean"],
        "expert_return": run["expert_return"], "normalized_return": final["normalized_return"],
        "best": {"policy": str(run_dir.best), "step": best["step"], "selected_by": score,
                 "learned_return_mean": best.get("learned_return_mean"),
                 "return_mean": best["return_mean"], "normalized_return": best["normalized_return"]},
        "wall_s": trainer.timers["wall_s"], "this_session_s": session_s,
        "time_shares": {k: v / max(trainer.timers["wall_s"], 1e-9) for k, v in trainer.timers.items() if k != "wall_s"},
    }
    atomic_write_text(run_dir.summary, json.dumps(summary, indent=2) + "\n")
    return summary
