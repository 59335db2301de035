"""Shared pytest fixtures."""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]

# ── Hub isolation ─────────────────────────────────────────────────────
#
# huggingface_hub and LeRobot read HF_* variables once, when first imported, so the
# defaults for in-process tests are set here, before any test module is collected:
# no network, and a throwaway cache instead of the user's ~/.cache/huggingface.
# Tests that need a Hub use the `hub_server` + `hub_env` fixtures and run the client
# in a subprocess that starts with `hub_env` as its environment.

_SESSION_HF_HOME = Path(tempfile.mkdtemp(prefix="ilflow-test-hf-home-"))
for _var in ("HF_ENDPOINT", "HF_TOKEN", "HF_HUB_CACHE", "HF_LEROBOT_HOME", "HUGGINGFACE_HUB_CACHE"):
    os.environ.pop(_var, None)
os.environ["HF_HUB_OFFLINE"] = "1"
os.environ["HF_HOME"] = str(_SESSION_HF_HOME)
os.environ["HF_HUB_DISABLE_TELEMETRY"] = "1"


def pytest_sessionfinish(session, exitstatus):
    shutil.rmtree(_SESSION_HF_HOME, ignore_errors=True)


# ── Order ─────────────────────────────────────────────────────────────
#
# The suite runs on two pytest-xdist workers, a file per worker in collection order
# (pyproject.toml: -n 2 --dist loadfile --no-loadscope-reorder). The two longest files go first,
# so that they run beside each other and beside the rest instead of one of them alone at the end.
LONGEST_FIRST = ("test_snippets.py", "test_bench.py")


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: the others keep their order


@pytest.fixture(autouse=True)
def _offline_hub(tmp_path_factory, monkeypatch):
    """Every test: Hub offline, and a fresh HF_HOME that subprocesses it starts inherit."""
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setenv("HF_HOME", str(tmp_path_factory.mktemp("hf_home")))


@pytest.fixture(scope="session")
def hub_server(tmp_path_factory):
    """A Hub-protocol server on 127.0.0.1 (tests/hubserver.py), one per test session.

    Tests may change ``hub_server.upload_mode`` (or use ``forced_upload_mode``) and
    inspect ``repos``, ``requests``, ``lfs_uploads``; ``errors`` must stay empty.
    """
    sys.path.insert(0, str(Path(__file__).parent))
    from hubserver import HubServer

    with HubServer(tmp_path_factory.mktemp("hubserver")) as server:
        yield server
    assert not server.errors, "hubserver raised:\n" + "\n".join(server.errors)


@pytest.fixture
def hub_env(hub_server, tmp_path_factory):
    """Environment for a subprocess that talks to `hub_server` with the real client.

    A fresh HF_HOME (so the Hub and LeRobot caches start empty), any token, no Xet
    (no local server can speak it) and no HF_HUB_OFFLINE.
    """
    env = dict(os.environ)
    env.pop("HF_HUB_OFFLINE", None)
    env.update(
        HF_ENDPOINT=hub_server.url,
        HF_TOKEN="hf_test_token",
        HF_HOME=str(tmp_path_factory.mktemp("hf_home")),
        HF_HUB_DISABLE_XET="1",
        HF_HUB_DISABLE_PROGRESS_BARS="1",
        PYTHONPATH=os.pathsep.join(p for p in (str(REPO_ROOT), env.get("PYTHONPATH")) if p),
    )
    return env


@pytest.fixture(scope="session")
def pendulum_reward(tmp_path_factory) -> Path:
    """A folder made once per test run: ``demos/`` (3 bundled-expert Pendulum-v1 episodes, seed 0) and
    ``reward/``, a flow reward fitted on them (2 epochs, no calibration episodes).

    The test modules that only need some valid demos and reward share this fit; one that changes
    either copies it first (``shutil.copytree``), so every module starts from the same files.
    """
    from ilflow_hub.demos.collect import collect
    from ilflow_hub.reward.fit import train_reward

    root = tmp_path_factory.mktemp("pendulum_reward")
    collect("Pendulum-v1", 3, root / "demos", seed=0)
    train_reward(str(root / "demos"), root / "reward", epochs=2, calibrate_expert="none")
    return root
