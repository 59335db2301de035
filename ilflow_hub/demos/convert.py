"""Import state-only demos from other formats into a spec-conforming LeRobot dataset.

Formats (``FORMATS``):

``npz``
    A NumPy archive, loaded with ``allow_pickle=False``. Either ``observations`` shaped
    ``(episodes, T+1, d)``, or flat ``(N, d)`` together with ``episode_ends`` (for each
    episode, the index one past its last frame). Optional, one entry per transition
    (T per episode): ``rewards`` ``(episodes, T)`` or flat ``(N − episodes,)``, and
    ``actions`` ``(episodes, T, a)`` or flat ``(N − episodes, a)``. Optional, one entry
    per episode: ``terminated`` (bool), ``action_noise`` (float), ``seeds`` (int). Any
    other key is an error, so a typo is not silently dropped.
``firl``
    f-IRL's expert files: a torch tensor ``(episodes, T, obs_dim)`` saved with
    ``torch.save``, loaded with ``weights_only=True`` (never unpickled). The files hold
    no start state, so an episode of T stored states becomes T frames (T−1 transitions).

An ``npz`` archive may decompress to at most ``max_bytes`` (:data:`MAX_BYTES`, 2 GB, by
default) in all, counted on what its members really decompress to (a 26 MB archive can
hold a real 6 GB array), before numpy allocates anything.
``minari``
    A Minari dataset id available locally (needs ``pip install ilflow-hub[minari]``).
"""

from __future__ import annotations

import math
import zipfile
from pathlib import Path

import numpy as np

from ilflow_hub.demos.dataset import Episode, write_demos
from ilflow_hub.errors import IlflowError

FORMATS = ("npz", "firl", "minari")

_NPZ_KEYS = {"observations", "episode_ends", "rewards", "actions", "terminated", "action_noise", "seeds"}
MAX_BYTES = 2_000_000_000  # the most an npz archive may decompress to, by default (`demos convert --max-bytes`)
_CHUNK = 2**20


def convert(
    src: str | Path,
    fmt: str,
    env_id: str,
    out: str | Path,
    *,
    overwrite: bool = False,
    max_bytes: int | None = None,
) -> Path:
    """Convert ``src`` (format ``fmt``) for env ``env_id`` into a demo set at ``out``; an ``npz``
    ``src`` may decompress to at most ``max_bytes`` (:data:`MAX_BYTES` if None)."""
    from ilflow_hub.demos.envinfo import env_info

    if fmt not in FORMATS:
        raise IlflowError(f"unknown format {fmt!r}; choose one of {', '.join(FORMATS)}")
    from ilflow_hub.atomic import check_free

    check_free(out, overwrite=overwrite, what="dataset", inputs=[src] if fmt != "minari" else [])
    if fmt != "minari":
        src = Path(src)
        if not src.exists():
            raise IlflowError(f"{src}: no such file")
        if not src.is_file():
            raise IlflowError(f"{src}: is a directory, expected a {fmt} file")
    env = env_info(env_id)
    provenance = {"method": "converted", "source_format": fmt}
    if fmt == "minari":
        episodes, provenance["source_dataset"] = _read_minari(str(src))
    else:
        episodes = read_npz(src, max_bytes=max_bytes or MAX_BYTES) if fmt == "npz" else read_firl(src)
        provenance["source_file"] = Path(str(src)).name
    _check_dim(src, episodes, env)
    return write_demos(out, env_id, episodes, provenance, env=env, overwrite=overwrite)


def _check_dim(src, episodes: list[Episode], env) -> None:
    d = episodes[0].states.shape[1]
    if d != env.state_dim:
        raise IlflowError(f"{src}: states have {d} dimensions but {env.id} observations have {env.state_dim}")
    if env.action_dim is not None:
        for ep in episodes:
            if ep.actions is not None and ep.actions.reshape(ep.transitions, -1).shape[1] != env.action_dim:
                raise IlflowError(
                    f"{src}: actions have {ep.actions.reshape(ep.transitions, -1).shape[1]} dimensions "
                    f"but {env.id} actions have {env.action_dim}"
                )


