"""`ilflow bench`: protocols checked, trials on a local Ray or a Ray head joined with --address,
resumed after a kill -9, failures reported, data named by Hub id pinned, the report's statistics
and plots."""

from __future__ import annotations

import json
import os
import re
import signal
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from ilflow_hub.errors import IlflowError

REPO = Path(__file__).resolve().parents[1]
SMOKE = REPO / "benchmarks" / "protocols" / "smoke.toml"
PNG = b"\x89PNG\r\n\x1a\n"


def bench(*args: str, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ilflow_hub.cli.main", "bench", *args], capture_output=True,
                          text=True, timeout=900, **kwargs)


def _tree(root: int) -> set[int]:
    """``root`` and every process below it (from /proc)."""
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        children.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    seen, todo = set(), [root]
    while todo:
        pid = todo.pop()
        if pid not in seen:
            seen.add(pid)
            todo += children.get(pid, [])
    return seen


def _listening(pids: set[int]) -> set[str]:
    """The local addresses the processes ``pids`` listen on (TCP, IPv4 and IPv6)."""
    inodes = {}
    for name in ("tcp", "tcp6"):
        for line in Path(f"/proc/net/{name}").read_text().splitlines()[1:]:
            parts = line.split()
            if parts[3] == "0A":  # LISTEN
                inodes[parts[9]] = bytes.fromhex(parts[1].split(":")[0])
    found = set()
    for pid in pids:
        try:
            links = [os.readlink(f) for f in Path(f"/proc/{pid}/fd").iterdir()]
        except OSError:
            continue
        for link in links:
            inode = link.removeprefix("socket:[").removesuffix("]")
            if link.startswith("socket:") and inode in inodes:
                raw = inodes[inode]  # little-endian 32-bit words, as the kernel prints them
                words = b"".join(raw[i:i + 4][::-1] for i in range(0, len(raw), 4))
                found.add(".".join(str(b) for b in words) if len(words) == 4 else
                          ("::ffff:" + ".".join(str(b) for b in words[12:]) if words[:12] == b"\0" * 10 + b"\xff\xff"
                           else words.hex()))
    return found


def _local_only(address: str) -> bool:
    return address in ("127.0.0.1", "::ffff:127.0.0.1") or address == "0" * 31 + "1"  # ::1


def _names(pids: set[int]) -> set[str]:
    names = set()
    for pid in pids:
        try:
            names.add(Path(f"/proc/{pid}/comm").read_text().strip())
        except OSError:
            pass
    return names


def _run_watching(args: list[str], stop=None, timeout: float = 900,
                  names: set[str] | None = None) -> tuple[subprocess.Popen, set[str], str]:
    """Run ``ilflow bench ARGS`` in its own process group, noting what its tree listens on (and
    the names of its processes, into ``names``); ``stop()`` true kills the whole group with
    SIGKILL. Returns the process, the addresses, stderr."""
    err = Path(os.environ.get("TMPDIR", "/tmp")) / f"bench-{os.getpid()}-{time.monotonic_ns()}.err"
    with open(err, "w") as f:
        proc = subprocess.Popen([sys.executable, "-m", "ilflow_hub.cli.main", "bench", *args], stdout=subprocess.PIPE,
                                stderr=f, text=True, start_new_session=True)
    addresses: set[str] = set()
    deadline = time.monotonic() + timeout
    while proc.poll() is None and time.monotonic() < deadline:
        tree = _tree(proc.pid)
        addresses |= _listening(tree)
        if names is not None:
            names |= _names(tree)
        if stop is not None and stop():
            os.killpg(proc.pid, signal.SIGKILL)
            break
        time.sleep(0.3)
    proc.wait(timeout=60)
    for _ in range(100):  # Ray's own processes go with the group
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            break
        time.sleep(0.1)
    text = err.read_text()
    err.unlink()
    return proc, addresses, text


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    """The shipped smoke protocol, uninterrupted, on a local Ray with 2 workers."""
    out = tmp_path_factory.mktemp("bench") / "smoke"
    started = time.monotonic()
    proc, addresses, stderr = _run_watching([str(SMOKE), "--out", str(out), "--workers", "2",
                                             "--progress-every", "5"])
    return {"out": out, "rc": proc.returncode, "stdout": proc.stdout.read(), "stderr": stderr,
            "addresses": addresses, "seconds": time.monotonic() - started}


def _numbers(report: dict) -> dict:
    """What a rerun must reproduce: per trial its curve, final and best."""
    return {t["id"]: {k: t[k] for k in ("curve", "final", "best")} for t in report["trials"]}


