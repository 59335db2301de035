"""Rerun recordings: files Rerun itself accepts, with the documented entities and the simulator's poses."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from ilflow_hub.errors import IlflowError
from ilflow_hub.viz.recording import RolloutRecorder
from ilflow_hub.viz.viewer import open_viewer, read_recording, rerun_binary

REPO_ROOT = Path(__file__).resolve().parents[1]

# env id → (episodes, max env steps per episode, bodies expected in the recording)
ENVS = {
    "InvertedPendulum-v5": (2, 50, {"world", "cart", "pole"}),
    "Pendulum-v1": (1, 40, {"pole"}),
    "Hopper-v5": (1, 40, {"torso", "thigh", "leg", "foot"}),
}


def _record(path: Path, env_id: str, episodes: int, steps: int) -> list[dict]:
    """Random-action rollouts of ``env_id`` into ``path``; returns what was logged, per episode."""
    env = gym.make(env_id)
    env.action_space.seed(0)
    logged = []
    with RolloutRecorder(path, env_id) as rec:
        for k in range(episodes):
            env.reset(seed=k)
            name = f"eval_000100/ep_{k}"
            rec.begin_episode(env, name)
            rewards, hs = [], []
            for t in range(1, steps + 1):
                _, reward, terminated, truncated, _ = env.step(env.action_space.sample())
                h = 0.01 * t
                rec.log_step(t, env, env_reward=reward, learned_reward=-2.0 * reward, h=h)
                rewards.append(reward)
                hs.append(h)
                if terminated or truncated:
                    break
            base = env.unwrapped
            final = base.data.geom_xpos.copy() if hasattr(base, "data") else np.array(base.state, dtype=float)
            logged.append({"name": name, "rewards": rewards, "h": hs, "final": final})
        rec.log_learning_curve(100, true_return=float(np.sum(rewards)), mean_h=None)
    env.close()
    return logged


def _rows(path: Path) -> dict[tuple[str, bool], dict[str, list]]:
    """Every chunk's columns read back with Rerun's reader, keyed by (entity path, static)."""
    from rerun.chunk import RrdReader

    rows: dict[tuple[str, bool], dict[str, list]] = {}
    for chunk in RrdReader(path).store().stream():
        columns = rows.setdefault((chunk.entity_path, chunk.is_static), {})
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            columns.setdefault(name, []).extend(batch.column(name).to_pylist())
    return rows


def _rotate(quat_xyzw: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vector ``v`` (3,) by the unit quaternion ``quat_xyzw`` (4,)."""
    q, w = np.asarray(quat_xyzw[:3]), quat_xyzw[3]
    return v + 2 * np.cross(q, np.cross(q, v) + w * v)


@pytest.fixture(scope="module")
def recordings(tmp_path_factory) -> dict[str, tuple[Path, list[dict]]]:
    out = {}
    for env_id, (episodes, steps, _) in ENVS.items():
        path = tmp_path_factory.mktemp(env_id) / "rollouts.rrd"
        out[env_id] = (path, _record(path, env_id, episodes, steps))
    return out


