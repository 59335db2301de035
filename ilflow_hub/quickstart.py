"""The whole IL-flOw chain on local defaults: demos → reward → policy (``ilflow quickstart``).

On Pendulum-v1 (swing-up: success is not mere survival, so an alive bonus cannot fake
it) with the bundled expert: collect 10 expert demos, fit the noise-conditioned flow
reward with the flows its default form ``contrast`` reads (the state density and the
density of degenerate behaviour), train finite-horizon SAC against that reward, and report
the normalized return of the true env reward. Each stage's output is kept under the
output directory and reused when the command is run again; an unfinished policy run
is resumed.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from ilflow_hub.envs.budgets import POLICY_STEPS


@dataclass(frozen=True)
class QuickstartConfig:
    """The quickstart's settings (measured in research/quickstart.md)."""

    env_id: str = "Pendulum-v1"
    demos: int = 10
    reward_epochs: int = 300
    state_flow: bool = True
    form: str = "contrast"  # the reward's default form, what a user who trains gets
    policy_steps: int = POLICY_STEPS["Pendulum-v1"]
    sac_hidden: tuple[int, ...] = (64, 64)
    seed: int = 0

    def sac_config(self):
        """The CPU preset with small networks: Pendulum needs no more, and it runs 10× faster."""
        from ilflow_hub.sac import CPU

        return CPU.replace(actor_hidden=self.sac_hidden, critic_hidden=self.sac_hidden)


def run(out: str | Path = "quickstart", config: QuickstartConfig = QuickstartConfig(),
        note: Callable[[str], None] = print, progress=None) -> dict:
    """Run (or finish) the chain under ``out``; returns the policy run's summary.

    ``progress``: where each stage's progress goes (the CLI's ``StageProgress``: ``stage(name,
    total=, unit=)`` yielding ``advance(done, **fields)``, and ``begin``/``advance``/``end`` for
    the reward fit's own stages); None shows only the ``note`` lines.
    """
    import contextlib

    def stage(name: str, total: int, unit: str):
        if progress is None:
            return contextlib.nullcontext(None)
        return progress.stage(name, total=total, unit=unit)

    from ilflow_hub.demos.collect import collect
    from ilflow_hub.demos.spec import dataset_violations
    from ilflow_hub.imitation import PolicyRunConfig, run_policy
    from ilflow_hub.reward.fit import train_reward

    out = Path(out)
    demos, reward, policy = out / "demos", out / "reward", out / "policy"
    if demos.is_dir() and not dataset_violations(demos):
        note(f"[1/3] demos: reusing {demos}")
    else:
        note(f"[1/3] demos: collecting {config.demos} episodes of {config.env_id} with the bundled expert")
        with stage("demos", config.demos, "episodes") as advance:
            collect(config.env_id, config.demos, demos, seed=config.seed,
                    progress=None if advance is None else lambda done, last: advance(done, **{"return": float(last)}))
    if (reward / "config.json").is_file():
        note(f"[2/3] reward: reusing {reward}")
    else:
        note(f"[2/3] reward: fitting the noise-conditioned flow ({config.reward_epochs} epochs)")
        train_reward(str(demos), reward, epochs=config.reward_epochs, state_flow=config.state_flow,
                     seed=config.seed, progress=progress)
    if (policy / "summary.json").is_file():
        note(f"[3/3] policy: already trained, {policy}")
        from ilflow_hub.jsonfile import read_json

        return read_json(policy / "summary.json", {"type": "object"}, nonfinite_ok=("$",))
    resume = (policy / "checkpoint").is_dir()
    note(f"[3/3] policy: {'resuming' if resume else 'training'} finite-horizon SAC for {config.policy_steps} steps "
         f"(reward form {config.form})")
    # the run keeps the reward form and SAC config it was started with
    settings = PolicyRunConfig(steps=config.policy_steps) if resume else PolicyRunConfig(
        steps=config.policy_steps, reward=str(reward), env_id=config.env_id, seed=config.seed, form=config.form,
        sac=config.sac_config())
    with stage("policy", config.policy_steps, "steps") as advance:
        last: dict = {}

        def on_event(event: dict) -> None:
            if event["kind"] == "eval":
                last.update(ret=event["return_mean"])
            advance(event["step"], **last)

        return run_policy(settings, policy, resume=resume, progress=None if advance is None else on_event)
