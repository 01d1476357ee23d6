"""The package's layout is its pipeline: ``sim -> dataset -> methods -> learn -> bench ->
study -> cli``, over the shared helpers (files, errors, seeds, config, figures) and under
the command line's own modules (apply, frames). Every import of the package's own modules,
lazy ones inside functions included, goes down the layers (or sideways within one), and no
two modules import each other, directly or through others."""

from __future__ import annotations

import ast
from pathlib import Path

from conftest import REPO

PACKAGE = REPO / "rsobench"
LAYERS = ("helpers", "sim", "dataset", "methods", "learn", "bench", "study", "cli")
TOP_LEVEL = {"files": "helpers", "errors": "helpers", "seeds": "helpers", "config": "helpers", "figures": "helpers", "machine": "helpers",
             "apply": "cli", "frames": "cli", "cli": "cli"}


def _module(path: Path) -> str:
    parts = path.relative_to(REPO).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path) -> set[str]:
    """The rsobench modules a file imports (absolute names)."""
    module = _module(path)
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.startswith("rsobench")}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            if name.startswith("rsobench"):
                candidates = [f"{name}.{a.name}" for a in node.names]
                found |= {c for c in candidates if _exists(c)} or {name}
    return {name for name in found if name != module}


def _exists(name: str) -> bool:
    path = REPO.joinpath(*name.split("."))
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


def _layer(module: str) -> int | None:
    """A module's layer; None for the package itself (its ``__init__`` re-exports the API)."""
    parts = module.split(".")
    if len(parts) < 2:
        return None
    return LAYERS.index(TOP_LEVEL.get(parts[1], parts[1]))


def _graph() -> dict[str, set[str]]:
    return {_module(p): _imports(p) for p in PACKAGE.rglob("*.py") if "_shipped" not in p.parts}


def test_imports_go_down_the_layers():
    upward = []
    for module, imported in _graph().items():
        here = _layer(module)
        for other in imported:
            there = _layer(other)
            if here is not None and there is not None and there > here:
                upward.append(f"{module} imports {other}")
    assert not upward, upward


def test_no_import_circle():
    graph = _graph()
    done: set[str] = set()

    def visit(module: str, path: list[str]) -> list[str] | None:
        if module in path:
            return path[path.index(module):] + [module]
        if module in done:
            return None
        for other in sorted(graph.get(module, ())):
            circle = visit(other, path + [module])
            if circle:
                return circle
        done.add(module)
        return None

    for module in sorted(graph):
        circle = visit(module, [])
        assert circle is None, " -> ".join(circle)