@pytest.mark.slow
def test_smoke_protocol_runs_end_to_end_on_local_ray(smoke):
    out = smoke["out"]
    assert smoke["rc"] == 0, smoke["stderr"][-3000:]
    done = [line for line in smoke["stderr"].splitlines() if line.startswith("done ")]
    assert len(done) == 4 and all("final" in line and "best" in line and "eta" in line for line in done)
    # between them, a line now and then with the running trials' steps (of 300) and an ETA
    running = [line for line in smoke["stderr"].splitlines() if line.startswith("run    ")]
    assert running and all(re.search(r"Pendulum-v1 \S+ .*seed \d .* at \d+/300", line) and "eta" in line
                           for line in running), smoke["stderr"][-3000:]
    # only Ray's servers listened, and only on the loopback interface
    assert smoke["addresses"] and all(_local_only(a) for a in smoke["addresses"]), smoke["addresses"]
    # one data cell, made once, shared by both contrast seeds
    cells = list((out / "data").glob("*/*"))
    assert [c.name for c in cells] == ["demos3-seed0"]
    from ilflow_hub.bench.runner import attempts

    assert [a["event"] for a in attempts(out, "data/Pendulum-v1/demos3-seed0")] == ["started", "finished"]
    # trials start in the protocol's order as workers free up: both contrast seeds (which wait for
    # the data cell) before the sac-env seeds that need none
    begun = {m: [attempts(out, f"Pendulum-v1/{m}/{'' if m == 'sac-env' else 'demos3/'}cpu-300/seed{s}")[0]["time"]
                 for s in (0, 1)] for m in ("contrast", "sac-env")}
    assert max(begun["contrast"]) < min(begun["sac-env"]), begun
    refs = {json.loads((out / "trials" / f"Pendulum-v1/contrast/demos3/cpu-300/seed{s}/run.json").read_text())
            ["reward"]["ref"] for s in (0, 1)}
    assert refs == {str(cells[0] / "reward")}
    report = json.loads((out / "bench.json").read_text())
    assert {t["id"] for t in report["trials"]} == {f"Pendulum-v1/{m}/cpu-300/seed{s}" if m == "sac-env" else
                                                   f"Pendulum-v1/{m}/demos3/cpu-300/seed{s}"
                                                   for m in ("contrast", "sac-env") for s in (0, 1)}
    for t in report["trials"]:
        assert [p["step"] for p in t["curve"]] == [100, 200, 300]
        assert t["final"]["normalized"] == pytest.approx(np.mean([p["normalized"] for p in t["curve"]]))
        assert t["best"]["by"] == ("env return" if t["method"] == "sac-env" else "learned return")
    groups = report["aggregates"]["per_env"]
    assert {(g["method"], g["demos"]) for g in groups} == {("contrast", 3), ("sac-env", None),
                                                           ("contrast (ema-0.001)", 3), ("contrast (ema-0.0001)", 3)}
    for g in groups:
        lo, hi = g["final"]["iqm_ci"]
        assert g["seeds"] == [0, 1] and lo <= g["final"]["iqm"] <= hi
    # contrast's probability of improvement over sac-env, over the one env, with its CI
    [poi] = [p for p in report["aggregates"]["improvement"] if p["y"] == "sac-env"]
    assert (poi["x"], poi["x_demos"], poi["y"], poi["y_demos"], poi["envs"], poi["runs"]) == \
        ("contrast", 3, "sac-env", None, ["Pendulum-v1"], [2, 2])
    for which in ("final", "best"):
        lo, hi = poi[which]["ci"]
        assert 0.0 <= lo <= poi[which]["probability"] <= hi <= 1.0
    assert report["bootstrap"]["reps"] == 200  # smoke.toml's
    # what trained each trial, as its run recorded it; sac-env's best/ re-evaluated on held-out seeds
    for t in report["trials"]:
        learner = t["learner"]
        if t["method"] == "sac-env":
            assert (learner["trainer"], learner["gamma"], learner["finite_horizon"]) == ("expert train", 0.99, False)
            assert t["best"]["held_out"]["episodes"] >= 10 and t["best"]["held_out"]["normalized"] is not None
            # picked on the evaluation's seeds by their env return: scored on the others
            assert t["best"]["normalized"] == t["best"]["held_out"]["normalized"]
            assert t["best"]["at_selection"]["normalized"] == next(
                p["normalized"] for p in t["curve"] if p["step"] == t["best"]["step"])
        else:
            assert (learner["trainer"], learner["finite_horizon"], learner["time_feature"]) == \
                ("policy train", True, True)
            # record_every = 300: the recording holds only the first and the last evaluation's policy
            run = out / t["run"]
            assert json.loads((run / "run.json").read_text())["record_every"] == 300
            assert len(list((run / "snapshots").iterdir())) == 2
            # the averaged actors policy train evaluated beside the trained one, per rate
            assert [a["rate"] for a in t["averaged_actors"]] == [1e-3, 1e-4]
            for a in t["averaged_actors"]:
                assert [p["step"] for p in a["curve"]] == [100, 200, 300] and a["best"]["by"] == "learned return"
                assert a["final"]["normalized"] == pytest.approx(np.mean([p["normalized"] for p in a["curve"]]))
    # the plots beside the report
    assert report["plots"] == {"IQM per env and method": "iqm.png", "performance profile": "profile.png",
                               "learning curves": "curves.png"}
    for name in report["plots"].values():
        assert (out / name).read_bytes()[:8] == PNG
    md = (out / "bench.md").read_text()
    assert "| Pendulum-v1 | contrast | 3 | 300 | cpu | 2 |" in md and "final / sac-env" in md
    assert "`final`: the mean of the last 3 evaluations" in md and "`best`: the evaluation of the run's `best/`" in md
    assert "| contrast (3 demos) | sac-env | Pendulum-v1 | 300 | cpu | 2, 2 |" in md
    assert "- `sac-env`: `ilflow expert train`" in md and "γ = 0.99: discounted and infinite-horizon" in md
    assert "![learning curves](curves.png)" in md and "200 resamples" in md
    # a row per trial: final beside best, and the averaged actors' finals of the IL-flOw trials
    assert "| env | method | demos | seed | final | best (step) | final − best | EMA 0.001 final | EMA 0.0001 final |" in md
    for t in report["trials"]:
        row = next(line for line in md.splitlines() if line.startswith(f"| {t['env']} | {t['method']} | ")
                   and f"| {t['seed']} | {t['final']['normalized']:.2f} |" in line)
        assert row.count("|") == 10 and (row.endswith("| — | — |") == (t["method"] == "sac-env"))
    assert "bench.md" in smoke["stdout"]


