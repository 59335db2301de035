"""Every fenced code block of the README and of the generated cards runs as written (issue 23, item 1).

``bash`` blocks run with bash, ``python`` blocks with this venv's python, ``json`` blocks are
parsed, a ``bibtex`` block must be one entry; the README's set-up block is what CI runs, so it is
checked against ``.ci/run`` rather than run (it installs). Budgets shrink only through the
variables the README documents (``ILFLOW_BUDGET_SCALE``, ``STEPS``); the Hub blocks talk to
tests/hubserver.py through ``HF_ENDPOINT`` and ``HF_TOKEN``. One small Pendulum-v1 chain (the
README's own pipeline) is built once and every later block reuses it.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
SMOKE = {"ILFLOW_BUDGET_SCALE": "0.01", "STEPS": "200"}  # what the README's test section documents
FENCE = re.compile(r"^```([\w+-]*)[^\n]*\n(.*?)^```[ \t]*$", re.M | re.S)
HUB_COMMAND = re.compile(r"\bilflow \w+ (push|pull)\b")


def code_blocks(text: str) -> list[tuple[str, str]]:
    """``(language, code)`` of every fenced block of a Markdown text, in order."""
    return FENCE.findall(text)


def readme_blocks() -> dict[str, list[tuple[str, str]]]:
    """The README's blocks by how they are checked: set-up (CI runs it), Hub, other shell, Python."""
    kinds: dict[str, list[tuple[str, str]]] = {"setup": [], "hub": [], "bash": [], "python": [], "other": []}
    for lang, code in code_blocks(README.read_text()):
        if lang == "bash" and "./install.sh" in code:
            kinds["setup"].append((lang, code))
        elif lang == "bash" and HUB_COMMAND.search(code):
            kinds["hub"].append((lang, code))
        elif lang in ("bash", "python"):
            kinds[lang].append((lang, code))
        else:
            kinds["other"].append((lang, code))
    return kinds


def smoke_env(**extra: str) -> dict[str, str]:
    """This test process's environment (offline Hub, throwaway HF_HOME) with the venv's ``ilflow``
    first on PATH and the documented smoke budgets."""
    env = dict(os.environ)
    env["PATH"] = os.pathsep.join([str(Path(sys.executable).parent), env.get("PATH", "")])
    env.update(SMOKE, **extra)
    return env


def run_block(lang: str, code: str, cwd: Path, env: dict[str, str]) -> None:
    """Run one block as written; a failure shows the block and the end of its output."""
    if lang == "json":
        json.loads(code)
        return
    if lang == "bibtex":
        assert re.fullmatch(r"\s*@\w+\{[^,]+,.*\}\s*", code, re.S), code
        return
    commands = {"bash": ["bash", "-euo", "pipefail", "-c", code], "python": [sys.executable, "-c", code]}
    assert lang in commands, f"a ```{lang} block, which this test cannot run:\n{code}"
    proc = subprocess.run(commands[lang], cwd=cwd, env=env, capture_output=True, text=True, timeout=1200)
    assert proc.returncode == 0, (f"this {lang} block failed in {cwd}:\n{code}\n--- stdout\n{proc.stdout[-3000:]}"
                                  f"\n--- stderr\n{proc.stderr[-6000:]}")


def run_card(card: Path, env: dict[str, str], *, only: set[str] | None = None) -> list[str]:
    """Run every block of the card ``card`` (or those in the languages ``only``) in its own folder,
    where a downloaded card sits; the languages of all its blocks."""
    blocks = code_blocks(card.read_text())
    assert blocks, f"{card} has no code blocks"
    for lang, code in blocks:
        if only is None or lang in only:
            run_block(lang, code, card.parent, env)
    return [lang for lang, _ in blocks]


@pytest.fixture(scope="module")
def chain(tmp_path_factory) -> Path:
    """The README's own pipeline (its non-Hub shell blocks, in order), run once at smoke budgets."""
    work = tmp_path_factory.mktemp("readme")
    for lang, code in readme_blocks()["bash"]:
        run_block(lang, code, work, smoke_env())
    return work


@pytest.fixture(scope="module")
def hub_smoke_env(hub_server, tmp_path_factory) -> dict[str, str]:
    """Like conftest's ``hub_env`` (a local Hub through HF_ENDPOINT, any token, a fresh HF_HOME), at smoke budgets."""
    env = smoke_env(HF_ENDPOINT=hub_server.url, HF_TOKEN="hf_test_token", HF_HUB_DISABLE_XET="1",
                    HF_HUB_DISABLE_PROGRESS_BARS="1", HF_HOME=str(tmp_path_factory.mktemp("hf_home")))
    env.pop("HF_HUB_OFFLINE", None)
    return env


@pytest.fixture(scope="module")
def shared(chain, hub_smoke_env) -> Path:
    """The README's Hub blocks, run once on the chain's outputs."""
    for lang, code in readme_blocks()["hub"]:
        run_block(lang, code, chain, hub_smoke_env)
    return chain


