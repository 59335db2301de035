"""Bad inputs at the file-system and Hub edges (issue 17 items 2, 6, 10, 12 and 14).

- 2: a push uploads nothing from outside the artifact's folder (a symlink out of it, or a
  special file, is refused before any request), and a model push uploads the artifact's
  known files only, naming the rest.
- 6: an npz archive may decompress to at most ``--max-bytes``, counted on what really
  decompresses, before numpy allocates.
- 10: a full disk while writing safetensors is an ``OSError`` (one line naming the output),
  not the library's own ``SafetensorError``.
- 12: reading a local dataset needs no writable ``HF_HOME``.
- 14: every file of a policy run follows the umask.

Small Pendulum artifacts are built once for the module.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import shlex
import shutil
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import numpy as np
import pytest
from mounts import MOUNTS
from inprocess import run_ilflow

from ilflow_hub.errors import IlflowError

SECRET = b"ilflow-test-secret: 9f4c2d71e3ab"


@pytest.fixture(scope="module")
def work(tmp_path_factory, pendulum_reward) -> Path:
    from ilflow_hub.imitation import train_policy

    w = tmp_path_factory.mktemp("io")
    shutil.copytree(pendulum_reward / "demos", w / "demos")
    shutil.copytree(pendulum_reward / "reward", w / "reward")
    for mask in (0o022, 0o027):  # item 14: one small run under each umask (027: neither tempfile's 0600 nor 0644)
        before = os.umask(mask)
        try:
            train_policy(str(w / "reward"), "Pendulum-v1", 200, w / f"run{mask:03o}", eval_every=200, eval_episodes=2,
                         tensorboard=False)
        finally:
            os.umask(before)
    (w / "secret.txt").write_bytes(SECRET)
    return w


def tree_digest(root: Path) -> dict[str, str]:
    """Every entry under ``root``: a symlink by its target, a file by its bytes' hash."""
    out = {}
    for p in sorted(root.rglob("*")):
        rel = p.relative_to(root).as_posix()
        if p.is_symlink():
            out[rel] = "-> " + os.readlink(p)
        elif p.is_file():
            out[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def _cli(*args: str, cwd: Path, env: dict | None = None) -> subprocess.CompletedProcess:
    """The CLI in a fork of this process; with ``env`` (a Hub's), in a fresh interpreter that reads it at import."""
    if env is None:
        return run_ilflow(args, cwd=cwd, timeout=600)
    return subprocess.run([sys.executable, "-m", "ilflow_hub.cli.main", *args], capture_output=True, text=True,
                          cwd=cwd, env=env, timeout=600)


def _one_error_line(proc: subprocess.CompletedProcess) -> str:
    assert proc.returncode == 1, proc.stderr
    assert "Traceback" not in proc.stderr, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    return lines[0]


# ── item 2: push uploads the artifact and nothing else ───────────────

LEAKS = [
    # (artifact in `work`, what to push it with, the link planted in it)
    ("reward", "model", "README.md"),
    ("reward", "model", "extra.txt"),
    ("run022/best", "model", "config.json"),
    ("demos", "dataset", "meta/notes.txt"),
]


@pytest.mark.slow
def test_push_refuses_a_symlink_out_of_the_folder_and_serves_no_byte_of_it(work, hub_server, hub_env, tmp_path):
    folders = []
    for i, (src, kind, link) in enumerate(LEAKS):
        folder = tmp_path / f"leak{i}"
        shutil.copytree(work / src, folder)
        (folder / link).unlink(missing_ok=True)
        (folder / link).symlink_to(work / "secret.txt")
        folders.append((str(folder), kind, f"alice/leak-{i}"))
    before = {f: tree_digest(Path(f)) for f, _, _ in folders}
    program = textwrap.dedent("""
        import json, sys
        from ilflow_hub.demos.card import push_demos
        from ilflow_hub.errors import IlflowError
        from ilflow_hub.hub import push_model

        outcomes = []
        for folder, kind, repo in json.loads(sys.argv[1]):
            try:
                (push_model if kind == "model" else push_demos)(folder, repo)
                outcomes.append("pushed")
            except IlflowError as e:
                outcomes.append(str(e))
        print(json.dumps(outcomes))
    """)
    proc = subprocess.run([sys.executable, "-c", program, json.dumps(folders)], env=hub_env, cwd=tmp_path,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-4000:]
    outcomes = json.loads(proc.stdout.strip().splitlines()[-1])
    for (folder, _, _), (_, _, link), message in zip(folders, LEAKS, outcomes, strict=True):
        assert "\n" not in message and f"{folder}/{link}" in message and "outside" in message, message
    served = [p.name for p in hub_server.blobs.iterdir() if SECRET in p.read_bytes()]
    assert not served, f"the Hub holds the secret in {served}"
    assert {f: tree_digest(Path(f)) for f, _, _ in folders} == before  # the push changed nothing locally


@pytest.mark.slow
def test_push_refuses_special_files(work, tmp_path):
    from ilflow_hub.hub import push_dataset, push_model

    folder = tmp_path / "reward"
    shutil.copytree(work / "reward", folder)
    os.mkfifo(folder / "pipe.md")
    with pytest.raises(IlflowError, match=r"pipe\.md: not a regular file"):
        push_model(folder, "alice/fifo")
    dataset = tmp_path / "demos"
    shutil.copytree(work / "demos", dataset)
    (dataset / "meta" / "zero").symlink_to("/dev/zero")
    with pytest.raises(IlflowError, match=r"meta/zero: a symlink to /dev/zero, outside"):
        push_dataset(dataset, "alice/zero")


@pytest.mark.slow
def test_model_push_uploads_known_files_only_and_names_the_rest(work, hub_server, hub_env, tmp_path):
    folder = tmp_path / "reward"
    shutil.copytree(work / "reward", folder)
    (folder / "notes.txt").write_bytes(SECRET)
    (folder / "scratch").mkdir()
    (folder / "scratch" / "big.json").write_bytes(SECRET)
    (folder / "card.md").symlink_to("README.md")  # a link that stays inside is the folder's own file
    proc = _cli("reward", "push", str(folder), "alice/known-files", cwd=tmp_path, env=hub_env)
    assert proc.returncode == 0, proc.stderr
    warning = [line for line in proc.stderr.splitlines() if line.startswith("warning: ")]
    assert len(warning) == 1 and "notes.txt" in warning[0] and "scratch/" in warning[0], proc.stderr
    tree = hub_server.repo("alice/known-files").commits[hub_server.head("alice/known-files")].tree
    assert set(tree) - {".gitattributes"} == {p.name for p in (work / "reward").iterdir()} | {"card.md"}
    assert not [p.name for p in hub_server.blobs.iterdir() if SECRET in p.read_bytes()]


# ── item 6: what an npz archive may decompress to ─────────────────────


def _deflated_npz(path: Path, member: str, nbytes: int) -> Path:
    """An npz whose ``member`` really decompresses to ``nbytes`` of zeros (a ``.npy`` of that many
    float64s, or raw bytes), streamed so the test never holds it: ~1000x smaller on disk."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as z, \
            z.open(member, "w", force_zip64=True) as f:
        if member.endswith(".npy"):
            np.lib.format.write_array_header_1_0(f, {"descr": "<f8", "fortran_order": False,
                                                     "shape": (nbytes // 24, 3)})
        chunk = bytes(2**20)
        for start in range(0, nbytes, len(chunk)):
            f.write(chunk[: nbytes - start])
    return path


@pytest.mark.parametrize("member", ["observations.npy", "notes"])
def test_npz_bomb_is_refused_before_it_is_allocated(tmp_path, member):
    import tracemalloc

    from ilflow_hub.demos.convert import read_npz

    bomb = _deflated_npz(tmp_path / "bomb.npz", member, 64_000_000)
    assert bomb.stat().st_size < 1_000_000
    tracemalloc.start()
    try:
        # a member that is no array is refused by name before it is read
        cause = r"16000000-byte cap.*--max-bytes" if member.endswith(".npy") else r"'notes' is not a \.npy array"
        with pytest.raises(IlflowError, match=rf"bomb\.npz: .*{cause}"):
            read_npz(bomb, max_bytes=16_000_000)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 8_000_000, f"{peak} bytes allocated before the refusal"


@pytest.mark.slow
def test_npz_bomb_is_one_line_and_max_bytes_raises_the_cap(work, tmp_path):
    bomb = _deflated_npz(tmp_path / "bomb.npz", "observations.npy", 64_000_000)
    line = _one_error_line(_cli("demos", "convert", str(bomb), "--from", "npz", "--env", "Pendulum-v1",
                                "--out", "o", "--max-bytes", "16000000", cwd=tmp_path))
    assert "bomb.npz" in line and "--max-bytes" in line, line
    assert not (tmp_path / "o").exists()
    from ilflow_hub.demos.convert import _check_npz_sizes

    _check_npz_sizes(bomb, 65_000_000)  # under a cap that fits, the same archive passes the check


def test_npz_members_that_are_no_arrays_or_overflow_their_size_are_one_line(tmp_path):
    """A member numpy would return as raw bytes, and a header whose size overflows int64 (a
    product of dims that numpy's own int64 arithmetic wraps to 0), are refused by name."""
    from ilflow_hub.demos.convert import read_npz

    raw = tmp_path / "raw.npz"
    with zipfile.ZipFile(raw, "w") as z:
        z.writestr("observations", b"\x00" * 64)  # no .npy: np.load gives back bytes
    with pytest.raises(IlflowError, match=r"raw\.npz: member 'observations' is not a \.npy array"):
        read_npz(raw)
    header = {"descr": "<f4", "fortran_order": False, "shape": (2**32, 2**32)}  # 2**64 elements: 0 in int64
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, header)  # the magic string and the header, no data
    huge = tmp_path / "huge.npz"
    with zipfile.ZipFile(huge, "w") as z:
        z.writestr("observations.npy", buf.getvalue())
    with pytest.raises(IlflowError, match=r"huge\.npz: member 'observations.npy' declares \(4294967296, 4294967296\)"):
        read_npz(huge)


# ── item 10: a full disk while writing safetensors ─────────────────────


def _in_mount_namespace(options: str, mount: Path, program: str, env: dict | None = None) -> dict:
    """Run ``program`` (it prints one JSON line last) with a tmpfs mounted at ``mount`` in a private namespace."""
    mount.mkdir(exist_ok=True)
    script = (f"mount -t tmpfs -o {options} tmpfs {mount} && {shlex.quote(sys.executable)} -c "
              f"{shlex.quote(textwrap.dedent(program))}")
    proc = subprocess.run(["unshare", "-m", "sh", "-c", script], capture_output=True, text=True, timeout=600,
                          env=env)
    assert proc.returncode == 0, proc.stderr[-4000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


@MOUNTS
@pytest.mark.slow
def test_full_disk_while_saving_safetensors_is_an_os_error_naming_the_output(tmp_path):
    mount = tmp_path / "mnt"
    out = _in_mount_namespace("size=64k", mount, f"""
        import errno, json, os, torch
        import gymnasium as gym
        from ilflow_hub.errors import IlflowError
        from ilflow_hub.policy.artifact import policy_config, save_policy
        from ilflow_hub.sac.networks import Actor

        mount = {str(mount)!r}
        env = gym.make("Pendulum-v1")
        actor = Actor(3, 1, (256, 256), "relu")
        try:
            save_policy(os.path.join(mount, "policy"), actor,
                        policy_config(env, actor, env_id="Pendulum-v1", evaluation=None, training={{}}))
            policy = "saved"
        except IlflowError as e:
            policy = str(e)
        try:
            from ilflow_hub.tensorfile import save_safetensors

            save_safetensors({{"x": torch.zeros(100_000)}}, os.path.join(mount, "x.safetensors"))
            helper = "saved"
        except OSError as e:
            helper = [e.errno == errno.ENOSPC, str(e)]
        print(json.dumps({{"policy": policy, "helper": helper, "left": os.listdir(mount)}}))
    """)
    assert str(mount / "policy") in out["policy"] and "No space left on device" in out["policy"], out
    assert out["helper"][0] is True and "No space left on device" in out["helper"][1], out
    assert out["left"] == [], out


# ── item 12: local reads need no writable Hub cache ────────────────────

LOCAL_READ = """
    import json
    from ilflow_hub.demos import load_demos

    demos = load_demos("demos")  # what demos info, reward train and reward score read with
    print(json.dumps({"episodes": len(demos.episodes)}))
"""


def _hf_home_env(hf_home: Path) -> dict:
    return {**os.environ, "HF_HOME": str(hf_home), "HF_HUB_OFFLINE": "1"}


@pytest.mark.slow
def test_local_read_with_hf_home_a_file(work):
    hf_home = work / "hf_home_file"
    hf_home.write_text("not a directory")
    proc = subprocess.run([sys.executable, "-c", textwrap.dedent(LOCAL_READ)], env=_hf_home_env(hf_home), cwd=work,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert json.loads(proc.stdout.strip().splitlines()[-1])["episodes"] == 3


@MOUNTS
@pytest.mark.slow
def test_local_read_with_a_read_only_hf_home(work):
    mount = work / "hf_home_ro"
    program = f"import os; os.chdir({str(work)!r})\n" + textwrap.dedent(LOCAL_READ)
    assert _in_mount_namespace("ro", mount, program, env=_hf_home_env(mount))["episodes"] == 3


# ── item 14: outputs follow the umask ─────────────────────────────────


@pytest.mark.parametrize("mask, file_mode, dir_mode", [(0o022, 0o644, 0o755), (0o027, 0o640, 0o750)],
                         ids=["umask 022", "umask 027"])
@pytest.mark.slow
def test_every_file_of_a_policy_run_follows_the_umask(work, mask, file_mode, dir_mode):
    run = work / f"run{mask:03o}"
    modes = {p.relative_to(run).as_posix(): p.stat().st_mode & 0o777 for p in [run, *run.rglob("*")]}
    assert {"policy/model.safetensors", "checkpoint/state.safetensors", "rollouts.rrd"} <= set(modes)
    wrong = {name: oct(m) for name, m in modes.items()
             if m != (dir_mode if (run / name).is_dir() else file_mode)}
    assert not wrong, f"not {oct(file_mode)}/{oct(dir_mode)} under umask {mask:03o}: {wrong}"


@pytest.mark.parametrize("extra, culprit", [
    (dict(observations=np.ones((2, 4, 3), np.complex64)), "'observations' has dtype complex64, expected real numbers"),
    (dict(observations=np.full((2, 4, 3), 1e39)), "'observations' is 1e+39 at index (0, 0, 0), beyond float32's range"),
    (dict(seeds=np.array([1.5, 2.0])), "'seeds' must be whole numbers in [0, 2**32), got [1.5, 2.0]"),
    (dict(seeds=np.array([-5, 3])), "'seeds' must be whole numbers in [0, 2**32)"),
    (dict(seeds=np.array([2**64 - 1, 0], np.uint64)), "'seeds' must be whole numbers in [0, 2**32)"),
    (dict(terminated=np.array([0.5, 1.0])), "'terminated' must be booleans (or 0/1), got [0.5]"),
    (dict(action_noise=np.array([-1.0, 0.1])), "'action_noise' must be >= 0, got [-1.0]"),
], ids=["complex", "float32-overflow", "seed-fraction", "seed-negative", "seed-uint64", "terminated-half",
        "noise-negative"])
def test_npz_values_that_would_be_stored_as_something_else_are_refused(tmp_path, extra, culprit):
    """Each was stored changed (the imaginary part dropped, a seed 1.5 as 1, terminated 0.5 as True,
    1e39 as inf) or refused later under another file's name."""
    from ilflow_hub.demos.convert import read_npz

    arrays = {"observations": np.zeros((2, 4, 3), np.float32), **extra}
    path = tmp_path / "demos.npz"
    np.savez(path, **arrays)
    with pytest.raises(IlflowError) as info:
        read_npz(path)
    assert str(info.value).startswith(f"{path}: ") and culprit in str(info.value)
