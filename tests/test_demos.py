"""State-only demo sets: convert → LeRobot dataset → LeRobot's loader, spec checks, bad input."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from inprocess import run_ilflow

from ilflow_hub.demos.convert import convert
from ilflow_hub.demos.dataset import Episode, read_local, write_demos
from ilflow_hub.demos.spec import dataset_violations
from ilflow_hub.errors import IlflowError

ENV = "InvertedPendulum-v5"  # 4-dim states, cheap to build


def run_cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return run_ilflow(args, cwd=cwd, timeout=300)


def assert_one_line_error(proc: subprocess.CompletedProcess, *needles: str) -> None:
    assert proc.returncode != 0, proc.stdout
    assert "Traceback" not in proc.stderr, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]


def lerobot_states(root: Path) -> np.ndarray:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("local/test", root=root, video_backend="pyav")
    return np.asarray(ds.hf_dataset.with_format("numpy")["observation.state"])


@pytest.fixture(scope="module")
def small_npz(tmp_path_factory) -> tuple[Path, np.ndarray]:
    rng = np.random.default_rng(0)
    obs = rng.standard_normal((3, 21, 4)).astype(np.float32)
    path = tmp_path_factory.mktemp("npz") / "demos.npz"
    np.savez(path, observations=obs, rewards=np.ones((3, 20), np.float32), terminated=np.array([False, True, False]))
    return path, obs


@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory, small_npz) -> Path:
    out = tmp_path_factory.mktemp("ds") / "demos"
    convert(small_npz[0], "npz", ENV, out)
    return out


def test_converted_dataset_loads_in_lerobot_bit_exact(small_npz, small_dataset):
    _, obs = small_npz
    states = lerobot_states(small_dataset)
    assert states.dtype == np.float32
    np.testing.assert_array_equal(states.view(np.uint32), obs.reshape(-1, 4).view(np.uint32))
    info = json.loads((small_dataset / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0"
    assert info["total_episodes"] == 3 and info["total_frames"] == 63
    assert info["features"]["observation.state"]["names"][1] == "pole_angle"
    assert dataset_violations(small_dataset) == []


def test_read_back_keeps_episodes_and_metadata(small_dataset):
    demos = read_local(small_dataset)
    assert demos.env_id == ENV and len(demos.episodes) == 3
    assert [ep.terminated for ep in demos.episodes] == [False, True, False]
    assert [ep.env_return for ep in demos.episodes] == [20.0, 20.0, 20.0]
    s, s_next = demos.transitions()
    assert s.shape == s_next.shape == (60, 4)
    np.testing.assert_array_equal(s[1], s_next[0])


def test_flat_layout_with_episode_ends_and_flat_rewards(tmp_path):
    rng = np.random.default_rng(1)
    obs = rng.standard_normal((5 + 8, 4)).astype(np.float32)
    path = tmp_path / "flat.npz"
    np.savez(path, observations=obs, episode_ends=np.array([5, 13]), rewards=np.arange(11, dtype=np.float32),
             actions=np.zeros((11, 1), np.float32))
    out = convert(path, "npz", ENV, tmp_path / "out")
    demos = read_local(out)
    assert [ep.transitions for ep in demos.episodes] == [4, 7]
    assert demos.episodes[1].env_return == pytest.approx(sum(range(4, 11)))
    np.testing.assert_array_equal(lerobot_states(out), obs)


def test_firl_tensor_has_no_start_state(tmp_path):
    import torch

    data = torch.randn(2, 10, 4)
    torch.save(data, tmp_path / "expert.pt")
    out = convert(tmp_path / "expert.pt", "firl", ENV, tmp_path / "out")
    demos = read_local(out)
    assert [ep.transitions for ep in demos.episodes] == [9, 9]
    np.testing.assert_array_equal(demos.episodes[1].states, data[1].numpy())


def test_minari_dataset_converts_bit_exact(tmp_path, monkeypatch):
    """A dataset written by Minari's own API (arrow backend), read by Minari, converted, read by LeRobot."""
    minari = pytest.importorskip("minari")
    import gymnasium as gym
    from minari.data_collector import EpisodeBuffer

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    env = gym.make(ENV)
    env.action_space.seed(0)
    buffers, states = [], []
    for ep in range(3):
        obs, _ = env.reset(seed=ep)
        obs_list, actions, rewards, terminated = [obs], [], [], False
        for _ in range(30):
            action = env.action_space.sample()
            obs, reward, terminated, truncated, _ = env.step(action)
            obs_list.append(obs)
            actions.append(action)
            rewards.append(reward)
            if terminated or truncated:
                break
        n = len(actions)
        buffers.append(EpisodeBuffer(id=ep, seed=ep, observations=np.asarray(obs_list), actions=np.asarray(actions),
                                     rewards=np.asarray(rewards), terminations=np.r_[np.zeros(n - 1, bool), [terminated]],
                                     truncations=np.r_[np.zeros(n - 1, bool), [not terminated]], infos={}))
        states.append(np.asarray(obs_list, np.float32))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # Minari asks for a description and an eval env
        minari.create_dataset_from_buffers("ip/random-v0", buffers, env=env, algorithm_name="random",
                                           author="test", author_email="test@example.com", code_permalink="none",
                                           data_format="arrow")
    out = convert("ip/random-v0", "minari", ENV, tmp_path / "out")
    np.testing.assert_array_equal(lerobot_states(out), np.concatenate(states))
    demos = read_local(out)
    assert [ep.transitions for ep in demos.episodes] == [len(x) - 1 for x in states]
    assert dataset_violations(out) == []
    with pytest.raises(IlflowError, match="not available locally") as refused:
        convert("ip/missing-v0", "minari", ENV, tmp_path / "out2")
    assert "download=True" not in str(refused.value)  # Minari's advice cannot work offline
    assert not (tmp_path / "out2").exists()