def _finite(src, name: str, a: np.ndarray) -> None:
    """Real numbers, finite, and within float32's range (every value is stored as float32)."""
    if (not np.issubdtype(a.dtype, np.number) and a.dtype != bool) or np.issubdtype(a.dtype, np.complexfloating):
        raise IlflowError(f"{src}: {name!r} has dtype {a.dtype}, expected real numbers")
    if np.issubdtype(a.dtype, np.floating) and not np.isfinite(a).all():
        idx = tuple(int(i) for i in np.argwhere(~np.isfinite(a))[0])
        raise IlflowError(f"{src}: {name!r} is {a[idx]} (not finite) at index {idx}")
    if a.size and np.issubdtype(a.dtype, np.number) and a.dtype != bool:
        big = np.abs(a.astype(np.float64)) > np.finfo(np.float32).max
        if big.any():
            idx = tuple(int(i) for i in np.argwhere(big)[0])
            raise IlflowError(f"{src}: {name!r} is {a[idx]} at index {idx}, beyond float32's range")


def _per_episode(src, key: str, a: np.ndarray) -> np.ndarray:
    """``terminated`` booleans (or 0/1), ``seeds`` integers in [0, 2**32), ``action_noise`` >= 0."""
    if key == "terminated" and not (a.dtype == bool or (np.issubdtype(a.dtype, np.number) and np.isin(a, (0, 1)).all())):
        raise IlflowError(f"{src}: 'terminated' must be booleans (or 0/1), got {a[~np.isin(a, (0, 1))][:3].tolist()}")
    if key == "seeds":
        whole = np.issubdtype(a.dtype, np.integer) or (np.issubdtype(a.dtype, np.floating) and (a == np.round(a)).all())
        if not whole or a.dtype == bool or (a.astype(np.float64) < 0).any() or (a.astype(np.float64) >= 2**32).any():
            raise IlflowError(f"{src}: 'seeds' must be whole numbers in [0, 2**32), got {a[:3].tolist()}")
    if key == "action_noise" and (a < 0).any():
        raise IlflowError(f"{src}: 'action_noise' must be >= 0, got {a[a < 0][:3].tolist()}")
    return a


def _check_npz_sizes(src: Path, max_bytes: int) -> None:
    """Refuse an archive that decompresses to more than ``max_bytes`` in all, or a member whose
    header declares more data than it holds, before numpy allocates anything.

    Counted on the bytes that come out of the decompressor (streamed in 1 MiB chunks, stopping
    at the cap), never on the sizes the zip directory or the ``.npy`` headers declare: a 322-byte
    archive can declare a 112 GiB array, and a 26 MB one can hold a real 6 GB array.
    """
    total = 0
    try:
        with zipfile.ZipFile(src) as archive:
            for info in archive.infolist():
                with archive.open(info) as f:
                    if not info.filename.endswith(".npy"):  # numpy would hand it back as raw bytes
                        raise IlflowError(f"{src}: member {info.filename!r} is not a .npy array; an .npz holds "
                                          "only .npy members (np.savez writes them)")
                    version = np.lib.format.read_magic(f)
                    shape, _, dtype = (np.lib.format.read_array_header_1_0(f) if version == (1, 0)
                                       else np.lib.format.read_array_header_2_0(f))
                    declared = math.prod(int(n) for n in shape) * dtype.itemsize  # exact: no int64 overflow
                    if total + declared > max_bytes:
                        raise IlflowError(f"{src}: member {info.filename!r} declares {shape} {dtype} "
                                          f"({declared / 2**30:.1f} GiB), over the {max_bytes}-byte cap on what "
                                          "an archive may decompress to; pass --max-bytes to raise it")
                    held = 0
                    while chunk := f.read(_CHUNK):
                        held += len(chunk)
                        if total + held > max_bytes:
                            raise IlflowError(f"{src}: member {info.filename!r} decompresses past the {max_bytes}-byte "
                                              "cap on what an archive may decompress to; pass --max-bytes to raise it")
                total += held
                if declared > held:
                    raise IlflowError(f"{src}: member {info.filename!r} declares {shape} {dtype} "
                                      f"({declared / 2**30:.1f} GiB) but holds {held} bytes; corrupt or hostile archive")
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as e:
        raise IlflowError(f"{src}: not a readable .npz archive (corrupt or truncated): {e}") from e


