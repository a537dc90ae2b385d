"""The package's layers import only downwards, and no modules import each other in a cycle.

Layers, lowest first (README, "How the code is laid out"):

    foundation (vicesbook, constants, paths, the GL state) -> robots -> control -> tasks
    -> rl (and the Gymnasium wrapper) -> experiments -> campaign -> command line

A module may import its own layer and those below it. Every ``import`` counts, the ones inside
functions too (a lazy import is still a dependency). The walk reads the source with ``ast``, so
it also sees imports that only run on some paths.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "vicesbook"

# single modules -> layer
MODULES = {
    "vicesbook": 0,
    "vicesbook.constants": 0,
    "vicesbook.paths": 0,
    "vicesbook.glstate": 0,
    "vicesbook.cli_args": 0,  # argparse types and formatting only (the commands' own modules use it)
    "vicesbook.gym": 4,
    "vicesbook.__main__": 7,
}
# packages -> layer (every module inside)
PACKAGES = {
    "vicesbook.robots": 1,
    "vicesbook.control": 2,
    "vicesbook.tasks": 3,
    "vicesbook.rl": 4,
    "vicesbook.experiments": 5,
    "vicesbook.campaign": 6,
}
NAMES = ("foundation", "robots", "control", "tasks", "rl", "experiments", "campaign", "command line")


def module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def layer(module: str) -> int:
    """The module's layer; a ``KeyError`` for a module that no layer names."""
    if module in MODULES:
        return MODULES[module]
    for package, level in PACKAGES.items():
        if module == package or module.startswith(package + "."):
            return level
    raise KeyError(f"{module} belongs to no layer: add it to MODULES or PACKAGES")


def modules() -> dict[str, Path]:
    return {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def imports(path: Path, known: dict[str, Path]) -> set[str]:
    """The vicesbook modules ``path`` imports (``from pkg import submodule`` names the
    submodule; ``from module import name`` names the module)."""
    me = module_name(path)
    package = me if path.name == "__init__.py" else me.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) \
                and node.value in known:  # importlib.import_module("vicesbook....")
            out.add(node.value)
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[:len(package.split(".")) - node.level + 1]
                base = ".".join(up + ([base] if base else []))
            for a in node.names:
                sub = f"{base}.{a.name}"
                out.add(sub if sub in known else base)
    return {m for m in out if m == "vicesbook" or m.startswith("vicesbook.")}


def graph() -> dict[str, set[str]]:
    known = modules()
    return {name: imports(path, known) - {name} for name, path in known.items()}


def upward_imports(edges: dict[str, set[str]]) -> list[str]:
    bad = []
    for src, targets in sorted(edges.items()):
        for dst in sorted(targets):
            if layer(dst) > layer(src):
                bad.append(f"{src} ({NAMES[layer(src)]}) imports {dst} ({NAMES[layer(dst)]})")
    return bad


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Import cycles between modules, a module importing its own package's ``__init__`` (which
    imports it back) included."""
    def deps(m):
        return edges.get(m, set())

    found, state = [], {}

    def visit(m, stack):
        state[m] = "open"
        stack.append(m)
        for d in sorted(deps(m)):
            if state.get(d) == "open":
                found.append(stack[stack.index(d):] + [d])
            elif d not in state:
                visit(d, stack)
        stack.pop()
        state[m] = "done"

    for m in sorted(edges):
        if m not in state:
            visit(m, [])
    return found


def test_every_module_belongs_to_a_layer():
    for name in modules():
        assert layer(name) in range(len(NAMES)), name
    with pytest.raises(KeyError, match="belongs to no layer"):
        layer("vicesbook.somewhere_new")


def test_no_layer_imports_a_layer_above_it():
    assert upward_imports(graph()) == []


def test_no_modules_import_each_other_in_a_cycle():
    assert cycles(graph()) == []


def test_the_check_fails_on_an_added_upward_import(tmp_path, monkeypatch):
    """A deliberately added upward import (control importing the campaign) is caught, as is the
    cycle it would close."""
    edges = graph()
    # modules named by string (importlib) count: the tasks' registry
    assert {"vicesbook.tasks.door", "vicesbook.tasks.wiping"} <= edges["vicesbook.tasks"]
    edges["vicesbook.control.loop"] = edges["vicesbook.control.loop"] | {"vicesbook.tasks.base"}
    assert upward_imports(edges) == [
        "vicesbook.control.loop (control) imports vicesbook.tasks.base (tasks)"]
    assert any(c[0] == c[-1] and "vicesbook.control.loop" in c for c in cycles(edges))
    # and on source text, through the same parser
    src = tmp_path / "vicesbook" / "robots"
    src.mkdir(parents=True)
    (src / "bad.py").write_text("def f():\n    from vicesbook.rl import ppo\n")
    monkeypatch.setattr(sys.modules[__name__], "PACKAGE", tmp_path / "vicesbook")
    assert imports(src / "bad.py", {"vicesbook.rl.ppo": src}) == {"vicesbook.rl.ppo"}


@pytest.mark.parametrize("limit", [620])
def test_no_module_is_longer_than_about_600_lines(limit):
    long = {name: n for name, path in modules().items()
            if (n := len(path.read_text().splitlines())) > limit}
    assert long == {}


def _body_lines(fn: ast.FunctionDef) -> int:
    body = fn.body
    if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant) \
            and isinstance(body[0].value.value, str):
        body = body[1:]  # the docstring does not count
    return body[-1].end_lineno - body[0].lineno + 1 if body else 0


def test_no_function_body_is_longer_than_about_60_lines():
    """Except the flat numba kernels (``cached_njit``), whose loops must stay in one function for
    the compiler and whose arguments come packed in tuples."""
    long = {}
    for name, path in modules().items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                kernel = any(ast.unparse(d) == "cached_njit" for d in node.decorator_list)
                if not kernel and (n := _body_lines(node)) > 60:
                    long[f"{name}.{node.name}"] = n
    assert long == {}
