"""`ilflow policy`: IL-flOw policy training against a pulled reward, and evaluation."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ilflow_hub.cli.options import (
    DeviceOpt,
    EvalEveryOpt,
    FormOpt,
    JsonOpt,
    LocalDirOpt,
    PaperStateWeightOpt,
    PresetOpt,
    PrivateOpt,
    PullRefArg,
    PushRepoArg,
    PushRevisionOpt,
    ResumeOpt,
    RevisionOpt,
    RunOutOpt,
    RunSeedOpt,
    StepsOpt,
    TensorboardOpt,
    paper_knob,
    pull_ref,
    push_target,
)
from ilflow_hub.cli.output import emit

app = typer.Typer(help="Train a policy against a pulled flow reward (finite-horizon SAC); evaluate it.",
                  no_args_is_help=True)


def summary_text(s: dict) -> str:
    norm = s.get("normalized_return")
    lines = [
        f"run        {s['run']}",
        f"env        {s['env_id']}   steps {s['steps']}   reward {s['reward']['ref']}",
        f"return     {s['return_mean']:.1f} ± {s['return_std']:.1f} (true env reward, 10 fixed seeds)",
        f"baselines  random {s['random_return']:.1f}   expert {s['expert_return'] if s['expert_return'] is None else round(s['expert_return'], 1)}",
        f"normalized {'unknown' if norm is None else f'{norm:.2f}'}   (agent − random) / (expert − random)",
        f"learned    return {s['learned_return_mean']:.1f}   mean h {s['h_mean']:.2f}   "
        f"reward share of step time {100 * s['time_shares'].get('reward_s', 0):.1f}%",
        f"recording  {s['recording']}   (open it: ilflow view {s['run']})",
    ]
    best = s.get("best")  # absent in summaries written before best/ existed
    if best is not None:
        norm = "unknown" if best["normalized_return"] is None else f"{best['normalized_return']:.2f}"
        lines.insert(-1, f"best       step {best['step']} by learned return ({best['learned_return_mean']:.1f}): "
                         f"true return {best['return_mean']:.1f}, normalized {norm}   policy {best['policy']}")
    return "\n".join(lines)


@app.command()
def train(
    ctx: typer.Context,
    out: RunOutOpt,
    steps: StepsOpt,
    reward: Annotated[str | None, typer.Option("--reward", help="Reward model: a path or user/name[@rev] "
                                                                "(pinned in run.json).")] = None,
    env: Annotated[str | None, typer.Option("--env", help="Gymnasium env id (must match the reward's).")] = None,
    seed: RunSeedOpt = None,
    resume: ResumeOpt = False,
    preset: PresetOpt = None,
    eval_every: EvalEveryOpt = None,
    record_every: Annotated[int | None, typer.Option("--record-every",
                                                     help="Env steps between recorded rollouts.")] = None,
    form: FormOpt = None,
    state_weight: PaperStateWeightOpt = None,
    buffer_size: Annotated[int | None, typer.Option("--buffer-size", help="Replay capacity in transitions "
                                                    "(default: --steps, at most 1M); a resume may grow it.")] = None,
    gamma: Annotated[float | None, typer.Option("--gamma", help="Discount inside the horizon (default: 0.99 "
                                                "for contrast, the measured design; 1, the paper's undiscounted "
                                                "objective, for paper).")] = None,
    act_with: Annotated[str | None, typer.Option("--act-with", help="The actor evaluated and saved as policy/ and "
                                                 "best/: an average of its weights, ema-0.0001 (default: it rides "
                                                 "through the trained actor's late collapses) or ema-0.001, or "
                                                 "trained (the others are evaluated beside it).")
                        ] = None,
    tensorboard: TensorboardOpt = None,
    device: DeviceOpt = "auto",
    as_json: JsonOpt = False,
) -> None:
    """Train a policy with IL-flOw against a reward model; true returns reported beside learned ones.

    Examples:
      ilflow policy train --reward rewards/pendulum --env Pendulum-v1 --steps 20000 --out runs/pendulum
      ilflow policy train --reward user/hopper-flow@main --env Hopper-v5 --steps 300000 --out runs/hopper
      ilflow policy train --reward rewards/pendulum --env Pendulum-v1 --steps 20000 --form paper --state-weight 1 --out runs/paper
      ilflow policy train --out runs/hopper --steps 400000 --resume --device cpu
    """
    paper_knob(ctx, state_weight, form)
    from ilflow_hub.cli.progress import run_progress
    from ilflow_hub.imitation import PolicyRunConfig, run_policy

    with run_progress(steps, f"IL-flOw on {env or out}", {"ret": "return_mean", "h": "h_mean"}) as on_event:
        config = PolicyRunConfig(steps=steps, reward=reward, env_id=env, seed=seed, preset=preset, form=form,
                                 state_weight=state_weight, eval_every=eval_every, record_every=record_every,
                                 buffer_size=buffer_size, gamma=gamma, device=device, act_with=act_with)
        summary = run_policy(config, out, resume=resume, progress=on_event, tensorboard=tensorboard)
    emit(summary, summary_text(summary), as_json=as_json)


def _policy_dir(path: Path) -> Path:
    """A policy artifact directory, or a run directory's best/ (else policy/)."""
    from ilflow_hub.errors import IlflowError

    for candidate in (path, path / "best", path / "policy"):
        if (candidate / "model.safetensors").is_file() and (candidate / "config.json").is_file():
            return candidate
    raise IlflowError(f"{path}: neither a policy artifact nor a run directory with best/ or policy/")