@pytest.mark.parametrize("env_id", list(ENVS))
def test_rerun_verifies_the_recording(recordings, env_id):
    binary = rerun_binary()
    if binary is None:
        pytest.skip("the rerun binary that ships with rerun-sdk is not installed")
    path, _ = recordings[env_id]
    result = subprocess.run([str(binary), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr


@pytest.mark.parametrize("env_id", list(ENVS))
def test_recording_holds_bodies_rewards_and_h(recordings, env_id):
    path, logged = recordings[env_id]
    entities = read_recording(path)
    bodies = ENVS[env_id][2]
    for episode in logged:
        root = f"/rollouts/{episode['name']}"
        for body in bodies:
            assert f"{root}/bodies/{body}" in entities
        for series in ("reward/env", "reward/learned", "h", "return/env", "return/learned"):
            assert f"{root}/{series}" in entities
    assert "/curves/true_return" in entities
    assert "/curves/mean_h" not in entities  # None values are skipped

    rows = _rows(path)
    for episode in logged:
        root = f"/rollouts/{episode['name']}"
        n = len(episode["rewards"])
        reward = rows[(f"{root}/reward/env", False)]
        assert reward["step"] == list(range(1, n + 1))
        np.testing.assert_allclose(np.ravel(reward["Scalars:scalars"]), episode["rewards"])
        learned = np.ravel(rows[(f"{root}/return/learned", False)]["Scalars:scalars"])
        np.testing.assert_allclose(learned, np.cumsum(-2.0 * np.array(episode["rewards"])))
        np.testing.assert_allclose(np.ravel(rows[(f"{root}/h", False)]["Scalars:scalars"]), episode["h"])
        for body in bodies:  # the reset state plus one pose per step
            assert rows[(f"{root}/bodies/{body}", False)]["step"] == list(range(n + 1))


@pytest.mark.parametrize("env_id", ["InvertedPendulum-v5", "Hopper-v5"])
def test_mujoco_geoms_sit_where_the_simulator_put_them(recordings, env_id):
    """Body pose (per step) composed with the geom's static offset gives MuJoCo's geom_xpos."""
    path, logged = recordings[env_id]
    model = gym.make(env_id).unwrapped.model
    rows = _rows(path)
    episode = logged[-1]
    root = f"/rollouts/{episode['name']}"
    checked = 0
    for g in range(model.ngeom):
        geom, body = model.geom(g).name, model.body(model.geom_bodyid[g]).name
        local = rows.get((f"{root}/bodies/{body}/{geom}", True))
        if local is None:  # planes are not drawn
            continue
        pose = rows[(f"{root}/bodies/{body}", False)]
        body_pos = np.ravel(pose["Transform3D:translation"][-1])
        body_quat = np.ravel(pose["Transform3D:quaternion"][-1])
        geom_pos = body_pos + _rotate(body_quat, np.ravel(local["Transform3D:translation"]))
        np.testing.assert_allclose(geom_pos, episode["final"][g], atol=1e-5)
        checked += 1
    assert checked == sum(model.geom_type[g] != 0 for g in range(model.ngeom))


def test_pendulum_rod_points_along_the_angle(recordings):
    path, logged = recordings["Pendulum-v1"]
    episode = logged[0]
    theta = episode["final"][0]
    pose = _rows(path)[(f"/rollouts/{episode['name']}/bodies/pole", False)]
    tip = _rotate(np.ravel(pose["Transform3D:quaternion"][-1]), np.array([0.0, 0.0, 1.0]))
    # Gymnasium's renderer draws the rod towards (-sin θ, cos θ); θ = 0 is upright.
    np.testing.assert_allclose(tip, [-np.sin(theta), 0.0, np.cos(theta)], atol=1e-5)


def test_episodes_of_a_round_stand_side_by_side(recordings):
    path, logged = recordings["InvertedPendulum-v5"]
    rows = _rows(path)
    offsets = [np.ravel(rows[(f"/rollouts/{e['name']}", True)]["Transform3D:translation"]) for e in logged]
    assert offsets[0][1] == 0.0 and offsets[1][1] > 0.0
    assert offsets[1][0] == 0.0 and offsets[1][2] == 0.0


def test_recording_carries_a_layout(recordings):
    from rerun.chunk import RrdReader

    path, _ = recordings["Hopper-v5"]
    reader = RrdReader(path)
    (blueprint,) = reader.blueprints()
    views = [
        kind
        for chunk in reader.store(store=blueprint).stream()
        if "ViewBlueprint:class_identifier" in (batch := chunk.to_record_batch()).schema.names
        for kinds in batch.column("ViewBlueprint:class_identifier").to_pylist()
        for kind in kinds
    ]
    # One round: its 3D view and three plots (reward, h, return); then one learning curve.
    assert sorted(views) == ["3D", "TimeSeries", "TimeSeries", "TimeSeries", "TimeSeries"]


def test_an_exception_mid_recording_leaves_nothing(tmp_path):
    env = gym.make("InvertedPendulum-v5")
    env.reset(seed=0)
    path = tmp_path / "rollouts.rrd"
    with pytest.raises(RuntimeError, match="boom"), RolloutRecorder(path, "InvertedPendulum-v5") as rec:
        rec.begin_episode(env, "ep_0")
        env.step(env.action_space.sample())
        rec.log_step(1, env, env_reward=1.0)
        raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_a_killed_process_leaves_no_recording(tmp_path):
    script = textwrap.dedent(
        """
        import os, sys
        import gymnasium as gym
        from ilflow_hub.viz.recording import RolloutRecorder
        env = gym.make("InvertedPendulum-v5")
        env.reset(seed=0)
        rec = RolloutRecorder(sys.argv[1], "InvertedPendulum-v5")
        rec.begin_episode(env, "ep_0")
        for t in range(1, 20):
            env.step(env.action_space.sample())
            rec.log_step(t, env, env_reward=1.0)
        os._exit(3)
        """
    )
    path = tmp_path / "rollouts.rrd"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO_ROOT), os.environ.get("PYTHONPATH")]))}
    result = subprocess.run([sys.executable, "-c", script, str(path)], env=env, capture_output=True, timeout=120)
    assert result.returncode == 3, result.stderr.decode()
    assert not path.exists()


