"""The state-only demo spec (``datasets_spec/``): checks that name every violation.

A demo set is a LeRobot v3.0 dataset plus one extra file, ``meta/ilflow.json``, whose
JSON Schema ships as ``ilflow_hub.datasets_spec/ilflow_demos.schema.json``. These
checks read the files directly (pyarrow, json) so that a broken dataset is described
precisely instead of failing somewhere inside a loader.
"""

from __future__ import annotations

import json
import os
from functools import cache
from pathlib import Path

import numpy as np

from ilflow_hub.errors import SpecError

SPEC_NAME = "ilflow-state-only-demos"
SPEC_VERSION = "1.0"
META_FILE = "meta/ilflow.json"
INFO_FILE = "meta/info.json"
CODEBASE_VERSION = "v3.0"
MAX_STATE_DIM = 1 << 20
# LeRobot's meta/info.json, the fields these checks read (types and ranges; LeRobot's own
# fields beyond them are left to LeRobot)
INFO_SCHEMA = {
    "type": "object",
    "properties": {
        "codebase_version": {"type": "string"},
        "features": {"type": "object", "additionalProperties": {"type": "object", "properties": {
            "dtype": {"type": "string"},
            "shape": {"type": "array", "items": {"type": "integer", "minimum": 0, "maximum": MAX_STATE_DIM}},
            "names": {"type": ["array", "object", "null"]}}}},
        "total_episodes": {"type": "integer", "minimum": 0},
        "total_frames": {"type": "integer", "minimum": 0},
        "fps": {"type": "number", "exclusiveMinimum": 0},
    },
}

REQUIRED_FEATURES = {
    "observation.state": "float32",
    "next.reward": "float32",
    "next.done": "bool",
}


@cache
def schema() -> dict:
    """The JSON Schema of ``meta/ilflow.json`` (spec version :data:`SPEC_VERSION`)."""
    from importlib.resources import files

    return json.loads(files("ilflow_hub.datasets_spec").joinpath("ilflow_demos.schema.json").read_text())


def meta_violations(meta: object) -> list[str]:
    """Every way ``meta`` (the parsed ``meta/ilflow.json``) breaks the schema."""
    import jsonschema

    if isinstance(meta, dict) and isinstance(meta.get("spec_version"), str):
        try:
            major = int(meta["spec_version"].split(".")[0])
        except ValueError:
            major = None
        if major is not None and major > int(SPEC_VERSION.split(".")[0]):
            return [
                f"spec_version {meta['spec_version']} is newer than this ilflow-hub understands "
                f"({SPEC_VERSION}); upgrade ilflow-hub"
            ]
    validator = jsonschema.Draft202012Validator(schema())
    out = []
    for err in sorted(validator.iter_errors(meta), key=lambda e: list(e.absolute_path)):
        where = "/".join(str(p) for p in err.absolute_path) or "(top level)"
        out.append(f"{META_FILE} {where}: {err.message}")
    return out


def check_meta(meta: object, where: str) -> None:
    """Raise :class:`SpecError` if ``meta`` breaks the schema."""
    violations = meta_violations(meta)
    if violations:
        raise SpecError(where, violations)


def dataset_violations(root: str | Path) -> list[str]:
    """Every violation of the spec by the dataset directory ``root`` (empty: it conforms)."""
    root = Path(root)
    if not root.exists():
        return [f"{root} does not exist"]
    if not root.is_dir():
        return [f"{root} is not a directory (a demo set is a LeRobot dataset folder)"]
    v: list[str] = []

    info = _read_json(root / INFO_FILE, v, INFO_SCHEMA)
    meta = _read_json(root / META_FILE, v)  # its schema's violations are listed below, all of them
    if info is None:
        return v
    version = info.get("codebase_version")
    if version != CODEBASE_VERSION:
        v.append(
            f"meta/info.json: LeRobot codebase_version is {version!r}, expected {CODEBASE_VERSION!r} "
            "(convert it with LeRobot's conversion script first)"
        )
        return v
    features = info.get("features", {})
    state_dim = None
    for name, dtype in REQUIRED_FEATURES.items():
        ft = features.get(name)
        if ft is None:
            v.append(f"meta/info.json: feature {name!r} is missing")
        elif ft.get("dtype") != dtype:
            v.append(f"meta/info.json: feature {name!r} has dtype {ft.get('dtype')!r}, expected {dtype!r}")
    if "observation.state" in features:
        shape = features["observation.state"].get("shape")
        if not (isinstance(shape, list) and len(shape) == 1 and shape[0] >= 1):
            v.append(f"meta/info.json: observation.state has shape {shape}, expected [d]")
        else:
            state_dim = shape[0]
    for name, ft in features.items():
        if ft.get("dtype") in ("image", "video"):
            v.append(f"meta/info.json: feature {name!r} is an {ft['dtype']}; state-only demo sets hold no images")
    if "action" in features and features["action"].get("dtype") != "float32":
        v.append(f"meta/info.json: feature 'action' has dtype {features['action'].get('dtype')!r}, expected 'float32'")

    if meta is not None:
        mv = meta_violations(meta)
        v.extend(mv)
        if mv:
            meta = None
    if meta is not None and state_dim is not None:
        names = features["observation.state"].get("names")
        if len(meta["state_names"]) != state_dim:
            v.append(f"{META_FILE}: {len(meta['state_names'])} state_names for a {state_dim}-dim observation.state")
        elif names is not None and list(names) != list(meta["state_names"]):
            v.append(f"{META_FILE}: state_names differ from observation.state names in meta/info.json")

    v.extend(_data_violations(root, info, meta, state_dim))
    return v


