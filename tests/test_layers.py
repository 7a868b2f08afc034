"""The import graph of the source tree: the algorithm package stays free of service plumbing,
no folder imports one above it, and no module-level import cycle exists.

Layers, lowest first (a folder may import its own layer's folders only where listed):
``adfq`` (the algorithm) < ``envs`` < ``services.plumbing`` < the four services and
``services.watchers`` < ``services.runners`` < ``reproduce`` < ``services.cli``.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("adfq", "envs", "services", "reproduce")
LAYER = {
    "adfq": 0,
    "services": 0,  # the bare package: empty, imports nothing
    "envs": 1,
    "services.plumbing": 2,
    "services.actor": 3,
    "services.learner": 3,
    "services.replay": 3,
    "services.evaluator": 3,
    "services.watchers": 3,
    "services.runners": 4,
    "reproduce": 5,
    "services.cli": 6,
}
PLUMBING_LIBRARIES = ("zenoh", "mcap", "mcap_zstd", "cryptography", "starlette", "uvicorn")


def _folder(module: str) -> str:
    """The layer unit a module belongs to: ``services.<x>`` for services, else the package."""
    parts = module.split(".")
    if parts[0] == "services" and len(parts) > 1:
        return f"services.{parts[1]}"
    return parts[0]


def _modules() -> dict[str, Path]:
    found = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            found[name] = path
    return found


def _is_type_checking(node: ast.AST) -> bool:
    return isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test)


def _imports(path: Path, module_level_only: bool, known: frozenset[str] = frozenset()) -> list[str]:
    """Absolute module names imported by a file (all of them, or those run at import time).

    ``from pkg import sub`` counts as an import of ``pkg.sub`` alone when ``pkg.sub`` is in
    ``known``: the idiom does not need ``pkg`` to have finished initialising.
    """
    names: list[str] = []

    def visit(node: ast.AST, top: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if _is_type_checking(child):
                continue
            if isinstance(child, ast.Import):
                names.extend(alias.name for alias in child.names)
            elif isinstance(child, ast.ImportFrom) and child.module and child.level == 0:
                subs = [f"{child.module}.{alias.name}" for alias in child.names]
                names.extend(subs if all(sub in known for sub in subs) else [child.module])
            inner = isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda)
            if not (module_level_only and inner):
                visit(child, top and not inner)

    visit(ast.parse(path.read_text()), True)
    return names


def test_the_algorithm_package_imports_no_service_plumbing() -> None:
    offenders = []
    for name, path in _modules().items():
        if _folder(name) not in ("adfq", "envs"):
            continue
        for imported in _imports(path, module_level_only=False):
            top = imported.split(".")[0]
            if top in PLUMBING_LIBRARIES or top in ("services", "reproduce"):
                offenders.append(f"{name} imports {imported}")
    assert not offenders, "\n".join(offenders)


def test_importing_every_algorithm_module_loads_no_plumbing_library() -> None:
    """The same rule at run time: import all of ``adfq`` in a fresh interpreter."""
    code = (
        "import importlib, pkgutil, sys\n"
        "import adfq\n"
        "for info in pkgutil.walk_packages(adfq.__path__, 'adfq.'):\n"
        "    importlib.import_module(info.name)\n"
        f"print(sorted(m for m in sys.modules if m.split('.')[0] in {PLUMBING_LIBRARIES!r}))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == "[]", out.stdout


def test_no_folder_imports_one_above_it() -> None:
    modules = _modules()
    upward = []
    for name, path in modules.items():
        here = _folder(name)
        assert here in LAYER, f"{name}: folder {here} has no layer in this test"
        for imported in _imports(path, module_level_only=False):
            if imported.split(".")[0] not in PACKAGES:
                continue
            there = _folder(imported)
            if there != here and LAYER.get(there, -1) >= LAYER[here]:
                upward.append(f"{name} ({here}) imports {imported} ({there})")
    assert not upward, "\n".join(sorted(set(upward)))


def test_no_import_cycle_at_module_level() -> None:
    modules = _modules()
    graph = {
        name: sorted(
            {
                i
                for i in _imports(path, module_level_only=True, known=frozenset(modules))
                if i in modules and i != name
            }
        )
        for name, path in modules.items()
    }
    state: dict[str, int] = {}
    cycles: list[list[str]] = []

    def walk(node: str, stack: list[str]) -> None:
        state[node] = 1
        stack.append(node)
        for nxt in graph[node]:
            if state.get(nxt) == 1:
                cycles.append([*stack[stack.index(nxt) :], nxt])
            elif nxt not in state:
                walk(nxt, stack)
        stack.pop()
        state[node] = 2

    for name in graph:
        if name not in state:
            walk(name, [])
    assert not cycles, "\n".join(" -> ".join(c) for c in cycles)


@pytest.mark.parametrize("bad", ["services.plumbing.wire", "zenoh"])
def test_the_walk_sees_a_function_local_import(tmp_path: Path, bad: str) -> None:
    """The checks above would miss a lazy import if the walk skipped function bodies."""
    source = tmp_path / "m.py"
    source.write_text(f"def f():\n    import {bad}\n")
    assert bad in _imports(source, module_level_only=False)
    assert bad not in _imports(source, module_level_only=True)
