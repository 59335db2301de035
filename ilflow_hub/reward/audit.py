"""The trap audit: can this reward be gamed by doing little?

A learned reward can rank expert, noisy and random episodes perfectly and still teach
an agent to stand still (``research/locomotion.md``): what matters is whether some
*easy* behaviour collects most of an expert's learned return under the rule policy
training uses. The audit scores fixed behaviours with a reward form
(:class:`~ilflow_hub.reward.shaping.RewardShaping`): held-out expert episodes,
noisy-expert episodes at several action-noise levels, uniform-random actions, and the
"do little" behaviours — zero actions, small random actions and, on planar MuJoCo
walkers, a PD controller that holds the joints still (Hopper/Walker2d stand,
HalfCheetah lies still) — at each noise level h of a grid and at the best h per step
(what the h-action lets an agent collect).

Headline: the **trap margin** ``(expert − best do-little) / (expert − random)`` in
full-horizon learned return (each fall scores the zero level for every step it did not
live). 1 means doing little earns what random flailing does; 0 or less means the agent
can collect an expert's return without imitating. The margin depends on the expert
episodes it is measured against: ``reward train`` uses the demo set's held-out episodes
(one of ten demos), ``reward calibrate`` ten fresh expert rollouts; the audit records which
(``expert_source``), and both commands say so beside the margins.
"""

from __future__ import annotations

import numpy as np
import torch

H_GRID = (0.0, 0.25, 0.5, 1.0, 2.0, 4.5)  # noise levels scored (clipped to the reward's h_max)
NOISE_LEVELS = (0.25, 0.5, 1.0)  # action noise of the noisy-expert behaviours
AUDIT_SEED = 60_000  # reset seeds: far from demos (0…), evaluations and calibration
DO_LITTLE = ("zero action", "small random (0.1)", "hold still (PD)")
EXPERT = "expert (held out)"  # the expert's behaviour in an audit; what its episodes are: ``expert_source``
STILL_GAINS = (4.0, 0.3)  # (kp, kd) of the hold-still controller, in normalized action units


def random_policy():
    """Uniform-random actions (what :func:`~ilflow_hub.demos.collect.collect_episodes` does for ``act=None``)."""
    from ilflow_hub.demos.collect import ResolvedPolicy

    return ResolvedPolicy(None, "random")


def zero_policy(action_dim: int):
    """All-zero actions: doing nothing."""
    from ilflow_hub.demos.collect import ResolvedPolicy

    zero = np.zeros(action_dim, np.float32)
    return ResolvedPolicy(lambda obs, rng: zero, "zero action",
                          act_batch=lambda obs: np.zeros((len(obs), action_dim), np.float32))


def small_random_policy(action_dim: int, level: float = 0.1):
    """Uniform actions in ``[-level, level]``: fidgeting."""
    from ilflow_hub.demos.collect import ResolvedPolicy

    return ResolvedPolicy(lambda obs, rng: rng.uniform(-level, level, action_dim).astype(np.float32),
                          f"small random ({level:g})")


def hold_still_policy(env):
    """A PD controller holding every joint at 0, for planar MuJoCo walkers; None for other envs.

    Planar walkers (Hopper, Walker2d, HalfCheetah) observe ``qpos[1:]`` then ``qvel``,
    with a 3-dof root (x, z, pitch) and one actuator per joint, so the joint angles are
    ``obs[2 : 2+J]`` and their velocities ``obs[nq+2 : nq+2+J]``. Measured on Hopper-v5:
    stands for 1000 steps from every reset seed tried.
    """
    from ilflow_hub.demos.collect import ResolvedPolicy

    model = getattr(env.unwrapped, "model", None)
    if model is None or not hasattr(model, "nq"):
        return None
    nq, nv, nu = int(model.nq), int(model.nv), int(model.nu)
    if env.observation_space.shape != (nq - 1 + nv,) or nu != nq - 3 or env.action_space.shape != (nu,):
        return None
    kp, kd = STILL_GAINS
    low, high = env.action_space.low, env.action_space.high

    def act(obs, rng=None):  # one observation (d,) or a batch (N, d)
        a = -kp * obs[..., 2:2 + nu] - kd * obs[..., nq + 2:nq + 2 + nu]
        return np.clip(a, low, high).astype(np.float32)

    return ResolvedPolicy(act, "hold still (PD)", act_batch=act)


