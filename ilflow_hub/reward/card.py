"""The reward model's card: ``README.md`` with Hub metadata, usage, training data, calibration."""

from __future__ import annotations

import json
from pathlib import Path

from ilflow_hub.envs.budgets import POLICY_STEPS
from ilflow_hub.hub.ref import local_name


def _fmt(v, digits: int = 3) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return str(v)


def _dataset_line(ds: dict) -> str:
    """The card's dataset: a Hub dataset by id and commit, a local one by its folder's name and
    the SHA-256 of its states (rewards from before ``local`` was recorded hold the full path)."""
    if ds.get("commit"):
        return f"`{ds.get('source')}` at commit `{ds['commit']}`"
    if ds.get("source") is None:
        return "n/a"
    sha = f", states SHA-256 `{ds['states_sha256']}`" if ds.get("states_sha256") else ""
    return f"`{local_name(ds['source'])}` (a local dataset{sha})"


def pulled_name(hub_ref: str) -> str:
    """The folder a card's pull command writes: the repo's name (``user/name@rev`` → ``name``)."""
    return hub_ref.split("@")[0].split("/")[-1]


def card_text(model, hub_ref: str | None = None) -> str:
    """The model card of ``model`` (a :class:`~ilflow_hub.reward.FlowRewardModel`) as Markdown.

    Args:
        model: the reward model.
        hub_ref: the ``user/name[@revision]`` the card is pushed to: its blocks pull from there;
            None for the card on disk, whose blocks use its own folder.
    """
    cfg = model.config
    env_id = cfg.get("env_id", "")
    ds = cfg.get("dataset") or {}
    tags = ["reward-model", "imitation-learning", "normalizing-flow", "il-flow", "learning-from-observation",
            env_id]
    meta = {"library_name": "ilflow-hub", "tags": [t for t in tags if t], "license": "apache-2.0"}
    if ds.get("repo_id"):
        meta["datasets"] = [ds["repo_id"]]
    metrics = []
    audit = cfg.get("audit") or {}
    for name, form in (audit.get("forms") or {}).items():
        if form.get("trap_margin") is not None:
            metrics.append({"type": "trap_margin", "name": f"Trap margin, form {name}",
                            "value": round(float(form["trap_margin"]), 4)})
    figures = _figures((cfg.get("calibration") or {}).get("figure") or {})
    if figures:  # the default form's (the first)
        label, numbers = figures[0][1], figures[0][2]
        sp = numbers.get("noisy_spearman") or {}
        if sp.get("learned_return") is not None:
            metrics.append({"type": "spearmanr",
                            "name": f"Spearman(env return, learned return), noisy-expert set, form {label}",
                            "value": round(float(sp["learned_return"]), 4)})
    if metrics:  # the Hub's structured results block (model-index)
        meta["model-index"] = [{"name": f"ilflow-reward-{env_id}", "results": [{
            "task": {"type": "reinforcement-learning", "name": "Imitation learning from observation"},
            "dataset": {"type": ds.get("repo_id") or "local", "name": f"{env_id} state-only demos"},
            "metrics": metrics}]}]
    front = "---\n" + "\n".join(f"{k}: {json.dumps(v)}" for k, v in meta.items()) + "\n---\n"
    cal = cfg.get("calibration") or {}
    fig = cal.get("figure") or {}
    folder = "." if hub_ref is None else pulled_name(hub_ref)
    where = "this folder, or a reward's path" if hub_ref is None else "the folder `ilflow reward pull` wrote"
    lines = [
        front,
        f"# IL-flOw reward for {env_id}",
        "",
        "A noise-conditioned normalizing flow `log p(s'|s,h)` fitted to state-only expert transitions "
        "(IL-flOw, Chang et al.): a stationary reward for imitation learning from observation. "
        "Rational-quadratic spline coupling flow, conditioned on the standardized state and the noise "
        "level h, conditional diagonal-normal base."
        + (" The artifact also holds the unconditional state flow `log p(s'|h)` for the optional "
           "state-density term." if model.has_state_flow else "")
        + (" It also holds a flow of degenerate behaviour `log p_D(s')` (uniform-random, zero and small actions "
           "from the resets) for the `contrast` form, `log p(s') − log p_D(s')`" + _support_text(model) + "."
           if getattr(model, "has_contrast", False) else ""),
        "",
        "## Use",
        "",
        "```bash",
        *_use_commands(env_id, hub_ref),
        "```",
        "",
        *([f"{POLICY_STEPS[env_id]:,} env steps is what this project trained {env_id} with (`ilflow quickstart` "
           "on Pendulum-v1, `benchmarks/locomotion.py` on the MuJoCo locomotion envs)."] if env_id in POLICY_STEPS
          else []),
        "",
        "```python",
        "import gymnasium as gym",
        "from ilflow_hub.reward import FlowReward, FlowRewardModel",
        f"model = FlowRewardModel.from_pretrained({folder!r})  # {where}; safetensors + JSON, never unpickled",
        f"env = FlowReward(gym.make('{env_id}'), model)  # policy training's reward (default form): falling never pays",
        "obs, info = env.reset(seed=0)",
        "obs, reward, terminated, truncated, info = env.step(env.action_space.sample())",
        "```",
        "",
        "In LeRobot (`config.json` is LeRobot's reward config, type `ilflow_flow`; ilflow's own is "
        "`ilflow_reward.json`):",
        "",
        "```python",
        "import torch",
        "from lerobot.configs.rewards import RewardModelConfig",
        "from lerobot.rewards import make_reward_model",
        "import ilflow_hub.lerobot_plugin  # registers the type",
        f"config = RewardModelConfig.from_pretrained({folder!r}); config.pretrained_path = {folder!r}  # {where}",
        f"states = torch.zeros(4, 2, {cfg.get('state_dim')})  # observation.state at delta indices [0, 1]: (B, 2, d) = (s, s')",
        "reward = make_reward_model(config).compute_reward({'observation.state': states})  # (B,)",
        "# the default form's training reward, as FlowReward gives it; config.form = 'paper' for the seed's",
        "```",
        "",
        "## Training data",
        "",
        f"- dataset: {_dataset_line(ds)}",
        f"- episodes: {ds.get('episodes')} ({len(ds.get('train_episodes', []))} for training, "
        f"{len(ds.get('val_episodes', []))} held out), {ds.get('transitions')} training transitions",
        f"- expert return in the data: {_fmt(ds.get('return_mean'), 1)} ± {_fmt(ds.get('return_std'), 1)}",
        "",
        "## Model",
        "",
        f"- state dim {cfg.get('state_dim')}: {', '.join(cfg.get('state_names', []))}",
        f"- h ∈ [0, {cfg.get('h_max')}] in state standard deviations, {cfg.get('noise')} noise",
        f"- flow: {json.dumps(cfg.get('flow', {}))}",
        f"- training: {json.dumps(cfg.get('training', {}))}",
        "",
        "## Calibration",
        "",
        *_shaping_lines(model),
        "The paper's form (`--form paper`) reads the medians of log p(s'|s,h) (nats per transition) of held-out "
        f"expert transitions at h = 0, {_fmt(cal.get('expert', {}).get('conditional_h0'))}, and of uniform-random "
        f"rollouts at h = h_max, {_fmt(cal.get('random', {}).get('conditional_hmax'))}.",
        "",
    ]
    for key, label, numbers, png in figures:
        sp = numbers.get("noisy_spearman", {})
        default = " (the default)" if key == figures[0][0] and "default_form" in fig else ""
        lines += [f"### Form `{label}`{default}: ℓ = {numbers.get('formula') or LEGACY_FORMULAS[key]}", "",
                  "| set | episodes | env return | learned return | ℓ per step |", "|---|---|---|---|---|"]
        for name, v in numbers["sets"].items():
            lines.append(f"| {name} | {v['episodes']} | {_fmt(v['env_return_mean'], 1)} | "
                         f"{_fmt(v['learned_return_mean'], 1)} | {_fmt(v['logp_per_step_mean'])} |")
        lines += ["", f"Expert > noisy > random (mean learned return): **{numbers.get('orders_expert_noisy_random')}**. "
                  f"Spearman(env return, learned return) on the noisy-expert set: **{_fmt(sp.get('learned_return'))}** "
                  f"(per-step mean {_fmt(sp.get('logp_mean'))}, plain sum {_fmt(sp.get('logp_sum'))}).", ""]
        lines += [f"![calibration, form {label}]({png})", ""]
    audit = cfg.get("audit")
    if audit and audit.get("forms"):
        from ilflow_hub.reward.audit import SMALL_MARGIN, audit_table, margin_basis

        lines += ["## Trap audit: can this reward be gamed by doing little?", "",
                  "Full-horizon learned return (the rule policy training uses; a fall scores the zero level for "
                  "every step it did not live) of fixed behaviours, per reward form (`ilflow policy train --form`). "
                  "Trap margin = (expert − best do-little behaviour) / (expert − random): 1 means doing little "
                  "earns what random flailing does, 0 or less that an agent can collect an expert's return "
                  f"without imitating. Measured against {margin_basis(audit)} (`ilflow reward calibrate` measures "
                  "it again against fresh expert episodes, so its margins differ a little).", "",
                  audit_table(audit), ""]
        for name, f in audit["forms"].items():
            m = f.get("trap_margin")
            if m is not None and m < SMALL_MARGIN:
                lines += [f"**Warning**: under `{name}` the trap margin is {m:.2f}: `{f['worst_do_little']}` "
                          f"earns {f['learned_return'][f['worst_do_little']]:.0f} against the expert's "
                          f"{f['learned_return'].get('expert (held out)', float('nan')):.0f}; a policy trained "
                          "with this form may learn to do little.", ""]
    return "\n".join(lines)


