"""A policy artifact's model card: ``README.md`` with Hub metadata and the evaluation as model-index.

The results block follows the Hub's convention for RL models (metric ``mean_reward``,
value ``"mean +/- std"``), so the Hub shows the policy's deterministic return.
"""

from __future__ import annotations

import json
from pathlib import Path


def policy_card_text(config: dict, hub_ref: str | None = None) -> str:
    """The model card of a policy artifact described by its ``config.json``.

    Args:
        config: the artifact's ``config.json``.
        hub_ref: the ``user/name[@revision]`` the card is pushed to: its blocks pull the policy
            from there and evaluate it; None for the card on disk, whose blocks use its folder.
    """
    env_id = config.get("env_id", "")
    training = config.get("training") or {}
    algorithm = str(training.get("algorithm", "SAC"))
    imitation = "IL-flOw" in algorithm
    folder = "." if hub_ref is None else hub_ref.split("@")[0].split("/")[-1]
    tags = ["reinforcement-learning", "sac", env_id, "ilflow-hub"] + (["imitation-learning",
                                                                        "learning-from-observation"] if imitation else [])
    meta: dict = {"library_name": "ilflow-hub", "tags": [t for t in tags if t], "license": "apache-2.0"}
    ev = config.get("evaluation") or {}
    if ev.get("return_mean") is not None:
        value = f"{ev['return_mean']:.2f} +/- {ev.get('return_std', 0.0):.2f}"
        meta["model-index"] = [{"name": f"{'ilflow' if imitation else 'sac'}-{env_id}", "results": [{
            "task": {"type": "reinforcement-learning", "name": "reinforcement-learning"},
            "dataset": {"type": env_id, "name": env_id},
            "metrics": [{"type": "mean_reward", "name": "mean_reward", "value": value, "verified": False}]}]}]
    front = "---\n" + "\n".join(f"{k}: {json.dumps(v)}" for k, v in meta.items()) + "\n---\n"
    wrappers = config.get("wrappers") or []
    net = config.get("network") or {}
    lines = [
        front,
        f"# {'IL-flOw policy' if imitation else 'SAC policy'} for {env_id}",
        "",
        f"A tanh-squashed Gaussian MLP ({net.get('hidden')}, {net.get('activation')}) trained with {algorithm}.",
        "Weights are `model.safetensors`; `config.json` holds the spaces, the network and how it was trained "
        "and scored. Loading never unpickles.",
        "",
        "## Use",
        "",
        "```bash",
        *_shell_lines(env_id, hub_ref, folder, expert=not (wrappers or imitation)),
        "```",
        "",
        "```python",
        *_evaluate_lines(env_id, folder, ev, imitation=imitation, h_action=bool((training.get("shaping") or {})
                                                                                .get("h_action"))),
        "```",
        "",
        "## Evaluation",
        "",
        f"Deterministic return over {ev.get('episodes', 'n/a')} episodes from fixed seeds "
        f"{(ev.get('seeds') or [None])[0]}…: **{ev.get('return_mean', float('nan')):.1f} ± "
        f"{ev.get('return_std', float('nan')):.1f}** (true env reward)." if ev else "Not evaluated yet.",
        "",
        "## Training",
        "",
        f"```json\n{json.dumps(training, indent=1)}\n```",
        "",
    ]
    return "\n".join(lines)


def _shell_lines(env_id: str, hub_ref: str | None, folder: str, *, expert: bool) -> list[str]:
    """The card's shell block: on disk, what to do in this folder; pushed, the pull into ``folder``."""
    if hub_ref is None:
        if expert:
            return [f"ilflow demos collect --env {env_id} --expert . --episodes 10 --out ../{env_id}-demos  # in this "
                    "folder; from elsewhere give --expert its path or Hub id"]
        return ["ilflow policy eval .  # in RUN/policy or RUN/best: this policy in the run's env (as `policy train` "
                "wrapped it), true and learned returns"]
    lines = [f"ilflow policy pull {hub_ref} --local-dir {folder}  # nothing pickled; pinned to the commit it "
             "resolved"]
    if expert:
        lines.append(f"ilflow demos collect --env {env_id} --expert {folder} --episodes 10 --out {env_id}-demos")
    return lines


def _evaluate_lines(env_id: str, folder: str, ev: dict, *, imitation: bool, h_action: bool) -> list[str]:
    """The card's Python block: load the policy from ``folder`` and measure its deterministic true return
    in the env it acts in (an imitation policy's: time-to-horizon feature, and the h-action of ``paper``)."""
    if imitation:
        env = ("from ilflow_hub.envs.imitation import make_imitation_env",
               f"env = make_imitation_env({env_id!r}{'' if h_action else ', h_max=None'})  # as `policy train` "
               f"wrapped it: time-to-horizon feature{', h-action' if h_action else ''}")
    else:
        env = ("import gymnasium as gym", f"env = gym.make({env_id!r})")
    where = "this folder, or a path" if folder == "." else "the folder `ilflow policy pull` wrote"
    seed = (ev.get("seeds") or [0])[0]
    return [
        env[0],
        "from ilflow_hub.policy import evaluate_policy, load_policy",
        f"policy = load_policy({folder!r})  # {where}; safetensors + JSON, never unpickled",
        env[1],
        f"result = evaluate_policy(policy, env, episodes={ev.get('episodes') or 10}, seed={seed})  # deterministic, "
        "fixed seeds",
        "print(f\"true env return {result['return_mean']:.1f} ± {result['return_std']:.1f}\")",
    ]


def push_policy(policy, repo_id: str, *, revision: str | None = None, private: bool = False):
    """Push a loaded policy artifact (:func:`~ilflow_hub.policy.load_policy`, which refuses a broken one)
    with a card whose blocks pull it from ``repo_id``; its folder's own card is left as it is.

    Returns :class:`~ilflow_hub.hub.Pushed`.
    """
    from ilflow_hub.hub import push_model

    hub_ref = repo_id if revision in (None, "main") else f"{repo_id}@{revision}"
    return push_model(policy.path, repo_id, revision=revision, private=private,
                      card=policy_card_text(_published_config(policy.config), hub_ref),
                      replace=_without_local_paths(policy))


def _published_config(config: dict) -> dict:
    """The policy's config with its training's local sources named by folder (policies saved before
    they were: their reward's or demos' path), as a push uploads it."""
    from ilflow_hub.hub.ref import published

    training = dict(config.get("training") or {})
    for key in ("reward", "demos"):
        pin = training.get(key)
        if isinstance(pin, dict) and pin.get("ref") and pin.get("repo_id") is None and "local" not in pin:
            training[key] = published(pin)
    return {**config, "training": training} if training else config


def _without_local_paths(policy) -> dict[str, bytes]:
    """``config.json`` as a push uploads it: the file on disk, its training's local sources by name."""
    from ilflow_hub.safeload import CONFIG_FILE

    on_disk = json.loads((Path(policy.path) / CONFIG_FILE).read_text())
    published = _published_config(on_disk)
    if published == on_disk:
        return {}
    return {CONFIG_FILE: (json.dumps(published, indent=2) + "\n").encode()}