@pytest.mark.slow
def test_a_moved_bench_directory_reports_and_runs_from_where_it_is(smoke, tmp_path):
    """cell.json records the paths inside the bench directory relative to it, and a trial finds a
    fitted reward from the directory wherever it is now: a bench can be moved, committed or shared."""
    import shutil

    from ilflow_hub.bench import load_protocol, plan
    from ilflow_hub.bench.runner import cell_reward, rebuild_report, run_cell

    moved = tmp_path / "moved"
    shutil.copytree(smoke["out"], moved)
    shutil.rmtree(smoke["out"] / "data")  # nothing may still read the old place
    try:
        cell_json = json.loads(next((moved / "data").glob("*/*/cell.json")).read_text())
        assert cell_json["reward"]["ref"] == "data/Pendulum-v1/demos3-seed0/reward"
        assert cell_json["dataset"]["source"] == "data/Pendulum-v1/demos3-seed0/demos"
        before = _numbers(json.loads((moved / "bench.json").read_text()))
        rebuild_report(moved)
        assert _numbers(json.loads((moved / "bench.json").read_text())) == before
        # the report names paths inside the bench directory relative to it, none of the machine it ran on
        for text in ((moved / "bench.json").read_text(), (moved / "bench.md").read_text()):
            assert str(smoke["out"]) not in text and str(moved) not in text
        protocol = load_protocol(moved / "protocol.toml")
        trial = next(t for t in plan(protocol) if t.data is not None)
        assert run_cell(trial.data, protocol.settings, moved)["reward"]["ref"] == cell_json["reward"]["ref"]
        assert cell_reward(trial.data, moved) == str(moved / "data/Pendulum-v1/demos3-seed0/reward")
        assert Path(cell_reward(trial.data, moved), "model.safetensors").is_file()
    finally:
        shutil.copytree(moved / "data", smoke["out"] / "data")


@pytest.mark.slow
def test_only_runs_the_matching_trials_and_the_report_still_covers_all(smoke):
    """--only picks trials by glob over their ids; the report is the whole protocol's."""
    assert smoke["rc"] == 0
    proc = bench(str(SMOKE), "--out", str(smoke["out"]), "--only", "*/sac-env/*/seed1", "--json")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert (summary["trials"], summary["selected"], summary["ran"], summary["skipped"]) == (4, 1, 0, 1)
    assert "skip   Pendulum-v1 sac-env seed 1" in proc.stderr and "contrast" not in proc.stderr
    assert len(json.loads((smoke["out"] / "bench.json").read_text())["trials"]) == 4


def test_only_matching_no_trial_is_one_line_and_writes_nothing(tmp_path):
    proc = bench(str(SMOKE), "--out", str(tmp_path / "out"), "--only", "*/seed0", "--only", "*/gaifo/*")
    assert proc.returncode == 1 and len(proc.stderr.strip().splitlines()) == 1
    assert proc.stderr.startswith("error: --only '*/gaifo/*' matches none of the protocol's 4 trials")
    assert "Pendulum-v1/contrast/demos3/cpu-300/seed0" in proc.stderr and not (tmp_path / "out").exists()


@pytest.mark.slow
def test_report_rebuilds_the_same_files_from_the_run_directories(smoke):
    from ilflow_hub.bench import rebuild_report

    assert smoke["rc"] == 0
    files = ("bench.json", "bench.md", "iqm.png", "profile.png", "curves.png")
    written = {name: (smoke["out"] / name).read_bytes() for name in files}
    rebuild_report(smoke["out"])
    assert {name: (smoke["out"] / name).read_bytes() for name in files} == written


@pytest.mark.slow
def test_killed_bench_resumes_to_the_numbers_of_an_uninterrupted_run(smoke, tmp_path):
    out = tmp_path / "smoke"
    trials = out / "trials" / "Pendulum-v1"

    def mid_trial() -> bool:  # a contrast trial has checkpointed, and not finished
        return any((run / "checkpoint").is_dir() and not (run / "summary.json").is_file()
                   for run in trials.glob("contrast/demos3/cpu-300/seed*"))

    proc, _, stderr = _run_watching([str(SMOKE), "--out", str(out), "--workers", "2"], stop=mid_trial)
    assert proc.returncode == -signal.SIGKILL, stderr[-3000:]
    from ilflow_hub.bench import load_protocol, plan
    from ilflow_hub.bench.report import is_finished

    every = plan(load_protocol(SMOKE))
    finished = [t for t in every if is_finished(t, out)]
    assert len(finished) < len(every)
    stamps = {t.id: [p.stat().st_mtime_ns for p in sorted(t.root(out).rglob("*")) if p.is_file()] for t in finished}
    # the report names the trials the rerun will resume, and one whose replay buffer is gone
    from ilflow_hub.bench.runner import rebuild_report

    killed = next(t for t in every if not is_finished(t, out) and (t.root(out) / "checkpoint").is_dir())
    buffer = killed.root(out) / "checkpoint" / "state.safetensors"
    step = json.loads((killed.root(out) / "checkpoint" / "state.json").read_text())["env_steps"]
    assert rebuild_report(out)["in_progress"][killed.id] == {"step": step, "resumable": True}
    assert f"- `{killed.id}`: checkpoint at step {step}\n" in (out / "bench.md").read_text()
    buffer.rename(buffer.with_suffix(".aside"))
    assert rebuild_report(out)["in_progress"][killed.id] == {"step": step, "resumable": False}
    assert f"lacks its replay buffer (state.safetensors): it cannot resume; remove `trials/{killed.id}`" in \
        (out / "bench.md").read_text()
    buffer.with_suffix(".aside").rename(buffer)

    again = bench(str(SMOKE), "--out", str(out), "--workers", "2")
    assert again.returncode == 0, again.stderr[-3000:]
    skipped = [line for line in again.stderr.splitlines() if line.startswith("skip ")]
    assert len(skipped) == len(finished)
    for t in finished:  # not retrained: no file of theirs was touched
        assert [p.stat().st_mtime_ns for p in sorted(t.root(out).rglob("*")) if p.is_file()] == stamps[t.id]
    # the trial that was killed mid-run went on from its checkpoint, not from scratch
    assert any('"resuming on' in (t.root(out) / "metrics.jsonl").read_text() for t in every if t not in finished)
    resumed = json.loads((out / "bench.json").read_text())
    reference = json.loads((smoke["out"] / "bench.json").read_text())
    assert _numbers(resumed) == _numbers(reference)