def test_minari_data_collector_dataset_keeps_namespace_and_seeds(tmp_path, monkeypatch):
    """The usual way to make a Minari dataset (DataCollector, hdf5): `[minari]` can create it, and the
    conversion keeps the full dataset id and each episode's reset seed."""
    minari = pytest.importorskip("minari")
    import gymnasium as gym
    from minari import DataCollector

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    env = DataCollector(gym.make(ENV))
    env.action_space.seed(0)
    seeds, states = [41, 7, 1234], []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        trajectory = [obs]
        for _ in range(25):
            obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
            trajectory.append(obs)
            if terminated or truncated:
                break
        states.append(np.asarray(trajectory, np.float32))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        env.create_dataset("lab-name/pendulum-random-v0", algorithm_name="random", author="test",
                           author_email="test@example.com", code_permalink="none")
    assert minari.load_dataset("lab-name/pendulum-random-v0").storage.metadata["data_format"] == "hdf5"
    out = convert("lab-name/pendulum-random-v0", "minari", ENV, tmp_path / "out")
    demos = read_local(out)
    assert [ep.seed for ep in demos.episodes] == seeds
    np.testing.assert_array_equal(lerobot_states(out), np.concatenate(states))
    collection = demos.meta["collection"]
    assert collection["source_format"] == "minari"
    assert collection["source_dataset"]["id"] == "lab-name/pendulum-random-v0"
    assert collection["source_dataset"]["env"] == ENV and collection["source_dataset"]["algorithm"] == "random"


