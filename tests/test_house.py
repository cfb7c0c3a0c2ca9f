"""The house rules of the code base, checked on the source: functions of a screen or
less, C in C files, one atomic-write helper, layers that import one way."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("symbolic", "codegen", "sim", "verify", "swarmshape")
LAYER_OF = {"symbolic": 0, "codegen": 1, "sim": 2, "verify": 3, "swarmshape": 4}


def _modules(*folders: str) -> list[Path]:
    return sorted(p for f in folders for p in (ROOT / f).rglob("*.py"))


def _docstrings(tree: ast.AST) -> set[int]:
    ids = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                ids.add(id(body[0].value))
    return ids


@pytest.mark.parametrize("path", _modules(*PACKAGES, "tests", "benchmarks"), ids=lambda p: str(p.relative_to(ROOT)))
def test_no_function_over_100_lines(path):
    tree = ast.parse(path.read_text(encoding="utf-8"))
    long = [
        f"{n.name} ({n.end_lineno - n.lineno + 1} lines)"
        for n in ast.walk(tree)
        if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)) and n.end_lineno - n.lineno + 1 > 100
    ]
    assert not long


@pytest.mark.parametrize("path", _modules(*PACKAGES), ids=lambda p: str(p.relative_to(ROOT)))
def test_no_c_in_python_strings(path):
    """C lives in .c/.h files (codegen/c, sim/c); a string literal may hold a few lines of template."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    docs = _docstrings(tree)
    offenders = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docs:
            text = node.value
            c_like = text.count(";\n") + text.count("{\n") + text.count("#include") + text.count("#define")
            if text.count("\n") > 6 and c_like >= 2:
                offenders.append(f"line {node.lineno}: {text.count(chr(10))} lines")
    assert not offenders


def test_one_atomic_write_helper():
    """Every file the package writes goes through symbolic.files: no other module moves a
    temporary file into place or makes one."""
    movers = {"replace", "rename", "mkstemp", "NamedTemporaryFile"}
    users = []
    for path in _modules(*PACKAGES):
        if path.relative_to(ROOT).as_posix() == "symbolic/files.py":
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr in movers:
                owner = node.func.value
                if isinstance(owner, ast.Name) and owner.id in {"os", "tempfile", "shutil"}:
                    users.append(f"{path.relative_to(ROOT)}:{node.lineno} {owner.id}.{node.func.attr}")
    assert not users


@pytest.mark.parametrize("path", _modules(*PACKAGES), ids=lambda p: str(p.relative_to(ROOT)))
def test_layers_import_one_way(path):
    """symbolic imports none of the others, codegen only symbolic, sim those two, verify those three."""
    own = path.relative_to(ROOT).parts[0]
    tree = ast.parse(path.read_text(encoding="utf-8"))
    above = []
    for node in ast.walk(tree):
        names = []
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        for name in names:
            parts = name.split(".")
            if parts[0] == "swarmshape" and len(parts) > 1:
                layer = parts[1] if parts[1] in LAYER_OF else "swarmshape"
                if LAYER_OF[layer] > LAYER_OF[own]:
                    above.append(name)
    assert not above