# What the figure numbers of rewards trained before the default form was calibrated (no
# ``default_form`` in ``calibration.figure``) hold: the paper's form, without and with the state term.
LEGACY_FIGURES = (("conditional", "paper", "calibration.png"), ("with_state_term", "paper, w=1",
                                                                 "calibration_state_w1.png"))
LEGACY_FORMULAS = {"conditional": "log p(s'|s,h)", "with_state_term": "log p(s'|s,h) + log p(s'|h)"}


def _figures(fig: dict) -> list[tuple[str, str, dict, str]]:
    """``(key, form label, numbers, figure file)`` of each calibrated form, the default form's first."""
    if "default_form" not in fig:
        return [(key, label, fig[key], png) for key, label, png in LEGACY_FIGURES if fig.get(key)]
    from ilflow_hub.reward.calibrate import FIGURE_KEYS

    first = FIGURE_KEYS.get(fig["default_form"], fig["default_form"])
    keys = [first] + [k for k, v in fig.items() if k != first and isinstance(v, dict) and "sets" in v]
    return [(k, fig[k].get("label", k), fig[k], fig[k].get("figure", "calibration.png")) for k in keys if fig.get(k)]


def _support_text(model) -> str:
    """How the card states the `contrast` form's support veto: its level, or that this reward has none."""
    from ilflow_hub.errors import IlflowError
    from ilflow_hub.reward.shaping import SUPPORT_NATS, RewardShaping

    try:
        sh = RewardShaping.for_model(model, form="contrast")
    except IlflowError:  # no calibration numbers: nothing to state
        return ""
    if sh.support_level is None:
        return (" (fitted before the support veto: off the expert's states its ratio is two flows' extrapolations, "
                "which can pay such states; retrain with `ilflow reward train`)")
    return (f", capped, minus a whole step's worth per {SUPPORT_NATS:g} nats that `log p(s')` falls below "
            f"{sh.support_level:.1f} (the held-out expert's 1% quantile): off the expert's states the ratio is "
            "vetoed")