@pytest.mark.slow
def test_cli_converts_40_episodes_of_1001_frames_bit_exact(tmp_path):
    rng = np.random.default_rng(2)
    obs = rng.standard_normal((40, 1001, 4)).astype(np.float32)
    np.savez(tmp_path / "big.npz", observations=obs)
    proc = run_cli("demos", "convert", "big.npz", "--from", "npz", "--env", ENV, "--out", "big", "--json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    assert result["episodes"] == 40 and result["frames"] == 40040
    np.testing.assert_array_equal(lerobot_states(tmp_path / "big").view(np.uint32), obs.reshape(-1, 4).view(np.uint32))
    proc = run_cli("demos", "validate", "big", cwd=tmp_path)
    assert proc.returncode == 0 and "conforms" in proc.stdout, proc.stderr
    assert "torchcodec" not in proc.stderr and "Traceback" not in proc.stderr


# ── bad input: one line, non-zero exit, nothing left behind ─────────────────


def _npz(tmp_path: Path, **arrays) -> Path:
    path = tmp_path / "bad.npz"
    np.savez(path, **arrays)
    return path


def _good_obs(episodes=2, frames=6):
    return np.random.default_rng(3).standard_normal((episodes, frames, 4)).astype(np.float32)


@pytest.mark.parametrize(
    ("make", "needle"),
    [
        (lambda p: p / "missing.npz", "no such file"),
        (lambda p: _write(p / "c.npz", b"PK\x03\x04 definitely not a zip"), "not a readable .npz"),
        (lambda p: _truncated(_npz(p, observations=_good_obs(4, 200))), "not a readable .npz"),
        (lambda p: _npz(p, observations=np.zeros((2, 3, 4, 1), np.float32)), "rank 4"),
        (lambda p: _npz(p, observations=np.zeros(7, np.float32)), "rank 1"),
        (lambda p: _npz(p, observations=_with_nan(_good_obs())), "not finite"),
        (lambda p: _npz(p, observations=np.zeros((2, 1, 4), np.float32)), "at least 2 states"),
        (lambda p: _npz(p, observations=np.zeros((0, 5, 4), np.float32)), "no frames"),
        (lambda p: _npz(p, observations=np.zeros((6, 4), np.float32), episode_ends=np.array([3, 4, 6])), "at least 2"),
        (lambda p: _npz(p, observations=_good_obs()[..., :3]), "3 dimensions"),
        (lambda p: _npz(p, observations=_good_obs(), rewards=np.zeros((2, 6))), "one entry per transition"),
        (lambda p: _npz(p, observations=_good_obs(), obs=_good_obs()), "unknown keys"),
        (lambda p: _npz(p, observations=np.array([{"a": 1}], dtype=object)), "pickled"),
    ],
    ids=["missing", "corrupt", "truncated", "rank4", "rank1", "nan", "one-frame", "empty", "flat-one-frame",
         "wrong-dim", "rewards-per-frame", "unknown-key", "pickle"],
)
def test_bad_npz_gives_one_line_error_and_no_output(tmp_path, make, needle):
    src = make(tmp_path)
    proc = run_cli("demos", "convert", str(src), "--from", "npz", "--env", ENV, "--out", str(tmp_path / "out"))
    assert_one_line_error(proc, needle)
    assert not (tmp_path / "out").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out")], "temporary output left behind"


def _write(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


def _truncated(path: Path) -> Path:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    return path


def _with_nan(obs: np.ndarray) -> np.ndarray:
    obs[1, 3, 2] = np.nan
    return obs


def test_firl_pickle_is_refused(tmp_path):
    import pickle

    (tmp_path / "evil.pt").write_bytes(pickle.dumps({"states": [1, 2, 3]}))
    proc = run_cli("demos", "convert", str(tmp_path / "evil.pt"), "--from", "firl", "--env", ENV, "--out", "o",
                   cwd=tmp_path)
    assert_one_line_error(proc, "evil.pt")
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("garbage", [b"hello world", b"\x80\x02}q\x00.", b"PK\x03\x04garbage", bytes(range(256))])
def test_a_file_that_is_no_torch_file_is_one_line(tmp_path, garbage):
    """torch's restricted unpickler fails on garbage with KeyError, IndexError and others: each is one line."""
    from ilflow_hub.pickles import load_weights_only

    with pytest.raises(IlflowError, match=r"expert.pt: (not a readable torch file|holds pickled objects)"):
        load_weights_only(garbage, "expert.pt")


def test_unknown_env_and_format(tmp_path, small_npz):
    proc = run_cli("demos", "convert", str(small_npz[0]), "--from", "npz", "--env", "NoSuchEnv-v0", "--out", "o",
                   cwd=tmp_path)
    assert_one_line_error(proc, "NoSuchEnv-v0")
    proc = run_cli("demos", "convert", str(small_npz[0]), "--from", "csv", "--env", ENV, "--out", "o", cwd=tmp_path)
    assert_one_line_error(proc, "unknown format 'csv'")


def test_existing_output_is_not_overwritten(tmp_path, small_npz):
    (tmp_path / "o").mkdir()
    proc = run_cli("demos", "convert", str(small_npz[0]), "--from", "npz", "--env", ENV, "--out", "o", cwd=tmp_path)
    assert_one_line_error(proc, "already exists")


# ── validate names each problem in a broken dataset ──────────────────────────


def _copy(src: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(src, dst)
    return dst


def _break_parquet_truncate(root: Path) -> None:
    f = root / "data" / "chunk-000" / "file-000.parquet"
    f.write_bytes(f.read_bytes()[:200])


def _break_version(root: Path) -> None:
    info = json.loads((root / "meta" / "info.json").read_text())
    info["codebase_version"] = "v2.1"
    (root / "meta" / "info.json").write_text(json.dumps(info))


def _break_nan_state(root: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    f = root / "data" / "chunk-000" / "file-000.parquet"
    table = pq.read_table(f)
    states = np.stack(table.column("observation.state").to_numpy(zero_copy_only=False)).astype(np.float32)
    states[7, 1] = np.inf
    col = pa.FixedSizeListArray.from_arrays(pa.array(states.reshape(-1)), 4) if pa.types.is_fixed_size_list(
        table.schema.field("observation.state").type) else pa.array(list(states), type=table.schema.field("observation.state").type)
    table = table.set_column(table.column_names.index("observation.state"), "observation.state", col)
    pq.write_table(table, f)


def _break_meta_missing(root: Path) -> None:
    (root / "meta" / "ilflow.json").unlink()


def _break_meta_count(root: Path) -> None:
    meta = json.loads((root / "meta" / "ilflow.json").read_text())
    meta["episodes"][1]["transitions"] = 5
    meta["spec"] = "something-else"
    (root / "meta" / "ilflow.json").write_text(json.dumps(meta))


def _break_meta_newer(root: Path) -> None:
    meta = json.loads((root / "meta" / "ilflow.json").read_text())
    meta["spec_version"] = "2.0"
    (root / "meta" / "ilflow.json").write_text(json.dumps(meta))


@pytest.mark.parametrize(
    ("breaker", "needles"),
    [
        (_break_parquet_truncate, ["file-000.parquet", "corrupt or truncated"]),
        (_break_version, ["codebase_version is 'v2.1'"]),
        (_break_nan_state, ["not finite", "episode 0 frame 7"]),
        (_break_meta_missing, ["meta/ilflow.json is missing"]),
        (_break_meta_count, ["'ilflow-state-only-demos' was expected"]),
        (_break_meta_newer, ["newer than this ilflow-hub"]),
    ],
    ids=["truncated-parquet", "codebase-version", "inf-state", "no-extra-metadata", "bad-metadata", "newer-spec"],
)
def test_validate_names_the_problem(tmp_path, small_dataset, breaker, needles):
    root = _copy(small_dataset, tmp_path / "broken")
    breaker(root)
    proc = run_cli("demos", "validate", str(root))
    assert proc.returncode == 1 and "Traceback" not in proc.stderr, proc.stderr
    for needle in needles:
        assert needle in proc.stderr, proc.stderr
    # loading it is the same one-line error
    assert_one_line_error(run_cli("demos", "info", str(root)), needles[0])


def test_validate_lists_every_violation(tmp_path, small_dataset):
    root = _copy(small_dataset, tmp_path / "broken")
    _break_meta_count(root)
    meta = json.loads((root / "meta" / "ilflow.json").read_text())
    meta["spec"] = "ilflow-state-only-demos"
    (root / "meta" / "ilflow.json").write_text(json.dumps(meta))
    info = json.loads((root / "meta" / "info.json").read_text())
    info["total_frames"] = 1
    (root / "meta" / "info.json").write_text(json.dumps(info))
    proc = run_cli("demos", "validate", str(root), "--json")
    result = json.loads(proc.stdout)
    assert not result["ok"] and len(result["violations"]) == 2, result
    assert any("total_frames" in v for v in result["violations"])
    assert any("says 5 transitions" in v for v in result["violations"])


def test_write_demos_refuses_bad_episodes_before_writing(tmp_path):
    with pytest.raises(IlflowError, match="not finite"):
        write_demos(tmp_path / "o", ENV, [Episode(states=np.full((3, 4), np.nan, np.float32))], {"method": "other"})
    assert not (tmp_path / "o").exists()


# ── the CLI through the local Hub server ──────────────────────────────────────


@pytest.mark.slow
def test_cli_push_pull_round_trip_is_byte_identical_and_pinned(hub_server, hub_env, small_dataset, tmp_path):
    def cli(*args):
        return subprocess.run([sys.executable, "-m", "ilflow_hub.cli.main", *args], capture_output=True, text=True,
                              env=hub_env, cwd=tmp_path, timeout=300)

    proc = cli("demos", "push", str(small_dataset), "alice/ip-demos", "--json")
    assert proc.returncode == 0, proc.stderr
    pushed = json.loads(proc.stdout)
    # the dataset card, read with huggingface_hub's own API: LeRobot's card, with our facts in it
    code = ("import json; from huggingface_hub import DatasetCard; c = DatasetCard.load('alice/ip-demos'); "
            "print(json.dumps({'tags': c.data.tags, 'text': c.text}))")
    card = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=hub_env, cwd=tmp_path,
                          timeout=120)
    assert card.returncode == 0, card.stderr
    card = json.loads(card.stdout)
    assert {"LeRobot", "imitation-learning", "state-only", "InvertedPendulum-v5"} <= set(card["tags"])
    description = card["text"].split("## Dataset Description")[1].split("## Dataset Structure")[0]
    assert "InvertedPendulum-v5" in description and "Env return:" in description and "Episodes:" in description
    assert "More Information Needed" not in description and "LeRobotDataset(\"alice/ip-demos\")" in description
    proc = cli("demos", "pull", "alice/ip-demos", "--local-dir", "pulled", "--json")
    assert proc.returncode == 0, proc.stderr
    pulled = json.loads(proc.stdout)
    old_name = cli("demos", "pull", "alice/ip-demos", "--out", "pulled-old", "--json")  # the old spelling, one release
    assert old_name.returncode == 0 and "--local-dir" in old_name.stderr, old_name.stderr
    assert json.loads(old_name.stdout)["commit"] == pulled["commit"]
    assert pulled["commit"] == pushed["commit"] and len(pulled["commit"]) == 40
    for f in sorted(small_dataset.rglob("*")):
        if f.is_file() and f.name != "README.md":  # the card: the one on disk uses its folder, the pushed one the repo
            rel = f.relative_to(small_dataset)
            assert (tmp_path / "pulled" / rel).read_bytes() == f.read_bytes(), rel
    assert "ilflow reward train --dataset . " in (small_dataset / "README.md").read_text()  # `demos convert` wrote it
    assert "ilflow demos pull alice/ip-demos " in (tmp_path / "pulled" / "README.md").read_text()
    # info on the Hub id records the revision it resolved
    proc = cli("demos", "info", "alice/ip-demos", "--json")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["commit"] == pushed["commit"]
    proc = cli("demos", "validate", f"alice/ip-demos@{pushed['commit']}")
    assert proc.returncode == 0, proc.stderr
    assert_one_line_error(cli("demos", "pull", "alice/no-such-demos"), "alice/no-such-demos", "not found")


def test_unknown_hub_dataset_offline_is_one_line(tmp_path):
    assert_one_line_error(run_cli("demos", "info", "alice/never-pulled", cwd=tmp_path), "alice/never-pulled")


def test_shipped_spec_example_conforms_and_loads():
    root = Path(__file__).resolve().parents[1] / "datasets_spec" / "example"
    assert dataset_violations(root) == []
    demos = read_local(root)
    assert demos.env_id == "Pendulum-v1" and [ep.transitions for ep in demos.episodes] == [200, 200]
    np.testing.assert_array_equal(lerobot_states(root), np.concatenate([ep.states for ep in demos.episodes]))


def _damage(root: Path, how: str) -> str:
    """Damage a copy of a demo set; returns the file the error must name."""
    if how == "no episode index":
        shutil.rmtree(root / "meta" / "episodes")
        return "meta/episodes"
    if how == "truncated episode index":
        f = next((root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
        f.write_bytes(f.read_bytes()[:100])
        return "meta/episodes/chunk-000/file-000.parquet"
    stats = json.loads((root / "meta" / "stats.json").read_text())
    stats["observation.state"]["mean"] = stats["observation.state"]["mean"][:2]
    (root / "meta" / "stats.json").write_text(json.dumps(stats))
    return "meta/stats.json"


@pytest.mark.parametrize("how", ["no episode index", "truncated episode index", "stats of the wrong shape"])
@pytest.mark.slow
def test_damaged_local_dataset_is_an_error_and_never_a_hub_request(small_dataset, tmp_path, hub_server, hub_env, how):
    root = tmp_path / "demos"
    shutil.copytree(small_dataset, root)
    culprit = _damage(root, how)
    before = {p.relative_to(root): p.read_bytes() for p in root.rglob("*") if p.is_file()}
    mark = len(hub_server.requests)

    def cli(*args):
        return subprocess.run([sys.executable, "-m", "ilflow_hub.cli.main", *args], capture_output=True, text=True,
                              env=hub_env, cwd=tmp_path, timeout=300)

    proc = cli("demos", "validate", "demos")
    assert proc.returncode == 1 and culprit in proc.stdout + proc.stderr and "Traceback" not in proc.stderr
    for args in (("demos", "info", "demos"), ("reward", "train", "--dataset", "demos", "--out", "r", "--epochs", "1")):
        assert_one_line_error(cli(*args), culprit)
    assert not (tmp_path / "r").exists()
    assert hub_server.requests_since(mark) == [], [r.path for r in hub_server.requests_since(mark)]
    after = {p.relative_to(root): p.read_bytes() for p in root.rglob("*") if p.is_file()}
    assert after == before  # nothing fetched into it, nothing replaced
