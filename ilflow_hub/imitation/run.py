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

from dataclasses import dataclass
from pathlib import Path

from ilflow_hub.errors import IlflowError
from ilflow_hub.imitation.evaluate import EVAL_SEED, evaluate, normalized, rollout
from ilflow_hub.reward.model import load_reward
from ilflow_hub.reward.shaping import SHAPING_SCHEMA, RewardShaping
from ilflow_hub.runlog import RUN_SCHEMA, RunDir, read_metrics

RECORD_EPISODES = 2
RUN_FORMAT = "ilflow-imitation-run"
# run.json of an IL-flOw run: every run's fields, plus the reward it was pinned to and its shaping
IMITATION_RUN_SCHEMA = {"allOf": [RUN_SCHEMA, {
    "required": ["reward", "shaping"],
    "properties": {
        "reward": {"type": "object", "required": ["ref"], "properties": {
            "ref": {"type": "string", "minLength": 1}, "repo_id": {"type": ["string", "null"]},
            "revision": {"type": ["string", "null"]}, "commit": {"type": ["string", "null"]}}},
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


@dataclass
class RunSetup:
    """Everything rebuilt from ``run.json``: the reward, its shaping, the env factory."""

    files: RunFiles
    run: dict
    model: object
    shaping: RewardShaping

    @property
    def env_id(self) -> str:
        return self.run["env_id"]

    def make_env(self):
        """The run's env, for training and evaluation alike: time-to-horizon, and the h-action where the form has it."""
        from ilflow_hub.envs.imitation import make_imitation_env

        return make_imitation_env(self.env_id, h_max=self.run["h_max"])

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


def run_shaping(files: RunFiles, run: dict) -> RewardShaping:
    """The shaping ``run.json`` records; one line naming the file where it cannot be read
    (a research form, no longer part of ilflow-hub, or a field of a newer release)."""
    try:
        return RewardShaping.from_dict(run["shaping"])
    except IlflowError as e:
        raise IlflowError(f"{files.run_json}: {e}") from e


def load_run(files: RunFiles) -> RunSetup:
    """Rebuild a run's setup from its ``run.json`` (the reward is loaded at its pinned commit)."""
    run = files.read()
    shaping = run_shaping(files, run)  # before the reward is fetched
    model, _ = load_reward(run["reward"]["ref"])
    return RunSetup(files, run, model, shaping)


def evaluate_run(run: str | Path, *, episodes: int = 10, record: bool = False, seed: int = EVAL_SEED) -> dict:
    """Evaluate a finished (or checkpointed) run's policy; optionally (re)build its recording."""
    from ilflow_hub.checks import at_least

    at_least("--episodes", episodes)
    files = RunFiles(Path(run))
    setup = load_run(files)
    policy = setup.load_policy()
    result = evaluate(setup.make_env, lambda obs: policy.act(obs), setup.model, setup.shaping, episodes=episodes,
                      seed=seed)
    result["normalized_return"] = normalized(result["return_mean"], setup.run["random"]["return_mean"],
                                             setup.run.get("expert_return"))
    if record:
        result["recording"] = str(setup.build_recording())
    return result