def audit_behaviours(env_id: str, *, expert_episodes=None, expert=None, seed: int = AUDIT_SEED,
                     noisy_episodes: int = 3, progress=None) -> dict:
    """Episodes of each audited behaviour: ``{name: [Episode, …]}``.

    Args:
        env_id: the gymnasium env.
        expert_episodes: held-out expert episodes (e.g. the demo set's validation split).
        expert: a :class:`~ilflow_hub.demos.collect.ResolvedPolicy` for the noisy-expert
            behaviours (left out without one).
        seed: first reset seed.
        noisy_episodes: episodes per noise level.
        progress: a stage's ``advance(done, total, **fields)`` (:mod:`~ilflow_hub.reward.trainlog`),
            told as each episode ends.
    """
    from ilflow_hub.demos.collect import collect_episodes, collect_episodes_batched
    from ilflow_hub.envs.registry import make_env
    from ilflow_hub.reward.trainlog import tally_episodes

    env = make_env(env_id)
    try:
        nu = int(np.prod(env.action_space.shape))
        still = hold_still_policy(env)
        total = (len(NOISE_LEVELS) * noisy_episodes if expert is not None else 0) + 10 + 3 + 3 + \
            (3 if still is not None else 0)
        tally = tally_episodes(progress, total)
        sets = {}
        if expert_episodes:
            sets[EXPERT] = list(expert_episodes)
        if expert is not None:  # the expert's rollouts are the costly ones: all episodes of a level at once
            for i, level in enumerate(NOISE_LEVELS):
                sets[f"noisy expert L={level:g}"] = collect_episodes_batched(
                    env_id, noisy_episodes, expert, seed=seed + 100 * i, action_noise=level, progress=tally)
        sets["random"] = collect_episodes(env_id, 10, random_policy(), seed=seed + 1000, env=env, progress=tally)
        sets["zero action"] = collect_episodes(env_id, 3, zero_policy(nu), seed=seed + 1100, env=env, progress=tally)
        sets["small random (0.1)"] = collect_episodes(env_id, 3, small_random_policy(nu), seed=seed + 1200, env=env,
                                                      progress=tally)
        if still is not None:
            sets["hold still (PD)"] = collect_episodes(env_id, 3, still, seed=seed + 1300, env=env, progress=tally)
        return sets
    finally:
        env.close()


def _log_prob_grid(model, episodes, hs) -> list[np.ndarray]:
    """Per episode ``(H, 3, T)``: conditional, state and contrast log-probs at every h (0 where absent)."""
    out = []
    for ep in episodes:
        s = torch.from_numpy(np.ascontiguousarray(ep.states[:-1], np.float32))
        s_next = torch.from_numpy(np.ascontiguousarray(ep.states[1:], np.float32))
        rows = []
        with torch.no_grad():
            for h in hs:
                lp = model.flow.log_probs(s, s_next, float(h)).double().numpy()
                state = lp[1] if len(lp) > 1 else np.zeros_like(lp[0])
                deg = model.contrast_log_prob(s_next, float(h)).double().numpy() if model.has_contrast \
                    else np.zeros_like(lp[0])
                rows.append(np.stack([lp[0], state, deg]))
        out.append(np.stack(rows))
    return out


def trap_audit(model, forms: dict, sets: dict, *, h_grid=H_GRID) -> dict:
    """Score each behaviour of ``sets`` under each reward form of ``forms`` (name → RewardShaping).

    Returns a JSON-ready dict: the h grid, per behaviour its episode count, mean length
    and env return, and per form the shaping, the median shaped per-step reward at each
    h, the mean best-h per-step reward, the full-horizon learned return (at the best h
    per step when the form has the h-action, else at h = 0) and the trap margin.
    """
    hs = [float(h) for h in h_grid if h <= model.h_max + 1e-9]
    grids = {name: _log_prob_grid(model, eps, hs) for name, eps in sets.items()}
    behaviours = {name: {"episodes": len(eps), "length_mean": float(np.mean([len(ep.states) - 1 for ep in eps])),
                         "env_return_mean": float(np.mean([ep.env_return for ep in eps]))}
                  for name, eps in sets.items()}
    result = {"h_grid": hs, "behaviours": behaviours, "forms": {}}
    for form_name, shaping in forms.items():
        per_h, best_h, learned = {}, {}, {}
        for name, grid in grids.items():
            shaped = [shaping(shaping.combine(g[:, 0], g[:, 1], g[:, 2])) for g in grid]  # (H, T) each
            pooled = np.concatenate(shaped, axis=1)
            per_h[name] = [float(np.median(row)) for row in pooled]
            best_h[name] = float(pooled.max(0).mean())
            learned[name] = float(np.mean([(x.max(0) if shaping.h_action else x[0]).sum() for x in shaped]))
        result["forms"][form_name] = {"shaping": shaping.to_dict(), "per_step_median_by_h": per_h,
                                      "per_step_best_h_mean": best_h, "learned_return": learned,
                                      **_margin(learned)}
    return result


