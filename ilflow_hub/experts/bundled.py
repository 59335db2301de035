"""Experts that ship with the package, trained with ``train_expert`` and listed in a manifest.

``bundled/<env_id>/`` is a policy artifact; ``bundled/manifest.json`` says, per env, how
it was trained (preset, steps, seed, wall time) and what it scored (deterministic
return mean ± std over 10 episodes from seeds it was not selected on).
"""

from __future__ import annotations

import json
from pathlib import Path

from ilflow_hub.errors import IlflowError

BUNDLED_DIR = Path(__file__).parent / "bundled"
MANIFEST = BUNDLED_DIR / "manifest.json"


def manifest() -> dict:
    """The bundled experts' manifest (``{"experts": {env_id: {...}}}``); empty if none ship."""
    if not MANIFEST.is_file():
        return {"experts": {}}
    try:
        return json.loads(MANIFEST.read_text())
    except json.JSONDecodeError as e:
        raise IlflowError(f"{MANIFEST}: corrupt manifest ({e}); reinstall ilflow-hub") from e


def builtin_expert(env_id: str) -> Path:
    """Path of the bundled expert artifact for ``env_id``; an IlflowError lists the known ones."""
    known = manifest()["experts"]
    path = BUNDLED_DIR / env_id
    if env_id not in known or not (path / "model.safetensors").is_file():
        choices = ", ".join(sorted(k for k in known if (BUNDLED_DIR / k / "model.safetensors").is_file())) or "none"
        raise IlflowError(f"no bundled expert for env {env_id!r}; bundled: {choices} (or pass --expert PATH)")
    return path


def add_to_bundle(policy_dir: str | Path, note: str | None = None) -> Path:
    """Copy a trained artifact into ``bundled/<env_id>/`` and record it in the manifest (maintainers)."""
    from ilflow_hub.atomic import atomic_dir, atomic_write_text
    from ilflow_hub.policy.artifact import load_policy
    from ilflow_hub.safeload import CONFIG_FILE, MODEL_FILE

    policy = load_policy(policy_dir)
    config, training, evaluation = policy.config, policy.config["training"], policy.config["evaluation"]
    if evaluation is None or evaluation["episodes"] < 10:
        raise IlflowError(f"{policy_dir}: bundled experts need an evaluation over at least 10 episodes")
    env_id = config["env_id"]
    with atomic_dir(BUNDLED_DIR / env_id, overwrite=True, what="bundled expert") as tmp:
        for name in (MODEL_FILE, CONFIG_FILE):
            (tmp / name).write_bytes((Path(policy_dir) / name).read_bytes())
    data = manifest()
    data["experts"][env_id] = {
        "path": env_id,
        "return_mean": evaluation["return_mean"],
        "return_std": evaluation["return_std"],
        "eval_episodes": evaluation["episodes"],
        "eval_seeds": [evaluation["seeds"][0], evaluation["seeds"][-1]],
        "algorithm": training["algorithm"],
        "preset": training["preset"],
        "network": {"hidden": config["network"]["hidden"], "activation": config["network"]["activation"]},
        "steps": training["steps"],
        "steps_budget": training["total_steps"],
        "seed": training["seed"],
        "wall_time_s": training["wall_time_s"],
        "selection_return_mean": training["selection"]["return_mean"],
        "random_return_mean": random_return(env_id, evaluation["seeds"]),
        "library_version": config["library"]["version"],
        "note": note,
    }
    data["description"] = (
        "Experts trained with ilflow_hub.experts.train_expert on 2 shared CPU cores. return_* is the "
        "deterministic return over eval_episodes episodes from seeds the policy was not selected on; "
        "steps is the env step at which the bundled policy was selected (best periodic evaluation), "
        "steps_budget the run's total; random_return_mean is a uniform-random policy on the same seeds."
    )
    atomic_write_text(MANIFEST, json.dumps(data, indent=2) + "\n")
    return BUNDLED_DIR / env_id


def random_return(env_id: str, seeds: list[int]) -> float:
    """Mean return of uniform-random actions from the consecutive reset seeds ``seeds``
    (:func:`ilflow_hub.envs.rollout.random_returns`, the baseline every run uses)."""
    from ilflow_hub.envs.registry import make_env
    from ilflow_hub.envs.rollout import random_returns

    if list(seeds) != list(range(seeds[0], seeds[0] + len(seeds))):
        raise ValueError(f"random_return: seeds must be consecutive, got {seeds}")
    return random_returns(lambda: make_env(env_id), episodes=len(seeds), seed=seeds[0])["return_mean"]