def _shaping_lines(model) -> list[str]:
    """What policy training is given by default: the default form, its ℓ, zero level and scale."""
    from ilflow_hub.errors import IlflowError
    from ilflow_hub.reward.shaping import LearnedReward

    try:
        reward = LearnedReward.of(model)
    except IlflowError:  # a reward without the calibration numbers: nothing to state
        return []
    sh = reward.shaping
    cap = "" if sh.cap is None else f", ℓ capped at {_fmt(sh.cap)}"
    return [f"Policy training's reward, by default (`ilflow policy train`, `FlowReward`, LeRobot's `compute_reward`, "
            f"`ilflow reward score`): form `{reward.form}`, ℓ = {reward.formula()}"
            + (", the agent choosing h" if sh.h_action else " at h = 0")
            + f", paid (max(ℓ, floor) − floor) / scale with floor {_fmt(sh.floor)} (zero level "
            f"`{sh.zero_level}`) and scale {_fmt(sh.scale)}{cap}. Every form's numbers are in `ilflow_reward.json` "
            "under `shaping`.", ""]


ACTS_WITH = "policy/ and best/: the actor's slow average (--act-with ema-0.0001, the default)"


def _use_commands(env_id: str, hub_ref: str | None) -> list[str]:
    """The card's shell block: policy training on this reward, run from the card's folder
    (on disk) or anywhere (pushed: pull, then train against the Hub id, pinned to its commit)."""
    steps = POLICY_STEPS.get(env_id, 100_000)
    if hub_ref is None:
        return ["# in this reward's folder; from elsewhere give --reward its path or Hub id (user/name[@revision])",
                f"ilflow policy train --reward . --env {env_id} --steps {steps} --out ../{env_id}-policy  "
                f"# {ACTS_WITH}"]
    return [f"ilflow reward pull {hub_ref} --local-dir {pulled_name(hub_ref)}  # nothing pickled; "
            "pinned to the commit it resolved",
            f"ilflow policy train --reward {hub_ref} --env {env_id} --steps {steps} --out {env_id}-policy  "
            f"# {ACTS_WITH}"]


