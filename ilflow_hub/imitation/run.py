"""An IL-flOw run directory: its files, its setup rebuilt from ``run.json``, its evaluation.

A run directory holds::

    run.json          what was asked and what was resolved: env, reward (pinned commit),
                      shaping (the reward form and its floor and scale), random and expert
                      returns, the replay-buffer size
    checkpoint/       the trainer's state (safetensors + JSON), replaced atomically
    policy/           the latest policy artifact (safetensors + config.json)
    best/             the policy of the evaluation with the highest learned return (model
                      selection without the env reward; SAC's evaluations swing a lot)
    snapshots/        policy artifacts at the recording points, for rollouts.rrd
    metrics.jsonl     episodes and evaluations, one JSON object a line
    rollouts.rrd      the Rerun recording (rebuilt from snapshots + metrics at the end)
    summary.json      the final evaluation and normalized return

:mod:`ilflow_hub.imitation.train` creates and continues runs; this module only reads them.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

from ilflow_hub.errors import IlflowError
from ilflow_hub.imitation.evaluate import EVAL_SEED, evaluate, normalized, rollout
from ilflow_hub.reward.model import load_reward
from ilflow_hub.reward.shaping import SHAPING_SCHEMA, RewardShaping
from ilflow_hub.runlog import RUN_SCHEMA, RunDir, found_from_run, read_metrics, relative_to_run

RECORD_EPISODES = 2
RUN_FORMAT = "ilflow-imitation-run"
# run.json of an IL-flOw run: every run's fields, plus the reward it was pinned to and its shaping
IMITATION_RUN_SCHEMA = {"allOf": [RUN_SCHEMA, {
    "required": ["reward", "shaping"],
    "properties": {
        "reward": {"type": "object", "required": ["ref"], "properties": {
            "ref": {"type": "string", "minLength": 1}, "repo_id": {"type": ["string", "null"]},
            "revision": {"type": ["string", "null"]}, "commit": {"type": ["string", "null"]},
            "sha256": {"type": "string", "pattern": "^[0-9a-f]{64}$"}}},
        "shaping": SHAPING_SCHEMA,
        "h_max": {"type": ["number", "null"], "minimum": 0},
        "expert_return": {"type": ["number", "null"]},
        "random": {"type": "object", "required": ["return_mean"], "properties": {"return_mean": {"type": "number"}}},
    },
}]}


class RunFiles(RunDir):
    """An IL-flOw run directory (:class:`~ilflow_hub.runlog.RunDir`'s layout, plus the recording)."""

    schema = IMITATION_RUN_SCHEMA

    def __init__(self, root: str | Path, *, tensorboard: bool | None = None):
        super().__init__(root, RUN_FORMAT, what="imitation run", tensorboard=tensorboard)

    @property
    def recording(self) -> Path:
        return self.root / "rollouts.rrd"

    def read_run(self) -> PolicyRun:
        """``run.json``, checked and typed; a shaping this version cannot read (a research form,
        no longer part of ilflow-hub, or a field of a newer release) is one line naming the file."""
        return PolicyRun.from_json(self.read(), self.run_json)

    def write_run(self, run: PolicyRun) -> None:
        """Replace ``run.json`` with ``run`` (atomically)."""
        self.write({"format": self.fmt, **run.to_json()})

    def create_run(self, run: PolicyRun) -> None:
        """Start a new run with ``run`` as its ``run.json`` (:meth:`~ilflow_hub.runlog.RunDir.create`)."""
        self.create({"format": self.fmt, **run.to_json()})


@dataclass(frozen=True)
class RewardPin:
    """The reward a run trains against, pinned: ``ref`` as given, and for a Hub reward the commit it resolved."""

    ref: str
    commit: str | None = None
    repo_id: str | None = None
    revision: str | None = None
    # a local reward's folder relative to the run directory, so the run finds it from any working
    # directory (runs from before it was recorded: None, and ``ref`` is read relative to the cwd)
    path: str | None = None
    # a local reward's weights (model.safetensors' SHA-256): a resume or an evaluation refuses a
    # folder retrained since (runs from before it was recorded: None, not checked)
    sha256: str | None = None

    @classmethod
    def from_dict(cls, pin: dict) -> RewardPin:
        return cls(pin["ref"], pin.get("commit"), pin.get("repo_id"), pin.get("revision"), pin.get("path"),
                   pin.get("sha256"))

    def to_dict(self) -> dict:
        """As :func:`~ilflow_hub.reward.model.load_reward` pins it (a local reward: ``ref``, ``commit``,
        ``path`` and ``sha256``)."""
        if self.repo_id is None and self.revision is None:
            local = {"ref": self.ref, "commit": self.commit}
            for key in ("path", "sha256"):
                if getattr(self, key) is not None:
                    local[key] = getattr(self, key)
            return local
        return {"ref": self.ref, "repo_id": self.repo_id, "revision": self.revision, "commit": self.commit}

    def located(self, run_dir: Path) -> RewardPin:
        """This pin with a local reward's folder recorded relative to ``run_dir`` (a Hub pin: itself)."""
        if self.repo_id is not None or not Path(self.ref).is_dir():
            return self
        return dataclasses.replace(self, path=relative_to_run(self.ref, run_dir))

    def source(self, run_dir: Path) -> str:
        """What to load: a local reward by its folder relative to ``run_dir`` where that was
        recorded and still exists, else ``ref`` as given (a Hub id, or a path from the cwd)."""
        return found_from_run(self.path, self.ref, run_dir)


# run.json's keys in the order a run writes them; the fields of PolicyRun, each under its own name
_RUN_KEYS = ("format_version", "tool", "env_id", "reward", "h_max", "shaping", "preset", "seed", "steps",
             "eval_episodes", "eval_seed", "eval_every", "expert_return", "record_every", "buffer_size", "gamma",
             "training_reward", "device", "device_changes", "act_with", "random")
# recorded only by the runs that resolved them (older runs: None, and left out when written back)
_OMITTED_WHEN_NONE = frozenset({"eval_every", "record_every", "buffer_size", "training_reward", "device_changes"})


@dataclass(frozen=True)
class PolicyRun:
    """``run.json`` of an IL-flOw run, typed: the settings it resolved and what it measured.

    Read with :meth:`from_json` (a run written by an earlier version gets the defaults below
    for the fields it lacks; keys this version does not know are kept in ``extra`` and written
    back as they were), written with :meth:`to_json`.

    Args:
        env_id: the gymnasium env.
        reward: the pinned reward.
        shaping: the reward form with its floor and scale.
        random: the uniform-random policy's returns (``return_mean`` and the rest).
        h_max: the h-action's bound (None: the form has no h-action).
        preset: SAC preset name, or ``custom`` for a given SAC config.
        seed: run seed.
        steps: the total env steps asked for last.
        eval_episodes, eval_seed: evaluation episodes and their first reset seed.
        eval_every, record_every: the cadence the run started with (None in runs from before
            it was recorded: ``steps // 10`` and ``steps // 5`` of the session).
        expert_return: the demos' mean return (the normalization's 1), if known.
        buffer_size: replay capacity (None in runs from before it was recorded: the checkpoint's).
        gamma: discount inside the horizon (runs from before it was recorded: 1, undiscounted).
        training_reward: how the replay buffer is labelled (None: before the cap, see
            :meth:`~ilflow_hub.reward.shaping.RewardShaping.reward`).
        device: where the latest session trained (runs from before devices: the CPU).
        device_changes: each resume that moved the run (:meth:`~ilflow_hub.runlog.RunDir.record_device`).
        act_with: the actor evaluated first, saved as ``policy/`` and ``best/`` and selected by
            (``trained``, or an average: :data:`~ilflow_hub.imitation.config.ACTORS`; runs from
            before it was recorded: ``trained``).
        format_version, tool: the file's version and the release that wrote it.
    """

    env_id: str
    reward: RewardPin
    shaping: RewardShaping
    random: dict
    h_max: float | None = None
    preset: str = "cpu"
    seed: int = 0
    steps: int = 1
    eval_episodes: int = 10
    eval_seed: int = EVAL_SEED
    eval_every: int | None = None
    record_every: int | None = None
    expert_return: float | None = None
    buffer_size: int | None = None
    gamma: float = 1.0
    training_reward: dict | None = None
    device: str = "cpu"
    device_changes: tuple[dict, ...] | None = None
    act_with: str = "trained"
    format_version: int = 1
    tool: str | None = None
    extra: dict = field(default_factory=dict, compare=False)

    @property
    def random_return(self) -> float:
        return self.random["return_mean"]

    def replace(self, **changes) -> PolicyRun:
        return dataclasses.replace(self, **changes)

    def on_device(self, device: str, change: dict | None) -> PolicyRun:
        """This run as trained on ``device`` from now on; ``change``: the move to record
        (:func:`~ilflow_hub.runlog.device_session`), or None."""
        changes = self.device_changes if change is None else (*(self.device_changes or ()), change)
        return self.replace(device=device, device_changes=changes)

    def to_json(self) -> dict:
        """The JSON object ``run.json`` holds (without ``format``, which :class:`RunFiles` adds)."""
        d = {}
        for key in _RUN_KEYS:
            value = getattr(self, key)
            if value is None and key in _OMITTED_WHEN_NONE:
                continue
            if key == "reward":
                value = value.to_dict()
            elif key == "shaping":
                value = value.to_dict()
            elif key == "device_changes":
                value = [dict(c) for c in value]
            d[key] = value
        return {**d, **self.extra}

    @classmethod
    def from_json(cls, run: dict, where) -> PolicyRun:
        """The typed form of ``run`` (checked against :data:`IMITATION_RUN_SCHEMA` by the caller);
        a shaping this version cannot read is one line naming ``where``."""
        try:
            shaping = RewardShaping.from_dict(run["shaping"])
        except IlflowError as e:
            raise IlflowError(f"{where}: {e}") from e
        known = {f.name for f in dataclasses.fields(cls)} - {"extra"}
        values = {k: v for k, v in run.items() if k in known}
        values.update(reward=RewardPin.from_dict(run["reward"]), shaping=shaping)
        if values.get("device_changes") is not None:
            values["device_changes"] = tuple(dict(c) for c in values["device_changes"])
        if "random" not in values:
            raise IlflowError(f"{where}: no random-policy returns (random); not a complete IL-flOw run")
        return cls(**values, extra={k: v for k, v in run.items() if k not in known and k != "format"})


@dataclass
class RunSetup:
    """Everything rebuilt from ``run.json``: the reward, its shaping, the env factory."""

    files: RunFiles
    run: PolicyRun
    model: object

    @property
    def env_id(self) -> str:
        return self.run.env_id

    @property
    def shaping(self) -> RewardShaping:
        return self.run.shaping

    def make_env(self):
        """The run's env, for training and evaluation alike: time-to-horizon, and the h-action where the form has it."""
        from ilflow_hub.envs.imitation import make_imitation_env

        return make_imitation_env(self.env_id, h_max=self.run.h_max)

    def training_reward(self, env, device="cpu"):
        """The trainer's batched ``reward_fn(obs, action, next_obs)`` for ``env`` (built like
        :meth:`make_env`): the shaped reward of :meth:`RewardShaping.reward`, cap included,
        computed on ``device`` (where the trainer's replay buffer lives)."""
        from ilflow_hub.envs.imitation import imitation_reward_fn

        model, shaping = reward_model_on(self.model, device), self.shaping
        return imitation_reward_fn(env, lambda s, h, s_next: shaping.reward(model, s, s_next, h))

    def load_policy(self, path: Path | None = None):
        from ilflow_hub.policy import load_policy

        path = path or self.files.policy
        if not (path / "config.json").is_file():
            raise IlflowError(f"{self.files.root}: no policy yet (the run has not reached its first evaluation)")
        env = self.make_env()
        try:
            return load_policy(path, env)
        finally:
            env.close()

    def build_recording(self) -> Path:
        """Write ``rollouts.rrd`` from the snapshots (2 episodes each) and the learning curves."""
        from ilflow_hub.viz import RolloutRecorder

        snapshots = sorted(self.files.snapshots.glob("step_*")) if self.files.snapshots.is_dir() else []
        env = self.make_env()
        try:
            with RolloutRecorder(self.files.recording, self.env_id, overwrite=True) as rec:
                for snap in snapshots:
                    policy = self.load_policy(snap)
                    for k in range(RECORD_EPISODES):
                        rollout(env, lambda obs, p=policy: p.act(obs), EVAL_SEED + k, recorder=rec,
                                name=f"eval_{snap.name.removeprefix('step_')}/ep_{k}", model=self.model,
                                shaping=self.shaping)
                for m in read_metrics(self.files.metrics):
                    if m.get("kind") == "eval":
                        rec.log_learning_curve(m["step"], true_return=m["return_mean"],
                                               learned_return=m["learned_return_mean"],
                                               normalized_return=m.get("normalized_return"), mean_h=m["h_mean"])
        finally:
            env.close()
        return self.files.recording


def reward_model_on(model, device):
    """``model`` (a :class:`~ilflow_hub.reward.FlowRewardModel`) with its flows on ``device``.

    On the CPU, where rewards are loaded, the model itself; elsewhere a copy whose flows were
    moved there (the loaded model stays on the CPU for evaluation).
    """
    import copy

    import torch

    if torch.device(device).type == "cpu":
        return model
    moved = copy.copy(model)
    for name in ("flow", "contrast"):
        flow = getattr(model, name)
        setattr(moved, name, None if flow is None else copy.deepcopy(flow).to(device))
    return moved


def load_run(files: RunFiles) -> RunSetup:
    """Rebuild a run's setup from its ``run.json`` (the reward is loaded at its pinned commit)."""
    run = files.read_run()  # its shaping is checked before the reward is fetched
    where = run.reward.source(files.root)
    model, pin = load_reward(where)
    if run.reward.sha256 is not None and pin.get("sha256") != run.reward.sha256:
        raise IlflowError(f"{files.root}: the reward at {where} is not the one this run started with (its "
                          f"model.safetensors changed: sha256 {str(pin.get('sha256'))[:12]}…, the run's "
                          f"{run.reward.sha256[:12]}…); restore that reward, or start a new --out")
    return RunSetup(files, run, model)


def evaluate_run(run: str | Path, *, episodes: int = 10, record: bool = False, seed: int = EVAL_SEED,
                 policy: str | Path | None = None) -> dict:
    """Evaluate a finished (or checkpointed) run's policy (``policy``: another of its artifacts,
    e.g. ``RUN/best``); optionally (re)build its recording."""
    from ilflow_hub.checks import at_least

    at_least("--episodes", episodes)
    files = RunFiles(Path(run))
    setup = load_run(files)
    policy = setup.load_policy(None if policy is None else Path(policy))
    result = evaluate(setup.make_env, lambda obs: policy.act(obs), setup.model, setup.shaping, episodes=episodes,
                      seed=seed)
    result["normalized_return"] = normalized(result["return_mean"], setup.run.random_return, setup.run.expert_return)
    if record:
        result["recording"] = str(setup.build_recording())
    return result


def evaluate_artifact(path: str | Path, *, episodes: int = 10, seed: int = EVAL_SEED) -> dict:
    """Evaluate a policy folder on its own (pulled, or copied out of its run): deterministic
    episodes in the env its ``config.json`` records (with its wrappers), scored by the env's
    reward; normalized by the bundled expert's numbers where the env has one. A learned return
    needs the run (:func:`evaluate_run`)."""
    from ilflow_hub.checks import at_least
    from ilflow_hub.experts.bundled import manifest
    from ilflow_hub.envs.imitation import env_from_specs
    from ilflow_hub.policy import evaluate_policy, load_policy

    at_least("--episodes", episodes)
    policy = load_policy(path)
    env = env_from_specs(policy.env_id, policy.config.get("wrappers") or [])
    try:
        policy.check_env(env)
        result = evaluate_policy(policy, env, episodes=episodes, seed=seed)
    finally:
        env.close()
    expert = manifest()["experts"].get(policy.env_id) or {}
    known = expert.get("random_return_mean") is not None
    result["normalized_return"] = normalized(result["return_mean"], expert["random_return_mean"],
                                             expert["return_mean"]) if known else None
    result.update(env_id=policy.env_id, normalized_by="bundled expert" if known else None)
    return result