def check_dataset(root: str | Path) -> None:
    """Raise :class:`SpecError` naming every violation of the spec by ``root``."""
    violations = dataset_violations(root)
    if violations:
        raise SpecError(str(root), violations)


def _read_json(path: Path, v: list[str], schema: dict | None = None, nonfinite_ok: tuple[str, ...] = ()):
    """``path`` read by :func:`~ilflow_hub.jsonfile.read_json` (None, and a violation in ``v``, if it fails)."""
    from ilflow_hub.errors import IlflowError
    from ilflow_hub.jsonfile import read_json

    rel = path.relative_to(path.parents[1])
    if not os.path.lexists(path):
        hint = " (the extra file ilflow's spec defines; was this made by ilflow?)" if path.name == "ilflow.json" else ""
        v.append(f"{rel} is missing{hint}")
        return None
    try:
        return read_json(path, schema, nonfinite_ok=nonfinite_ok)
    except IlflowError as e:
        v.append(f"{rel}: {str(e).removeprefix(f'{path}: ')}")
        return None


def _data_violations(root: Path, info: dict, meta: dict | None, state_dim: int | None) -> list[str]:
    import numpy as np
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    v: list[str] = []
    files = sorted((root / "data").glob("chunk-*/file-*.parquet"))
    if not files:
        return ["data/: no parquet files (data/chunk-*/file-*.parquet)"]
    tables = []
    for f in files:
        rel = f.relative_to(root)
        try:
            t = pq.read_table(f)
        except (pa.ArrowException, OSError) as e:
            v.append(f"{rel} is not a readable parquet file (corrupt or truncated): {str(e).splitlines()[0]}")
            continue
        declared = [k for k, f in (info.get("features") or {}).items()
                    if not (isinstance(f, dict) and f.get("dtype") in ("video", "image"))]  # those live in videos/
        missing = [c for c in dict.fromkeys(("observation.state", "episode_index", "frame_index", "task_index",
                                              *declared)) if c not in t.column_names]
        if missing:
            v.append(f"{rel}: columns {missing} are missing")
            continue
        tables.append((rel, t))
    if v or not tables:
        return v

    ep_idx = np.concatenate([t.column("episode_index").to_numpy() for _, t in tables])
    frame_idx = np.concatenate([t.column("frame_index").to_numpy() for _, t in tables])
    task_idx = np.concatenate([t.column("task_index").to_numpy() for _, t in tables])
    offset = 0
    for rel, t in tables:
        col = t.column("observation.state").combine_chunks()
        flat = col.values.to_numpy(zero_copy_only=False) if hasattr(col, "values") else None
        n = len(t)
        lengths = pc.list_value_length(col).to_numpy(zero_copy_only=False) if hasattr(col, "values") else None
        if flat is None or state_dim is None or flat.size != n * state_dim or (lengths != state_dim).any():
            v.append(f"{rel}: observation.state is not a list of {state_dim} float32 values per frame")
            offset += n
            continue
        states = flat.reshape(n, state_dim)
        bad = ~np.isfinite(states)
        if bad.any():
            row, dim = np.argwhere(bad)[0]
            v.append(
                f"{rel}: observation.state is {states[row, dim]} (not finite) at episode {ep_idx[offset + row]} "
                f"frame {frame_idx[offset + row]}, dimension {dim}; {int(bad.any(axis=1).sum())} frame(s) affected"
            )
        offset += n

    if (np.diff(ep_idx) < 0).any():  # readers split the frames into episodes in file order
        row = int(np.argmax(np.diff(ep_idx) < 0)) + 1
        v.append(f"data: episode_index goes back from {ep_idx[row - 1]} to {ep_idx[row]} at row {row}; an "
                 "episode's frames must be one run, episodes in order")
    episodes, starts, counts = np.unique(ep_idx, return_index=True, return_counts=True)
    if not np.array_equal(episodes, np.arange(len(episodes))):
        v.append("data: episode_index values are not 0..E-1")
    for e, a, c in zip(episodes, starts, counts, strict=True):
        if c < 2:
            v.append(f"episode {e}: {c} frame(s); an episode needs at least 2 states (one transition)")
        if not np.array_equal(frame_idx[a : a + c], np.arange(c)):
            v.append(f"episode {e}: frame_index is not contiguous from 0 (frames out of order or missing)")
    if info.get("total_episodes") != len(episodes):
        v.append(f"meta/info.json: total_episodes is {info.get('total_episodes')}, the data holds {len(episodes)}")
    if info.get("total_frames") != len(ep_idx):
        v.append(f"meta/info.json: total_frames is {info.get('total_frames')}, the data holds {len(ep_idx)}")

    tasks_file = root / "meta" / "tasks.parquet"
    try:
        tasks = pq.read_table(tasks_file).to_pandas()
    except (pa.ArrowException, OSError) as e:
        v.append(f"meta/tasks.parquet is not readable: {str(e).splitlines()[0]}")
        tasks = None
    v.extend(_episodes_violations(root, len(episodes)))
    v.extend(_stats_violations(root, state_dim))
    if meta is not None:
        env_id = meta["env"]["id"]
        if tasks is not None:
            by_index = dict(zip(tasks["task_index"], tasks.index)) if "task_index" in tasks.columns else {}
            used = {by_index.get(i) for i in np.unique(task_idx)}
            if used != {env_id}:
                v.append(f"task: frames carry tasks {sorted(map(str, used))}, expected only the env id {env_id!r}")
        if len(meta["episodes"]) != len(episodes):
            v.append(f"{META_FILE}: describes {len(meta['episodes'])} episodes, the data holds {len(episodes)}")
        else:
            for m, c in zip(meta["episodes"], counts, strict=True):
                if m["transitions"] + 1 != c:
                    v.append(
                        f"episode {m['index']}: {META_FILE} says {m['transitions']} transitions, "
                        f"the data holds {c} frames (expected transitions + 1)"
                    )
    return v


