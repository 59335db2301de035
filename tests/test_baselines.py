"""The baselines (GAIfO, f-IRL forward KL, BCO): they learn, resume bit for bit, and run in the bench."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from ilflow_hub.errors import IlflowError

ENV = "Pendulum-v1"


@pytest.fixture(scope="module")
def demos(tmp_path_factory) -> Path:
    from ilflow_hub.demos.collect import collect

    path = tmp_path_factory.mktemp("baselines") / "demos"
    collect(ENV, 4, path, seed=0)
    return path


def tiny_sac():
    from ilflow_hub.sac import CPU

    return CPU.replace(actor_hidden=(32, 32), critic_hidden=(32, 32), batch_size=64)


def evals(run: Path) -> list[dict]:
    return [e for e in map(json.loads, (run / "metrics.jsonl").read_text().splitlines()) if e["kind"] == "eval"]


@pytest.mark.slow
@pytest.mark.parametrize(("method", "steps", "stop"), [("gaifo", 600, 400), ("firl-fkl", 800, 600), ("bco", 600, 400)])
def test_a_resumed_run_equals_an_uninterrupted_one(demos, tmp_path, method, steps, stop):
    """The learner's weights and optimizer are in the checkpoint: resumed, a run logs and ends as one
    that never stopped (f-IRL's runs iterate every 2 horizons, at 400 and 800 steps: one iteration
    before the resume, one after; fewer discriminator steps than the authors' 1200 keep it short;
    BCO's rounds come every 100 steps, with its cloning optimizer bound to the resumed actor; the
    resume reads the config back from run.json)."""
    from ilflow_hub.baselines import train_baseline
    from ilflow_hub.baselines.bco import BCOConfig
    from ilflow_hub.baselines.firl import FIRLConfig

    learner = {"firl-fkl": FIRLConfig(iteration_episodes=2, disc_steps=50),
               "bco": BCOConfig(hidden=(32, 32), pretrain_steps=30, train_every=100, idm_steps=20, bc_steps=20),
               }.get(method)
    settings = dict(eval_every=200, eval_episodes=2, learning_starts=200, buffer_size=steps, device="cpu",
                    tensorboard=False)  # the buffer of the whole run from the start: a smaller one would forget
    whole = train_baseline(method, str(demos), ENV, steps, tmp_path / "whole", sac=tiny_sac(), learner=learner,
                           **settings)
    train_baseline(method, str(demos), ENV, stop, tmp_path / "split", sac=tiny_sac(), learner=learner, **settings)
    split = train_baseline(None, None, None, steps, tmp_path / "split", resume=True, **settings)
    keys = ("step", "returns", "step_score" if method == "bco" else "learned_returns", "best")
    assert [{k: e[k] for k in keys} for e in evals(tmp_path / "split")] == \
        [{k: e[k] for k in keys} for e in evals(tmp_path / "whole")]
    assert split["return_mean"] == whole["return_mean"] and split["best"]["step"] == whole["best"]["step"]
    a, b = (load_file(tmp_path / run / "checkpoint" / "state.safetensors") for run in ("whole", "split"))
    learner = sorted(k for k in a if k.startswith("reward_learner."))
    assert learner and sorted(a) == sorted(b)
    assert all(torch.equal(a[k], b[k]) for k in a)
    meta = json.loads((tmp_path / "whole" / "checkpoint" / "state.json").read_text())["reward_learner"]
    assert meta["method"] == method
    policy = json.loads((tmp_path / "whole" / "best" / "config.json").read_text())
    assert policy["wrappers"] == [{"name": "TimeToHorizon", "horizon": 200}]  # the view it acts in: no h-action
    assert policy["training"]["method"] == method
    if method == "firl-fkl":
        assert meta["iterations"] == 2  # the reward was updated before the resume and after it
    if method == "bco":  # pre-trained at the warm-up's end (200), then rounds at 300, ..., 600: two after the resume
        assert meta["pretrained"] and meta["rounds"] == 4 and "reward_learner.clone_opt.0.exp_avg" in a
        assert [e["best"] for e in evals(tmp_path / "whole")] == [True, True, True]  # the latest policy
        assert policy["training"]["algorithm"].startswith("baseline bco: behavioural cloning")
        assert all(e["reward_share"] == 0 for e in evals(tmp_path / "whole")), "BCO's cloning was timed as a reward"
        assert whole["time_shares"]["reward_s"] == 0 < whole["time_shares"]["update_s"]


@pytest.mark.slow
def test_gaifo_learns_pendulum_from_the_bundled_experts_demos(tmp_path):
    """GAIfO swings Pendulum up from 10 expert demos in 6k SAC steps (the quickstart's SAC).

    Measured (research/baselines.md, 10 demos, seeds 0 and 1): normalized 0.90 and 1.01 at 6k steps
    (1.02 and 1.01 at 10k); this is seed 0's run, and the threshold leaves room below its 0.90.
    """
    from ilflow_hub.baselines import train_baseline
    from ilflow_hub.demos.collect import collect
    from ilflow_hub.quickstart import QuickstartConfig

    collect(ENV, 10, tmp_path / "demos", seed=0)
    summary = train_baseline("gaifo", str(tmp_path / "demos"), ENV, 6_000, tmp_path / "run", seed=0,
                             sac=QuickstartConfig().sac_config(), eval_every=6_000, device="cpu", tensorboard=False)
    assert summary["normalized_return"] >= 0.8, summary
    assert summary["steps"] == 6_000


@pytest.mark.slow
def test_bco_learns_pendulum_from_the_bundled_experts_demos(tmp_path):
    """BCO clones the swing-up from 10 expert demos in 16k steps with the cpu preset's actor, no
    reward and no critic.

    Measured (research/baselines.md, 10 demos, 16k steps, evaluations every 2k): seed 1 reaches
    1.00 at 12k and holds it to 16k; seed 0 ends at 0.89 (0.97 at 12k), seed 2 swings between 0.55
    and 0.91 from 10k on (BCO's labels move with its model). This is seed 1's run: a broken model
    or cloning step stays below 0.5 (random is 0). The quickstart's 64² actor cannot clone the
    swing-up this precisely (0.23 at 20k).
    """
    from ilflow_hub.baselines import train_baseline
    from ilflow_hub.demos.collect import collect

    collect(ENV, 10, tmp_path / "demos", seed=0)
    summary = train_baseline("bco", str(tmp_path / "demos"), ENV, 16_000, tmp_path / "run", seed=1, preset="cpu",
                             eval_every=16_000, device="cpu", tensorboard=False)
    assert summary["normalized_return"] >= 0.8, summary
    assert summary["best"]["selected_by"] == "step_score" and summary["best"]["step"] == 16_000
    assert summary["learned_return_mean"] is None  # no reward was learned
    run = json.loads((tmp_path / "run" / "run.json").read_text())
    assert run["learner"]["bc_steps"] == 1000 and run["learner"]["train_every"] == 1000


@pytest.mark.slow
def test_firl_at_a_short_budgets_pace_learns_pendulum(tmp_path):
    """f-IRL (forward KL) swings Pendulum up in 8k steps when it iterates every horizon, with 5
    reward steps at lr 1e-3 and 200 discriminator steps (at the authors' pace, a reward step every
    5 horizons, 10k steps are 9 reward steps and it ends at −0.29).

    Measured (research/baselines.md, 10 demos, seeds 0 and 1): normalized 1.01 and 1.02 at 8k
    steps (0.98 and 0.60 at 6k; 1.02 and 1.02 at 10k); this is seed 0's run, and the threshold
    leaves room below its 1.01.
    """
    from ilflow_hub.baselines import train_baseline
    from ilflow_hub.demos.collect import collect
    from ilflow_hub.quickstart import QuickstartConfig

    collect(ENV, 10, tmp_path / "demos", seed=0)
    summary = train_baseline("firl-fkl", str(tmp_path / "demos"), ENV, 8_000, tmp_path / "run", seed=0,
                             sac=QuickstartConfig().sac_config(), pace="short", eval_every=8_000, device="cpu",
                             tensorboard=False)
    assert summary["normalized_return"] >= 0.8, summary
    run = json.loads((tmp_path / "run" / "run.json").read_text())
    assert run["pace"] == "short"
    assert run["learner"]["iteration_episodes"] == 1 and run["learner"]["reward_steps"] == 5


def test_gaifo_never_rewards_a_fall():
    """Under the termination rule every surviving step earns at least what a fall's remaining steps do (0)."""
    from ilflow_hub.baselines.demo_data import DemoTensors
    from ilflow_hub.baselines.gaifo import GAIfOReward

    g = torch.Generator().manual_seed(0)
    states = torch.randn(50, 3, generator=g)
    learner = GAIfOReward(DemoTensors(states, states + 0.1, torch.tensor([0]), torch.tensor([50])), seed=0)
    with torch.no_grad():
        learner.disc.net[-1].bias.fill_(-100.0)  # a discriminator sure that nothing is the expert's
    far = torch.cat([torch.full((4, 3), 50.0), torch.ones(4, 1)], dim=1)
    assert torch.equal(learner.rewards(far, far), torch.zeros(4))  # the floor: worth exactly a fallen step


@pytest.mark.slow
def test_a_firl_reward_step_raises_the_demo_states_reward_over_the_agents(demos):
    """The sign of f-IRL's gradient (forward KL: h_f(u) = −u): the reward rises where the expert's states are."""
    from ilflow_hub.baselines.demo_data import DemoTensors
    from ilflow_hub.baselines.firl import FIRLConfig, FIRLReward
    from ilflow_hub.demos import load_demos
    from ilflow_hub.envs.imitation import make_imitation_env
    from ilflow_hub.sac.trainer import Trainer

    data = DemoTensors.from_demos(load_demos(demos))
    config = FIRLConfig(iteration_episodes=1, agent_episodes=5, reward_steps=20, reward_lr=1e-2, disc_steps=30)
    learner = FIRLReward(data, 200, config, seed=0)
    trainer = Trainer(lambda: make_imitation_env(ENV, h_max=None),
                      tiny_sac().replace(learning_starts=10**6, buffer_size=2000))
    for _ in range(1000):  # 5 episodes of uniform-random actions
        trainer.step()
    states, episode = learner._agent_episodes(trainer)
    assert episode.unique().tolist() == [0, 1, 2, 3, 4] and len(states) == 1000

    def gap() -> float:
        with torch.no_grad():
            return float(learner.r(data.next_states).mean() - learner.r(states).mean())

    before = gap()
    learner.update(trainer)
    assert learner.iterations == 1 and gap() > before + 1.0


def test_resume_refuses_another_method_and_a_learner_mismatch(demos, tmp_path):
    from ilflow_hub.baselines import train_baseline
    from ilflow_hub.envs.imitation import make_imitation_env
    from ilflow_hub.sac.trainer import Trainer

    run = tmp_path / "run"
    train_baseline("gaifo", str(demos), ENV, 300, run, sac=tiny_sac(), eval_every=300, eval_episodes=1,
                   learning_starts=250, device="cpu", tensorboard=False)
    with pytest.raises(IlflowError, match="--method firl-fkl conflicts with the run's gaifo"):
        train_baseline("firl-fkl", None, None, 400, run, resume=True, device="cpu")
    with pytest.raises(IlflowError, match="trained with a reward learner; resume it the same way"):
        Trainer.resume(run / "checkpoint", lambda: make_imitation_env(ENV, h_max=None))


def test_new_run_errors_are_one_line_and_write_nothing(demos, tmp_path):
    from ilflow_hub.baselines import train_baseline

    with pytest.raises(IlflowError, match="--method 'gail': unknown; choose one of gaifo, firl-fkl"):
        train_baseline("gail", str(demos), ENV, 300, tmp_path / "a")
    with pytest.raises(IlflowError, match="the demos .* are of Pendulum-v1"):
        train_baseline("gaifo", str(demos), "Hopper-v5", 300, tmp_path / "b", device="cpu")
    with pytest.raises(IlflowError, match="--demo-episodes 9: the demos .* hold only 4 episodes"):
        train_baseline("gaifo", str(demos), ENV, 300, tmp_path / "c", demo_episodes=9, device="cpu")
    assert not any((tmp_path / d).exists() for d in "abc")
    for option in ("--dataset", "--demos"):  # reward train's name, and the older one
        cli = subprocess.run([sys.executable, "-m", "ilflow_hub.cli.main", "baseline", "train", "--method", "gail",
                              option, str(demos), "--steps", "300", "--out", str(tmp_path / "d")],
                             capture_output=True, text=True)
        assert cli.returncode != 0 and "Traceback" not in cli.stderr
        assert "unknown; choose one of gaifo, firl-fkl" in cli.stderr
        assert not (tmp_path / "d").exists()


@pytest.mark.slow
def test_a_bench_runs_a_baseline_trial_from_demos_alone(tmp_path):
    """A cell only baselines use collects its demos and fits no reward; the trial reports like IL-flOw's."""
    from ilflow_hub.bench import load_protocol, plan
    from ilflow_hub.bench.runner import run_cell, run_trial

    path = tmp_path / "p.toml"
    path.write_text(f'envs = "{ENV}"\nmethods = ["gaifo", "bco", "sac-env"]\ndemos = 2\nseeds = 0\nsteps = 300\n'
                    'eval_every = 150\neval_episodes = 1\n')
    protocol = load_protocol(path)
    trials = plan(protocol)
    assert [t.id for t in trials] == [f"{ENV}/gaifo/demos2/cpu-300/seed0", f"{ENV}/bco/demos2/cpu-300/seed0",
                                      f"{ENV}/sac-env/cpu-300/seed0"]
    assert trials[0].data == trials[1].data  # one cell of demos for both baselines
    out = tmp_path / "bench"
    trial = trials[0]
    cell = run_cell(trial.data, protocol.settings, out, fit_reward=False)
    assert "reward" not in cell and cell["dataset"]["episodes"] == 2
    assert not (trial.data.root(out) / "reward").exists()
    record = run_trial(trial, protocol.settings, out, cell)
    assert record["learner"]["trainer"] == "baseline train" and record["learner"]["finite_horizon"]
    assert [p["step"] for p in record["curve"]] == [150, 300]
    assert record["final"]["normalized"] is not None and record["data"]["demos_pin"]["episodes"] == 2
    bco = run_trial(trials[1], protocol.settings, out, cell)  # no reward: its best is its latest policy
    assert bco["learner"] == {"trainer": "baseline train", "reward": None, "gamma": None, "finite_horizon": True,
                              "time_feature": True, "h_action": False}
    assert bco["best"]["step"] == 300 and [p["learned"] for p in bco["curve"]] == [None, None]


def test_firls_pace_is_named_recorded_and_kept_by_a_resume(demos, tmp_path):
    from ilflow_hub.baselines import train_baseline
    from ilflow_hub.baselines.firl import PACES, FIRLConfig
    from ilflow_hub.bench import load_protocol
    from ilflow_hub.bench.config import FIRL_PACES

    assert tuple(PACES) == FIRL_PACES and PACES["authors"] == FIRLConfig()
    run = tmp_path / "run"
    kwargs = dict(eval_every=300, eval_episodes=1, device="cpu", tensorboard=False)
    train_baseline("firl-fkl", str(demos), ENV, 300, run, sac=tiny_sac(), pace="short", learning_starts=250, **kwargs)
    recorded = json.loads((run / "run.json").read_text())
    assert recorded["pace"] == "short" and recorded["learner"] == PACES["short"].to_dict()
    with pytest.raises(IlflowError, match="--pace authors conflicts with the run's short"):
        train_baseline(None, None, None, 400, run, resume=True, pace="authors", device="cpu")
    assert train_baseline(None, None, None, 400, run, resume=True, pace="short", **kwargs)["steps"] == 400
    with pytest.raises(IlflowError, match="--pace 'fast': unknown; choose one of authors, short"):
        train_baseline("firl-fkl", str(demos), ENV, 300, tmp_path / "a", pace="fast")
    with pytest.raises(IlflowError, match="only firl-fkl has a pace, not gaifo"):
        train_baseline("gaifo", str(demos), ENV, 300, tmp_path / "b", pace="short")
    with pytest.raises(IlflowError, match="a pace or a learner config, not both"):
        train_baseline("firl-fkl", str(demos), ENV, 300, tmp_path / "c", pace="short", learner=FIRLConfig())
    assert not any((tmp_path / d).exists() for d in "abc")
    # a bench protocol names the pace its firl-fkl trials train at
    path = tmp_path / "p.toml"
    path.write_text(f'envs = "{ENV}"\nmethods = ["firl-fkl"]\ndemos = 2\nseeds = 0\nsteps = 300\nfirl_pace = "short"\n')
    assert load_protocol(path).settings.firl_pace == "short"
    path.write_text(f'envs = "{ENV}"\nmethods = ["firl-fkl"]\ndemos = 2\nseeds = 0\nsteps = 300\nfirl_pace = "fast"\n')
    with pytest.raises(IlflowError, match="p.toml: firl_pace: unknown pace 'fast'; choose from authors, short"):
        load_protocol(path)


def test_a_moved_run_resumes_with_the_demos_that_moved_with_it(demos, tmp_path):
    """A baseline run records its local demos relative to itself too: moved or copied together
    (a bench directory, committed and rerun elsewhere), it resumes without being told the demos."""
    import shutil

    from ilflow_hub.baselines import train_baseline

    here = tmp_path / "here"
    shutil.copytree(demos, here / "data" / "demos")
    settings = dict(eval_every=100, eval_episodes=1, learning_starts=100, device="cpu", tensorboard=False)
    train_baseline("gaifo", str(here / "data" / "demos"), ENV, 200, here / "run", sac=tiny_sac(), **settings)
    assert json.loads((here / "run" / "run.json").read_text())["demos"]["path"] == "../data/demos"
    there = tmp_path / "there"
    here.rename(there)
    summary = train_baseline(None, None, None, 300, there / "run", resume=True, **settings)
    assert summary["steps"] == 300


def test_a_resume_refuses_demos_that_changed_and_a_run_inside_its_demos_is_refused(demos, tmp_path):
    """A local dataset was pinned by path and episode count: recollected under the same path, a
    resume trained on other demos. And a run inside its dataset went with the dataset's --overwrite."""
    import shutil

    from ilflow_hub.baselines import train_baseline
    from ilflow_hub.demos.collect import collect

    data = tmp_path / "demos"
    shutil.copytree(demos, data)
    settings = dict(eval_every=100, eval_episodes=1, learning_starts=100, device="cpu", tensorboard=False)
    with pytest.raises(IlflowError, match=r"run directory .*inside the input"):
        train_baseline("gaifo", str(data), ENV, 200, data / "run", sac=tiny_sac(), **settings)
    train_baseline("gaifo", str(data), ENV, 200, tmp_path / "run", sac=tiny_sac(), **settings)
    collect(ENV, 4, data, seed=9, overwrite=True)
    with pytest.raises(IlflowError, match=r"the demos at .* changed since the run started"):
        train_baseline(None, None, None, 300, tmp_path / "run", resume=True, **settings)