def _stop_group(proc: subprocess.Popen) -> None:
    """SIGKILL the process group that ``proc`` (started here, in a session of its own) leads,
    and wait until every process of it is gone."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        return
    proc.wait(timeout=60)  # the leader reaped; its children go to init, which reaps them
    for _ in range(200):
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.1)
    pytest.fail(f"processes of group {proc.pid} outlived SIGKILL: {sorted(_names(_tree(proc.pid)))}")


@pytest.fixture(scope="module")
def ray_head():
    """A Ray head on 127.0.0.1 (2 CPUs, no GPU), started as a user would for --address, killed after."""
    from ilflow_hub.bench.runner import LOCAL_ONLY_ENV

    temp = Path(tempfile.mkdtemp(prefix="rayh", dir="/tmp"))  # short: Ray's socket paths must fit in 107 bytes
    log = temp.with_suffix(".log")
    with open(log, "w") as f:
        proc = subprocess.Popen([str(Path(sys.executable).parent / "ray"), "start", "--head", "--block",
                                 "--node-ip-address", "127.0.0.1", "--port", "0", "--include-dashboard=false",
                                 "--num-cpus", "2", "--num-gpus", "0", "--temp-dir", str(temp),
                                 "--disable-usage-stats"], stdout=f, stderr=subprocess.STDOUT, start_new_session=True,
                                env={**os.environ, LOCAL_ONLY_ENV[0]: LOCAL_ONLY_ENV[1]})
    try:
        deadline = time.monotonic() + 180
        while "block forever" not in log.read_text():
            assert proc.poll() is None and time.monotonic() < deadline, log.read_text()[-3000:]
            time.sleep(0.5)
        yield {"address": (temp / "ray_current_cluster").read_text().strip(), "pid": proc.pid}
    finally:
        _stop_group(proc)
        shutil.rmtree(temp, ignore_errors=True)
        log.unlink(missing_ok=True)


@pytest.fixture(scope="module")
def joined(ray_head, tmp_path_factory):
    """A bench joined to ``ray_head`` with --address: one sac-env trial that runs, one that cannot."""
    work = tmp_path_factory.mktemp("joined")
    protocol = work / "bad-cell.toml"
    protocol.write_text('envs = ["Pendulum-v1", "NoSuchEnv-v0"]\nmethods = ["sac-env"]\ndemos = [3]\nseeds = [0]\n'
                        'steps = 300\neval_every = 100\neval_episodes = 1\nbootstrap_reps = 100\n')
    names: set[str] = set()
    proc, addresses, stderr = _run_watching([str(protocol), "--out", str(work / "out"), "--address",
                                             ray_head["address"]], names=names)
    return {"out": work / "out", "rc": proc.returncode, "stderr": stderr, "addresses": addresses, "names": names,
            "head_addresses": _listening(_tree(ray_head["pid"]))}


@pytest.mark.slow
def test_address_joins_a_running_ray_and_nothing_listens_beyond_loopback(joined, ray_head):
    assert f"Ray: 2 CPUs at {ray_head['address']}" in joined["stderr"], joined["stderr"][-3000:]
    # the bench started no Ray of its own: the trials ran on the head's workers
    assert not joined["names"] & {"raylet", "gcs_server"}, joined["names"]
    assert joined["head_addresses"] and all(_local_only(a) for a in joined["head_addresses"]), joined["head_addresses"]
    assert all(_local_only(a) for a in joined["addresses"]), joined["addresses"]


@pytest.mark.slow
def test_a_failing_trial_is_retried_once_then_reported_and_the_others_finish(joined):
    out = joined["out"]
    assert joined["rc"] == 1
    last = joined["stderr"].strip().splitlines()[-1]
    assert last.startswith("error: 1 trial(s) failed: NoSuchEnv-v0/sac-env/cpu-300/seed0") and "NoSuchEnv" in last
    assert "FAILED NoSuchEnv-v0 sac-env seed 0 (cpu, 300 steps) after 2 attempt(s)" in joined["stderr"]
    from ilflow_hub.bench.runner import attempts

    assert [a["event"] for a in attempts(out, "NoSuchEnv-v0/sac-env/cpu-300/seed0")] == ["started", "failed"] * 2
    report = json.loads((out / "bench.json").read_text())
    assert [t["id"] for t in report["trials"]] == ["Pendulum-v1/sac-env/cpu-300/seed0"]
    assert [f["id"] for f in report["failed"]] == ["NoSuchEnv-v0/sac-env/cpu-300/seed0"]
    assert "NoSuchEnv" in report["failed"][0]["error"] and report["failed"][0]["attempts"] == 2
    assert "## Failed trials" in (out / "bench.md").read_text()


@pytest.mark.slow
def test_more_gpus_per_trial_than_the_ray_has_is_one_line_not_a_hang(ray_head, tmp_path):
    protocol = tmp_path / "p.toml"
    protocol.write_text('envs = ["Pendulum-v1"]\nmethods = ["sac-env"]\ndemos = [3]\nseeds = [0]\nsteps = 300\n')
    started = time.monotonic()
    proc = bench(str(protocol), "--out", str(tmp_path / "out"), "--address", ray_head["address"],
                 "--gpus-per-trial", "1")
    assert proc.returncode == 1 and time.monotonic() - started < 300
    assert proc.stderr.strip().splitlines() == ["error: --gpus-per-trial 1: this Ray has no GPU, so no trial could "
                                                "start; give 0 to train on the CPU, or join a cluster with GPUs "
                                                "(--address)"], proc.stderr
    assert not (tmp_path / "out" / "attempts").exists()  # no trial was started


@pytest.mark.parametrize("gpus", [1.5, -1.0, float("nan")])
def test_gpus_per_trial_is_a_fraction_or_whole_gpus(tmp_path, gpus):
    from ilflow_hub.bench import load_protocol, run_bench

    path = tmp_path / "p.toml"
    path.write_text(GOOD)
    with pytest.raises(IlflowError, match="--gpus-per-trial must be a fraction of one GPU or a whole number"):
        run_bench(load_protocol(path), tmp_path / "out", gpus_per_trial=gpus)
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_data_named_by_hub_id_is_pinned_in_the_report_and_used_by_its_trials(smoke, hub_server, hub_env, tmp_path):
    """The smoke bench's demos and reward pushed to the local Hub, then named in [[data]]."""
    cell = smoke["out"] / "data" / "Pendulum-v1" / "demos3-seed0"

    def cli(*args):
        return subprocess.run([sys.executable, "-m", "ilflow_hub.cli.main", *args], capture_output=True, text=True,
                              env=hub_env, cwd=tmp_path, timeout=900)

    pushed = {}
    for kind, folder, repo in (("demos", "demos", "alice/bench-demos"), ("reward", "reward", "alice/bench-flow")):
        proc = cli(kind, "push", str(cell / folder), repo, "--json")
        assert proc.returncode == 0, proc.stderr
        pushed[kind] = json.loads(proc.stdout)["commit"]
    protocol = tmp_path / "hub.toml"
    protocol.write_text('envs = ["Pendulum-v1"]\nmethods = ["contrast"]\ndemos = [2, 3]\nseeds = [0]\nsteps = 300\n'
                        'eval_every = 300\neval_episodes = 1\nreward_epochs = 2\nbootstrap_reps = 100\n'
                        '[[data]]\nenv = "Pendulum-v1"\ndemos = 2\ndataset = "alice/bench-demos"\n'
                        '[[data]]\nenv = "Pendulum-v1"\ndemos = 3\nreward = "alice/bench-flow"\n')
    proc = cli("bench", str(protocol), "--out", "out", "--workers", "2")
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = tmp_path / "out"
    report = {t["demos"]: t for t in json.loads((out / "bench.json").read_text())["trials"]}
    # demos named by Hub id: the reward fitted here on its first 2 episodes, at the pushed commit
    dataset = report[2]["data"]["dataset"]
    assert (dataset["repo_id"], dataset["commit"], dataset["episodes"]) == ("alice/bench-demos", pushed["demos"], 2)
    assert report[2]["data"]["reward"]["ref"] == "data/Pendulum-v1/demos2-seed0/reward"  # inside the bench dir
    # a reward named by Hub id: pinned at the pushed commit, and the trial trained on that pin
    pin = report[3]["data"]["reward"]
    assert (pin["repo_id"], pin["commit"]) == ("alice/bench-flow", pushed["reward"])
    assert report[3]["data"]["reward_pin"]["commit"] == pushed["reward"]
    run = json.loads((out / report[3]["run"] / "run.json").read_text())
    assert run["reward"]["ref"] == f"alice/bench-flow@{pushed['reward']}"
    assert not (out / "data" / "Pendulum-v1" / "demos3-seed0" / "reward").exists()  # nothing fitted for it