def write_card(directory: str | Path, model) -> Path:
    """Write ``README.md`` into ``directory``."""
    path = Path(directory) / "README.md"
    path.write_text(card_text(model))
    return path


def push_reward(folder: str | Path, repo_id: str, *, revision: str | None = None, private: bool = False):
    """Push the reward model at ``folder`` with a card whose blocks pull it from ``repo_id``.

    The model is loaded first (a broken one is never published); the folder's own card
    is left as it is. Returns :class:`~ilflow_hub.hub.Pushed`.
    """
    from ilflow_hub.hub import push_model
    from ilflow_hub.reward.model import FlowRewardModel

    model = FlowRewardModel.from_pretrained(folder)
    hub_ref = repo_id if revision in (None, "main") else f"{repo_id}@{revision}"
    return push_model(folder, repo_id, revision=revision, private=private, card=card_text(model, hub_ref),
                      replace=_without_local_paths(Path(folder)))


def _without_local_paths(folder: Path) -> dict[str, bytes]:
    """``ilflow_reward.json`` as a push uploads it, where a reward fitted before local datasets were
    recorded by name still holds the dataset's path (a reward of this version: nothing to change)."""
    from ilflow_hub.reward.model import CONFIG_FILE

    path = folder / CONFIG_FILE
    if not path.is_file():
        return {}
    config = json.loads(path.read_text())
    ds = config.get("dataset") or {}
    if ds.get("commit") or "local" in ds or not ds.get("source"):
        return {}
    config["dataset"] = {**ds, "source": local_name(ds["source"]), "local": True}
    return {CONFIG_FILE: (json.dumps(config, indent=2) + "\n").encode()}
