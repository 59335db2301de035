"""Experts that ship with the package, trained with ``train_expert`` and listed in a manifest.

``bundled/<env_id>/`` is a policy artifact; ``bundled/manifest.json`` says, per env, how
it was trained (preset, steps, seed, wall time) and what it scored (deterministic
return mean ± std over 10 episodes from seeds it was not selected on).
"""

from __future__ import annotations

import json
from pathlib import Path

from ilflow_hub.errors import IlflowError

BUNDLED_DIR = Path(__file__).parent / "bundled"
MANIFEST = BUNDLED_DIR / "manifest.json"


def manifest() -> dict:
    """The bundled experts' manifest (``{"experts": {env_id: {...}}}``); empty if none ship."""
    if not MANIFEST.is_file():
        return {"experts": {}}
    try:
        return json.loads(MANIFEST.read_text())
    except json.JSONDecodeError as e:
        raise IlflowError(f"{MANIFEST}: corrupt manifest ({e}); reinstall ilflow-hub") from e


def builtin_expert(env_id: str) -> Path:
    """Path of the bundled expert artifact for ``env_id``; an IlflowError lists the known ones."""
    known = manifest()["experts"]
    path = BUNDLED_DIR / env_id
    if env_id not in known or not (path / "model.safetensors").is_file():
        choices = ", ".join(sorted(k for k in known if (BUNDLED_DIR / k / "model.safetensors").is_file())) or "none"
        raise IlflowError(f"no bundled expert for env {env_id!r}; bundled: {choices} (or pass --expert PATH)")
    return path
