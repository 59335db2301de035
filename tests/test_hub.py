"""The Hub layer: real round trips through the real client against tests/hubserver.py.

huggingface_hub reads HF_ENDPOINT and HF_HUB_OFFLINE at import, so every step that
talks to the server runs in a fresh interpreter started with the `hub_env` fixture's
environment. Tests that need no server run in-process, offline (see conftest.py).
"""

from __future__ import annotations

import json
import re
import shutil
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from ilflow_hub.errors import HubError, IlflowError
from ilflow_hub.hub import parse_ref, pull_model, push_dataset, push_model, resolve

TESTS = Path(__file__).resolve().parent


def run_client(code: str, env: dict, cwd: Path, *args: str) -> dict:
    """Run ``code`` (with ``json`` and ``sys`` imported) in a fresh interpreter; it prints one JSON line last."""
    program = "import json, sys\n" + textwrap.dedent(code)
    proc = subprocess.run(
        [sys.executable, "-c", program, *args], env=env, cwd=cwd, capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, f"client failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-6000:]}"
    return json.loads(proc.stdout.strip().splitlines()[-1])


def make_model(folder: Path, scale: float = 1.0) -> Path:
    from safetensors.numpy import save_file

    folder.mkdir(parents=True)
    save_file({"weight": np.arange(2048, dtype=np.float32) * scale}, str(folder / "model.safetensors"))
    (folder / "config.json").write_text(json.dumps({"state_dim": 3, "scale": scale}))
    (folder / "README.md").write_text("---\nlibrary_name: ilflow-hub\ntags:\n- reward-model\n---\n# A reward\n")
    return folder


def assert_same_files(pulled: Path, original: Path) -> None:
    names = sorted(p.name for p in original.iterdir())
    assert sorted(p.name for p in pulled.iterdir()) == names
    for name in names:
        assert (pulled / name).read_bytes() == (original / name).read_bytes(), name


def dead_endpoint() -> str:
    """A 127.0.0.1 URL where nothing listens (connections are refused at once)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    return f"http://127.0.0.1:{port}"


# ── addressing ────────────────────────────────────────────────────────


def test_parse_ref_local_path_wins_over_hub_id(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "alice" / "demos").mkdir(parents=True)
    assert parse_ref("alice/demos").local_path == Path("alice/demos")
    assert parse_ref(tmp_path / "alice").is_local

    hub = parse_ref("alice/other@v1.0")
    assert (hub.local_path, hub.repo_id, hub.revision) == (None, "alice/other", "v1.0")
    assert parse_ref("gpt2").repo_id == "gpt2" and parse_ref("gpt2").revision is None
    assert str(parse_ref("a/b@refs/pr/1")) == "a/b@refs/pr/1"


@pytest.mark.parametrize("bad", ["a/b/c", "a--b/c", "user/name@", ""])
def test_parse_ref_rejects_what_is_neither(bad, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(IlflowError, match="no such file or Hub id"):
        parse_ref(bad)


@pytest.mark.parametrize("missing", ["/no/such/dir", "./missing", "../up", "~/nothing-here", "experts/ppo_hopper.zip",
                                     "demos.npz", "runs/expert.pt"])
def test_a_missing_local_path_is_never_taken_for_a_hub_id(missing, tmp_path, monkeypatch):
    """A path-like or file-named ref that does not exist is a missing file: no request sends its name."""
    monkeypatch.chdir(tmp_path)
    with pytest.raises(IlflowError, match=f"^{re.escape(missing)}: no such file or directory$"):
        parse_ref(missing)


@pytest.mark.parametrize("ref", ["user/repo.git", "user/repo.git@main"])
def test_a_git_url_ending_is_refused_in_one_line(ref):
    with pytest.raises(IlflowError, match="a Hub repo id has no .git ending"):
        parse_ref(ref)
    assert parse_ref("user/my.github").repo_id == "user/my.github"


def test_missing_pathlike_is_a_missing_file(tmp_path):
    with pytest.raises(IlflowError, match="no such file or directory"):
        parse_ref(tmp_path / "alice" / "demos")


def test_local_paths_never_touch_the_hub(tmp_path):
    folder = make_model(tmp_path / "model")
    pulled = pull_model(str(folder))
    assert (pulled.path, pulled.repo_id, pulled.commit) == (folder, None, None)
    resolved = resolve(folder, kind="model")
    assert resolved == pulled and resolved.pin() == {"ref": str(folder), "commit": None}


# ── offline, in-process (conftest sets HF_HUB_OFFLINE=1 and an empty HF_HOME) ──


def test_offline_pull_of_uncached_model_is_one_line():
    with pytest.raises(HubError, match=r"alice/absent is not in the local cache and the network is off") as e:
        pull_model("alice/absent")
    assert "\n" not in str(e.value)


def test_a_pull_into_a_local_dir_refuses_a_file_and_leaves_no_folder_it_made(tmp_path):
    (tmp_path / "afile").write_text("mine")
    with pytest.raises(IlflowError, match="afile: exists and is not a directory"):
        pull_model("alice/absent", local_dir=tmp_path / "afile")
    with pytest.raises(HubError, match="not in the local cache"):
        pull_model("alice/absent", local_dir=tmp_path / "new")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]


def test_offline_push_refuses(tmp_path):
    with pytest.raises(HubError, match="network is off"):
        push_model(make_model(tmp_path / "model"), "alice/model")
    with pytest.raises(IlflowError, match="no meta/info.json"):
        push_dataset(tmp_path / "model", "alice/data")


def test_push_refuses_pickle_files(tmp_path):
    folder = make_model(tmp_path / "model")
    (folder / "optimizer.pt").write_bytes(b"\x80\x04K\x01.")
    with pytest.raises(IlflowError, match=r"pickle-capable files \(optimizer.pt\)"):
        push_model(folder, "alice/model")


# ── models through the server ─────────────────────────────────────────


@pytest.mark.parametrize("mode", ["regular", "lfs"])
def test_model_round_trip_is_byte_identical_and_pinned(mode, hub_server, hub_env, tmp_path):
    folder = make_model(tmp_path / "model")
    repo = f"alice/reward-{mode}"
    with hub_server.forced_upload_mode(mode):
        out = run_client(
            """
            from ilflow_hub.hub import pull_model, push_model, resolve
            folder, repo = sys.argv[1:]
            first = push_model(folder, repo)
            again = push_model(folder, repo)  # nothing changed
            pulled = pull_model(repo)
            assert resolve(repo, kind="model") == pulled
            print(json.dumps(dict(first=first.commit, again=again.commit, url=first.url, pin=pulled.pin(),
                                  path=str(pulled.path), commit=pulled.commit, revision=pulled.revision)))
            """,
            hub_env, tmp_path, str(folder), repo,
        )
    head = hub_server.head(repo)
    assert out["first"] == out["again"] == out["commit"] == head
    assert out["pin"] == {"ref": f"{repo}@{head}", "repo_id": repo, "revision": None, "commit": head}
    assert out["url"] == f"{hub_server.url}/{repo}"
    assert len(hub_server.repo(repo).commits) == 2, "the no-op re-upload made a commit"
    assert_same_files(Path(out["path"]), folder)

    stored = hub_server.repo(repo).commits[head].tree
    via_lfs = {path for path, entry in stored.items() if entry.lfs}
    uploads = [oid for r, oid in hub_server.lfs_uploads if r == repo]
    if mode == "lfs":
        assert via_lfs == {"model.safetensors", "config.json", "README.md"}
        assert len(uploads) == 3
    else:
        assert via_lfs == set() and uploads == []


def test_model_revisions_branches_and_history(hub_server, hub_env, tmp_path):
    v1, v2 = make_model(tmp_path / "v1", scale=1.0), make_model(tmp_path / "v2", scale=2.0)
    repo = "alice/reward-history"
    page_size, hub_server.tree_page_size = hub_server.tree_page_size, 2  # make the client follow Link pages
    mark = len(hub_server.requests)
    try:
        out = run_client(
            """
            from ilflow_hub.hub import pull_model, push_model
            v1, v2, repo = sys.argv[1:]
            old = push_model(v1, repo)
            new = push_model(v2, repo, commit_message="scale 2")
            exp = push_model(v1, repo, revision="exp")
            pulls = {r: pull_model(r) for r in (repo, f"{repo}@{old.commit}", f"{repo}@{old.commit[:8]}", f"{repo}@exp")}
            print(json.dumps(dict(old=old.commit, new=new.commit, exp=exp.commit,
                                  pulls={r: [str(p.path), p.commit] for r, p in pulls.items()})))
            """,
            hub_env, tmp_path, str(v1), str(v2), repo,
        )
    finally:
        hub_server.tree_page_size = page_size
    assert len({out["old"], out["new"], out["exp"]}) == 3
    assert hub_server.head(repo) == out["new"] and hub_server.head(repo, revision="exp") == out["exp"]
    pulls = out["pulls"]
    assert pulls[repo][1] == out["new"]
    assert_same_files(Path(pulls[repo][0]), v2)
    for old_ref in (f"{repo}@{out['old']}", f"{repo}@{out['old'][:8]}"):
        assert pulls[old_ref][1] == out["old"]
        assert_same_files(Path(pulls[old_ref][0]), v1)
    assert pulls[f"{repo}@exp"][1] == out["exp"]
    assert_same_files(Path(pulls[f"{repo}@exp"][0]), v1)
    assert any("cursor=" in r.path for r in hub_server.requests_since(mark)), "tree listing was not paginated"


def test_a_pull_over_an_earlier_one_holds_the_new_revision_only(hub_server, hub_env, tmp_path):
    """huggingface_hub never deletes in a local dir: a pull of a revision that dropped a file
    (here the `best/` weights) over an earlier pull kept it, so the folder held two revisions.
    The files the user added stay, and a failed pull leaves the folder as it was."""
    from safetensors.numpy import save_file

    v1, v2 = make_model(tmp_path / "v1", scale=1.0), make_model(tmp_path / "v2", scale=2.0)
    (v1 / "best").mkdir()
    save_file({"weight": np.ones(4, dtype=np.float32)}, str(v1 / "best" / "model.safetensors"))
    into = tmp_path / "pulled"
    out = run_client(
        """
        from pathlib import Path
        from huggingface_hub import HfApi
        from ilflow_hub.errors import HubError
        from ilflow_hub.hub import pull_model
        v1, v2, into = sys.argv[1:]
        api, repo = HfApi(), "alice/reward-dropped"
        api.create_repo(repo)
        old = api.upload_folder(folder_path=v1, repo_id=repo).oid
        new = api.upload_folder(folder_path=v2, repo_id=repo, delete_patterns=["*"]).oid  # v2 replaces v1

        def files():
            return sorted(p.relative_to(into).as_posix() for p in Path(into).rglob("*")
                          if p.is_file() and ".cache" not in p.parts)
        first = pull_model(f"{repo}@{old}", local_dir=into)
        listed = [files()]
        (Path(into) / "notes.txt").write_text("mine")
        second = pull_model(repo, local_dir=into)
        listed.append(files())
        try:
            pull_model(f"{repo}@no-such-branch", local_dir=into)
        except HubError as e:
            failed = str(e)
        listed.append(files())
        print(json.dumps(dict(old=old, new=new, commits=[first.commit, second.commit], listed=listed, failed=failed,
                              path=str(second.path))))
        """,
        hub_env, tmp_path, str(v1), str(v2), str(into),
    )
    assert out["commits"] == [out["old"], out["new"]] and out["path"] == str(into)
    assert out["listed"][0] == ["README.md", "best/model.safetensors", "config.json", "model.safetensors"]
    assert out["listed"][1] == out["listed"][2] == ["README.md", "config.json", "model.safetensors", "notes.txt"]
    assert not (into / "best").exists() and not (into / ".cache/huggingface/download/best").exists()
    assert (into / "model.safetensors").read_bytes() == (v2 / "model.safetensors").read_bytes()
    assert "has no revision 'no-such-branch'" in out["failed"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pulled", "v1", "v2"], "a staged copy was left behind"
    # offline, the folder answers only for what it holds: main (pulled last), or its commit
    offline = run_client(
        """
        from ilflow_hub.errors import HubError
        from ilflow_hub.hub import pull_model
        into, repo, old, new = sys.argv[1:]
        out = {}
        for ref in (repo, f"{repo}@main", f"{repo}@{new[:8]}", f"{repo}@{old}", f"{repo}@exp", "alice/other"):
            try:
                out[ref] = pull_model(ref, local_dir=into).commit
            except HubError as e:
                out[ref] = str(e)
        print(json.dumps(out))
        """,
        {**hub_env, "HF_HUB_OFFLINE": "1"}, tmp_path, str(into), "alice/reward-dropped", out["old"], out["new"],
    )
    repo = "alice/reward-dropped"
    assert offline[repo] == offline[f"{repo}@main"] == offline[f"{repo}@{out['new'][:8]}"] == out["new"]
    assert offline[f"{repo}@{out['old']}"] == (f"{into}: holds commit {out['new'][:12]}, not {out['old']}; "
                                               f"pull Hub model {repo}@{out['old']} once online")
    assert offline[f"{repo}@exp"] == (f"{into}: holds revision 'main' ({out['new'][:12]}), not 'exp'; "
                                      f"pull Hub model {repo}@exp once online")
    assert offline["alice/other"] == f"{into}: holds {repo}@{out['new'][:12]}, not Hub model alice/other; pull it once online"
    # pulled from inside the folder, which cannot be swapped under the shell standing in it: in place
    inside = run_client(
        """
        import os
        from pathlib import Path
        from ilflow_hub.hub import pull_model
        pulled = pull_model(f"alice/reward-dropped@{sys.argv[1]}", local_dir=".")
        print(json.dumps([pulled.commit, str(pulled.path), os.path.samefile(os.getcwd(), sys.argv[2]),
                          sorted(p.as_posix() for p in Path(".").rglob("*") if p.is_file() and ".cache" not in p.parts)]))
        """,
        hub_env, into, out["old"], str(into),
    )
    assert inside == [out["old"], ".", True, out["listed"][0][:1] + ["best/model.safetensors", "config.json",
                                                                     "model.safetensors", "notes.txt"]]


def test_a_pull_whose_files_are_not_all_of_its_commit_is_refused(tmp_path):
    """huggingface_hub keeps a local file as it is when the Hub does not answer for it mid-pull, and
    the pull succeeds: the folder would hold two commits under one pin. Offline, such a folder
    (an interrupted pull in place) is refused too."""
    from ilflow_hub.hub.client import DOWNLOAD_RECORDS, check_pulled, earlier_pull

    records = tmp_path / DOWNLOAD_RECORDS
    records.mkdir(parents=True)
    for name, commit in (("config.json", "b" * 40), ("model.safetensors", "a" * 40)):
        (tmp_path / name).write_text("{}")
        (records / f"{name}.metadata").write_text(f"{commit}\netag\n{time.time()}\n")
    with pytest.raises(HubError, match=r"^Hub model u/n: the Hub did not answer for model.safetensors \(still the "
                                       r"earlier pull's files\); pull again$"):
        check_pulled(tmp_path, "b" * 40, ["config.json", "model.safetensors"], what="Hub model u/n")
    check_pulled(tmp_path, "b" * 40, ["config.json"], what="Hub model u/n")
    with pytest.raises(HubError, match="holds files of several commits"):
        earlier_pull(tmp_path, "u/n", "main", what="Hub model u/n")


def test_a_push_leaves_on_the_hub_only_the_files_of_the_artifact_it_pushes(hub_server, hub_env, tmp_path):
    """A re-push once kept the files dropped since the last push (a pull then brought them back),
    and a branch made from main kept main's; files a pull never reads are left alone."""
    folder = make_model(tmp_path / "model")
    (folder / "extra.json").write_text("{}")
    (folder / "figure.png").write_bytes(b"\x89PNG")
    repo = "alice/reward-trimmed"
    refused = run_client(
        """
        from pathlib import Path
        from huggingface_hub import HfApi
        from ilflow_hub.hub import push_model
        folder, repo = Path(sys.argv[1]), sys.argv[2]
        push_model(folder, repo)
        HfApi().upload_file(path_or_fileobj=b"MIT", path_in_repo="LICENSE", repo_id=repo)  # not the artifact's
        (folder / "extra.json").unlink()
        (folder / "figure.png").unlink()
        push_model(folder, repo)
        (folder / "notes.json").write_text("{}")
        push_model(folder, repo, revision="exp")
        HfApi().create_tag(repo, tag="v1")
        from ilflow_hub.errors import IlflowError
        refused = []
        for branch in ("v1", "abcdef1"):  # a tag's name, a commit id's look: no branch to make
            try:
                push_model(folder, repo, revision=branch)
            except IlflowError as e:
                refused.append(str(e))
        print(json.dumps(refused))
        """,
        hub_env, tmp_path, str(folder), repo,
    )
    assert refused == [f"--revision v1: {repo} has a tag of that name; a branch beside it would make @v1 ambiguous: "
                       "name another branch", "--revision abcdef1: reads as a commit id; name a branch to push to"]
    server = hub_server.repo(repo)
    assert set(server.branches) == {"main", "exp"}
    main = sorted(server.commits[server.branches["main"]].tree)
    exp = sorted(server.commits[server.branches["exp"]].tree)
    assert [f for f in main if f != ".gitattributes"] == ["LICENSE", "README.md", "config.json", "model.safetensors"]
    assert [f for f in exp if f != ".gitattributes"] == ["LICENSE", "README.md", "config.json", "model.safetensors",
                                                         "notes.json"]


def test_unknown_repo_and_revision_are_one_line_errors(hub_server, hub_env, tmp_path):
    folder = make_model(tmp_path / "model")
    out = run_client(
        """
        from ilflow_hub.errors import HubError
        from ilflow_hub.hub import pull_model, push_model
        push_model(sys.argv[1], "alice/known")
        messages = []
        for ref in ("alice/unknown", "alice/known@no-such-branch"):
            try:
                pull_model(ref)
            except HubError as e:
                messages.append(str(e))
        print(json.dumps(messages))
        """,
        hub_env, tmp_path, str(folder),
    )
    assert out == [
        f"Hub repo alice/unknown not found at {hub_server.url}",
        f"Hub model alice/known has no revision 'no-such-branch' at {hub_server.url}",
    ]


def test_pull_refuses_repo_with_pickle_files_without_downloading(hub_server, hub_env, tmp_path):
    folder = make_model(tmp_path / "model")
    (folder / "pytorch_model.bin").write_bytes(b"\x80\x04K\x01.")
    repo = "alice/has-pickle"
    mark = len(hub_server.requests)
    out = run_client(
        """
        from huggingface_hub import HfApi
        from ilflow_hub.errors import IlflowError
        from ilflow_hub.hub import pull_model
        folder, repo = sys.argv[1:]
        HfApi().create_repo(repo)
        HfApi().upload_folder(folder_path=folder, repo_id=repo)  # someone else's repo, pushed without ilflow
        try:
            pull_model(repo)
        except IlflowError as e:
            print(json.dumps(str(e)))
        """,
        hub_env, tmp_path, str(folder), repo,
    )
    assert "pytorch_model.bin" in out and "refusing" in out
    assert not [r for r in hub_server.requests_since(mark) if "/resolve/" in r.path], "pull_model downloaded files"


def test_model_offline_and_unreachable_use_the_warm_cache(hub_server, hub_env, tmp_path):
    folder = make_model(tmp_path / "model")
    repo = "alice/reward-cached"
    online = run_client(
        """
        from ilflow_hub.hub import pull_model, push_model
        push_model(sys.argv[1], sys.argv[2])
        p = pull_model(sys.argv[2])
        print(json.dumps([str(p.path), p.commit]))
        """,
        hub_env, tmp_path, str(folder), repo,
    )
    cached = """
        from ilflow_hub.errors import HubError
        from ilflow_hub.hub import pull_model
        p = pull_model(sys.argv[1])
        try:
            pull_model("alice/never-pulled")
        except HubError as e:
            print(json.dumps([str(p.path), p.commit, str(e)]))
        """
    offline = run_client(cached, {**hub_env, "HF_HUB_OFFLINE": "1"}, tmp_path, repo)
    dead = dead_endpoint()
    unreachable = run_client(cached, {**hub_env, "HF_ENDPOINT": dead}, tmp_path, repo)

    assert offline[:2] == unreachable[:2] == online == [online[0], hub_server.head(repo)]
    assert_same_files(Path(online[0]), folder)
    assert offline[2] == (
        "Hub model alice/never-pulled is not in the local cache and the network is off (HF_HUB_OFFLINE=1); "
        "pull it once online"
    )
    assert unreachable[2] == f"Hub model alice/never-pulled is not in the local cache and the Hub at {dead} is unreachable"


# ── datasets through the server (LeRobot's own push_to_hub and loader) ──

DATASET_STATES = np.random.default_rng(7).normal(size=(2, 5, 3)).astype(np.float32)  # 2 episodes x 5 frames

MAKE_AND_PUSH_DATASET = """
import numpy as np, torch
torch.set_num_threads(1)
from pathlib import Path
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from ilflow_hub.errors import HubError
from ilflow_hub.hub import pull_dataset, push_dataset

root, repo = Path(sys.argv[1]), sys.argv[2]
states = np.asarray(json.loads(sys.argv[3]), dtype=np.float32)
features = {"observation.state": {"dtype": "float32", "shape": (3,), "names": ["x", "y", "z"]}}
ds = LeRobotDataset.create(repo, fps=10, features=features, root=root, use_videos=False)
for episode in states:
    for state in episode:
        ds.add_frame({"observation.state": state, "task": "Pendulum-v1"})
    ds.save_episode()
ds.finalize()
pushed = push_dataset(root, repo)
"""

READ_PULLED = """
def read(pulled):
    back = LeRobotDataset(repo, root=pulled.path)
    states = [back[i]["observation.state"].tolist() for i in range(len(back))]
    return dict(path=str(pulled.path), commit=pulled.commit, revision=pulled.revision, states=states)
"""


@pytest.mark.slow
def test_dataset_round_trip_with_lerobot_push_and_loader(hub_server, hub_env, tmp_path):
    repo = "alice/pendulum-demos"
    pulled_root = tmp_path / "pulled"
    out = run_client(
        MAKE_AND_PUSH_DATASET + READ_PULLED + textwrap.dedent("""
        from huggingface_hub import constants
        out = dict(pushed=pushed.commit, url=pushed.url,
                   cache=read(pull_dataset(repo)), root=read(pull_dataset(repo, root=sys.argv[4])))
        try:
            pull_dataset("alice/no-such-dataset", root=sys.argv[4] + "-unknown")
        except HubError as e:
            out["unknown"] = str(e)
        from huggingface_hub import HfApi
        HfApi().create_repo("alice/not-lerobot", repo_type="dataset")
        HfApi().upload_file(
            path_or_fileobj=b"hi", path_in_repo="notes.txt", repo_id="alice/not-lerobot", repo_type="dataset"
        )
        out["not_lerobot"] = []
        for ref in ("alice/not-lerobot", "alice/not-lerobot@main"):
            try:
                pull_dataset(ref)
            except HubError as e:
                out["not_lerobot"].append(str(e))
        import shutil
        from ilflow_hub.errors import IlflowError
        broken = root.with_name("broken")
        shutil.copytree(root, broken)
        for parquet in (broken / "data").rglob("*.parquet"):
            parquet.unlink()
        try:
            push_dataset(broken, "alice/broken")
        except IlflowError as e:
            out["broken"] = str(e)
        # Offline from here on: the flag HF_HUB_OFFLINE=1 sets at import (one LeRobot import, not two).
        constants.HF_HUB_OFFLINE = True
        out["offline"] = dict(cache=read(pull_dataset(repo)), root=read(pull_dataset(repo, root=sys.argv[4])))
        try:
            pull_dataset("alice/never-pulled")
        except HubError as e:
            out["uncached"] = str(e)
        print(json.dumps(out))
        """),
        hub_env, tmp_path, str(tmp_path / "made"), repo, json.dumps(DATASET_STATES.tolist()), str(pulled_root),
    )
    server_repo = hub_server.repo(repo, "dataset")
    tagged = server_repo.tags["v3.0"]
    assert tagged == server_repo.branches["main"] == out["pushed"]
    assert out["url"] == f"{hub_server.url}/datasets/{repo}"
    parquet = [entry for path, entry in server_repo.commits[tagged].tree.items() if path.endswith(".parquet")]
    assert parquet and all(entry.lfs for entry in parquet)  # the Hub's .gitattributes: parquet via LFS

    expected = DATASET_STATES.reshape(-1, 3)
    for pulled in (out["cache"], out["root"], out["offline"]["cache"], out["offline"]["root"]):
        assert pulled["commit"] == tagged and pulled["revision"] == "v3.0"
        np.testing.assert_array_equal(np.asarray(pulled["states"], dtype=np.float32), expected)
    assert Path(out["root"]["path"]) == pulled_root
    assert out["offline"]["cache"]["path"] == out["cache"]["path"]
    assert out["offline"]["root"]["path"] == out["root"]["path"]

    assert out["unknown"] == f"Hub repo alice/no-such-dataset not found at {hub_server.url}"
    assert not Path(str(pulled_root) + "-unknown").exists(), "a failed pull left its root behind"
    assert out["not_lerobot"] == [
        "Hub dataset alice/not-lerobot has no LeRobot version tag (v3.0); push it with LeRobot's push_to_hub, "
        "or name a revision with @",
        "Hub dataset alice/not-lerobot is not a LeRobot dataset (no info.json)",
    ]
    assert out["broken"].endswith("incomplete LeRobot dataset (files are missing); finalize() it before pushing")
    assert ("dataset", "alice/broken") not in hub_server.repos, "a broken dataset was pushed"
    assert out["uncached"] == (
        "Hub dataset alice/never-pulled@v3.0 is not in the local cache and the network is off (HF_HUB_OFFLINE=1); "
        "pull it once online"
    )


@pytest.mark.slow
def test_a_dataset_pull_over_an_earlier_one_serves_the_new_revision_only(hub_server, hub_env, tmp_path):
    """LeRobot's loader reads every data/*/*.parquet under the root: a parquet file that a newer
    revision dropped, left by an earlier pull into the same root, was served as frames."""
    repo = "alice/demos-dropped"
    out = run_client(
        MAKE_AND_PUSH_DATASET + READ_PULLED + textwrap.dedent("""
        from huggingface_hub import HfApi
        api, into = HfApi(), sys.argv[4]
        extra = "data/chunk-000/file-001.parquet"
        grown = api.upload_file(path_or_fileobj=(root / "data/chunk-000/file-000.parquet").read_bytes(),
                                path_in_repo=extra, repo_id=repo, repo_type="dataset").oid
        shrunk = api.delete_file(extra, repo_id=repo, repo_type="dataset").oid
        rows = lambda pulled: LeRobotDataset(repo, root=pulled.path).hf_dataset.num_rows
        before = rows(pull_dataset(f"{repo}@{grown}", root=into))
        pulled = pull_dataset(f"{repo}@{shrunk}", root=into)
        after = dict(read(pulled), rows=rows(pulled))
        print(json.dumps(dict(shrunk=shrunk, before=before, after=after,
                              parquet=sorted(p.relative_to(into).as_posix() for p in Path(into).rglob("*.parquet")
                                             if ".cache" not in p.parts))))
        """),
        hub_env, tmp_path, str(tmp_path / "made"), repo, json.dumps(DATASET_STATES.tolist()), str(tmp_path / "pulled"),
    )
    expected = DATASET_STATES.reshape(-1, 3)
    assert out["before"] == 2 * len(expected)  # the grown revision really loads the extra file's rows
    assert out["after"]["rows"] == len(expected)
    assert out["after"]["commit"] == out["shrunk"] and out["after"]["path"] == str(tmp_path / "pulled")
    np.testing.assert_array_equal(np.asarray(out["after"]["states"], dtype=np.float32), expected)
    assert out["parquet"] == ["data/chunk-000/file-000.parquet", "meta/episodes/chunk-000/file-000.parquet",
                             "meta/tasks.parquet"]


@pytest.mark.slow
def test_a_dataset_push_uploads_the_dataset_alone_and_drops_what_it_no_longer_holds(hub_server, hub_env, tmp_path):
    """LeRobot uploads its whole folder: notes, a .env, and the parquet files an earlier push left
    on the Hub (which its loader reads beside the new ones) were all published."""
    repo = "alice/demos-only"
    out = run_client(
        MAKE_AND_PUSH_DATASET + READ_PULLED + textwrap.dedent("""
        from huggingface_hub import HfApi
        from ilflow_hub.errors import IlflowError
        api = HfApi()
        api.upload_file(path_or_fileobj=(root / "data/chunk-000/file-000.parquet").read_bytes(),
                        path_in_repo="data/chunk-000/file-001.parquet", repo_id=repo, repo_type="dataset")
        (root / "notes.txt").write_text("mine")
        (root / ".env").write_text("HF_TOKEN=secret")
        again = push_dataset(root, repo)
        (root / "meta" / "model.pkl").write_bytes(b"x")
        try:
            push_dataset(root, repo)
        except IlflowError as e:
            refused = str(e)
        pulled = read(pull_dataset(repo, root=sys.argv[4]))
        print(json.dumps(dict(commit=again.commit, refused=refused, pulled=pulled)))
        """),
        hub_env, tmp_path, str(tmp_path / "made"), repo, json.dumps(DATASET_STATES.tolist()), str(tmp_path / "pulled"),
    )
    server = hub_server.repo(repo, "dataset")
    files = sorted(server.commits[server.tags["v3.0"]].tree)
    assert server.tags["v3.0"] == out["commit"] == out["pulled"]["commit"]
    assert not {"notes.txt", ".env", "data/chunk-000/file-001.parquet"} & set(files), files
    assert {"README.md", "meta/info.json", "data/chunk-000/file-000.parquet"} <= set(files)
    assert out["refused"].endswith("refusing to push pickle-capable files (meta/model.pkl); a pull refuses them")
    np.testing.assert_array_equal(np.asarray(out["pulled"]["states"], dtype=np.float32), DATASET_STATES.reshape(-1, 3))


# ── nothing leaks to the public Hub ───────────────────────────────────

NETNS_PROGRAM = """
import json, socket, subprocess, sys, tempfile, threading
sys.path.insert(0, sys.argv[1])
from hubserver import HubServer

hits = []
def trap(port):  # huggingface.co resolves here inside the namespace: count who calls
    s = socket.socket(); s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    s.bind(("127.0.0.1", port)); s.listen()
    while True:
        conn, _ = s.accept(); hits.append(port); conn.close()
for port in (80, 443):
    threading.Thread(target=trap, args=(port,), daemon=True).start()

with HubServer(tempfile.mkdtemp()) as hub:
    env = {**json.loads(sys.argv[2]), "HF_ENDPOINT": hub.url}
    proc = subprocess.run([sys.executable, "-c", sys.argv[3], *sys.argv[4:]], env=env, capture_output=True, text=True)
print(json.dumps(dict(rc=proc.returncode, hits=hits, stdout=proc.stdout[-2000:], stderr=proc.stderr[-4000:])))
"""


def _netns_available() -> bool:
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return False
    probe = subprocess.run(["unshare", "-nm", "true"], capture_output=True)
    return probe.returncode == 0


@pytest.mark.slow
@pytest.mark.skipif(not _netns_available(), reason="needs `unshare -nm` (root) and `ip`")
def test_round_trips_in_a_loopback_only_network_namespace(hub_env, tmp_path):
    hosts = tmp_path / "hosts"
    hosts.write_text("127.0.0.1 localhost\n127.0.0.1 huggingface.co hub-ci.huggingface.co cdn-lfs.huggingface.co\n")
    folder = make_model(tmp_path / "model")
    client = "import json, sys\n" + textwrap.dedent(MAKE_AND_PUSH_DATASET) + textwrap.dedent("""
        from ilflow_hub.hub import pull_model, push_model
        model = pull_model(push_model(sys.argv[4], "alice/netns-model").repo_id)
        data = pull_dataset(repo)
        print(json.dumps([model.commit, data.commit, pushed.commit]))
        """)
    env = {k: v for k, v in hub_env.items() if k != "HF_ENDPOINT"}
    shell = 'mount --bind "$0" /etc/hosts && ip link set lo up && exec "$@"'
    proc = subprocess.run(
        ["unshare", "-nm", "sh", "-c", shell, str(hosts), sys.executable, "-c", NETNS_PROGRAM,
         str(TESTS), json.dumps(env), client,
         str(tmp_path / "made"), "alice/netns-demos", json.dumps(DATASET_STATES.tolist()), str(folder)],
        capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["hits"] == [], f"the client called the public Hub host:\n{result['stderr']}"
    assert result["rc"] == 0, result["stderr"]
    model_commit, data_commit, pushed_commit = json.loads(result["stdout"].strip().splitlines()[-1])
    assert data_commit == pushed_commit and len(model_commit) == 40


@pytest.mark.parametrize("ref", ["u/n@../../../../outside", "u/n@/etc", "u/n@a//b", "u/n@.git", "u/n@a/", "u/n@",
                                 "u/n@a/../b", "../n", "u/n@x y"])
def test_hub_refs_that_could_leave_the_cache_are_refused_before_any_request(ref):
    from ilflow_hub.hub import parse_ref

    with pytest.raises(IlflowError, match="no such file (or Hub id|or directory)"):
        parse_ref(ref)


@pytest.mark.parametrize("ref", ["u/n@main", "u/n@refs/pr/1", "u/n@v1.0.2", "u/n@" + "a" * 40, "name"])
def test_ordinary_hub_refs_parse(ref):
    from ilflow_hub.hub import parse_ref

    parsed = parse_ref(ref)
    assert parsed.repo_id and not parsed.is_local


# ── the commands, as `hf` orders and names things ─────────────────────

REPO_ROOT = TESTS.parent
PLACEHOLDER = re.compile(r"<[^<>\n]*>")  # `<this repo id>`, `<local dir>`: no pushed card may keep one


def ilflow(env: dict, cwd: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ilflow_hub.cli.main", *args], env=env, cwd=cwd,
                          capture_output=True, text=True, timeout=600)


def ok(proc: subprocess.CompletedProcess) -> dict:
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert "Traceback" not in proc.stderr
    return json.loads(proc.stdout)


def one_line_usage_error(proc: subprocess.CompletedProcess, *needles: str) -> str:
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 2 and len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    assert all(n in lines[0] for n in needles), lines[0]
    return lines[0]


def test_push_arguments_are_told_apart_by_what_exists(tmp_path, monkeypatch):
    from ilflow_hub.hub import push_target, with_revision

    monkeypatch.chdir(tmp_path)
    for d in ("reward", "alice/a", "alice/b"):
        (tmp_path / d).mkdir(parents=True)
    new, old = push_target("alice/flow@exp", "reward"), push_target("reward", "alice/flow")
    assert (new.repo_id, new.revision, new.path, new.old_order) == ("alice/flow", "exp", Path("reward"), False)
    assert (old.repo_id, old.revision, old.path, old.old_order) == ("alice/flow", None, Path("reward"), True)
    assert push_target("alice/a", "./alice/b").path == Path("alice/b")  # the way out of the ambiguity
    for args, message in ((("alice/a", "alice/b"), r"each a local directory and a Hub repo id: write the "
                                                   r"directory as \./alice/b"),
                          (("alice/flow", "missing"), "missing: no such directory"),
                          (("reward", "flow"), "'flow': not a Hub repo id"),
                          (("flow", "reward"), "'flow': not a Hub repo id"),
                          (("x", "y"), "neither 'x' nor 'y' is a local directory")):
        with pytest.raises(IlflowError, match=message):
            push_target(*args)
    assert with_revision("alice/flow", "exp") == with_revision("alice/flow@exp", "exp") == "alice/flow@exp"
    assert with_revision("alice/flow@exp", None) == "alice/flow@exp"
    with pytest.raises(IlflowError, match="names revision 'exp' and --revision says 'main'; give one"):
        with_revision("alice/flow@exp", "main")
    with pytest.raises(IlflowError, match="not a branch, tag or commit id"):
        with_revision("alice/flow", "../x")


@pytest.mark.slow
def test_model_push_and_pull_commands_follow_hf(hub_server, hub_env, tmp_path):
    """`reward push REPO PATH` (and the old PATH REPO, with a note), `--revision` beside `@rev`,
    `reward pull --local-dir`; the pushed card names the repo, the folder's own card is left alone."""
    reward = tmp_path / "reward"
    shutil.copytree(TESTS / "data" / "reward-format2-hopper", reward)
    local_card = (reward / "README.md").read_bytes()

    first = ok(ilflow(hub_env, tmp_path, "reward", "push", "alice/flow", "reward", "--json"))
    head = hub_server.head("alice/flow")
    assert first["commit"] == head and first["revision"] is None
    old = ilflow(hub_env, tmp_path, "reward", "push", "reward", "alice/flow-old", "--json")
    assert ok(old)["commit"] == hub_server.head("alice/flow-old")
    assert "`ilflow reward push PATH REPO` is now `ilflow reward push REPO PATH`" in old.stderr
    for d in ("alice/x", "alice/y"):  # both orders fit
        shutil.copytree(reward, tmp_path / d)
    one_line_usage_error(ilflow(hub_env, tmp_path, "reward", "push", "alice/x", "alice/y"),
                         "write the directory as ./alice/y")
    assert not {("model", "alice/x"), ("model", "alice/y")} & set(hub_server.repos)

    card = hub_server.file_bytes("alice/flow", "README.md").decode()
    assert "ilflow reward pull alice/flow --local-dir flow" in card and "--reward alice/flow " in card
    assert "from_pretrained('flow')" in card and "'.'" not in card and not PLACEHOLDER.findall(card)
    assert (reward / "README.md").read_bytes() == local_card, "the push rewrote the folder's own card"

    branch = ok(ilflow(hub_env, tmp_path, "reward", "push", "alice/flow", "reward", "--revision", "exp", "--json"))
    assert branch["commit"] == hub_server.head("alice/flow", revision="exp") != head
    assert "ilflow reward pull alice/flow@exp --local-dir flow" in hub_server.file_bytes(
        "alice/flow", "README.md", revision="exp").decode()
    one_line_usage_error(ilflow(hub_env, tmp_path, "reward", "push", "alice/flow@exp", "reward", "--revision", "v2"),
                         "alice/flow@exp and --revision v2 name two revisions")

    pulled = ok(ilflow(hub_env, tmp_path, "reward", "pull", "alice/flow", "--revision", "exp", "--local-dir",
                       "pulled", "--json"))
    assert pulled["path"] == "pulled" and pulled["commit"] == branch["commit"]  # the directory as given
    assert (tmp_path / "pulled" / "model.safetensors").read_bytes() == (reward / "model.safetensors").read_bytes()
    assert "alice/flow@exp" in (tmp_path / "pulled" / "README.md").read_text()
    again = ok(ilflow(hub_env, tmp_path, "reward", "pull", "alice/flow@exp", "--revision", "exp", "--local-dir",
                      "pulled", "--json"))  # updated in place, same pin
    assert again["commit"] == branch["commit"] and again["revision"] == "exp"
    offline = ok(ilflow({**hub_env, "HF_HUB_OFFLINE": "1"}, tmp_path, "reward", "pull", "alice/flow@exp",
                        "--local-dir", "pulled", "--json"))  # what the earlier pull left answers
    assert offline["commit"] == branch["commit"] and offline["path"] == "pulled"
    one_line_usage_error(ilflow(hub_env, tmp_path, "reward", "pull", "alice/flow@exp", "--revision", "main"),
                         "names revision 'exp' and --revision says 'main'")
    (tmp_path / "someones").mkdir()
    (tmp_path / "someones" / "notes.txt").write_text("mine")
    refused = ilflow(hub_env, tmp_path, "reward", "pull", "alice/flow", "--local-dir", "someones")
    assert refused.returncode == 1 and "is not an earlier pull" in refused.stderr
    assert sorted(p.name for p in (tmp_path / "someones").iterdir()) == ["notes.txt"]

    expert = tmp_path / "expert"
    shutil.copytree(REPO_ROOT / "ilflow_hub" / "experts" / "bundled" / "Pendulum-v1", expert)
    ok(ilflow(hub_env, tmp_path, "policy", "push", "alice/pendulum-expert", "expert", "--json"))
    policy = ok(ilflow(hub_env, tmp_path, "policy", "pull", "alice/pendulum-expert", "--local-dir", "pe", "--json"))
    assert policy["commit"] == hub_server.head("alice/pendulum-expert") and policy["env_id"] == "Pendulum-v1"
    card = (tmp_path / "pe" / "README.md").read_text()
    assert "ilflow policy pull alice/pendulum-expert --local-dir pendulum-expert" in card
    assert "evaluate_policy(policy, env" in card and not PLACEHOLDER.findall(card)


@pytest.mark.slow
def test_a_demo_set_carries_its_card_and_its_push_names_the_repo(hub_server, hub_env, tmp_path):
    from ilflow_hub.demos.collect import collect

    collect("Pendulum-v1", 2, tmp_path / "demos")
    on_disk = (tmp_path / "demos" / "README.md").read_text()
    assert "State-only demonstrations of **Pendulum-v1**" in on_disk and "More Information Needed" not in on_disk
    assert "ilflow reward train --dataset . --out ../Pendulum-v1-reward" in on_disk

    old = ilflow(hub_env, tmp_path, "demos", "push", "demos", "alice/demos", "--json")
    assert ok(old)["commit"] == hub_server.repo("alice/demos", "dataset").tags["v3.0"]
    assert "`ilflow demos push PATH REPO` is now `ilflow demos push REPO PATH`" in old.stderr
    one_line_usage_error(ilflow(hub_env, tmp_path, "demos", "push", "alice/demos@exp", "demos"),
                         "alice/demos@exp", "pushes to main")
    pushed = ok(ilflow(hub_env, tmp_path, "demos", "push", "alice/demos", "demos", "--json"))
    card = hub_server.file_bytes("alice/demos", "README.md", "dataset", revision="v3.0").decode()
    assert 'LeRobotDataset("alice/demos")' in card and "ilflow demos pull alice/demos --local-dir demos" in card
    assert "More Information Needed" not in card and "'.'" not in card and "root=" not in card
    pulled = ok(ilflow(hub_env, tmp_path, "demos", "pull", "alice/demos", "--revision", "v3.0", "--local-dir",
                       "pulled", "--json"))
    assert pulled["commit"] == pushed["commit"] and pulled["revision"] == "v3.0"
