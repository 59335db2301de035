"""A policy artifact's model card: ``README.md`` with Hub metadata and the evaluation as model-index.

The results block follows the Hub's convention for RL models (metric ``mean_reward``,
value ``"mean +/- std"``), so the Hub shows the policy's deterministic return.
"""

from __future__ import annotations

import json


def policy_card_text(config: dict) -> str:
    """The model card of a policy artifact described by its ``config.json``."""
    env_id = config.get("env_id", "")
    training = config.get("training") or {}
    algorithm = str(training.get("algorithm", "SAC"))
    imitation = "IL-flOw" in algorithm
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
        f"ilflow demos collect --env {env_id} --expert . --episodes 10 --out ../{env_id}-demos  # in this folder; "
        "from elsewhere give --expert its path or Hub id" if not (wrappers or imitation) else
        "ilflow policy eval ..  # in RUN/policy or RUN/best: the run's true-reward evaluation (the policy acts in "
        "the run's env as `policy train` wrapped it)",
        "```",
        "",
        "```python",
        "from ilflow_hub.policy import load_policy",
        "policy = load_policy('.')  # this folder, or a path; safetensors + JSON, never unpickled",
        "action = policy.act(policy.observation_space.sample())  # obs as the env (with its wrappers) gives it",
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
