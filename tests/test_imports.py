"""No import circle anywhere in ``ilflow_hub``: no module imports (at any level, inside a
function included) a module that imports it back, directly or through others.

:mod:`tests.test_layers` keeps the packages in order; this test looks inside them too
(``sac/checkpoint.py`` and ``sac/trainer.py`` once imported each other).
"""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "ilflow_hub"


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _graph() -> dict[str, set[str]]:
    """Module → the ``ilflow_hub`` modules it imports (a package's ``__init__`` counts as the package)."""
    modules = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    graph: dict[str, set[str]] = {name: set() for name in modules}
    for name, path in modules.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:  # relative: from the package, `level - 1` packages up
                    up = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                    base = ".".join(up + ([base] if base else []))
                # `from a.b import c`: c may be a submodule of a.b, else a name in it
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
            else:
                continue
            for target in targets:
                while target and target not in modules:  # `import a.b.c` names a.b.c; a name in a module: the module
                    target = target.rpartition(".")[0]
                if target.startswith("ilflow_hub") and target != name:
                    graph[name].add(target)
    return graph


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import circle of ``graph`` (its modules in order, the first repeated at the end), or None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                return path[path.index(nxt):] + [nxt]
            if nxt not in state and (found := visit(nxt)):
                return found
        path.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (found := visit(node)):
            return found
    return None


def test_the_graph_sees_function_level_and_submodule_imports():
    graph = _graph()
    assert "ilflow_hub.sac.checkpoint" in graph["ilflow_hub.sac.trainer"]
    assert "ilflow_hub.sac.episodes" in graph["ilflow_hub.sac.checkpoint"]
    # `from ilflow_hub.policy import policy_config` inside a function of imitation/train.py
    assert any(dst.startswith("ilflow_hub.policy") for dst in graph["ilflow_hub.imitation.train"])


def test_the_cycle_finder_finds_one():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None


def test_no_import_circle_anywhere():
    found = _cycle(_graph())
    assert found is None, "an import circle (each imports the next, at some level): " + " -> ".join(found)