def test_refuses_to_overwrite_unless_asked(tmp_path):
    path = tmp_path / "rollouts.rrd"
    path.write_bytes(b"old")
    with pytest.raises(IlflowError, match="already exists"):
        RolloutRecorder(path, "Pendulum-v1")
    RolloutRecorder(path, "Pendulum-v1", overwrite=True).close()
    assert read_recording(path) >= {"/rollouts"}


def test_log_step_needs_an_episode(tmp_path):
    rec = RolloutRecorder(tmp_path / "rollouts.rrd", "Pendulum-v1")
    with pytest.raises(IlflowError, match="begin_episode"):
        rec.log_step(1, gym.make("Pendulum-v1"), env_reward=0.0)
    rec.abort()
    assert list(tmp_path.iterdir()) == []


def test_reader_and_viewer_errors_are_one_line(tmp_path, monkeypatch):
    bad = tmp_path / "bad.rrd"
    bad.write_bytes(b"not a recording")
    with pytest.raises(IlflowError, match="not a readable Rerun recording"):
        read_recording(bad)
    with pytest.raises(IlflowError, match="has no rollouts.rrd"):
        read_recording(tmp_path)
    with pytest.raises(IlflowError, match="bad.rrd: not a readable Rerun recording"):  # before any viewer starts
        open_viewer(bad)
    headed = tmp_path / "headed.rrd"
    headed.write_bytes(b"RRF2" + bytes(8))
    monkeypatch.setattr(sys, "platform", "linux")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(IlflowError, match="no display"):
        open_viewer(headed)


def test_view_web_serves_the_viewer_page_without_a_display(recordings):
    """`ilflow view --web` on a headless machine: the bundled rerun serves its web viewer over HTTP."""
    import socket
    import subprocess
    import time
    import urllib.request

    def free_port() -> int:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            return s.getsockname()[1]

    path, _ = recordings["Pendulum-v1"]
    port, grpc = free_port(), free_port()
    from ilflow_hub.viz.viewer import serve_web

    server = serve_web(path, port=port, wait=False, grpc_port=grpc)  # the default: this machine only
    try:
        deadline, page = time.monotonic() + 60, None
        while time.monotonic() < deadline and page is None:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=2) as r:
                    page = r.read().decode("utf-8", "replace")
            except OSError:
                time.sleep(0.5)
        assert page is not None and "Rerun" in page and server.poll() is None
        # bound to loopback only: another address of this machine does not answer
        other = socket.gethostbyname(socket.gethostname())
        if not other.startswith("127."):
            with pytest.raises(OSError):
                socket.create_connection((other, port), timeout=2).close()
    finally:
        server.terminate()
        server.wait(timeout=30)
