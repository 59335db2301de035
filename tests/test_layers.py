"""The layering the README's "Layout" section promises: every import points down.

Each subpackage (or top-level module) of ``ilflow_hub`` and ``cli`` has a rank; a module
may import only from ranks below its own, so there is no import cycle between packages
and nothing low (``flow``, ``sac``, ``reward``...) reaches up into ``imitation`` or ``cli``.
Imports inside functions count too (they are cycles waiting to happen).
"""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

RANK = {
    "errors": 0,
    "pickles": 1, "atomic": 1, "checks": 1, "devices": 1, "jsonfile": 1, "lazy": 1, "threads": 1, "__init__": 1,
    "runlog": 2, "safeload": 2, "tensorfile": 2,
    "hub": 3, "envs": 3, "flow": 3, "runloop": 3,
    "sac": 4,
    "policy": 5, "viz": 5,
    "experts": 6,
    "demos": 7,
    "reward": 8,
    "imitation": 9, "lerobot_plugin": 9,
    "quickstart": 10, "baselines": 10,
    "bench": 11,
    "cli": 12,
}


def _unit(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def _imports():
    files = list((ROOT / "ilflow_hub").rglob("*.py")) + list((ROOT / "cli").rglob("*.py"))
    for f in files:
        rel = f.relative_to(ROOT).with_suffix("").as_posix().split("/")
        src = "cli" if rel[0] == "cli" else ("__init__" if rel == ["ilflow_hub", "__init__"] else rel[1])
        for node in ast.walk(ast.parse(f.read_text(), str(f))):
            names = []
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            for name in names:
                if name.startswith("ilflow_hub.") or name == "ilflow_hub":
                    yield f.relative_to(ROOT), node.lineno, src, _unit(name)
                elif name.startswith("cli.") or name == "cli":
                    yield f.relative_to(ROOT), node.lineno, src, "cli"


def test_every_unit_has_a_rank():
    units = {src for _, _, src, _ in _imports()} | {dst for _, _, _, dst in _imports()}
    assert units <= set(RANK), f"add to RANK (and to the README's layout): {sorted(units - set(RANK))}"


def test_imports_point_down():
    upward = [f"{path}:{line}: {src} imports {dst}" for path, line, src, dst in _imports()
              if src != dst and RANK[dst] >= RANK[src]]
    assert not upward, "imports that do not point down a layer:\n" + "\n".join(upward)
