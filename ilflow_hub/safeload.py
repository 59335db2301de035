"""The one artifact check: read a ``model.safetensors`` + ``config.json`` folder without
running anything from it.

Reward models (:mod:`ilflow_hub.reward.model`) and policies (:mod:`ilflow_hub.policy`)
are both such folders. :func:`open_artifact` refuses pickle-capable files, reads the JSON,
checks its ``format`` and ``format_version``, and loads the safetensors;
:func:`check_tensors` compares the tensors with what the config implies (names, shapes,
finite values). Every failure is one :class:`~ilflow_hub.errors.IlflowError` line that
names the file.
"""

from __future__ import annotations

import json
from pathlib import Path

from ilflow_hub.errors import IlflowError
from ilflow_hub.pickles import is_pickle_capable

MODEL_FILE, CONFIG_FILE = "model.safetensors", "config.json"


def _refuse_pickle(path: Path) -> None:
    """Refuse a file whose first bytes are a pickle protocol header or a zip (torch.save)."""
    with open(path, "rb") as f:
        head = f.read(8)
    if head[:1] == b"\x80" or head[:2] == b"PK":
        raise IlflowError(f"{path}: is a pickle/torch file; ilflow never unpickles, convert it to safetensors")


def open_artifact(directory: str | Path, *, what: str, fmt: str, version: int,
                  config_name: str = CONFIG_FILE) -> tuple[Path, dict, dict]:
    """Read the artifact folder ``directory``: ``(directory, config, tensors)``.

    Args:
        directory: the folder.
        what: how errors name it ("policy", "reward model").
        fmt: the ``format`` its config file must declare.
        version: the newest ``format_version`` this release reads.
        config_name: the JSON file holding ilflow's config (``config.json``; reward
            artifacts from format 2 on keep theirs in ``ilflow_reward.json``).
    """
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    directory = Path(directory)
    if directory.is_file():
        _refuse_pickle(directory)
        raise IlflowError(f"{directory}: a {what} is a directory with {MODEL_FILE} and {CONFIG_FILE}, not a file")
    if not directory.is_dir():
        raise IlflowError(f"{directory}: no such {what} directory")
    pickles = sorted(p.name for p in directory.iterdir() if is_pickle_capable(p.name))
    if pickles:
        raise IlflowError(f"{directory}: holds {', '.join(pickles)}: pickle files are refused (a {what} is "
                          f"{MODEL_FILE} + {CONFIG_FILE}; convert to safetensors)")
    config_file, model_file = directory / config_name, directory / MODEL_FILE
    try:
        config = json.loads(config_file.read_text())
    except FileNotFoundError as e:
        raise IlflowError(f"{directory}: missing {config_name}") from e
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise IlflowError(f"{config_file}: not valid JSON ({e})") from e
    if not isinstance(config, dict):
        raise IlflowError(f"{config_file}: not a JSON object")
    if config.get("format") != fmt:
        raise IlflowError(f"{config_file}: not an {fmt} config (format {config.get('format')!r})")
    found_version = config.get("format_version")
    if not isinstance(found_version, int) or isinstance(found_version, bool) or found_version < 1:
        raise IlflowError(f"{config_file}: format_version {found_version!r} is not a positive integer")
    if found_version > version:
        raise IlflowError(f"{config_file}: format_version {found_version} is newer than this ilflow-hub reads "
                          f"({version}); upgrade ilflow-hub")
    if not model_file.is_file():
        raise IlflowError(f"{directory}: missing {MODEL_FILE}")
    _refuse_pickle(model_file)
    try:
        tensors = load_file(str(model_file))
    except (SafetensorError, OSError, ValueError) as e:
        raise IlflowError(f"{model_file}: corrupt safetensors file ({e})") from e
    return directory, config, tensors


def check_tensors(model_file: Path, tensors: dict, expected: dict[str, tuple], config_name: str = CONFIG_FILE) -> None:
    """Refuse ``tensors`` unless their names and shapes are ``expected`` and all values are finite."""
    import torch

    found = {k: tuple(v.shape) for k, v in tensors.items()}
    if found != expected:
        missing = sorted(set(expected) - set(found))
        unexpected = sorted(set(found) - set(expected))
        wrong = sorted(k for k in set(expected) & set(found) if expected[k] != found[k])
        raise IlflowError(f"{model_file}: weights do not match {config_name} (missing {missing[:3]}, "
                          f"unexpected {unexpected[:3]}, wrong shape {wrong[:3]})")
    bad = sorted(k for k, v in tensors.items() if v.is_floating_point() and not torch.isfinite(v).all())
    if bad:
        raise IlflowError(f"{model_file}: tensors {bad[:3]} hold NaN or inf")
