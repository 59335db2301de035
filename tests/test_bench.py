"""`ilflow bench`: protocols checked, trials on a local Ray, resumed after a kill -9, failures reported."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ilflow_hub.errors import IlflowError

REPO = Path(__file__).resolve().parents[1]
SMOKE = REPO / "benchmarks" / "protocols" / "smoke.toml"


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


def _run_watching(args: list[str], stop=None, timeout: float = 900) -> tuple[subprocess.Popen, set[str], str]:
    """Run ``ilflow bench ARGS`` in its own process group, noting what its tree listens on;
    ``stop()`` true kills the whole group with SIGKILL. Returns the process, the addresses, stderr."""
    err = Path(os.environ.get("TMPDIR", "/tmp")) / f"bench-{os.getpid()}-{time.monotonic_ns()}.err"
    with open(err, "w") as f:
        proc = subprocess.Popen([sys.executable, "-m", "ilflow_hub.cli.main", "bench", *args], stdout=subprocess.PIPE,
                                stderr=f, text=True, start_new_session=True)
    addresses: set[str] = set()
    deadline = time.monotonic() + timeout
    while proc.poll() is None and time.monotonic() < deadline:
        addresses |= _listening(_tree(proc.pid))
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
    proc, addresses, stderr = _run_watching([str(SMOKE), "--out", str(out), "--workers", "2"])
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
    # only Ray's servers listened, and only on the loopback interface
    assert smoke["addresses"] and all(_local_only(a) for a in smoke["addresses"]), smoke["addresses"]
    # one data cell, made once, shared by both contrast seeds
    cells = list((out / "data").glob("*/*"))
    assert [c.name for c in cells] == ["demos3-seed0"]
    from ilflow_hub.bench.runner import attempts

    assert [a["event"] for a in attempts(out, "data/Pendulum-v1/demos3-seed0")] == ["started", "finished"]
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
    assert {(g["method"], g["demos"]) for g in groups} == {("contrast", 3), ("sac-env", None)}
    for g in groups:
        lo, hi = g["final"]["iqm_ci"]
        assert g["seeds"] == [0, 1] and lo <= g["final"]["iqm"] <= hi
    md = (out / "bench.md").read_text()
    assert "| Pendulum-v1 | contrast | 3 | 300 | cpu | 2 |" in md and "final / sac-env" in md
    assert "bench.md" in smoke["stdout"]


@pytest.mark.slow
def test_report_rebuilds_the_same_files_from_the_run_directories(smoke):
    from ilflow_hub.bench import rebuild_report

    assert smoke["rc"] == 0
    written = (smoke["out"] / "bench.json").read_text()
    rebuild_report(smoke["out"])
    assert (smoke["out"] / "bench.json").read_text() == written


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


@pytest.mark.slow
def test_a_failing_trial_is_retried_once_then_reported_and_the_others_finish(tmp_path):
    protocol = tmp_path / "bad-cell.toml"
    protocol.write_text('envs = ["Pendulum-v1", "NoSuchEnv-v0"]\nmethods = ["sac-env"]\ndemos = [3]\nseeds = [0]\n'
                        'steps = 300\neval_every = 100\neval_episodes = 1\n')
    out = tmp_path / "out"
    proc = bench(str(protocol), "--out", str(out), "--workers", "2")
    assert proc.returncode == 1
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("error: 1 trial(s) failed: NoSuchEnv-v0/sac-env/cpu-300/seed0") and "NoSuchEnv" in last
    assert "FAILED NoSuchEnv-v0 sac-env seed 0 (cpu, 300 steps) after 2 attempt(s)" in proc.stderr
    from ilflow_hub.bench.runner import attempts

    assert [a["event"] for a in attempts(out, "NoSuchEnv-v0/sac-env/cpu-300/seed0")] == ["started", "failed"] * 2
    report = json.loads((out / "bench.json").read_text())
    assert [t["id"] for t in report["trials"]] == ["Pendulum-v1/sac-env/cpu-300/seed0"]
    assert [f["id"] for f in report["failed"]] == ["NoSuchEnv-v0/sac-env/cpu-300/seed0"]
    assert "NoSuchEnv" in report["failed"][0]["error"] and report["failed"][0]["attempts"] == 2
    assert "## Failed trials" in (out / "bench.md").read_text()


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


def test_a_rerun_with_other_settings_is_refused(tmp_path):
    from ilflow_hub.bench import load_protocol
    from ilflow_hub.bench.runner import _prepare

    path = tmp_path / "p.toml"
    path.write_text(GOOD)
    _prepare(tmp_path / "out", load_protocol(path))
    path.write_text(GOOD + "eval_episodes = 3\n")
    with pytest.raises(IlflowError, match="was run with other settings"):
        _prepare(tmp_path / "out", load_protocol(path))
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    with pytest.raises(IlflowError, match="not a bench directory"):
        _prepare(tmp_path / "other", load_protocol(path))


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
    from ilflow_hub.bench.report import interval_estimates

    # 8 runs: the IQM drops the 2 lowest and 2 highest, the mean of 2, 3, 4, 5
    scores = np.array([[7.0], [0.0], [5.0], [1.0], [6.0], [2.0], [4.0], [3.0]])
    est = interval_estimates(scores)
    assert est["iqm"] == pytest.approx(3.5) and est["mean"] == pytest.approx(3.5)
    assert est["iqm_ci"][0] < 3.5 < est["iqm_ci"][1] and 0.0 <= est["mean_ci"][0] < est["mean_ci"][1] <= 7.0
    assert interval_estimates(scores) == est  # the resamples are seeded: a rebuilt report is the same
    # every run alike: no spread to resample
    flat = interval_estimates(np.full((3, 2), 0.25))
    assert flat["iqm_ci"] == pytest.approx([0.25, 0.25]) and flat["mean_ci"] == pytest.approx([0.25, 0.25])
    # two tasks are resampled each within itself (stratified): the mean's CI stays between
    # the tasks' own means' extremes, here [0, 1] for a task at 0 and one at 1
    two = interval_estimates(np.array([[0.0, 1.0], [0.0, 1.0], [0.0, 1.0]]))
    assert two["mean"] == pytest.approx(0.5) and two["mean_ci"] == pytest.approx([0.5, 0.5])


@pytest.mark.parametrize("args", [("-h",), ("run", "-h")])
def test_help_documents_address_and_workers(args):
    proc = bench(*args)
    assert proc.returncode == 0 and "--address" in proc.stdout and "--workers" in proc.stdout