def test_the_readmes_set_up_commands_are_the_ones_ci_runs():
    (setup,) = readme_blocks()["setup"]
    commands = [line.split("#")[0].strip() for line in setup[1].splitlines() if line.split("#")[0].strip()]
    ci = [line.strip() for line in (REPO / ".ci" / "run").read_text().splitlines()
          if line.strip() and not line.startswith(("#", "set ", "cd "))]
    assert ci == [commands[1]], f".ci/run runs {ci}, the README's test command is {commands[1]!r}"
    assert commands[0].startswith("./install.sh && ") and "quickstart" in commands[0]
    assert "ILFLOW_BUDGET_SCALE=0.01" in README.read_text() and "STEPS=200" in README.read_text()


def test_every_readme_block_is_one_this_module_runs():
    kinds = readme_blocks()
    assert not kinds["other"], f"README blocks no test runs: {kinds['other']}"
    assert all(kinds[k] for k in ("setup", "hub", "bash", "python")), {k: len(v) for k, v in kinds.items()}


def test_the_readme_pipeline_runs_as_written(chain):
    assert (chain / "demos" / "meta" / "info.json").is_file() and (chain / "noisy-demos").is_dir()
    assert (chain / "reward" / "model.safetensors").is_file() and (chain / "reward" / "README.md").is_file()
    assert (chain / "run" / "best" / "model.safetensors").is_file()


def test_the_readme_python_blocks_run_as_written(chain):
    for lang, code in readme_blocks()["python"]:
        run_block(lang, code, chain, smoke_env())


def test_the_readme_hub_blocks_run_as_written(shared, hub_server):
    assert {"user/pendulum-demos", "user/pendulum-flow", "user/pendulum-policy"} <= {
        repo_id for (_, repo_id) in hub_server.repos}


def test_the_reward_cards_blocks_run_as_written(chain):
    assert run_card(chain / "reward" / "README.md", smoke_env()) == ["bash", "python", "python"]
    assert (chain / "Pendulum-v1-policy" / "best").is_dir()


def test_an_imitation_policys_card_blocks_run_as_written(chain):
    card = chain / "run" / "best" / "README.md"
    assert run_card(card, smoke_env(), only={"python", "json"}) == ["bash", "python", "json"]


def test_an_imitation_policys_card_evaluates_its_run_as_written(chain):
    run_card(chain / "run" / "best" / "README.md", smoke_env(), only={"bash"})


def test_an_experts_card_blocks_run_as_written(tmp_path):
    from ilflow_hub.policy import policy_card_text

    expert = tmp_path / "expert"
    shutil.copytree(REPO / "ilflow_hub" / "experts" / "bundled" / "Pendulum-v1", expert)
    (expert / "README.md").write_text(policy_card_text(json.loads((expert / "config.json").read_text())))
    assert run_card(expert / "README.md", smoke_env()) == ["bash", "python", "json"]  # an expert's
    assert (tmp_path / "Pendulum-v1-demos" / "meta" / "info.json").is_file()


def download_card(repo_id: str, env: dict[str, str], dest: Path, repo_type: str = "model") -> Path:
    """The README.md a push left in ``repo_id``, downloaded from the Hub as a user sees it, alone in ``dest``."""
    fetch = ("import sys; from huggingface_hub import hf_hub_download; "
             "print(hf_hub_download(sys.argv[1], 'README.md', repo_type=sys.argv[2], local_dir=sys.argv[3]))")
    proc = subprocess.run([sys.executable, "-c", fetch, repo_id, repo_type, str(dest)], env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return Path(proc.stdout.strip().splitlines()[-1])


def test_the_dataset_cards_blocks_run_as_written(shared, hub_smoke_env, tmp_path):
    """The card LeRobot's push wrote for the README's demos."""
    card = download_card("user/pendulum-demos", hub_smoke_env, tmp_path / "card", repo_type="dataset")
    assert run_card(card, hub_smoke_env) == ["python", "bash", "json", "bibtex"]
    assert (card.parent / "pendulum-demos" / "meta" / "info.json").is_file()  # its pull command
    assert (card.parent / "reward" / "model.safetensors").is_file()


def test_the_dataset_cards_blocks_run_as_written_on_disk(chain):
    """The card `demos collect` wrote into the README's demos, before any push."""
    assert run_card(chain / "demos" / "README.md", smoke_env()) == ["python", "bash", "json", "bibtex"]
    assert (chain / "Pendulum-v1-reward" / "model.safetensors").is_file()


def test_the_pushed_reward_cards_blocks_run_as_written(shared, hub_smoke_env, tmp_path):
    """The card `reward push` wrote for the README's reward: it pulls the reward, then trains on it."""
    card = download_card("user/pendulum-flow", hub_smoke_env, tmp_path / "card")
    assert run_card(card, hub_smoke_env) == ["bash", "python", "python"]
    assert (card.parent / "pendulum-flow" / "model.safetensors").is_file()
    assert json.loads((card.parent / "Pendulum-v1-policy" / "run.json").read_text())["reward"]["repo_id"] == \
        "user/pendulum-flow"


def test_the_pushed_policy_cards_blocks_run_as_written(shared, hub_smoke_env, tmp_path):
    """The card `policy push` wrote for the README's run: it pulls the policy and evaluates it."""
    card = download_card("user/pendulum-policy", hub_smoke_env, tmp_path / "card")
    assert run_card(card, hub_smoke_env) == ["bash", "python", "json"]
    assert (card.parent / "pendulum-policy" / "model.safetensors").is_file()
