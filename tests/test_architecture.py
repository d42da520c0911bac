"""The layout's two rules, checked over the source: no import cycle, no function over 100 lines.

The import graph is built with :mod:`ast` over ``planner/``, ``environments/`` and
``benchmarks/``: every ``import`` and ``from ... import`` statement counts, at module level and
inside functions (a lazy import is still a dependency), and ``from package import name`` is an
edge to ``package.name`` when that is a module. Both checks are run on small synthetic trees
first, so a check that silently finds nothing fails.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("planner", "environments", "benchmarks")
#: The longest function the house rules allow, in lines (``def`` line to last line).
MAX_FUNCTION_LINES = 100


def _modules(root: Path, packages: tuple[str, ...]) -> dict[str, Path]:
    """Dotted module name to file, for every ``.py`` under the packages."""
    found: dict[str, Path] = {}
    for package in packages:
        for path in sorted((root / package).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            found[".".join(parts)] = path
    return found


def _absolute(module: str, is_package: bool, level: int, target: str | None) -> str:
    """The absolute name of a (possibly relative) ``from`` import's module."""
    if level == 0:
        return target or ""
    base = module.split(".") if is_package else module.split(".")[:-1]
    base = base[:len(base) - (level - 1)]
    return ".".join(base + ([target] if target else []))


def _owner(name: str, modules: dict[str, Path]) -> str | None:
    """The project module ``name`` is, or lies in (``a.b.c`` -> ``a.b`` if only that exists)."""
    while name:
        if name in modules:
            return name
        name = name.rpartition(".")[0]
    return None


def import_graph(root: Path, packages: tuple[str, ...] = PACKAGES) -> dict[str, set[str]]:
    """Project module to the project modules it imports (anywhere in its body)."""
    modules = _modules(root, packages)
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for module, path in modules.items():
        is_package = path.name == "__init__.py"
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = _absolute(module, is_package, node.level, node.module)
                # `from pkg import sub` depends on the submodule when there is one.
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base
                           for a in node.names]
            for target in targets:
                owner = _owner(target, modules)
                if owner is not None and owner != module:
                    graph[module].add(owner)
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle as ``[a, b, ..., a]``, or ``None`` (iterative depth-first search)."""
    state: dict[str, int] = {}  # 1: on the current path, 2: finished
    for start in sorted(graph):
        if state.get(start):
            continue
        path, stack = [start], [iter(sorted(graph[start]))]
        state[start] = 1
        while stack:
            nxt = next(stack[-1], None)
            if nxt is None:
                state[path.pop()] = 2
                stack.pop()
            elif state.get(nxt) == 1:
                return path[path.index(nxt):] + [nxt]
            elif not state.get(nxt):
                state[nxt] = 1
                path.append(nxt)
                stack.append(iter(sorted(graph.get(nxt, ()))))
    return None


def long_functions(root: Path, packages: tuple[str, ...] = PACKAGES,
                   limit: int = MAX_FUNCTION_LINES) -> list[str]:
    """``file:line name (N lines)`` for every function or method longer than ``limit``."""
    offenders = []
    for path in _modules(root, packages).values():
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                first = min([node.lineno] + [d.lineno for d in node.decorator_list])
                n = node.end_lineno - first + 1
                if n > limit:
                    rel = path.relative_to(root).as_posix()
                    offenders.append(f"{rel}:{node.lineno} {node.name} ({n} lines)")
    return sorted(offenders)


def test_the_checks_catch_a_synthetic_cycle_and_a_long_function(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    # a -> pkg.sub.b through `from pkg.sub import b` at module level; b -> a lazily.
    (pkg / "a.py").write_text("from pkg.sub import b\n")
    body = "".join(f"    x{k} = {k}\n" for k in range(99))
    (pkg / "sub" / "b.py").write_text(f"def late():\n    from .. import a\n{body}\n"
                                      "def short():\n    return 1\n")
    graph = import_graph(tmp_path, ("pkg",))
    assert graph["pkg.a"] == {"pkg.sub.b"} and graph["pkg.sub.b"] == {"pkg.a"}
    assert find_cycle(graph) == ["pkg.a", "pkg.sub.b", "pkg.a"]
    assert long_functions(tmp_path, ("pkg",)) == ["pkg/sub/b.py:1 late (101 lines)"]
    assert long_functions(tmp_path, ("pkg",), limit=101) == []
    (pkg / "sub" / "b.py").write_text("import pkg.sub\n")  # a package's own __init__: no cycle
    assert find_cycle(import_graph(tmp_path, ("pkg",))) is None


def test_no_import_cycle_between_project_modules():
    graph = import_graph(ROOT)
    assert "planner.pipeline" in graph and graph["planner.pipeline"]  # the walk found edges
    cycle = find_cycle(graph)
    assert cycle is None, "import cycle: " + " -> ".join(cycle or [])


def test_no_function_is_longer_than_the_limit():
    offenders = long_functions(ROOT)
    assert not offenders, (f"{len(offenders)} functions over {MAX_FUNCTION_LINES} lines:\n  "
                           + "\n  ".join(offenders))
