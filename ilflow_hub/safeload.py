"""The one artifact check: read a ``model.safetensors`` + ``config.json`` folder without
running anything from it.

Reward models (:mod:`ilflow_hub.reward.model`) and policies (:mod:`ilflow_hub.policy`)
are both such folders. :func:`open_artifact` refuses pickle-capable files, reads the JSON
(:func:`~ilflow_hub.jsonfile.read_json`), checks its ``format`` and ``format_version`` and
then its schema, and reads the safetensors *header* only (names, dtypes, shapes: nothing
is allocated for the weights yet); :func:`check_tensors` compares that header with the
shapes the config implies, computed from the config alone, so that a config asking for
a huge network is refused before anything is built; :func:`load_tensors` then loads the
weights and refuses NaN and inf. Every failure is one
:class:`~ilflow_hub.errors.IlflowError` line that names the file.
"""

from __future__ import annotations

import os
import struct
from pathlib import Path

from ilflow_hub.errors import IlflowError
from ilflow_hub.jsonfile import check, parse_json, read_json
from ilflow_hub.pickles import is_pickle_capable

MODEL_FILE, CONFIG_FILE = "model.safetensors", "config.json"
MAX_HEADER_BYTES = 100_000_000  # safetensors' own limit
DTYPE_BYTES = {"BOOL": 1, "U8": 1, "I8": 1, "F8_E5M2": 1, "F8_E4M3": 1, "I16": 2, "U16": 2, "F16": 2, "BF16": 2,
               "I32": 4, "U32": 4, "F32": 4, "I64": 8, "U64": 8, "F64": 8}


def _refuse_pickle(path: Path) -> None:
    """Refuse a file whose first bytes are a pickle protocol header or a zip (torch.save)."""
    with open(path, "rb") as f:
        head = f.read(8)
    if head[:1] == b"\x80" or head[:2] == b"PK":
        raise IlflowError(f"{path}: is a pickle/torch file; ilflow never unpickles, convert it to safetensors")


def open_artifact(directory: str | Path, *, what: str, fmt: str, version: int, config_name: str = CONFIG_FILE,
                  schema: dict | None = None, nonfinite_ok: tuple[str, ...] = ()) -> tuple[Path, dict, dict]:
    """Read the artifact folder ``directory``: ``(directory, config, header)``.

    ``header`` maps each tensor of ``model.safetensors`` to ``(dtype, shape)``, e.g.
    ``("F32", (2, 4, 8, 12))``; the weights themselves are read by :func:`load_tensors`
    once :func:`check_tensors` has compared the header with the config.

    Args:
        directory: the folder.
        what: how errors name it ("policy", "reward model").
        fmt: the ``format`` its config file must declare.
        version: the newest ``format_version`` this release reads.
        config_name: the JSON file holding ilflow's config (``config.json``; reward
            artifacts from format 2 on keep theirs in ``ilflow_reward.json``).
        schema: the JSON Schema the config must meet (checked after its format and version).
        nonfinite_ok: JSON paths of the config where NaN/inf may stay (descriptive records).
    """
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
    if not os.path.lexists(config_file):
        raise IlflowError(f"{directory}: missing {config_name}")
    config = read_json(config_file, nonfinite_ok=nonfinite_ok)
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
    if schema is not None:
        check(config, schema, config_file)
    if not model_file.is_file():
        raise IlflowError(f"{directory}: missing {MODEL_FILE}")
    _refuse_pickle(model_file)
    return directory, config, read_header(model_file)


def read_header(model_file: Path) -> dict[str, tuple[str, tuple[int, ...]]]:
    """``{name: (dtype, shape)}`` from a safetensors file's header, checked against the file's size.

    The header is an 8-byte little-endian length and that many bytes of JSON; nothing of
    the data is read.
    """
    size = model_file.stat().st_size
    with open(model_file, "rb") as f:
        head = f.read(8)
        length = struct.unpack("<Q", head)[0] if len(head) == 8 else -1
        if not 0 < length <= min(MAX_HEADER_BYTES, size - 8):
            raise IlflowError(f"{model_file}: corrupt safetensors file (header length {length}, file {size} bytes)")
        try:
            header = parse_json(f.read(length), model_file)
        except IlflowError as e:
            raise IlflowError(f"{model_file}: corrupt safetensors file (header: "
                              f"{str(e).removeprefix(f'{model_file}: ')})") from None
    if not isinstance(header, dict):
        raise IlflowError(f"{model_file}: corrupt safetensors file (the header is not a JSON object)")
    data_bytes, out = size - 8 - length, {}
    for name, entry in header.items():
        if name == "__metadata__":
            continue
        try:
            dtype, shape, (start, end) = entry["dtype"], tuple(entry["shape"]), entry["data_offsets"]
            count = 1
            for n in shape:
                if not isinstance(n, int) or n < 0:
                    raise ValueError(f"shape {list(shape)}")
                count *= n
            if not (isinstance(start, int) and isinstance(end, int) and 0 <= start <= end <= data_bytes):
                raise ValueError(f"data offsets {start}..{end} outside the {data_bytes} data bytes")
            if dtype in DTYPE_BYTES and end - start != count * DTYPE_BYTES[dtype]:
                raise ValueError(f"{end - start} bytes for a {dtype} tensor of shape {list(shape)}")
        except (KeyError, TypeError, ValueError) as e:
            raise IlflowError(f"{model_file}: corrupt safetensors file (tensor {name!r}: {e})") from None
        out[name] = (str(dtype), shape)
    return out


def check_tensors(model_file: Path, header: dict, expected: dict[str, tuple], config_name: str = CONFIG_FILE,
                  dtype: str = "F32") -> None:
    """Refuse a ``header`` (from :func:`open_artifact`) unless its names and shapes are ``expected``
    and every tensor is ``dtype``; call it before building anything from the config."""
    found = {k: shape for k, (_, shape) in header.items()}
    if found != expected:
        missing = sorted(set(expected) - set(found))
        unexpected = sorted(set(found) - set(expected))
        wrong = sorted(k for k in set(expected) & set(found) if expected[k] != found[k])
        raise IlflowError(f"{model_file}: weights do not match {config_name} (missing {missing[:3]}, "
                          f"unexpected {unexpected[:3]}, wrong shape {wrong[:3]})")
    other = sorted(k for k, (found_dtype, _) in header.items() if found_dtype != dtype)
    if other:
        raise IlflowError(f"{model_file}: tensors {other[:3]} are {header[other[0]][0]}, expected {dtype} "
                          f"(weights saved in another dtype; save them as {dtype})")


def load_tensors(model_file: Path) -> dict:
    """The tensors of ``model_file`` (after :func:`check_tensors`), refusing NaN and inf."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    try:
        tensors = load_file(str(model_file))
    except (SafetensorError, OSError, ValueError) as e:
        raise IlflowError(f"{model_file}: corrupt safetensors file ({e})") from e
    check_finite(tensors, model_file)
    return tensors


def check_finite(tensors: dict, where: str | Path) -> None:
    """Refuse ``tensors`` (``{name: torch.Tensor}``) if a floating-point one holds NaN or inf."""
    import torch

    bad = sorted(k for k, v in tensors.items() if v.is_floating_point() and not torch.isfinite(v).all())
    if bad:
        raise IlflowError(f"{where}: tensors {bad[:3]} hold NaN or inf")
