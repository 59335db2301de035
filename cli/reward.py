"""`ilflow reward`: fit, score, calibrate and share noise-conditioned flow rewards."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ilflow_hub.cli.options import (
    DeviceOpt,
    EpochsOpt,
    FitSeedOpt,
    FormOpt,
    JsonOpt,
    LocalDirOpt,
    OverwriteOpt,
    PaperStateWeightOpt,
    PrivateOpt,
    PullRefArg,
    PushRepoArg,
    PushRevisionOpt,
    RefArg,
    RevisionOpt,
    RewardOpt,
    paper_knob,
    pull_ref,
    push_target,
    renamed,
)
from ilflow_hub.cli.output import emit, note

app = typer.Typer(help="Flow reward models log p(s'|s,h): train, score, calibrate, info, push, pull.",
                  no_args_is_help=True)


@app.command()
def train(
    dataset: Annotated[str, typer.Option("--dataset", help="Demo set: a path or user/name[@rev].")],
    out: Annotated[Path, typer.Option("--out", help="Artifact directory (must not exist).")],
    epochs: EpochsOpt = 1000,
    h_max: Annotated[float, typer.Option("--h-max", help="Largest noise level, in state std units.")] = 4.5,
    noise: Annotated[str, typer.Option("--noise", help="normal or cauchy.")] = "normal",
    first_episodes: Annotated[int | None, typer.Option("--first-episodes",
                                                       help="Use the first K episodes only.")] = None,
    episodes_old: Annotated[int | None, typer.Option("--episodes", hidden=True)] = None,
    state_flow: Annotated[bool, typer.Option("--state-flow/--no-state-flow",
                                             help="Also fit the state-density flow p(s'|h).")] = True,
    contrast: Annotated[bool, typer.Option("--contrast/--no-contrast",
                                           help="With the state flow, also fit the flow p_D(s') of degenerate "
                                                "behaviour that the default form contrast reads.")] = True,
    seed: FitSeedOpt = 0,
    device: DeviceOpt = "auto",
    calibrate_with: Annotated[str, typer.Option("--calibrate-expert",
                                                help="Expert for the calibration figure: builtin, a policy directory, "
                                                     "a Hub id, a Stable-Baselines3 model.zip (as demos collect "
                                                     "--expert), or none.")] = "builtin",
    push: Annotated[str | None, typer.Option("--push", help="Also upload to this Hub repo id.")] = None,
    overwrite: OverwriteOpt = False,
    as_json: JsonOpt = False,
) -> None:
    """Fit the noise-conditioned flow to a demo set's state transitions.

    Examples:
      ilflow reward train --dataset pendulum-demos --out rewards/pendulum
      ilflow reward train --dataset user/hopper-demos --first-episodes 10 --out rewards/hopper --push user/hopper-flow
    """
    episodes = renamed(first_episodes, episodes_old, new="--first-episodes", old="--episodes")
    from ilflow_hub.cli.progress import stage_progress

    with stage_progress() as progress:  # shown from the start: the first stage imports torch and LeRobot
        from ilflow_hub.reward.fit import train_reward

        result = train_reward(dataset, out, epochs=epochs, h_max=h_max, noise=noise, episodes=episodes,
                              state_flow=state_flow, contrast=contrast, seed=seed,
                              calibrate_expert=calibrate_with, overwrite=overwrite, progress=progress, device=device)
    if push:
        from ilflow_hub.cli.output import note_skipped
        from ilflow_hub.reward.card import push_reward

        pushed = push_reward(out, push)
        note_skipped(out, pushed)
        result.update(repo_id=pushed.repo_id, commit=pushed.commit)
    if contrast and result["default_form"] != "contrast":
        note(f"note: {out}: the contrast form's calibration failed (its expert median does not beat random), so "
             f"this reward's default form is {result['default_form']}: policy train then uses its discount and "
             "h-action (docs/method.md)")
    emit(result, train_summary(result), as_json=as_json)


def _fmt3(v: float | None) -> str:
    """A correlation as the summaries print it: three digits, n/a where undefined."""
    return "n/a" if v is None else f"{v:.3f}"


def train_summary(result: dict) -> str:
    """``reward train``'s human summary of :func:`~ilflow_hub.reward.fit.train_reward`'s result."""
    cal = result.get("calibration_summary") or {}
    lines = [f"wrote {result['path']}", f"held-out log-likelihood {result['val_ll']:.3f} per transition (h = 0)"
             if result.get("val_ll") is not None else "no held-out episodes",
             f"main flow fit {result['seconds']:.1f} s over {result['epochs_run']} epochs",
             "stages: " + ", ".join(f"{k} {v:.1f} s" for k, v in result["stage_seconds"].items())]
    if result.get("metrics"):
        lines.append(f"log {result['metrics']}, curves {result['curves']}")
    if cal:
        lines.append(f"calibration ({cal.get('form')}): expert > noisy > random: "
                     f"{cal.get('orders_expert_noisy_random')}, noisy-set Spearman "
                     f"{_fmt3(cal.get('spearman_learned_return'))}")
    margins = result.get("trap_margin") or {}
    if margins:
        lines.append(f"trap margin over {result['trap_margin_basis']} (`reward calibrate` measures it again over "
                     "fresh expert episodes; 1: doing little earns what random does, <= 0: it earns an expert's): "
                     + ", ".join(f"{k} {'n/a' if v is None else f'{v:.2f}'}" for k, v in margins.items()))
    if result.get("repo_id"):
        lines.append(f"pushed to {result['repo_id']}@{result['commit']}")
    return "\n".join(lines)


def calibrate_summary(numbers: dict) -> str:
    """``reward calibrate``'s human summary: the form, each set's returns, the ranks, the trap audit."""
    from ilflow_hub.reward.audit import audit_table

    sp = numbers.get("noisy_spearman", {})
    text = [f"wrote {numbers['figure']}", f"form {numbers['form']}: ℓ = {numbers['formula']}",
            "fresh rollouts from held-out seeds:"]
    text += [f"{k:>7} ({v['episodes']:>2} episodes): env return {v['env_return_mean']:.1f}, learned return "
             f"{v['learned_return_mean']:.1f}" for k, v in numbers["sets"].items()]
    text.append(f"expert > noisy > random: {numbers.get('orders_expert_noisy_random')}; noisy-set Spearman "
                f"learned return {_fmt3(sp.get('learned_return'))}, per-step mean {_fmt3(sp.get('logp_mean'))}")
    card = numbers.get("card_trap_margin_basis")
    against = f"; the card's, from reward train, over {card}" if card else ""
    text += ["", f"trap audit over {numbers['trap_margin_basis']}{against}: full-horizon learned return per "
             "behaviour and reward form", audit_table(numbers["audit"])]
    return "\n".join(text)


@app.command()
def score(
    ctx: typer.Context,
    reward: RewardOpt,
    dataset: Annotated[str, typer.Option("--dataset", help="Demo set to score.")],
    form: FormOpt = None,
    h: Annotated[float, typer.Option("--h", help="Noise level to score at, with --form paper (the h-action); "
                                                 "the other forms are scored at 0.")] = 0.0,
    state_weight: PaperStateWeightOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Learned return per episode (policy training's reward of one form) beside the env return, and their ranks.

    Examples:
      ilflow reward score --reward rewards/pendulum --dataset pendulum-noisy
      ilflow reward score --reward rewards/pendulum --dataset pendulum-noisy --form paper --state-weight 1
    """
    paper_knob(ctx, state_weight, form)
    from ilflow_hub.demos import load_demos
    from ilflow_hub.reward.model import load_reward
    from ilflow_hub.reward.score import score_dataset
    from ilflow_hub.reward.shaping import LearnedReward

    model, pin = load_reward(reward)
    learned = LearnedReward.of(model, form, state_weight=state_weight, option="--state-weight")
    demos = load_demos(dataset)
    result = score_dataset(learned, demos, h=h)
    result.update(reward=pin, dataset=dataset)
    rows = [f"form {result['form']}: ℓ = {result['formula']}" + (f" at h = {h:g}" if h else ""),
            "episode  env return  learned return      ℓ sum     ℓ mean  noise"]
    for r in result["episodes"]:
        env_r = "?" if r["env_return"] is None else f"{r['env_return']:.1f}"
        noise = "" if r["action_noise"] is None else f"{r['action_noise']:.2f}"
        rows.append(f"{r['episode']:>7}  {env_r:>10}  {r['learned_return']:>14.1f}  {r['logp_sum']:>9.1f}  "
                    f"{r['logp_mean']:>10.3f}  {noise:>5}")
    sp = result["spearman"]
    rows.append(f"Spearman vs env return: learned return {_fmt3(sp['learned_return'])}, "
                f"per-step mean {_fmt3(sp['logp_mean'])}, plain sum {_fmt3(sp['logp_sum'])}")
    ps = result["per_step"]
    rows.append(f"ℓ per step: mean {ps['mean']:.3f}  std {ps['std']:.3f}  min {ps['min']:.3f}  max {ps['max']:.3f}")
    emit(result, "\n".join(rows), as_json=as_json)


