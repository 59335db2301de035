"""``ilflow reward train``: a demo set in, a reward artifact out (weights, config, card, figure).

Stages: load the demo set (pinned to its commit when it comes from the Hub) and hold out
episodes for validation; fit the noise-conditioned flow (:func:`ilflow_hub.flow.train_flow`)
and, for the `contrast` form, roll out degenerate behaviour and fit its flow; measure the
calibration numbers that policy training's shaping reads (median log-prob of held-out
expert transitions at h = 0 and of uniform-random rollouts at h = h_max, and both sets'
median contrast); run the trap audit; draw the paper's Figure 2 when an expert is
available to roll out; write the weights, the model card, the log (``metrics.jsonl``) and
its curves (``curves.png``), and publish the directory atomically. Each stage is timed,
logged and shown as it goes (:mod:`ilflow_hub.reward.trainlog`).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ilflow_hub import __version__
from ilflow_hub.atomic import atomic_dir, check_free
from ilflow_hub.errors import IlflowError
from ilflow_hub.reward.trainlog import CURVES_FILE, METRICS_FILE, TrainLog, tally_episodes

RANDOM_SEED = 90_000  # reset seeds of the random rollouts used for the floor
RANDOM_EPISODES = 10


def validation_split(episodes: int) -> tuple[list[int], list[int]]:
    """Train and held-out episode indices: the last ~10% (at least one) are held out from 4 episodes on."""
    held = 0 if episodes < 4 else max(1, round(0.1 * episodes))
    return list(range(episodes - held)), list(range(episodes - held, episodes))


def _medians(model, s: np.ndarray, s_next: np.ndarray, h: float) -> dict:
    """Medians of the flows' log-probs at ``h``, and the state flow's low quantile (`contrast`'s support veto)."""
    import torch

    from ilflow_hub.reward.shaping import SUPPORT_QUANTILE

    with torch.no_grad():
        lp = model.flow.log_probs(torch.from_numpy(s), torch.from_numpy(s_next), h).double().numpy()
    out = {"conditional": float(np.median(lp[0]))}
    if lp.shape[0] > 1:
        out["state"] = float(np.median(lp[1]))
        out["state_low"] = float(np.quantile(lp[1], SUPPORT_QUANTILE))
    return out


def shaping_numbers(model, s_expert: np.ndarray, s_next_expert: np.ndarray, env_id: str, *, progress=None) -> dict:
    """The numbers :class:`~ilflow_hub.reward.shaping.RewardShaping` reads from the config; ``progress(done,
    env_return)`` is told each random rollout."""
    from ilflow_hub.demos.collect import collect_episodes
    from ilflow_hub.reward.audit import random_policy

    h_max = float(model.config["h_max"])
    expert = _medians(model, s_expert, s_next_expert, 0.0)
    random_eps = collect_episodes(env_id, RANDOM_EPISODES, random_policy(), seed=RANDOM_SEED, progress=progress)
    random = _medians(model, *_transitions(random_eps), h_max)
    if model.has_contrast:
        expert["contrast"] = _contrast_median(model, s_next_expert)
        random["contrast"] = _contrast_median(model, _transitions(random_eps)[1])
    return {
        "expert": {"conditional_h0": expert["conditional"], "state_h0": expert.get("state"),
                   # the support veto's T: the 1% quantile of log p(s') (shaping.SUPPORT_QUANTILE)
                   "state_q01_h0": expert.get("state_low") if model.has_contrast else None,
                   "contrast_h0": expert.get("contrast"), "transitions": int(len(s_expert))},
        "random": {"conditional_hmax": random["conditional"], "state_hmax": random.get("state"),
                   "contrast_h0": random.get("contrast"), "episodes": RANDOM_EPISODES, "seed": RANDOM_SEED},
    }


def _contrast_median(model, s_next: np.ndarray) -> float:
    """Median of ``log p̃(s') − log p̃_D(s')`` at h = 0 (the `contrast` form's log ratio)."""
    import torch

    s_next = torch.from_numpy(np.ascontiguousarray(s_next, np.float32))
    h0 = torch.zeros(len(s_next))
    ratio = model.state_log_prob(s_next, h0) - model.contrast_log_prob(s_next, h0)
    return float(np.median(ratio.double().numpy()))


def _transitions(episodes) -> tuple[np.ndarray, np.ndarray]:
    return (np.concatenate([ep.states[:-1] for ep in episodes]), np.concatenate([ep.states[1:] for ep in episodes]))


MIN_SIDE_EPOCHS = 50
# The contrast flow's optimizer steps as a share of the expert flow's. Measured on Hopper-v5
# (10 demos, research/reward_train_speed.md): 1/4 of the steps left the `contrast` trap
# margin at 0.998 (0.998 with all of them) and cut the fit from about half of the main fit's
# time to about a seventh; the state density of degenerate behaviour needs less than the
# expert's two flows.
CONTRAST_STEP_SHARE = 0.25


def side_epochs(epochs: int, n_demo: int, n_side: int, share: float = 1.0) -> int:
    """Epochs for the contrast flow: a share of the expert flow's optimizer steps.

    Its data come from env rollouts and can be many times the demos (HalfCheetah never
    terminates: 90 degenerate episodes are 90k states against 9k demo transitions), and
    the same epoch count made ``reward train`` take hours there. With ``share`` times the
    optimizer steps of the expert flow (never more epochs than it, at least
    :data:`MIN_SIDE_EPOCHS`), it costs at most about what the expert flow costs.
    """
    return int(min(epochs, max(MIN_SIDE_EPOCHS, math.ceil(share * epochs * n_demo / max(n_side, 1)))))


def _check_env_states(demos, dataset) -> None:
    """Refuse demos whose states are not the env's they name (before the flows train for nothing);
    an env this machine cannot make is not checked (its reward can still be fitted and shared)."""
    from ilflow_hub.demos.envinfo import env_info

    try:
        env_dim = env_info(demos.env_id).state_dim
    except IlflowError:
        return
    if demos.state_dim != env_dim:
        raise IlflowError(f"{dataset}: its states have {demos.state_dim} dimensions, but {demos.env_id}'s "
                          f"observations have {env_dim}")


def train_reward(
    dataset: str,
    out: str | Path,
    *,
    epochs: int = 1000,
    h_max: float = 4.5,
    noise: str = "normal",
    episodes: int | None = None,
    state_flow: bool = True,
    contrast: bool = True,
    seed: int = 0,
    device: str = "cpu",
    calibrate_expert: str | None = "builtin",
    overwrite: bool = False,
    progress=None,
) -> dict:
    """Fit a flow reward to ``dataset`` and write the artifact to ``out``; returns a summary dict.

    The flows fitted are the ones a form reads: the noise-conditioned transition flow
    (``paper``) and, with ``state_flow``, the state flow; with ``contrast`` (and the state
    flow) the state flow of degenerate behaviour that the default form ``contrast``
    divides by. The artifact holds the log, ``metrics.jsonl`` (every epoch of each fit,
    each stage's wall time: :mod:`~ilflow_hub.reward.trainlog`), and its curves,
    ``curves.png``. ``progress`` is told each stage's progress as it goes
    (``begin``/``advance``/``end``, :mod:`~ilflow_hub.reward.trainlog`); None: silent.
    """
    from ilflow_hub.checks import at_least, finite, seed as check_seed
    from ilflow_hub.flow import FlowConfig

    at_least("--epochs", epochs)
    finite("--h-max", h_max, 0.0)
    at_least("--first-episodes", episodes)
    check_seed("--seed", seed)
    config = FlowConfig(epochs=epochs, h_max=h_max, noise=noise, state_flow=state_flow)  # checked before any work
    log = TrainLog(progress)
    with log.stage("load demos", message=f"importing torch and LeRobot, reading {dataset}"):
        from ilflow_hub.demos import load_demos
        from ilflow_hub.devices import resolve_device

        device = resolve_device(device)  # before anything is read or written
        inputs = [dataset] + ([calibrate_expert] if calibrate_expert not in (None, "none", "builtin") else [])
        out = check_free(out, overwrite=overwrite, what="reward model", inputs=inputs)
        demos = load_demos(dataset)
        _check_env_states(demos, dataset)
        eps = demos.episodes
        if episodes is not None:
            if episodes < 1 or episodes > len(eps):
                raise IlflowError(f"--first-episodes {episodes}: the dataset has {len(eps)} episodes")
            eps = eps[:episodes]
        train_idx, val_idx = validation_split(len(eps))
        demos.episodes = eps
        s, s_next = demos.transitions(train_idx)
        val = demos.transitions(val_idx) if val_idx else None
    with atomic_dir(out, overwrite=overwrite, what="reward model", inputs=inputs) as tmp:
        log.write_to(tmp)
        summary = _fit_into(tmp, log, config, demos, eps, (s, s_next), val, train_idx, val_idx, contrast=contrast,
                            seed=seed, device=device, calibrate_expert=calibrate_expert)
    summary.update(path=str(out), metrics=str(out / METRICS_FILE), curves=str(out / CURVES_FILE),
                   stage_seconds=log.seconds)
    return summary


def _fit_progress(advance):
    """:func:`~ilflow_hub.flow.train_flow`'s per-epoch callback, told to a stage's ``advance``."""
    def on_epoch(epoch: int, train_ll: float, val_ll: float | None) -> None:
        advance(epoch, train_ll=train_ll, **({} if val_ll is None else {"val_ll": val_ll}))

    return on_epoch


def _fit_into(tmp: Path, log: TrainLog, config, demos, eps, train, val, train_idx, val_idx, *, contrast, seed, device,
              calibrate_expert) -> dict:
    """:func:`train_reward`'s stages after loading, writing into the artifact's temporary directory ``tmp``;
    ``config`` is the main flow's :class:`~ilflow_hub.flow.FlowConfig`."""
    from ilflow_hub.flow import FlowConfig, train_flow
    from ilflow_hub.reward import FlowRewardModel
    from ilflow_hub.reward.card import write_card

    s, s_next = train
    epochs, h_max, noise, state_flow = config.epochs, config.h_max, config.noise, config.state_flow
    flows = "p(s'|s,h) and p(s'|h)" if state_flow else "p(s'|s,h)"
    with log.stage("main flow", total=epochs, unit="epochs", message=f"fitting {flows} to {len(s)} transitions") \
            as advance:
        flow, history = train_flow(s, s_next, config, val=val, seed=seed, progress=_fit_progress(advance),
                                   device=device)
        log.log_fit("main flow", history, epochs)
    contrast_flow, contrast_info = None, None
    if contrast and state_flow:
        from ilflow_hub.reward.degenerate import CONTRAST_EPISODES, degenerate_states

        total = sum(CONTRAST_EPISODES.values())
        with log.stage("contrast data", total=total, unit="episodes",
                       message="uniform-random, zero and small actions from resets") as advance:
            s_deg, s_next_deg, contrast_info = degenerate_states(demos.env_id,
                                                                 progress=tally_episodes(advance, total))
        # Only its state density is read (form `contrast`): no transition flow to fit.
        contrast_config = FlowConfig(epochs=side_epochs(epochs, len(s), len(s_deg), CONTRAST_STEP_SHARE),
                                     h_max=h_max, noise=noise, state_flow=True, transition_flow=False)
        with log.stage("contrast flow", total=contrast_config.epochs, unit="epochs",
                       message=f"fitting p_D(s') to {len(s_deg)} states") as advance:
            contrast_flow, deg_history = train_flow(s_deg, s_next_deg, contrast_config, seed=seed + 2,
                                                    progress=_fit_progress(advance), device=device)
            log.log_fit("contrast flow", deg_history, contrast_config.epochs)
        contrast_info = {"data": contrast_info,
                         "training": {"epochs_run": deg_history["epochs_run"], "seconds": deg_history["seconds"],
                                      "final_train_ll": deg_history["train_ll"][-1]}}

    returns = [ep.env_return for ep in eps if ep.env_return is not None]
    from ilflow_hub.demos.dataset import states_sha256
    from ilflow_hub.hub.ref import local_name

    local = demos.commit is None
    dataset_info = {  # a local dataset by its folder's name: a pushed reward does not publish the user's path
        "source": local_name(demos.source) if local and demos.source else demos.source,
        "local": local,
        "states_sha256": states_sha256(eps),
        "repo_id": None if local else demos.source,
        "revision": demos.revision,
        "commit": demos.commit,
        "episodes": len(eps),
        "train_episodes": train_idx,
        "val_episodes": val_idx,
        "transitions": int(len(s)),
        "collection": demos.meta.get("collection", {}).get("method"),
        "return_mean": float(np.mean(returns)) if returns else None,
        "return_std": float(np.std(returns)) if returns else None,
    }
    model = FlowRewardModel(flow, env_id=demos.env_id, state_names=demos.state_names, dataset=dataset_info,
                            training={"seed": seed, "epochs_run": history["epochs_run"],
                                      "stopped_early": history["stopped_early"], "best_epoch": history["best_epoch"],
                                      "seconds": history["seconds"], "final_train_ll": history["train_ll"][-1],
                                      "val_ll": history["val_ll"][-1] if history["val_ll"] else None,
                                      "device": str(device), "library_version": __version__},
                            contrast=contrast_flow, contrast_info=contrast_info)
    s_cal, s_next_cal = val if val is not None else (s, s_next)
    with log.stage("shaping numbers", total=RANDOM_EPISODES, unit="episodes",
                   message="medians of held-out expert transitions and of random rollouts") as advance:
        model.config["calibration"] = shaping_numbers(model, s_cal, s_next_cal, demos.env_id,
                                                      progress=tally_episodes(advance, RANDOM_EPISODES))
    from ilflow_hub.reward.audit import margin_basis, run_audit
    from ilflow_hub.reward.shaping import default_form, shapings

    # The shaping of every named form, under stable keys, for readers that do not run our code.
    model.config["shaping"] = {name: shaping.to_dict() for name, shaping in shapings(model).items()}
    model.config["default_form"] = default_form(model)

    with log.stage("trap audit", unit="episodes",
                   message="rolling out and scoring random, do-little and noisy-expert behaviours") as advance:
        model.config["audit"] = run_audit(model, expert_episodes=[eps[i] for i in val_idx] or eps[-1:],
                                          expert_source="held-out demo episodes" if val_idx else
                                          "demo episodes (none held out: the last, trained on)",
                                          expert=calibrate_expert, progress=advance)

    figure_numbers = None
    if calibrate_expert and calibrate_expert != "none":
        from ilflow_hub.reward.calibrate import SET_EPISODES

        with log.stage("calibration figure", total=sum(SET_EPISODES), unit="episodes",
                       message="rolling out fresh expert, noisy-expert and random episodes, drawing each form's "
                               "figure") as advance:
            figure_numbers = _calibrate_into(model, tmp, calibrate_expert, progress=advance)
        model.config["calibration"]["figure"] = figure_numbers
    with log.stage("write", message="weights, configs, model card, curves"):
        from ilflow_hub.viz.curves import write_fit_curves

        model.save_pretrained(tmp)
        write_fit_curves(tmp / METRICS_FILE, tmp / CURVES_FILE, title=f"reward train on {demos.env_id}: "
                                                                     "log-likelihood per epoch")
        write_card(tmp, model)
    summary = {
        "env_id": demos.env_id,
        "dataset": dataset_info,
        "epochs_run": history["epochs_run"],
        "seconds": history["seconds"],
        "train_ll": history["train_ll"][-1],
        "val_ll": history["val_ll"][-1] if history["val_ll"] else None,
        "calibration": model.config["calibration"],
        "trap_margin": {name: f["trap_margin"] for name, f in model.config["audit"]["forms"].items()},
        "trap_margin_basis": margin_basis(model.config["audit"]),
        "default_form": model.config["default_form"],
    }
    if figure_numbers:
        from ilflow_hub.reward.calibrate import FIGURE_KEYS

        form = figure_numbers.get("default_form", "paper")
        default = figure_numbers[FIGURE_KEYS.get(form, form)]  # the form policy training uses
        sp = default.get("noisy_spearman", {})
        summary["calibration_summary"] = {
            "form": form,
            "orders_expert_noisy_random": default.get("orders_expert_noisy_random"),
            "spearman_learned_return": sp.get("learned_return"),
            "spearman_logp_mean": sp.get("logp_mean"),
        }
    return summary


def _calibrate_into(model, directory: Path, expert: str, progress=None) -> dict | None:
    """Roll out held-out expert / noisy / random sets, draw the default form's figure and the
    paper form's beside it, return the numbers (:func:`~ilflow_hub.reward.calibrate.calibrate_forms`)."""
    from ilflow_hub.reward.calibrate import calibrate_forms, collect_sets

    env_id = model.config["env_id"]
    try:
        sets = collect_sets(env_id, expert=expert, progress=progress)
    except IlflowError as e:
        import sys

        print(f"note: no calibration figure ({e})", file=sys.stderr)
        return None
    numbers = calibrate_forms(model, sets, directory)
    numbers["expert"] = expert
    return numbers
