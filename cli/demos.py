"""`ilflow demos`: make, import, inspect, check and share state-only demo sets."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ilflow_hub.cli.options import (
    CollectSeedOpt,
    EnvOpt,
    JsonOpt,
    LocalDirOpt,
    MaxBytesOpt,
    OutDirOpt,
    OverwriteOpt,
    PrivateOpt,
    PullRefArg,
    PushRepoArg,
    RefArg,
    RevisionOpt,
    pull_ref,
    push_target,
    renamed,
)
from ilflow_hub.cli.output import emit

app = typer.Typer(help="State-only demo sets (LeRobot v3.0 datasets): collect, convert, info, validate, push, pull.",
                  no_args_is_help=True)


def _summary_lines(info: dict) -> str:
    r = info.get("return_stats")
    ret = f"{r['mean']:.1f} ± {r['std']:.1f} (min {r['min']:.1f}, max {r['max']:.1f})" if r else "no rewards recorded"
    lines = [
        f"dataset   {info['path']}",
        f"env       {info['env_id']}",
        f"episodes  {info['episodes']}   frames {info['frames']}   transitions {info['transitions']}",
        f"state     {info['state_dim']} dims: {', '.join(info['state_names'][:6])}{' …' if info['state_dim'] > 6 else ''}",
        f"return    {ret}",
        f"collected {info['method']}",
    ]
    if info.get("commit"):
        lines.append(f"revision  {info['repo_id']}@{info['commit']}")
    return "\n".join(lines)


def _parse_range(text: str | None) -> tuple[float, float] | None:
    from ilflow_hub.errors import IlflowError

    if text is None:
        return None
    try:
        lo, hi = (float(x) for x in text.split(","))
    except ValueError as e:
        raise IlflowError(f"--noise-range must be LO,HI (two numbers), got {text!r}") from e
    return lo, hi


@app.command()
def collect(
    env: EnvOpt,
    episodes: Annotated[int, typer.Option("--episodes", help="Number of episodes.")],
    out: OutDirOpt,
    expert: Annotated[str, typer.Option("--expert", help=(
        "builtin, a policy directory, a Hub id, or a Stable-Baselines3 model.zip (MlpPolicy of SAC, TD3/DDPG or "
        "PPO/A2C; weights read without unpickling; activation from the zip, else SB3's default: ReLU for "
        "SAC/TD3/DDPG, Tanh for PPO/A2C; no VecNormalize)."))] = "builtin",
    policy: Annotated[str, typer.Option("--policy", help="expert (default) or random (uniform actions).")] = "expert",
    seed: CollectSeedOpt = 0,
    deterministic: Annotated[bool, typer.Option("--deterministic/--stochastic",
                                                help="Expert's mean action, or a sample.")] = True,
    action_noise: Annotated[float | None, typer.Option("--action-noise",
                                                       help="Gaussian action-noise std L (normalized units).")] = None,
    noise_range: Annotated[str | None, typer.Option("--noise-range",
                                                    help="LO,HI: per-episode L ~ U(LO, HI), e.g. 0,1.5.")] = None,
    push: Annotated[str | None, typer.Option("--push", help="Also upload to this Hub repo id.")] = None,
    overwrite: OverwriteOpt = False,
    as_json: JsonOpt = False,
) -> None:
    """Roll out an expert (or a random policy) and write its states as a demo set.

    Examples:
      ilflow demos collect --env InvertedPendulum-v5 --episodes 10 --out ip-demos
      ilflow demos collect --env Hopper-v5 --episodes 100 --noise-range 0,1.5 --out hopper-noisy
      ilflow demos collect --env Pendulum-v1 --episodes 10 --expert sac_pendulum.zip --out sb3-demos
    """
    from ilflow_hub.cli.progress import episode_progress
    from ilflow_hub.demos.collect import collect as run
    from ilflow_hub.demos.dataset import read_local
    from ilflow_hub.errors import IlflowError

    if policy not in ("expert", "random"):
        raise IlflowError(f"--policy must be expert or random, got {policy!r}")
    with episode_progress(episodes, f"collecting {env}") as progress:
        path = run(env, episodes, out, expert=expert, random_policy=policy == "random", seed=seed,
                   deterministic=deterministic, action_noise=action_noise, noise_range=_parse_range(noise_range),
                   overwrite=overwrite, progress=progress)
    info = read_local(path, check=False).describe(path)
    if push:
        from ilflow_hub.demos.card import push_demos

        pushed = push_demos(path, push)
        info.update(repo_id=pushed.repo_id, commit=pushed.commit)
    emit(info, f"wrote {path}\n" + _summary_lines(info), as_json=as_json)


@app.command()
def convert(
    src: Annotated[str, typer.Argument(help="Source file (npz, firl) or Minari dataset id.")],
    fmt: Annotated[str, typer.Option("--from", help="Source format: npz, firl or minari.")],
    env: EnvOpt,
    out: OutDirOpt,
    max_bytes: MaxBytesOpt = None,
    overwrite: OverwriteOpt = False,
    as_json: JsonOpt = False,
) -> None:
    """Import state-only demos from another format.

    An npz archive may decompress to at most --max-bytes (2 GB by default),
    counted on what it really decompresses to, before any array is allocated.

    Example: ilflow demos convert demos.npz --from npz --env Hopper-v5 --out hopper-demos
    """
    from ilflow_hub.demos.convert import convert as run
    from ilflow_hub.demos.dataset import read_local

    path = run(src, fmt, env, out, overwrite=overwrite, max_bytes=max_bytes)
    info = read_local(path, check=False).describe(path)
    emit(info, f"wrote {path}\n" + _summary_lines(info), as_json=as_json)


@app.command()
def info(ref: RefArg, as_json: JsonOpt = False) -> None:
    """Episodes, frames, state dim, env and return statistics of a demo set.

    Example: ilflow demos info hopper-demos
    """
    from ilflow_hub.demos import load_demos

    demos = load_demos(ref)
    data = demos.describe(ref)
    emit(data, _summary_lines(data), as_json=as_json)


@app.command()
def validate(ref: RefArg, as_json: JsonOpt = False) -> None:
    """Check a demo set against the spec (datasets_spec/) and name every violation.

    Example: ilflow demos validate user/hopper-demos@v3.0
    """
    from ilflow_hub.demos import validate as run
    from ilflow_hub.demos.spec import SPEC_VERSION

    result = run(ref)
    data = {"path": str(result.root), "ok": result.ok, "violations": result.violations,
            "spec_version": SPEC_VERSION, "commit": result.commit}
    if result.ok:
        emit(data, f"{ref}: conforms to the ilflow state-only demo spec {SPEC_VERSION}", as_json=as_json)
        return
    if as_json:
        emit(data, "", as_json=True)
    else:
        import sys

        sys.stderr.write(f"{ref}: {len(result.violations)} violation(s) of the spec {SPEC_VERSION}:\n")
        for v in result.violations:
            sys.stderr.write(f"  - {v}\n")
    raise typer.Exit(1)


@app.command()
def push(
    repo: PushRepoArg,
    path: Annotated[str, typer.Argument(metavar="PATH", help="Local demo set directory.")],
    private: PrivateOpt = False,
    as_json: JsonOpt = False,
) -> None:
    """Upload a demo set to the Hub with LeRobot's own push (to main, tagged v3.0), its card naming the repo.

    Example: ilflow demos push user/hopper-demos hopper-demos
    """
    repo_id, _, folder, deprecation = push_target("ilflow demos push", repo, path, branches=False)
    from ilflow_hub.cli.output import report_pushed
    from ilflow_hub.demos.card import push_demos
    from ilflow_hub.demos.spec import check_dataset

    check_dataset(folder)
    report_pushed(folder, push_demos(folder, repo_id, private=private), deprecation=deprecation, as_json=as_json)


@app.command()
def pull(
    ref: PullRefArg,
    revision: RevisionOpt = None,
    local_dir: LocalDirOpt = None,
    out_old: Annotated[Path | None, typer.Option("--out", hidden=True)] = None,
    as_json: JsonOpt = False,
) -> None:
    """Download a demo set with LeRobot's loader and record the commit it resolved.

    Without a revision, LeRobot's rule picks the commit its v3.0 tag points to.

    Examples:
      ilflow demos pull user/hopper-demos --local-dir hopper-demos
      ilflow demos pull user/hopper-demos --revision main
    """
    ref = pull_ref(ref, revision)
    out = renamed(local_dir, out_old, new="--local-dir", old="--out")
    from ilflow_hub.demos.spec import check_dataset
    from ilflow_hub.hub import resolve

    pulled = resolve(ref, kind="dataset", root=out)
    check_dataset(pulled.path)
    data = {"path": str(pulled.path), "repo_id": pulled.repo_id, "revision": pulled.revision, "commit": pulled.commit}
    emit(data, f"pulled {pulled.repo_id}@{pulled.commit} to {pulled.path}", as_json=as_json)
