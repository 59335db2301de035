"""Share a bench report as a Hub dataset: ``ilflow bench report DIR --push REPO``.

What is uploaded is the report, not the runs: ``bench.json`` (every trial's curve, ``final``,
``best``, data and reward commits, the aggregates), ``bench.md``, the plots, the protocol
(``protocol.toml``), and a dataset card (``README.md``) that is ``bench.md`` under Hub metadata
with the command that reproduces it. Weights, checkpoints and replay buffers stay local.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

from ilflow_hub.errors import HubError, IlflowError
from ilflow_hub.hub.client import check_push_branch, hub_errors, is_offline
from ilflow_hub.hub.ref import Pushed, require_hub_id

REPORT_FILES = ("bench.json", "bench.md", "protocol.toml")  # required
CARD_FILE = "README.md"


def report_files(out: Path) -> tuple[list[str], dict]:
    """The files of ``out`` a push uploads (the report, the protocol and the plots bench.json names),
    and the report."""
    from ilflow_hub.jsonfile import read_json

    for name in REPORT_FILES:
        if not (out / name).is_file():
            raise IlflowError(f"{out / name}: no such file; run `ilflow bench report {out}` first")
    report = read_json(out / "bench.json", {"type": "object", "required": ["format", "trials"]},
                       nonfinite_ok=("$",))
    if report.get("format") != "ilflow-bench-report":
        raise IlflowError(f"{out / 'bench.json'}: not a bench report (format {report.get('format')!r})")
    plots = [name for name in (report.get("plots") or {}).values() if isinstance(name, str)]
    names = [*REPORT_FILES, *plots]
    for name in names:
        path = out / name
        # only plain files directly in out: a link could lead anywhere on this machine
        if Path(name).name != name or path.is_symlink() or not path.is_file():
            raise IlflowError(f"{path}: not a plain file in {out}; refusing to push it")
    return names, report


# an absolute path on this machine (``/home/alice/x/demos``, ``~/x``): not a URL's tail, not a ratio
_LOCAL_PATH = re.compile(r"(?<![\w.:/~])(?:/|~/)(?:[^\s/'\"`:,;()\[\]{}<>|]+/)*([^\s/'\"`:,;()\[\]{}<>|]+)")


def scrubbed(text: str, out: Path) -> str:
    """``text`` as it may be shared: the bench directory's own path as ``.``, any other absolute
    path on this machine (a protocol's local data, a failed trial's error) as ``…/NAME`` (its last
    component): a pushed report must not publish where its user keeps files."""
    for root in {str(out.resolve()), str(out.absolute())}:
        text = text.replace(root + "/", "./").replace(root, ".")
    return _LOCAL_PATH.sub(lambda m: f"…/{m.group(1)}", text)


def card_text(out: Path, report: dict, repo_id: str, revision: str | None = None) -> str:
    """The dataset card of ``report`` (``out``'s bench.json): Hub metadata, how to fetch and rerun
    it, then ``bench.md``."""
    envs = sorted({t["env"] for t in report["trials"] if isinstance(t, dict) and "env" in t})
    front = {"tags": ["ilflow-hub", "benchmark", "imitation-learning", "reinforcement-learning"],
             "pretty_name": f"ilflow bench: {report.get('name', out.name)}"}
    lines = [
        "---",
        *(f"{k}: {json.dumps(v)}" for k, v in front.items()),
        "---",
        "",
        f"Results of `ilflow bench` on {', '.join(envs) or 'no finished trial yet'}: `bench.json` holds every "
        "trial's curve, `final` and `best` with the data and reward commits; `bench.md` (below) the "
        "aggregates with 95% stratified bootstrap CIs; `protocol.toml` the grid.",
        "",
        "```bash",
        f"hf download {repo_id} --repo-type dataset"
        + ("" if revision in (None, "main") else f" --revision {revision}") + " --local-dir bench-report",
        "ilflow bench bench-report/protocol.toml --out bench/rerun   # run the same protocol yourself",
        "```",
        "",
        (out / "bench.md").read_text(),
    ]
    return scrubbed("\n".join(lines).rstrip() + "\n", out)


def push_report(out: str | Path, repo_id: str, *, revision: str | None = None, private: bool = False) -> Pushed:
    """Upload the bench report in ``out`` to the Hub dataset ``repo_id`` (created if missing).

    Args:
        out: a bench directory with ``bench.json`` and ``bench.md`` written.
        repo_id: ``user/name``.
        revision: the branch to commit to (created from ``main`` if missing); ``main`` if None.
        private: create the repo private (an existing repo keeps its visibility).

    Unchanged files are not sent again; every file is checked before any request.
    """
    out = Path(out)
    if not out.is_dir():
        raise IlflowError(f"{out}: not a bench directory (no such directory)")
    require_hub_id(repo_id)
    names, report = report_files(out)
    card = card_text(out, report, repo_id, revision)

    from huggingface_hub import CommitOperationAdd, HfApi

    def content(name: str):  # the text files with local paths taken out; the plots as they are
        if name in REPORT_FILES:
            return scrubbed((out / name).read_text(), out).encode()
        return str(out / name)

    operations = [CommitOperationAdd(path_in_repo=name, path_or_fileobj=content(name)) for name in names]
    operations.append(CommitOperationAdd(path_in_repo=CARD_FILE, path_or_fileobj=card.encode()))
    api = HfApi()
    with hub_errors(repo_id, kind="dataset", revision=revision, pushing=True):
        if is_offline():
            raise HubError(f"cannot push Hub dataset {repo_id}: the network is off (HF_HUB_OFFLINE=1)")
        url = api.create_repo(repo_id, repo_type="dataset", private=private, exist_ok=True)
        check_push_branch(api, repo_id, revision, repo_type="dataset")
        if revision not in (None, "main"):
            api.create_branch(repo_id, branch=revision, repo_type="dataset", exist_ok=True)
        commit = api.create_commit(repo_id, operations, repo_type="dataset", revision=revision,
                                   commit_message=f"Upload bench report {out.name} with ilflow-hub")
    return Pushed(repo_id=repo_id, commit=commit.oid, url=str(url), skipped=())