@app.command()
def push(
    repo: PushRepoArg,
    path: Annotated[str, typer.Argument(metavar="PATH", help="A policy directory, or a run directory (its best/ "
                                                             "is pushed).")],
    revision: PushRevisionOpt = None,
    private: PrivateOpt = False,
    as_json: JsonOpt = False,
) -> None:
    """Upload a policy (safetensors, config.json, a model card that pulls and evaluates it) to the Hub.

    Examples:
      ilflow policy push user/hopper-ilflow runs/hopper
      ilflow policy push user/hopper-ilflow runs/hopper/policy --revision latest
    """
    repo_id, revision, folder, deprecation = push_target("ilflow policy push", repo, path, revision)
    from ilflow_hub.cli.output import report_pushed
    from ilflow_hub.policy import load_policy
    from ilflow_hub.policy.card import push_policy

    folder = _policy_dir(folder)
    pushed = push_policy(load_policy(folder), repo_id, revision=revision, private=private)
    report_pushed(folder, pushed, revision=revision, deprecation=deprecation, as_json=as_json)


@app.command()
def pull(
    ref: PullRefArg,
    revision: RevisionOpt = None,
    local_dir: LocalDirOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Download a policy (safetensors, JSON, the card, figures and the log: nothing pickled) and record the commit it resolved.

    Examples:
      ilflow policy pull user/hopper-expert
      ilflow policy pull user/hopper-expert --revision v1 --local-dir hopper-expert
    """
    ref = pull_ref(ref, revision)
    from ilflow_hub.cli.output import pull_and_report
    from ilflow_hub.policy import load_policy

    pull_and_report(ref, load=lambda path: {"env_id": load_policy(path).env_id}, local_dir=local_dir,
                    as_json=as_json)


@app.command("eval")
def evaluate(
    run: Annotated[Path, typer.Argument(help="Run directory, or a policy folder: one of a run's (RUN/best, "
                                             "RUN/policy, a snapshot), or one on its own (pulled).")],
    episodes: Annotated[int, typer.Option("--episodes", help="Deterministic episodes from fixed seeds.")] = 10,
    record: Annotated[bool, typer.Option("--record", help="Rebuild RUN/rollouts.rrd.")] = False,
    as_json: JsonOpt = False,
) -> None:
    """Evaluate a policy with the env's true reward (and, within its run, the learned one).

    A run directory evaluates its latest policy (RUN/policy); a policy folder inside a run is
    evaluated in the run's env with the run's reward; a policy folder on its own in the env its
    config.json records, with the env's reward only.

    Examples:
      ilflow policy eval runs/pendulum --episodes 20 --record
      ilflow policy eval runs/pendulum/best
    """
    from ilflow_hub.checks import at_least
    from ilflow_hub.errors import IlflowError
    from ilflow_hub.imitation import evaluate_artifact, evaluate_run

    at_least("--episodes", episodes)
    run_dir, policy = _run_of(run)
    if run_dir is None and record:
        raise IlflowError(f"{run}: --record rebuilds a run's recording; this policy folder is not in a run")
    if run_dir is None:
        r = evaluate_artifact(run, episodes=episodes)
    else:
        r = evaluate_run(run_dir, episodes=episodes, record=record, policy=policy)
    norm = r["normalized_return"]
    text = (f"{run}: return {r['return_mean']:.1f} ± {r['return_std']:.1f} over {episodes} episodes, "
            f"normalized {'unknown' if norm is None else f'{norm:.2f}'}")
    if run_dir is not None:
        text += f", learned {r['learned_return_mean']:.1f}, mean h {r['h_mean']:.2f}"
    else:
        text += " (env reward only: the policy is not in its run)"
    if record:
        text += f"\nrecording {r['recording']}"
    emit(r, text, as_json=as_json)


def _run_of(path: Path) -> tuple[Path | None, Path | None]:
    """``(run directory, policy folder in it or None)`` for ``path``; ``(None, None)`` for a policy
    folder on its own. Anything else is one line naming it."""
    from ilflow_hub.errors import IlflowError

    if (path / "run.json").is_file():
        if _imitation_run(path) is False:  # unreadable (None): evaluate_run says what is wrong with it
            raise IlflowError(f"{path}: not an IL-flOw run (policy train's); give one of its policy folders, e.g. "
                              f"{path / 'best'}, to evaluate it with the env's reward")
        return path, None
    if not (path / "config.json").is_file():
        raise IlflowError(f"{path}: neither a run directory (run.json) nor a policy folder (config.json)")
    where = path.resolve()  # `policy eval .` inside RUN/best
    for up in (where.parent, where.parent.parent):  # RUN/best, RUN/policy; RUN/snapshots/step_N
        if (up / "run.json").is_file() and (up / "checkpoint").exists() and _imitation_run(up) is not False:
            return up, path
    return None, None


def _imitation_run(path: Path) -> bool | None:
    """Whether ``path/run.json`` is policy train's (expert and baseline runs have their own); None
    when it cannot be read."""
    import json

    from ilflow_hub.imitation.run import RUN_FORMAT

    try:
        return json.loads((path / "run.json").read_text()).get("format") == RUN_FORMAT
    except (OSError, ValueError, AttributeError):
        return None
