"""Run a bench on Ray: data cells and trials as Ray tasks, resumable from their directories.

Ray core tasks, not Ray Tune: a trial's state is our run directory (``run.json``,
``checkpoint/``, the lock, ``--resume``'s rules), so what Tune adds (its own trial
directories, experiment state and ``restore``) would be a second run-directory layout
beside ours. What we need from the engine is scheduling (``num_cpus``/``num_gpus`` per
task), dependencies (a trial waits for its data cell's object ref, and a sac-env trial for
nothing) and retries (``max_retries=1`` covers a worker or node that dies,
``retry_exceptions=True`` an error raised by the trial): core tasks give all three.

A rerun of the same command finds what is done from the files (a trial is finished when its
run directory says it ran to its steps; a cell when its ``cell.json`` exists), trains only
the rest, and resumes an unfinished trial from its last checkpoint, so its numbers are those
of an uninterrupted run wherever the trainer is bit-exact across a resume.

On a cluster (``address``) every node needs ilflow-hub installed and ``out`` on storage
all nodes see under the same path (trials read their cell's reward and write their run
directory there; the driver reads them to build the report).
"""

from __future__ import annotations

import contextlib
import ipaddress
import json
import os
import socket
import time
from collections.abc import Callable, Iterator
from pathlib import Path

from ilflow_hub.atomic import atomic_write_text
from ilflow_hub.bench.config import BASELINE_METHODS, REWARD_METHODS, SAC_ENV, Protocol, Settings
from ilflow_hub.bench.planner import DataCell, Trial, inside, plan, select
from ilflow_hub.bench.report import is_finished, trial_record, write_report
from ilflow_hub.errors import IlflowError
from ilflow_hub.jsonfile import read_json

