"""`ilflow expert`: train expert policies with plain SAC on the env reward."""

from __future__ import annotations

import typer

from ilflow_hub.cli.options import (
    DeviceOpt,
    EnvOpt,
    EvalEveryOpt,
    JsonOpt,
    PresetOpt,
    ResumeOpt,
    RunOutOpt,
    RunSeedOpt,
    StepsOpt,
    TensorboardOpt,
)
from ilflow_hub.cli.output import emit

app = typer.Typer(help="Expert policies: SAC on the env reward (to make demos).", no_args_is_help=True)


@app.command()
def train(
    env: EnvOpt,
    steps: StepsOpt,
    out: RunOutOpt,
    seed: RunSeedOpt = None,
    preset: PresetOpt = None,
    resume: ResumeOpt = False,
    eval_every: EvalEveryOpt = None,
    tensorboard: TensorboardOpt = None,
    device: DeviceOpt = "auto",
    as_json: JsonOpt = False,
) -> None:
    """Train an expert with SAC on the env reward; the expert is OUT/best (OUT/policy: the latest).

    Examples:
    ilflow expert train --env Hopper-v5 --steps 300000 --out experts/hopper
    ilflow expert train --env Hopper-v5 --steps 500000 --out experts/hopper --resume --device cpu
    """
    from ilflow_hub.cli.output import note
    from ilflow_hub.cli.progress import step_progress
    from ilflow_hub.experts import train_expert
    from ilflow_hub.policy import load_policy

    last: dict = {}
    with step_progress(steps, f"SAC on {env}") as bar:
        def on_event(event: dict) -> None:
            if event["kind"] == "device":
                note(event["message"])
            if event["kind"] == "eval":
                last["eval"] = event["return_mean"]
            if event["kind"] in ("episode", "eval"):
                bar(event["step"], **({"return": last["eval"]} if "eval" in last else {}))

        path = train_expert(env, steps, out, seed=seed, preset=preset, resume=resume, progress=on_event,
                             eval_every=eval_every, tensorboard=tensorboard, device=device)
    evaluation = load_policy(path).config["evaluation"]
    data = {"policy": str(path), "env_id": env, **{k: evaluation[k] for k in ("return_mean", "return_std", "episodes")}}
    emit(data, f"expert {path}: return {evaluation['return_mean']:.1f} ± {evaluation['return_std']:.1f} "
               f"over {evaluation['episodes']} episodes", as_json=as_json)