GOOD = 'envs = ["Pendulum-v1"]\nmethods = ["contrast"]\ndemos = [3]\nseeds = [0, 1]\nsteps = 300\n'


@pytest.mark.parametrize("text, message", [
    (GOOD + "epochs = 2\n", "unknown key 'epochs'"),
    (GOOD + "[[grid]]\nenvs = ['Hopper-v5']\nseed = [0]\n", "unknown key grid[1].'seed'"),
    (GOOD.replace("seeds = [0, 1]", "seeds = ['zero']"), "seeds: must be an integer >= 0, got 'zero'"),
    (GOOD.replace("steps = 300", "steps = 0"), "steps: must be an integer >= 1, got 0"),
    (GOOD + "eval_episodes = 1.5\n", "eval_episodes: must be an integer >= 1, got 1.5"),
    (GOOD.replace('"contrast"', '"gail"'), "methods: unknown method 'gail'; choose from"),
    (GOOD + 'preset = "gpu"\n', "preset: unknown SAC preset 'gpu'"),
    (GOOD.replace("demos = [3]\n", ""), "demos: is required"),
    (GOOD + "[[data]]\nenv = 'Pendulum-v1'\ndemos = 3\n", "data[1].dataset: give a dataset or a reward"),
    ("envs = [", "not a valid TOML file"),
    (GOOD.replace('"contrast"', '"state"'),
     "methods: unknown method 'state'; choose from contrast, paper, gaifo, firl-fkl, bco, sac-env"),
    (GOOD + "record_every = 0\n", "record_every: must be an integer >= 1, got 0"),
    (GOOD + "bootstrap_reps = 10\n", "bootstrap_reps: must be an integer >= 100, got 10"),
    (GOOD + 'act_with = "ema-0.5"\n', "act_with: unknown actor 'ema-0.5'; choose from trained, ema-0.001, ema-0.0001"),
    # every trial's last evaluation is at its last step: `final` ends there, and sac-env logs no other
    (GOOD + "eval_every = 200\n", "steps: 300: eval_every = 200 does not divide it"),
    (GOOD.replace("steps = 300", "steps = 305"), "steps: 305: the default cadence, steps // 10, does not divide it"),
    # a [[data]] entry is read when the protocol is, not hours into a bench
    (GOOD + "[[data]]\nenv = 'Hopper-v5'\ndemos = 3\ndataset = 'user/d'\n",
     "data[1].env: no trial of the grid reads Hopper-v5 with 3 demos"),
    (GOOD.replace('"contrast"', '"contrast", "gaifo"') + "[[data]]\nenv = 'Pendulum-v1'\ndemos = 3\nreward = 'user/r'\n",
     "data[1].reward: gaifo learn from the demos, and this entry names only a reward"),
])
def test_a_bad_protocol_is_one_line_naming_the_file_and_the_key(tmp_path, text, message):
    from ilflow_hub.bench import load_protocol

    path = tmp_path / "p.toml"
    path.write_text(text)
    with pytest.raises(IlflowError) as e:
        load_protocol(path)
    assert str(e.value).startswith(f"{path}: ") and message in str(e.value) and "\n" not in str(e.value)


def test_a_bad_protocol_exits_non_zero_and_writes_nothing(tmp_path):
    path = tmp_path / "p.toml"
    path.write_text(GOOD.replace('"contrast"', '"gail"'))
    for protocol, message in ((path, "methods: unknown method 'gail'"), (tmp_path / "missing.toml",
                                                                           "no such protocol file")):
        proc = bench(str(protocol), "--out", str(tmp_path / "out"))
        assert proc.returncode == 1 and proc.stderr.startswith(f"error: {protocol}: ") and message in proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1 and not (tmp_path / "out").exists()