def read_npz(src: Path, *, max_bytes: int = MAX_BYTES) -> list[Episode]:
    """Episodes from a NumPy ``.npz`` archive (layout in the module docstring) that decompresses
    to at most ``max_bytes``."""
    _check_npz_sizes(src, max_bytes)
    try:
        with np.load(src, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except ValueError as e:  # numpy refuses an object array with "Object arrays cannot be loaded ..."
        if "allow_pickle" in str(e) or "Object arrays" in str(e):
            raise IlflowError(f"{src}: holds pickled objects, which are never loaded ({e})") from e
        raise IlflowError(f"{src}: not a readable .npz archive ({' '.join(str(e).split())[:200]})") from e
    except (zipfile.BadZipFile, OSError, EOFError) as e:
        raise IlflowError(f"{src}: not a readable .npz archive (corrupt or truncated): {e}") from e
    unknown = sorted(set(arrays) - _NPZ_KEYS)
    if unknown:
        raise IlflowError(f"{src}: unknown keys {unknown}; accepted keys are {sorted(_NPZ_KEYS)}")
    if "observations" not in arrays:
        raise IlflowError(f"{src}: no 'observations' array (found {sorted(arrays) or 'no arrays'})")
    obs = arrays["observations"]
    _finite(src, "observations", obs)
    if obs.ndim == 3:
        if "episode_ends" in arrays:
            raise IlflowError(f"{src}: 'episode_ends' is only for flat (N, d) observations, these are {obs.shape}")
        ends = np.arange(1, obs.shape[0] + 1) * obs.shape[1]
        obs = obs.reshape(-1, obs.shape[2])
    elif obs.ndim == 2:
        if "episode_ends" not in arrays:
            raise IlflowError(f"{src}: flat (N, d) 'observations' need 'episode_ends' (index one past each episode)")
        ends = np.asarray(arrays["episode_ends"])
        if ends.ndim != 1 or not np.issubdtype(ends.dtype, np.integer):
            raise IlflowError(f"{src}: 'episode_ends' must be a 1-D integer array, got {ends.dtype} {ends.shape}")
        if ends.size == 0 or np.any(np.diff(np.concatenate([[0], ends])) <= 0) or ends[-1] != obs.shape[0]:
            raise IlflowError(
                f"{src}: 'episode_ends' must increase strictly and end at N = {obs.shape[0]} (got {ends[:5].tolist()}…)"
            )
    else:
        raise IlflowError(
            f"{src}: 'observations' has rank {obs.ndim} {obs.shape}; expected (episodes, T+1, d) or (N, d)"
        )
    starts = np.concatenate([[0], ends[:-1]])
    lengths = ends - starts
    if obs.shape[0] == 0 or len(lengths) == 0:
        raise IlflowError(f"{src}: 'observations' holds no frames")
    short = np.flatnonzero(lengths < 2)
    if short.size:
        raise IlflowError(
            f"{src}: episode {int(short[0])} has {int(lengths[short[0]])} frame(s); each needs at least 2 states"
        )
    E = len(lengths)
    per_transition = {}
    for key, trailing in (("rewards", 0), ("actions", 1)):
        if key not in arrays:
            continue
        a = arrays[key]
        _finite(src, key, a)
        per_transition[key] = _split_per_transition(src, key, a, lengths, trailing)
    per_episode = {}
    for key in ("terminated", "action_noise", "seeds"):
        if key in arrays:
            a = np.asarray(arrays[key]).reshape(-1)
            if a.shape[0] != E:
                raise IlflowError(f"{src}: {key!r} has {a.shape[0]} entries for {E} episodes")
            _finite(src, key, a)
            per_episode[key] = _per_episode(src, key, a)
    episodes = []
    for i, (a, b) in enumerate(zip(starts, ends, strict=True)):
        episodes.append(
            Episode(
                states=obs[a:b].astype(np.float32),
                rewards=per_transition["rewards"][i] if "rewards" in per_transition else None,
                actions=per_transition["actions"][i] if "actions" in per_transition else None,
                terminated=bool(per_episode["terminated"][i]) if "terminated" in per_episode else None,
                action_noise=float(per_episode["action_noise"][i]) if "action_noise" in per_episode else None,
                seed=int(per_episode["seeds"][i]) if "seeds" in per_episode else None,
            )
        )
    return episodes


def _split_per_transition(src, key: str, a: np.ndarray, lengths: np.ndarray, trailing: int) -> list[np.ndarray]:
    """Split a per-transition array, batched ``(E, T[, a])`` or flat ``(N − E[, a])``, by episode."""
    E = len(lengths)
    T = lengths - 1
    uniform = bool(np.all(T == T[0]))
    if key == "rewards" and a.ndim == 1 + trailing + 1 and a.shape[-1] == 1:
        a = a[..., 0]
    if a.ndim == 2 + trailing and uniform and a.shape[:2] == (E, T[0]):
        return [a[i].astype(np.float32) for i in range(E)]
    if a.ndim == 1 + trailing and a.shape[0] == int(T.sum()):
        bounds = np.cumsum(T)[:-1]
        return [x.astype(np.float32) for x in np.split(a, bounds)]
    expected = f"({E}, {T[0]}{', a' if trailing else ''}) or ({int(T.sum())}{', a' if trailing else ''},)"
    raise IlflowError(f"{src}: {key!r} has shape {a.shape}; expected one entry per transition: {expected}")


def read_firl(src: Path) -> list[Episode]:
    """Episodes from an f-IRL expert tensor ``(episodes, T, obs_dim)`` (no start state)."""
    import torch

    from ilflow_hub.pickles import load_weights_only

    data = load_weights_only(src, src)
    if isinstance(data, np.ndarray):
        data = torch.from_numpy(data)
    if not isinstance(data, torch.Tensor):
        raise IlflowError(f"{src}: holds a {type(data).__name__}, expected one tensor (episodes, T, obs_dim)")
    if data.ndim != 3:
        raise IlflowError(f"{src}: tensor has rank {data.ndim} {tuple(data.shape)}; expected (episodes, T, obs_dim)")
    if data.shape[0] == 0 or data.shape[1] < 2:
        raise IlflowError(f"{src}: tensor {tuple(data.shape)} has no episode with at least 2 states")
    arr = data.detach().to(torch.float32).numpy()
    _finite(src, "states", arr)
    return [Episode(states=arr[i].copy()) for i in range(arr.shape[0])]


def read_minari(dataset_id: str) -> list[Episode]:
    """Episodes from a locally available Minari dataset (observations must be flat Boxes),
    with the reset seed Minari stored for each episode."""
    return _read_minari(dataset_id)[0]


def _read_minari(dataset_id: str) -> tuple[list[Episode], dict]:
    """Episodes and the dataset's provenance: its full id (namespace included), env, algorithm."""
    try:
        import minari
    except ImportError as e:
        raise IlflowError("the minari format needs the optional extra: pip install 'ilflow-hub[minari]'") from e
    try:
        ds = minari.load_dataset(str(dataset_id), download=False)
    except Exception as e:  # Minari's own text says "Use download=True", which cannot work offline
        from minari.storage.datasets_root_dir import get_dataset_path

        raise IlflowError(f"Minari dataset {dataset_id!r} is not available locally (looked under "
                          f"{get_dataset_path()}; set MINARI_DATASETS_PATH, or fetch it first where a network "
                          "is reachable: minari download ID)") from e
    try:
        seeds = {int(m["id"]): m.get("seed") for m in ds.storage.get_episode_metadata(ds.episode_indices)}
    except Exception:  # older layouts without per-episode metadata: no seeds
        seeds = {}
    episodes = []
    for ep in ds.iterate_episodes():
        obs = np.asarray(ep.observations)
        if obs.ndim != 2:
            raise IlflowError(f"Minari dataset {dataset_id!r}: observations are not flat vectors ({obs.shape})")
        _finite(dataset_id, "observations", obs)
        episodes.append(
            Episode(
                states=obs.astype(np.float32),
                rewards=np.asarray(ep.rewards, np.float32),
                actions=np.asarray(ep.actions, np.float32).reshape(len(ep.rewards), -1),
                terminated=bool(np.asarray(ep.terminations)[-1]),
                seed=None if seeds.get(int(ep.id)) is None else int(seeds[int(ep.id)]),
            )
        )
    if not episodes:
        raise IlflowError(f"Minari dataset {dataset_id!r} holds no episodes")
    meta = ds.storage.metadata
    env_spec = getattr(ds.spec, "env_spec", None)
    source = {"id": str(meta.get("dataset_id", dataset_id)), "env": getattr(env_spec, "id", None),
              "algorithm": meta.get("algorithm_name"), "minari_version": meta.get("minari_version"),
              "episodes_with_seeds": sum(ep.seed is not None for ep in episodes)}
    return episodes, source