def _margin(learned: dict) -> dict:
    expert = learned.get(EXPERT)
    little = {k: v for k, v in learned.items() if k in DO_LITTLE}
    if expert is None or "random" not in learned or not little:
        return {"trap_margin": None, "worst_do_little": None}
    worst = max(little, key=little.get)
    span = expert - learned["random"]
    return {"trap_margin": float((expert - little[worst]) / span) if span > 0 else None, "worst_do_little": worst}


def audit_table(audit: dict) -> str:
    """The audit as a Markdown table: learned return per behaviour and form, the margins last.

    The expert's row says which episodes it is (:func:`margin_basis`): ``reward train``'s
    held-out demos or ``reward calibrate``'s fresh rollouts, the margins' other end.
    """
    forms = list(audit["forms"])
    lines = ["| behaviour | episodes | mean length | env return | " + " | ".join(f"`{f}`" for f in forms) + " |",
             "|---|---|---|---|" + "---|" * len(forms)]
    for name, b in audit["behaviours"].items():
        cells = [f"{audit['forms'][f]['learned_return'][name]:.1f}" for f in forms]
        label = f"expert: {margin_basis(audit)}" if name == EXPERT else name
        lines.append(f"| {label} | {b['episodes']} | {b['length_mean']:.0f} | {b['env_return_mean']:.1f} | "
                     + " | ".join(cells) + " |")
    margins = []
    for f in forms:
        m = audit["forms"][f]["trap_margin"]
        margins.append("n/a" if m is None else f"**{m:.2f}**")
    lines.append("| **trap margin** | | | | " + " | ".join(margins) + " |")
    return "\n".join(lines)


SMALL_MARGIN = 0.5  # below this the card warns that doing little pays


def standard_forms(model) -> dict:
    """The forms every reward is audited under: the paper's, the paper's with the state term, and `contrast`."""
    from ilflow_hub.reward.shaping import PAPER, RewardShaping, shapings

    forms = {PAPER: RewardShaping.for_model(model, form=PAPER)}
    if model.has_state_flow:
        forms["paper, w=1"] = RewardShaping.for_model(model, 1.0, form=PAPER)
    forms.update({name: shaping for name, shaping in shapings(model).items() if name != PAPER})
    return forms


def run_audit(model, *, expert_episodes=None, expert_source: str = "held-out demo episodes",
              expert: str | None = "builtin", progress=None) -> dict:
    """Collect the audit's behaviours for ``model``'s env and score them under :func:`standard_forms`.

    ``expert_episodes`` are the expert's side of the margin, ``expert_source`` says what
    they are (recorded with the audit). ``expert`` (builtin, a path or Hub id; None to
    skip) rolls out the noisy-expert behaviours; without an expert for the env they are
    left out with a note. ``progress``: a stage's ``advance(done, total, **fields)``, told as
    each rollout ends (:mod:`~ilflow_hub.reward.trainlog`).
    """
    import sys

    from ilflow_hub.errors import IlflowError

    env_id = model.config["env_id"]
    policy = None
    if expert and expert != "none":
        from ilflow_hub.demos.collect import resolve_expert
        from ilflow_hub.envs.registry import make_env

        env = make_env(env_id)
        try:
            policy = resolve_expert(expert, env_id, env)
        except IlflowError as e:
            print(f"note: trap audit without noisy-expert behaviours ({e})", file=sys.stderr)
        finally:
            env.close()
    sets = audit_behaviours(env_id, expert_episodes=expert_episodes, expert=policy, progress=progress)
    audit = trap_audit(model, standard_forms(model), sets)
    audit["expert"] = expert if policy is not None else None
    audit["expert_source"] = expert_source
    audit["seed"] = AUDIT_SEED
    return audit


def margin_basis(audit: dict) -> str:
    """What ``audit``'s trap margins were measured against, e.g. ``1 held-out demo episode``."""
    count = (audit.get("behaviours") or {}).get(EXPERT, {}).get("episodes")
    source = audit.get("expert_source", "held-out demo episodes")  # audits before the field: reward train's
    if count is None:
        return "no expert episodes"
    return f"{count} {source.replace('episodes', 'episode', 1) if count == 1 else source}"