@app.command()
def calibrate(
    ctx: typer.Context,
    reward: RewardOpt,
    env: Annotated[str | None, typer.Option("--env", help="Env id (default: the reward's).")] = None,
    figure: Annotated[Path | None, typer.Option("--figure", help="Figure path (.png; default "
                                                                  "calibration.png).")] = None,
    out_old: Annotated[Path | None, typer.Option("--out", hidden=True)] = None,
    expert: Annotated[str, typer.Option("--expert", help="Expert to roll out: builtin, a policy directory, a Hub id or a "
                                        "Stable-Baselines3 model.zip (as demos collect --expert).")] = "builtin",
    form: FormOpt = None,
    state_weight: PaperStateWeightOpt = None,
    overwrite: OverwriteOpt = False,
    as_json: JsonOpt = False,
) -> None:
    """The paper's Figure 2 for one reward form: learned vs env reward for expert, noisy-expert and random data.

    Examples:
      ilflow reward calibrate --reward rewards/pendulum --figure pendulum-calibration.png
      ilflow reward calibrate --reward rewards/pendulum --form paper --figure pendulum-paper.png
    """
    paper_knob(ctx, state_weight, form)
    out = renamed(figure, out_old, new="--figure", old="--out") or Path("calibration.png")
    from ilflow_hub.reward.calibrate import check_figure

    check_figure(out)  # a directory or an unwritable place: one line, before any work
    from ilflow_hub.atomic import check_free

    inputs = [reward] + ([expert] if Path(expert).exists() else [])  # a local expert is an input too
    check_free(out, overwrite=overwrite, what="figure", inputs=inputs, kind="file")  # before any work
    from ilflow_hub.cli.progress import stage_progress
    from ilflow_hub.reward.model import load_reward
    from ilflow_hub.reward.calibrate import SET_EPISODES, calibration_numbers, collect_sets, draw
    from ilflow_hub.reward.shaping import LearnedReward

    model, pin = load_reward(reward)
    learned = LearnedReward.of(model, form, state_weight=state_weight, option="--state-weight")  # before any rollout
    env_id = env or model.config["env_id"]
    if env_id != model.config["env_id"]:
        model.check_env(env_id, int(model.config["state_dim"]))  # names both envs, one line
    from ilflow_hub.reward.audit import margin_basis, run_audit

    with stage_progress() as progress:
        with progress.stage("calibration rollouts", total=sum(SET_EPISODES), unit="episodes",
                            message="fresh expert, noisy-expert and random episodes") as advance:
            sets = collect_sets(env_id, expert=expert, progress=advance)
        numbers = calibration_numbers(learned, sets)
        draw(learned, sets, out)
        numbers.update(figure=str(out), reward=pin)
        with progress.stage("trap audit", unit="episodes", message="random, do-little and noisy-expert behaviours, "
                                                                   "against the fresh expert episodes") as advance:
            numbers["audit"] = run_audit(model, expert_episodes=sets["expert"], expert_source="fresh expert episodes",
                                         expert=expert, progress=advance)
    # the margins differ from the card's for the expert episodes they are measured against: say which
    numbers["trap_margin_basis"] = margin_basis(numbers["audit"])
    if model.config.get("audit"):
        numbers["card_trap_margin_basis"] = margin_basis(model.config["audit"])
    emit(numbers, calibrate_summary(numbers), as_json=as_json)