def _episodes_violations(root: Path, n_episodes: int) -> list[str]:
    """LeRobot's per-episode index ``meta/episodes/chunk-*/file-*.parquet``: present, readable, complete."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    files = sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
    if not files:
        return ["meta/episodes/: missing (LeRobot's episode index, meta/episodes/chunk-*/file-*.parquet)"]
    v, indices = [], []
    for f in files:
        rel = f.relative_to(root)
        try:
            table = pq.read_table(f, columns=["episode_index"])
        except (pa.ArrowException, OSError, KeyError) as e:
            v.append(f"{rel} is not a readable episode index (corrupt or truncated): {str(e).splitlines()[0]}")
            continue
        indices.extend(table.column("episode_index").to_pylist())
    if not v and sorted(indices) != list(range(n_episodes)):
        v.append(f"meta/episodes/: indexes episodes {sorted(indices)[:5]}… ({len(indices)}), the data holds "
                 f"{n_episodes} (0…{n_episodes - 1})")
    return v


def _stats_violations(root: Path, state_dim: int | None) -> list[str]:
    """``meta/stats.json``: present, JSON, and observation.state's statistics of shape ``[d]``."""
    path = root / "meta" / "stats.json"
    if not os.path.lexists(path):
        return ["meta/stats.json: missing"]
    v: list[str] = []
    stats = _read_json(path, v, nonfinite_ok=("$",))  # LeRobot's statistics; only their shapes are checked here
    if v:
        return v
    state = stats.get("observation.state") if isinstance(stats, dict) else None
    if not isinstance(state, dict):
        return ["meta/stats.json: no statistics for observation.state"]
    for key in ("mean", "std", "min", "max"):
        value = np.asarray(state.get(key), dtype=object)
        if state.get(key) is None:
            v.append(f"meta/stats.json: observation.state has no {key!r}")
        elif state_dim is not None and value.shape != (state_dim,):
            v.append(f"meta/stats.json: observation.state {key} has shape {list(value.shape)}, expected [{state_dim}]")
    return v