def test_a_missing_bench_extra_is_one_line_naming_the_install_and_writes_nothing(tmp_path, monkeypatch):
    import importlib.util

    from inprocess import run_ilflow

    find_spec = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "ray" else find_spec(name, *a))
    path = tmp_path / "p.toml"
    path.write_text(GOOD)
    proc = run_ilflow(["bench", path, "--out", tmp_path / "out"])
    assert proc.returncode == 1 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert "needs ray" in proc.stderr and "pip install 'ilflow-hub[bench]'" in proc.stderr
    assert not (tmp_path / "out").exists()


def test_latest_step_reads_the_logs_tail_and_skips_a_torn_line(tmp_path):
    from ilflow_hub.bench.runner import latest_step

    assert latest_step(tmp_path) == 0  # no log yet
    log = tmp_path / "metrics.jsonl"
    lines = [json.dumps({"kind": "episode", "step": s, "return": 1.0, "pad": "x" * 200}) for s in range(0, 9000, 100)]
    log.write_text("\n".join(lines) + "\n" + '{"kind": "train", "st')  # longer than the tail read, cut at the end
    assert latest_step(tmp_path) == 8900
    log.write_text(json.dumps({"kind": "device", "step": 0}) + "\n" + json.dumps({"kind": "eval", "step": 300}) + "\n")
    assert latest_step(tmp_path) == 300


def test_a_rerun_with_other_settings_is_refused(tmp_path):
    from ilflow_hub.bench import load_protocol
    from ilflow_hub.bench.runner import _prepare

    path = tmp_path / "p.toml"
    path.write_text(GOOD)
    _prepare(tmp_path / "out", load_protocol(path))
    path.write_text(GOOD + "eval_episodes = 3\n")
    with pytest.raises(IlflowError, match="was run with other settings"):
        _prepare(tmp_path / "out", load_protocol(path))
    # a bench written before a setting existed ran with its default: a rerun that keeps it is accepted
    marker = tmp_path / "out" / "protocol.json"
    old = json.loads(marker.read_text())
    del old["settings"]["record_every"]
    del old["settings"]["act_with"]  # before policy train's default became the slow average: the trained actor
    marker.write_text(json.dumps(old))
    path.write_text(GOOD)
    _prepare(tmp_path / "out", load_protocol(path))
    assert load_protocol(path).settings.act_with == "trained"
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    with pytest.raises(IlflowError, match="not a bench directory"):
        _prepare(tmp_path / "other", load_protocol(path))


def test_a_rerun_may_grow_the_grid_but_not_drop_a_finished_trial(tmp_path):
    """The report is re-planned from the rerun's protocol: a finished trial it left out would vanish."""
    from ilflow_hub.bench import load_protocol, plan
    from ilflow_hub.bench.runner import _prepare

    path, out = tmp_path / "p.toml", tmp_path / "out"
    path.write_text(GOOD)
    _prepare(out, load_protocol(path))
    seed1 = next(t for t in plan(load_protocol(path)) if t.seed == 1)
    seed1.root(out).mkdir(parents=True)
    (seed1.root(out) / "summary.json").write_text(json.dumps({"steps": 300}))  # as a finished run leaves it
    path.write_text(GOOD.replace('"contrast"', '"contrast", "paper"'))  # grown: accepted
    _prepare(out, load_protocol(path))
    path.write_text(GOOD.replace("seeds = [0, 1]", "seeds = [0]"))
    with pytest.raises(IlflowError, match=r"leaves out 1 finished trial\(s\) .*seed1.*--only"):
        _prepare(out, load_protocol(path))
    assert "seeds = [0, 1]" in (out / "protocol.toml").read_text()  # the grown grid is kept


def test_trials_share_one_data_cell_and_sac_env_needs_none(tmp_path):
    from ilflow_hub.bench import load_protocol, plan

    path = tmp_path / "p.toml"
    path.write_text('envs = ["Hopper-v5"]\nmethods = ["contrast", "paper", "sac-env"]\ndemos = [10, 20]\n'
                    'seeds = [0, 1, 2]\nsteps = 1000\n')
    trials = plan(load_protocol(path))
    assert len(trials) == 2 * 2 * 3 + 3  # sac-env does not depend on the demo count
    assert {t.data.id for t in trials if t.data} == {"data/Hopper-v5/demos10-seed0", "data/Hopper-v5/demos20-seed0"}
    assert all(t.data is None and t.demos is None for t in trials if t.method == "sac-env")


def test_iqm_and_stratified_bootstrap_intervals_match_hand_computed_values():
    from ilflow_hub.bench.stats import interval_estimates

    # 8 runs: the IQM drops the 2 lowest and 2 highest, the mean of 2, 3, 4, 5
    scores = np.array([[7.0], [0.0], [5.0], [1.0], [6.0], [2.0], [4.0], [3.0]])
    est = interval_estimates(scores, reps=200)
    assert est["iqm"] == pytest.approx(3.5) and est["mean"] == pytest.approx(3.5)
    assert est["iqm_ci"][0] < 3.5 < est["iqm_ci"][1] and 0.0 <= est["mean_ci"][0] < est["mean_ci"][1] <= 7.0
    assert interval_estimates(scores, reps=200) == est  # the resamples are seeded: a rebuilt report is the same
    # every run alike: no spread to resample
    flat = interval_estimates(np.full((3, 2), 0.25), reps=200)
    assert flat["iqm_ci"] == pytest.approx([0.25, 0.25]) and flat["mean_ci"] == pytest.approx([0.25, 0.25])
    # two tasks are resampled each within itself (stratified): the mean's CI stays between
    # the tasks' own means' extremes, here [0, 1] for a task at 0 and one at 1
    two = interval_estimates(np.array([[0.0, 1.0], [0.0, 1.0], [0.0, 1.0]]), reps=200)
    assert two["mean"] == pytest.approx(0.5) and two["mean_ci"] == pytest.approx([0.5, 0.5])


