"""The dataset card of a demo set: LeRobot's own card (``push_to_hub``'s template), filled
with what ``meta/ilflow.json`` records instead of "More Information Needed".

:func:`card_fields` returns the tags and the template fields LeRobot's
``create_lerobot_dataset_card`` fills (``dataset_description``, ``paper``,
``citation_bibtex``, ``url``), so the card stays LeRobot's format and the Hub viewer keeps
working. :func:`write_card` puts the card into the dataset folder when the set is written
(``demos collect``, ``demos convert``); the card a push uploads names the repo.
"""

from __future__ import annotations

from pathlib import Path

PAPER = ("IL-flOw: Imitation Learning from Observation using Normalizing Flows (Chang, Gamboa Higuera, Fujimoto, "
         "Meger, Dudek; NeurIPS 2021 Workshop on Robot Learning)")
CITATION = """@inproceedings{chang2021ilflow,
  title     = {IL-flOw: Imitation Learning from Observation using Normalizing Flows},
  author    = {Chang, Wei-Di and Gamboa Higuera, Juan Camilo and Fujimoto, Scott and Meger, David and Dudek, Gregory},
  booktitle = {NeurIPS 2021 Workshop on Robot Learning},
  year      = {2021}
}"""


def card_fields(meta: dict, repo_id: str | None = None) -> dict:
    """``tags`` and LeRobot card-template fields for the demo set whose ``meta/ilflow.json`` is ``meta``.

    Args:
        meta: the demo set's metadata (what :mod:`ilflow_hub.demos.spec` describes).
        repo_id: the Hub repo the card is pushed to (its blocks pull from there); None for
            the card on disk, whose blocks use its own folder.
    """
    env = meta.get("env") or {}
    env_id = env.get("id", "?")
    state_names = list(meta.get("state_names") or [])
    episodes = meta.get("episodes") or []
    transitions = sum(ep.get("transitions", 0) for ep in episodes)
    collection = meta.get("collection") or {}
    stats = meta.get("return_stats")
    noise = sorted({ep["action_noise"] for ep in episodes if ep.get("action_noise")})
    method = collection.get("method") or "unknown"
    lines = [
        f"State-only demonstrations of **{env_id}** for imitation learning from observation "
        "(states only: actions and rewards are kept for evaluation, never for learning), written by "
        "ilflow-hub.",
        "",
        f"- **Env:** `{env_id}` (gymnasium {env.get('gymnasium_version', '?')}, "
        f"time limit {env.get('max_episode_steps', '?')} steps)",
        f"- **Collected by:** {method}" + (f", policy `{collection['policy']}`" if collection.get("policy") else "")
        + (f" at commit `{collection['policy_commit']}`" if collection.get("policy_commit") else ""),
        f"- **Episodes:** {len(episodes)} ({transitions + len(episodes)} frames, "
        f"{transitions} transitions); reset seeds from {collection.get('seed', '?')}",
        f"- **State ({len(state_names)} dims):** {', '.join(state_names)}",
    ]
    if stats:
        lines.append(f"- **Env return:** {stats['mean']:.1f} ± {stats['std']:.1f} (min {stats['min']:.1f}, "
                     f"max {stats['max']:.1f}, {stats['count']} episodes)")
    if noise:
        lines.append(f"- **Action noise L:** {noise[0]:.3g}–{noise[-1]:.3g} (Gaussian, normalized action units)")
    lines += [
        "",
        "Load it with LeRobot, or train an IL-flOw reward on it:",
        "",
        "```python",
        "from lerobot.datasets.lerobot_dataset import LeRobotDataset",
        f'ds = LeRobotDataset("{repo_id}")' if repo_id else
        f'ds = LeRobotDataset("local/{env_id}-demos", root=".")  # this folder, or a path',
        "```",
        "",
        "```bash",
        *([f"ilflow demos pull {repo_id} --local-dir {repo_id.split('/')[-1]}  # pinned to the commit it resolved",
           f"ilflow reward train --dataset {repo_id} --out reward"] if repo_id else
          ["# in this folder; from elsewhere give --dataset its path or Hub id (user/name[@revision])",
           f"ilflow reward train --dataset . --out ../{env_id}-reward"]),
        "```",
    ]
    tags = ["imitation-learning", "state-only", "learning-from-observation", "ilflow-hub", env_id]
    return {"tags": tags, "dataset_description": "\n".join(lines), "paper": PAPER, "citation_bibtex": CITATION,
            "url": "made with ilflow-hub (`ilflow demos info` prints these facts from `meta/ilflow.json`)"}


def _meta(root: Path) -> dict:
    from ilflow_hub.demos.spec import META_FILE, schema
    from ilflow_hub.jsonfile import read_json

    return read_json(root / META_FILE, schema())


def write_card(root) -> Path:
    """Write the card of the demo set at ``root`` (from its metadata files), as LeRobot's push would
    (its template, its info block), to ``root/README.md``."""
    from lerobot.datasets.io_utils import load_info
    from lerobot.datasets.utils import create_lerobot_dataset_card

    root = Path(root)
    fields = card_fields(_meta(root))
    card = create_lerobot_dataset_card(tags=fields.pop("tags"), dataset_info=load_info(root), license="apache-2.0",
                                       **fields)
    path = root / "README.md"
    path.write_text(str(card))
    return path


def push_demos(root, repo_id: str, *, private: bool = False):
    """Push the demo set at ``root`` with LeRobot's own push and a card filled from its metadata."""
    from ilflow_hub.hub import push_dataset

    return push_dataset(root, repo_id, private=private, card=card_fields(_meta(Path(root)), repo_id))