ATTEMPTS_DIR = "attempts"
# Ray would otherwise advertise, and bind its gRPC servers to, the machine's outward address:
# with this (Ray's switch for single-machine Windows/macOS installs) a local Ray takes
# 127.0.0.1 as its node address and every server it starts listens there only. Ray reads
# it once, when it is first imported.
LOCAL_ONLY_ENV = ("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
HEARTBEAT_S = 900.0  # how often a bench waiting on its trials says where they are (--progress-every)


def _attempt_log(out: Path, what: str, event: dict) -> None:
    """Append to ``out/attempts/<what>.jsonl`` (beside the run directory, never inside it)."""
    path = out / ATTEMPTS_DIR / (what.replace("/", "__") + ".jsonl")
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as f:
        f.write(json.dumps({**event, "time": time.time(), "host": socket.gethostname(), "pid": os.getpid()}) + "\n")


def attempts(out: str | Path, what: str) -> list[dict]:
    """The attempts logged for a trial or cell id (a last line cut short by a kill is dropped, as
    :func:`~ilflow_hub.runlog.read_metrics` drops one)."""
    from ilflow_hub.runlog import read_metrics

    return read_metrics(Path(out) / ATTEMPTS_DIR / (what.replace("/", "__") + ".jsonl"))


def _logged(out: Path, what: str, work: Callable[[], dict]) -> dict:
    _attempt_log(out, what, {"event": "started"})
    try:
        result = work()
    except BaseException as e:
        _attempt_log(out, what, {"event": "failed", "error": f"{type(e).__name__}: {e}"})
        raise
    _attempt_log(out, what, {"event": "finished"})
    return result


def cell_demos(cell: DataCell, out: Path) -> str:
    """Where the cell's demos are: the dataset it was given, or the ones collected into it."""
    return cell.dataset if cell.dataset is not None else str(cell.root(out) / "demos")


def run_cell(cell: DataCell, settings: Settings, out: str | Path, fit_reward: bool = True) -> dict:
    """Collect the cell's demos and, with ``fit_reward`` (an IL-flOw method uses the cell), fit its
    reward (each skipped when there); return its pins.

    A cell that only baselines use holds its demos alone; a later bench that runs an IL-flOw
    method on it fits the reward then.
    """
    out = Path(out)
    done = cell.root(out) / "cell.json"

    def made() -> dict | None:
        if done.is_file():
            info = read_json(done)
            if "reward" in info or not fit_reward:
                return info
        return None

    if (info := made()) is not None:
        return info

    def work() -> dict:
        root = cell.root(out)
        reward = cell.reward
        if reward is None and cell.dataset is None and not (root / "demos").is_dir():  # written atomically
            from ilflow_hub.demos.collect import collect

            collect(cell.env, cell.demos, root / "demos", seed=cell.seed)
        if not fit_reward:
            return _demos_only(cell, out, done)
        if reward is None:
            reward = str(root / "reward")
            if not (root / "reward").is_dir():
                from ilflow_hub.reward.fit import train_reward

                train_reward(cell_demos(cell, out), root / "reward", epochs=settings.reward_epochs,
                             episodes=cell.demos, seed=cell.seed, device="cpu", calibrate_expert="none")
        return _with_reward(cell, reward, done, out)

    with _cell_lock(cell.root(out)):  # another bench on this directory making the cell: wait, then use it
        if (info := made()) is not None:
            return info
        return _logged(out, cell.id, work)


@contextlib.contextmanager
def _cell_lock(root: Path) -> Iterator[None]:
    """Hold the cell directory ``root`` (``.lock``, flock, waiting for a holder): two benches on one
    directory (``--only`` shares) would each fit the cell's reward, the second swapping it under
    the first's trials (whose pins it would then break)."""
    import fcntl

    root.mkdir(parents=True, exist_ok=True)
    fd = os.open(root / ".lock", os.O_RDWR | os.O_CREAT, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)


def _demos_only(cell: DataCell, out: Path, done: Path) -> dict:
    """``cell.json`` of a cell whose demos are all its trials read (baselines only)."""
    from ilflow_hub.demos import load_demos

    _refuse_reward_only(cell)
    demos = load_demos(cell_demos(cell, out))
    if demos.env_id != cell.env:
        raise IlflowError(f"{cell.id}: the demos {cell_demos(cell, out)} are of {demos.env_id}, not {cell.env}")
    if len(demos.episodes) < cell.demos:
        raise IlflowError(f"{cell.id}: the demos {cell_demos(cell, out)} hold {len(demos.episodes)} episodes, "
                          f"fewer than {cell.demos}")
    info = {"env": cell.env, "demos": cell.demos, "seed": cell.seed,
            "dataset": {"source": demos.source, "repo_id": demos.source if demos.commit else None,
                        "revision": demos.revision, "commit": demos.commit, "episodes": cell.demos}}
    atomic_write_text(done, json.dumps(info, indent=2) + "\n")
    return info


def _refuse_reward_only(cell: DataCell) -> None:
    if cell.reward is not None:
        raise IlflowError(f"{cell.id}: a baseline learns from the demos, and the cell's [[data]] entry names only "
                          "a reward; name its dataset instead (the reward is then fitted here)")


def cell_reward(cell: DataCell, out: Path) -> str:
    """Where the cell's reward is: the one it was given, or the one fitted into it (found from the
    bench directory wherever it is now, so a bench directory can be moved or shared)."""
    return cell.reward if cell.reward is not None else str(cell.root(out) / "reward")


def _with_reward(cell: DataCell, reward: str, done: Path, out: Path) -> dict:
    """``cell.json`` of a cell with a fitted (or given) reward, checked to be the cell's; paths
    inside the bench directory are recorded relative to it."""
    from ilflow_hub.reward.model import load_reward

    model, pin = load_reward(reward)
    if model.config.get("env_id") != cell.env:
        raise IlflowError(f"{cell.id}: the reward {reward} is for {model.config.get('env_id')}, not {cell.env}")
    fitted_on = model.config.get("dataset", {}).get("episodes")
    if fitted_on is not None and fitted_on != cell.demos:  # its row of the table would name the wrong count
        raise IlflowError(f"{cell.id}: the reward {reward} was fitted on {fitted_on} demos, not {cell.demos}; "
                          f"name it in a [[data]] entry with demos = {fitted_on}")
    dataset = {k: model.config.get("dataset", {}).get(k) for k in ("source", "repo_id", "revision", "commit", "episodes")}
    if cell.reward is None and dataset["repo_id"] is None:  # fitted here: the reward names its demos by folder name
        dataset["source"] = cell_demos(cell, out)
    dataset["source"] = inside(dataset["source"], out)
    info = {"env": cell.env, "demos": cell.demos, "seed": cell.seed, "reward": {**pin, "ref": inside(pin["ref"], out)},
            "dataset": dataset}
    atomic_write_text(done, json.dumps(info, indent=2) + "\n")
    return info


def _pinned(pin: dict | None) -> str | None:
    """A Hub source of a cell at the commit cell.json pinned (``user/name@commit``), so every trial of
    the cell reads what it pinned even if the revision moves during the bench; a local one: None."""
    if pin and pin.get("repo_id") and pin.get("commit"):
        return f"{pin['repo_id']}@{pin['commit']}"
    return None


def run_trial(trial: Trial, settings: Settings, out: str | Path, cell: dict | None, gpus: float = 0.0) -> dict:
    """Train (or resume) the trial in its run directory to its steps; return its report record."""
    out = Path(out)
    if is_finished(trial, out):
        return trial_record(trial, out)

    def work() -> dict:
        from ilflow_hub.imitation.config import warmup_steps

        from ilflow_hub.sac.config import preset as sac_preset

        root = trial.root(out)
        root.parent.mkdir(parents=True, exist_ok=True)
        # only a checkpoint is resumed: a trial killed before its first one starts again, with the
        # protocol's config (a resume is given none: it keeps the run's, which such a trial lacks)
        resume = (root / "checkpoint").is_dir()
        overrides = dict(settings.sac)

        def custom(**fixed):
            """A new trial's preset changed by the protocol's [sac] (None: the preset itself, or a
            resume, which keeps the run's config)."""
            return sac_preset(trial.preset).replace(**{**fixed, **overrides}) if overrides and not resume else None

        common = dict(seed=trial.seed, preset=None if overrides else trial.preset, resume=resume,
                      eval_every=settings.eval_every or max(trial.steps // 10, 1), eval_episodes=settings.eval_episodes,
                      learning_starts=warmup_steps(trial.steps), tensorboard=False,
                      device="auto" if gpus else "cpu")  # no GPU unless Ray gave the task one
        if trial.method == SAC_ENV:
            from ilflow_hub.experts.train import train_expert

            train_expert(trial.env, trial.steps, root, config=custom(), **common)
        elif trial.method in BASELINE_METHODS:
            from ilflow_hub.baselines import train_baseline

            _refuse_reward_only(trial.data)
            from ilflow_hub.baselines.train import GAMMA

            # a resume keeps the run's demos (found relative to it: the bench may have moved)
            demos = None if resume else _pinned((cell or {}).get("dataset")) or cell_demos(trial.data, out)
            train_baseline(trial.method, demos, trial.env, trial.steps, root,
                           demo_episodes=trial.demos, pace=settings.firl_pace if trial.method == "firl-fkl" else None,
                           sac=custom(gamma=GAMMA), **common)
        else:
            from ilflow_hub.imitation.train import train_policy

            from ilflow_hub.imitation.config import ACTOR_EMA
            from ilflow_hub.reward.shaping import default_gamma

            sac = custom(actor_ema=ACTOR_EMA)  # a given config keeps its discount: give the form's
            # a resume keeps the run's pinned reward (found relative to it: the bench may have moved)
            reward = None if resume else _pinned((cell or {}).get("reward")) or cell_reward(trial.data, out)
            train_policy(reward, trial.env, trial.steps, root, form=trial.method,
                         record_every=settings.record_every, config=sac, act_with=None if resume else settings.act_with,
                         gamma=default_gamma(trial.method) if sac is not None else None, **common)
        return trial_record(trial, out)

    return _logged(out, trial.id, work)


def _prepare(out: Path, protocol: Protocol) -> None:
    """Make ``out`` a bench directory, or check that it is this protocol's (same settings and data)."""
    record = {"format": "ilflow-bench", "format_version": 1, "settings": protocol.settings.to_dict(),
              "data": [vars(d) for d in protocol.data]}
    marker = out / "protocol.json"
    if marker.is_file():
        old = read_json(marker)
        # a setting added since that bench ran was its default there
        old["settings"] = {**Settings().to_dict(), **old.get("settings", {})}
        for key in ("settings", "data"):
            if old.get(key) != record[key]:
                raise IlflowError(f"{out}: was run with other {key} ({old.get(key)}); a rerun keeps them: restore "
                                  f"them in {protocol.path} or choose another --out")
        _refuse_dropped_trials(out, protocol)
    elif out.exists() and any(out.iterdir()):
        raise IlflowError(f"{out}: exists and is not a bench directory (no protocol.json); choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(marker, json.dumps(record, indent=2) + "\n")
    atomic_write_text(out / "protocol.toml", protocol.path.read_text())  # `bench report` re-plans from it


def _refuse_dropped_trials(out: Path, protocol: Protocol) -> None:
    """A grid may grow between reruns (a method added), never lose a finished trial: the report is
    re-planned from ``protocol.toml``, which this run replaces, so a dropped trial would vanish from
    it (its run directory kept). A part of a protocol is run with ``--only`` instead."""
    from ilflow_hub.bench.config import load_protocol

    try:
        before = plan(load_protocol(out / "protocol.toml"))
    except IlflowError:  # a protocol this version reads otherwise: nothing to compare with
        return
    ids = {t.id for t in plan(protocol)}
    dropped = [t.id for t in before if t.id not in ids and is_finished(t, out)]
    if dropped:
        raise IlflowError(f"{out}: {protocol.path} leaves out {len(dropped)} finished trial(s) of its grid (e.g. "
                          f"{dropped[0]}), which its report would drop; run a part of it with --only, or choose "
                          "another --out")


def require_extra(*modules: str) -> None:
    """One line naming the install, before anything is written, where the bench extra is missing."""
    import importlib.util

    missing = [m for m in modules if importlib.util.find_spec(m) is None]
    if missing:
        raise IlflowError(f"`ilflow bench` needs {' and '.join(missing)}, which a plain install leaves out: "
                          "pip install 'ilflow-hub[bench]'")


def _loopback(address: str) -> bool:
    """Whether ``host:port`` names this machine's loopback interface."""
    host = address.rpartition(":")[0].strip("[]") or address
    try:
        return host == "localhost" or ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def start_ray(address: str | None, workers: int):
    """Join the cluster at ``address``, or start a local Ray of ``workers`` CPUs on 127.0.0.1:
    no dashboard, no job server, Ray's logs in its session directory (not on our stdout).

    A loopback ``address`` (``127.0.0.1:PORT``) is a Ray on this machine bound to 127.0.0.1
    (``ray start --head --node-ip-address 127.0.0.1``): the driver stays local-only too, since
    Ray would otherwise swap 127.0.0.1 for the machine's outward address and wait for a GCS
    there forever.
    """
    local = address is None or (not address.startswith("ray://") and _loopback(address))
    if local:
        os.environ[LOCAL_ONLY_ENV[0]] = LOCAL_ONLY_ENV[1]
    import ray
    from ray._private import ray_constants  # where Ray keeps the switch it read at import

    if local and ray_constants.ENABLE_RAY_CLUSTER:
        raise IlflowError("ray was imported before the bench could make it local-only; a local Ray would listen on "
                          f"every interface (set {LOCAL_ONLY_ENV[0]}={LOCAL_ONLY_ENV[1]} before importing ray)")
    if address is not None:
        ray.init(address=address, log_to_driver=False, configure_logging=False)
        return ray
    ray.init(address="local", num_cpus=workers, include_dashboard=False, log_to_driver=False,
             configure_logging=False, _node_ip_address="127.0.0.1")
    return ray


def _one_line(error: BaseException) -> str:
    cause = getattr(error, "cause", None) or error  # a RayTaskError carries the trial's own exception
    text = str(cause).strip().splitlines()
    return f"{type(cause).__name__}: {text[0] if text else ''}".strip()


def run_bench(protocol: Protocol, out: str | Path, *, workers: int | None = None, address: str | None = None,
              gpus_per_trial: float = 0.0, only: list[str] | None = None,
              on_event: Callable[[dict], None] | None = None, progress_every: float = HEARTBEAT_S) -> dict:
    """Run every unfinished trial of ``protocol`` under ``out``; write the report; return a summary.

    Args:
        protocol: from :func:`~ilflow_hub.bench.config.load_protocol`.
        out: the bench directory (new, or this protocol's from an earlier run: its finished
            trials are skipped and its unfinished ones resumed).
        workers: concurrent trials of a local Ray (default: the number of cores).
        address: an existing Ray cluster to join instead (``ray://…`` or ``host:port``).
        gpus_per_trial: GPUs Ray reserves for each trial (0: trials train on the CPU).
        only: glob patterns over trial ids (``ENV/METHOD/demosN/PRESET-STEPS/seedK``): run only the
            trials that match one (a share of the protocol, e.g. on one of several machines); the
            report still covers every finished trial of the protocol.
        on_event: told ``{"kind": "skipped"|"planned"|"ray"|"done"|"failed"|"progress", ...}`` as the
            bench goes (``planned``: how many trials are left to run; ``progress``: after
            ``progress_every`` seconds without a finished trial, each running trial's latest step).
        progress_every: seconds between ``progress`` events.
    """
    from ilflow_hub.checks import at_least

    at_least("--workers", workers)
    if not gpus_per_trial >= 0 or (gpus_per_trial > 1 and gpus_per_trial != int(gpus_per_trial)):
        raise IlflowError(f"--gpus-per-trial must be a fraction of one GPU or a whole number of GPUs, got "
                          f"{gpus_per_trial:g}")
    out = Path(out).absolute()  # the workers' working directory is not the driver's
    tell = on_event or (lambda event: None)
    trials = plan(protocol)
    chosen = select(trials, only)
    require_extra("ray", "rliable")
    _prepare(out, protocol)
    todo = []
    for trial in chosen:
        if is_finished(trial, out):
            tell({"kind": "skipped", "trial": trial.id, "label": trial.label()})
        else:
            todo.append(trial)
    failed: list[dict] = []
    tell({"kind": "planned", "total": len(todo), "skipped": len(chosen) - len(todo)})
    if todo:
        failed = _run_on_ray(todo, protocol.settings, out, workers=workers or os.cpu_count() or 1, address=address,
                             gpus=gpus_per_trial, tell=tell, heartbeat=progress_every)
    report = write_report(protocol.name, trials, out, failed, reps=protocol.bootstrap_reps)
    return {"out": str(out), "trials": len(trials), "selected": len(chosen), "ran": len(todo),
            "skipped": len(chosen) - len(todo),
            "failed": failed, "report": str(out / "bench.json"), "markdown": str(out / "bench.md"),
            "aggregates": report["aggregates"]}


def check_gpus(ray, gpus: float) -> None:
    """Refuse ``gpus`` per trial when no node of the Ray has that many: Ray would hold the trials
    as infeasible, waiting forever for a node that fits them."""
    if not gpus:
        return
    most = max((node["Resources"].get("GPU", 0) for node in ray.nodes() if node["Alive"]), default=0)
    if most < gpus:
        has = "no GPU" if most == 0 else f"at most {most:g} GPUs on one node"
        raise IlflowError(f"--gpus-per-trial {gpus:g}: this Ray has {has}, so no trial could start; give 0 to "
                          "train on the CPU, or join a cluster with GPUs (--address)")


def checkpoint_step(root: Path) -> int:
    """The env step a trial resumes from: its checkpoint's (0 without one, or one being written)."""
    try:
        step = read_json(root / "checkpoint" / "state.json").get("env_steps")
    except IlflowError:
        return 0
    return step if isinstance(step, int) else 0


def latest_step(root: Path) -> int:
    """The env step a trial's run directory has logged last (0 for none): the tail of its
    ``metrics.jsonl``, read without parsing the whole log."""
    path = root / "metrics.jsonl"
    try:
        with open(path, "rb") as f:
            f.seek(max(0, f.seek(0, os.SEEK_END) - 8192))
            tail = f.read().decode(errors="replace").splitlines()
    except OSError:
        return 0
    for line in reversed(tail[1:] if len(tail) > 1 else tail):  # the first may be cut by the seek
        try:
            step = json.loads(line).get("step")
        except (ValueError, AttributeError):
            continue
        if isinstance(step, int):
            return step
    return 0


def _run_on_ray(todo: list[Trial], settings: Settings, out: Path, *, workers: int, address: str | None,
                gpus: float, tell: Callable[[dict], None], heartbeat: float = HEARTBEAT_S) -> list[dict]:
    ray = start_ray(address, workers)
    try:
        check_gpus(ray, gpus)
        tell({"kind": "ray", "message": f"Ray: {ray.cluster_resources().get('CPU', 0):g} CPUs"
                                        + (f" at {address}" if address else " (local, 127.0.0.1 only)")})
        retry = dict(max_retries=1, retry_exceptions=True)
        cell_task = ray.remote(run_cell).options(num_cpus=1, **retry)
        trial_task = ray.remote(run_trial).options(num_cpus=1, num_gpus=gpus, **retry)
        cells = {}
        fit = {t.data.id for t in todo if t.data is not None and t.method in REWARD_METHODS}  # baselines need none

        def cell_of(trial: Trial):
            """The trial's data cell as a Ray future, started when its first trial is handed over."""
            if trial.data is None:
                return None
            if trial.data.id not in cells:
                cells[trial.data.id] = cell_task.remote(trial.data, settings, str(out), trial.data.id in fit)
            return cells[trial.data.id]

        # Trials (and the cells they need) are handed to Ray as slots free up, in the protocol's
        # order: all at once, Ray would first fit every cell's reward and start every trial that
        # needs no cell (sac-env) before any that waits for one.
        queue = list(todo)
        slots = max(1, int(ray.cluster_resources().get("CPU", workers)))
        pending: dict = {}

        first = {t.id: checkpoint_step(t.root(out)) for t in todo}  # where each resumes: 0, or its checkpoint
        trained_done = 0  # env steps the trials that ended (finished or failed) trained in this session

        def submit() -> None:
            while queue and len(pending) < slots:
                t = queue.pop(0)
                pending[trial_task.remote(t, settings, str(out), cell_of(t), gpus)] = t

        def steps_eta(elapsed: float) -> dict:
            """The running trials' steps, and an ETA from the env steps trained in this session."""
            now = {t.id: min(latest_step(t.root(out)), t.steps) for t in pending.values()}
            trained = sum(max(0, now[t.id] - first[t.id]) for t in pending.values()) + trained_done
            left = sum(t.steps - now[t.id] for t in pending.values()) + sum(t.steps - first[t.id] for t in queue)
            return {"running": [{"label": t.label(), "step": now[t.id], "steps": t.steps} for t in pending.values()],
                    "eta_s": elapsed / trained * left if trained > 0 else None}

        submit()
        started, finished, failed = time.monotonic(), 0, []
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=heartbeat)
            elapsed = time.monotonic() - started
            if not ready:  # a line now and then while trials run for hours
                tell({"kind": "progress", "done": finished, "total": len(todo), "elapsed_s": elapsed,
                      **steps_eta(elapsed)})
                continue
            trial = pending.pop(ready[0])
            finished += 1
            try:
                record, error = ray.get(ready[0]), None
                trained_done += trial.steps - first[trial.id]
            except Exception as e:  # the trial, its retry, or its data cell failed
                record, error = None, e
                trained_done += max(0, min(latest_step(trial.root(out)), trial.steps) - first[trial.id])
            submit()
            eta = steps_eta(elapsed)["eta_s"]
            progress = {"done": finished, "total": len(todo), "elapsed_s": elapsed,
                        "eta_s": eta if eta is not None else elapsed / finished * (len(todo) - finished)}
            if error is not None:
                failure = {"id": trial.id, "label": trial.label(), "error": _one_line(error),
                           "attempts": sum(a["event"] == "started" for a in attempts(out, trial.id))}
                failed.append(failure)
                tell({"kind": "failed", **failure, **progress})
                continue
            tell({"kind": "done", "trial": trial.id, "label": trial.label(), "record": record, **progress})
        return failed
    finally:
        ray.shutdown()


def rebuild_report(out: str | Path) -> dict:
    """Rebuild ``bench.json`` and ``bench.md`` from ``out``'s run directories (``ilflow bench report``).

    The trials are re-planned from ``out/protocol.toml``; an unfinished trial whose last attempt
    failed is reported with that error.
    """
    from ilflow_hub.bench.config import load_protocol

    out = Path(out)
    if not (out / "protocol.toml").is_file():
        raise IlflowError(f"{out}: not a bench directory (no protocol.toml)")
    require_extra("rliable")
    protocol = load_protocol(out / "protocol.toml")
    trials = plan(protocol)
    failed = []
    for trial in trials:
        tried = attempts(out, trial.id)
        if tried and tried[-1]["event"] == "failed" and not is_finished(trial, out):
            failed.append({"id": trial.id, "label": trial.label(), "error": tried[-1]["error"].splitlines()[0],
                           "attempts": sum(a["event"] == "started" for a in tried)})
    report = write_report(protocol.name, trials, out, failed, reps=protocol.bootstrap_reps)
    return {"out": str(out), "trials": len(trials), "finished": len(report["trials"]), "failed": failed,
            "in_progress": report["in_progress"], "report": str(out / "bench.json"),
            "markdown": str(out / "bench.md")}