def test_probability_of_improvement_matches_hand_counted_pairs():
    from ilflow_hub.bench.stats import probability_of_improvement

    # task 1: of the 9 pairs, X's run wins 6 (each of 1, 2, 3 beats both 0s, loses to 4): 2/3;
    # task 2: equal runs, 1/2; averaged over the tasks: 7/12
    x = np.array([[1.0, 5.0], [2.0, 5.0], [3.0, 5.0]])
    y = np.array([[0.0, 5.0], [0.0, 5.0], [4.0, 5.0]])
    est = probability_of_improvement(x, y, reps=200)
    assert est["probability"] == pytest.approx(7 / 12)
    assert 0.0 <= est["ci"][0] <= 7 / 12 <= est["ci"][1] <= 1.0
    assert probability_of_improvement(x, y, reps=200) == est  # seeded resamples
    assert probability_of_improvement(y, x, reps=200)["probability"] == pytest.approx(5 / 12)


def _record(env: str, method: str, seed: int, level: float) -> dict:
    """A finished trial as bench.json holds it, with a curve rising to ``level``."""
    curve = [{"step": step, "return": 0.0, "normalized": level * step / 300 + 0.01 * seed, "learned": 0.0}
             for step in (100, 200, 300)]
    return {"id": f"{env}/{method}/seed{seed}", "env": env, "method": method, "seed": seed, "steps": 300,
            "preset": "cpu", "demos": None if method == "sac-env" else 10,
            "learner": {"gamma": 0.99, "h_action": method == "paper"}, "curve": curve,
            "final": {"normalized": float(np.mean([p["normalized"] for p in curve]))}, "best": dict(curve[-1])}


@pytest.mark.slow
def test_report_compares_contrast_with_every_other_method_and_draws_the_plots(tmp_path):
    from ilflow_hub.bench.plots import write_plots
    from ilflow_hub.bench.report import aggregate, markdown
    from ilflow_hub.bench.stats import group_runs

    records = [_record(env, method, seed, level) for env in ("Hopper-v5", "Walker2d-v5")
               for method, level in (("contrast", 0.7), ("sac-env", 0.9)) for seed in range(3)]
    records += [_record("Hopper-v5", "paper", seed, 0.4) for seed in range(3)]
    agg = aggregate(records, reps=100)
    pairs = {(p["y"], p["y_demos"]): p for p in agg["improvement"]}
    assert set(pairs) == {("paper", 10), ("sac-env", None)}  # contrast against each; never paper against sac-env
    assert pairs["paper", 10]["envs"] == ["Hopper-v5"] and pairs["paper", 10]["final"]["probability"] == 1.0
    assert pairs["sac-env", None]["envs"] == ["Hopper-v5", "Walker2d-v5"]
    assert pairs["sac-env", None]["final"]["probability"] == 0.0
    report = {"aggregates": agg, "bootstrap": {"reps": 100}, "trials": records, "failed": [], "unfinished": []}
    report["plots"] = write_plots(agg, group_runs(records), tmp_path, reps=100)
    for name in report["plots"].values():
        assert (tmp_path / name).read_bytes()[:8] == PNG
    md = markdown("synthetic", report)
    assert "| contrast (10 demos) | paper (10 demos) | Hopper-v5 | 300 | cpu | 3, 3 | 1.00 [1.00, 1.00] |" in md
    assert "| all (Hopper-v5, Walker2d-v5) | contrast | 10 |" in md
    assert "- `paper`: `ilflow policy train --form paper`" in md and "picks the noise level h" in md
    # final: the curve's mean, 2/3 of its level, + 0.01 per seed: 0.4767 for contrast over 0.61 for sac-env
    assert "| Hopper-v5 | contrast | 10 | 300 | cpu | 3 | 0.48 [0.47, 0.49] | 0.71 [0.70, 0.72] | 0.78 |" in md
    # beside the paper's Table 1 row of the same method and demo count (its return over its expert's)
    assert "| Hopper-v5 | 10 | contrast | 300 | 3 | 0.48 [0.47, 0.49] | IL-flOw | 1000000 | 0.97 (3307 of 3420) |" in md
    assert "| Walker2d-v5 | 10 | contrast | 300 | 3 |" in md and "| 0.93 (4066 of 4370) |" in md
    assert "| Hopper-v5 | 10 | paper | 300 | 3 |" in md and "Table 1: 1M steps, 3 seeds" in md
    assert "| Hopper-v5 | — | sac-env |" not in md  # no paper row for the ceiling
    # a ceiling no better than random gives no ratio
    below = [_record("Hopper-v5", "contrast", 0, 0.5), _record("Hopper-v5", "sac-env", 0, -0.3)]
    below_md = markdown("below", {**report, "aggregates": aggregate(below, reps=100), "trials": below, "plots": {}})
    [row] = [line for line in below_md.splitlines() if line.startswith("| Hopper-v5 | contrast | 10 | 300 |")]
    assert row.endswith("| — |")
    # a trial that cannot be normalized (no expert return for its env) is named, not silently left out
    raw = _record("Ant-v5", "sac-env", 0, 0.5)
    raw["final"]["normalized"] = None
    raw["curve"] = [{**p, "normalized": None} for p in raw["curve"]]
    raw["best"]["normalized"] = None
    raw_md = markdown("raw", {**report, "aggregates": aggregate(below + [raw], reps=100), "trials": below + [raw],
                              "plots": {}})
    assert "Finished but not normalized, so in no aggregate" in raw_md and "`Ant-v5/sac-env/seed0`" in raw_md
    # one seed on an env: no CI, no aggregate over envs that cuts the other env's seeds to one, and no
    # probability of improvement from one run a side
    uneven = [r for r in records if not (r["env"] == "Hopper-v5" and r["method"] == "contrast" and r["seed"] > 0)]
    uneven_agg = aggregate(uneven, reps=100)
    assert [g["method"] for g in uneven_agg["over_envs"]] == ["sac-env"]
    assert uneven_agg["over_envs_pending"] == [{"method": "contrast", "demos": 10, "steps": 300, "preset": "cpu",
                                                "envs": ["Hopper-v5", "Walker2d-v5"],
                                                "runs": {"Hopper-v5": 1, "Walker2d-v5": 3}}]
    assert uneven_agg["improvement"] == [] and len(uneven_agg["improvement_pending"]) == 2
    uneven_md = markdown("uneven", {**report, "aggregates": uneven_agg, "trials": uneven, "plots": {}})
    assert "| Hopper-v5 | contrast | 10 | 300 | cpu | 1 | 0.47 (1 seed) | 0.70 (1 seed) |" in uneven_md
    assert ("| all (Hopper-v5, Walker2d-v5) | contrast | 10 | 300 | cpu | Hopper-v5 1, Walker2d-v5 3 | waits for "
            "as many seeds on every env (≥ 2) |") in uneven_md
    assert "contrast against sac-env (Hopper-v5 1, Walker2d-v5 3 against Hopper-v5 3, Walker2d-v5 3)" in uneven_md
    write_plots(uneven_agg, group_runs(uneven), tmp_path / "uneven", reps=100)  # the profile leaves contrast out
    # the averaged actors a run evaluated beside its trained one: rows of their own in bench.md, not in the README
    from ilflow_hub.bench.report import acting_with_averages, headline

    for r in records:
        if r["method"] == "contrast":
            r["averaged_actors"] = [{"rate": 1e-4, "curve": r["curve"], "final": {"normalized": 0.95},
                                     "best": dict(r["curve"][-1])}]
    averaged = acting_with_averages(records)
    assert {r["method"] for r in averaged} == {"contrast (ema-0.0001)"} and len(averaged) == 6
    both = aggregate(records + averaged, reps=100)
    pairs = {p["y"]: p for p in both["improvement"]}
    assert pairs["contrast (ema-0.0001)"]["final"]["probability"] == 0.0  # the trained actor's 0.48 against 0.95
    both_md = markdown("averaged", {**report, "aggregates": both, "plots": {}})
    assert "| Hopper-v5 | contrast (ema-0.0001) | 10 | 300 | cpu | 3 | 0.95 [0.95, 0.95] |" in both_md
    assert "- `METHOD (ema-R)`, R in 0.0001: the same runs" in both_md
    assert not [line for line in headline({**report, "aggregates": both}) if "ema-" in line]