@app.command()
def info(ref: RefArg, as_json: JsonOpt = False) -> None:
    """What a reward model is: env, state layout, h range, training data, calibration."""
    from ilflow_hub.reward.model import load_reward

    model, pin = load_reward(ref)
    cfg = model.config
    data = {"reward": pin, **{k: cfg.get(k) for k in ("env_id", "state_dim", "state_names", "h_max", "noise",
                                                    "dataset", "calibration")},
            "has_state_flow": bool(model.has_state_flow)}
    ds = cfg.get("dataset") or {}
    text = "\n".join([
        f"reward   {pin['ref']}",
        f"env      {cfg.get('env_id')}   state dim {cfg.get('state_dim')}   h in [0, {cfg.get('h_max')}]   "
        f"noise {cfg.get('noise')}   state flow {'yes' if model.has_state_flow else 'no'}",
        f"trained  on {ds.get('source')} ({ds.get('episodes')} episodes, commit {ds.get('commit')})",
    ])
    emit(data, text, as_json=as_json)


@app.command()
def push(
    repo: PushRepoArg,
    path: Annotated[str, typer.Argument(metavar="PATH", help="Reward model directory.")],
    revision: PushRevisionOpt = None,
    private: PrivateOpt = False,
    as_json: JsonOpt = False,
) -> None:
    """Upload a reward model to the Hub (safetensors, ilflow_reward.json, LeRobot config.json, figures, and a
    model card that pulls it).

    Examples:
      ilflow reward push user/pendulum-flow rewards/pendulum
      ilflow reward push user/pendulum-flow rewards/pendulum --revision wider-h
    """
    repo_id, revision, folder, deprecation = push_target("ilflow reward push", repo, path, revision)
    from ilflow_hub.cli.output import report_pushed
    from ilflow_hub.reward.card import push_reward

    report_pushed(folder, push_reward(folder, repo_id, revision=revision, private=private), revision=revision,
                  deprecation=deprecation, as_json=as_json)


@app.command()
def pull(
    ref: PullRefArg,
    revision: RevisionOpt = None,
    local_dir: LocalDirOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Download a reward model (safetensors, JSON, the card, figures and the log: nothing pickled) and record the commit it resolved.

    Examples:
      ilflow reward pull user/pendulum-flow
      ilflow reward pull user/pendulum-flow --revision main --local-dir pendulum-flow
    """
    ref = pull_ref(ref, revision)
    from ilflow_hub.cli.output import pull_and_report
    from ilflow_hub.reward import FlowRewardModel

    def check(path) -> None:
        FlowRewardModel.from_pretrained(path)  # safetensors + JSON, validated

    pull_and_report(ref, load=check, local_dir=local_dir, as_json=as_json)