@pytest.mark.parametrize("args", [("-h",), ("run", "-h")])
def test_help_documents_address_and_workers(args):
    proc = bench(*args)
    assert proc.returncode == 0 and "--address" in proc.stdout and "--workers" in proc.stdout


@pytest.mark.slow
def test_report_push_shares_the_report_as_a_hub_dataset_without_weights(smoke, hub_server, hub_env, tmp_path):
    """``bench report DIR --push REPO``: the report files byte for byte, a card that reproduces it, no run files."""
    assert smoke["rc"] == 0
    out = tmp_path / "smoke"
    shutil.copytree(smoke["out"], out)
    proc = bench("report", str(out), "--push", "alice/bench-report", "--json", env=hub_env, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    head = hub_server.head("alice/bench-report", "dataset")
    assert result["commit"] == head and result["repo_id"] == "alice/bench-report"
    repo = hub_server.repo("alice/bench-report", "dataset")
    tree = set(repo.commits[head].tree) - {".gitattributes"}
    for name in ("bench.json", "bench.md", "protocol.toml", "iqm.png", "profile.png", "curves.png"):
        assert hub_server.file_bytes("alice/bench-report", name, "dataset") == (out / name).read_bytes(), name
    card = hub_server.file_bytes("alice/bench-report", "README.md", "dataset").decode()
    assert card.startswith("---\ntags: ") and "hf download alice/bench-report --repo-type dataset" in card
    assert (out / "bench.md").read_text().strip() in card
    # the report only: no trial's weights, checkpoint, metrics or data
    assert tree == {"bench.json", "bench.md", "protocol.toml", "iqm.png", "profile.png", "curves.png", "README.md"}

    # local paths (a protocol's local data; a failed trial's error, scrubbed alike) are not published; a
    # branch's card fetches the branch
    with open(out / "protocol.toml", "a") as f:
        f.write(f'\n# data = "/home/alice/private/demos", the bench at {out}/trials\n')
    proc = bench("report", str(out), "--push", "alice/bench-report", "--revision", "exp", "--json", env=hub_env,
                 cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    pushed = {name: hub_server.file_bytes("alice/bench-report", name, "dataset", revision="exp").decode()
              for name in ("protocol.toml", "bench.md", "README.md")}
    assert '# data = "…/demos", the bench at ./trials' in pushed["protocol.toml"]
    assert all("/home/alice" not in text and str(tmp_path) not in text for text in pushed.values())
    assert "hf download alice/bench-report --repo-type dataset --revision exp --local-dir" in pushed["README.md"]

    # a plot that is a link out of the directory is refused before any request, in one line
    (out / "iqm.png").unlink()
    (out / "iqm.png").symlink_to(tmp_path / "elsewhere.png")
    (tmp_path / "elsewhere.png").write_bytes(PNG)
    from ilflow_hub.bench.share import push_report

    with pytest.raises(IlflowError, match="iqm.png: not a plain file"):
        push_report(out, "alice/bench-report")



def test_a_shared_report_names_no_path_of_this_machine(tmp_path):
    from ilflow_hub.bench.share import scrubbed

    out = tmp_path / "bench"
    text = (f'dataset = "/home/alice/private/demos"\n- `t`: FileNotFoundError: {out}/trials/x: no such file\n'
            "see https://huggingface.co/datasets/a/b, 1/2 of ~/data/x.npz and ./rel/path")
    assert scrubbed(text, out) == ('dataset = "…/demos"\n- `t`: FileNotFoundError: ./trials/x: no such file\n'
                                   "see https://huggingface.co/datasets/a/b, 1/2 of …/x.npz and ./rel/path")
