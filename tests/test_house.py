"""The house rules of the code base, checked on the source: functions of a screen or
less, C in C files, one atomic-write helper, layers that import one way, and text in the
present tense."""

from __future__ import annotations

import ast
import re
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


MAX_MODULE_LINES = 600


def _module_names() -> dict[str, Path]:
    """Every product module by its installed name (``swarmshape.sim.rhs`` for sim/rhs.py)."""
    names = {}
    for folder in PACKAGES:
        prefix = ["swarmshape"] if folder == "swarmshape" else ["swarmshape", folder]
        for path in (ROOT / folder).rglob("*.py"):
            parts = [p for p in path.relative_to(ROOT / folder).with_suffix("").parts if p != "__init__"]
            names[".".join(prefix + parts)] = path
    return names


def _type_checking_only(tree: ast.AST) -> set[int]:
    """ids of the imports under ``if TYPE_CHECKING:``: annotations for a reader and a type
    checker, never executed, so no import order can depend on them."""
    ids = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and ast.unparse(node.test) in ("TYPE_CHECKING", "typing.TYPE_CHECKING"):
            ids.update(id(n) for stmt in node.body for n in ast.walk(stmt))
    return ids


def import_graph(names: dict[str, Path]) -> dict[str, set[str]]:
    """Module -> the product modules it imports, at module level or inside a function."""
    graph: dict[str, set[str]] = {}
    for name, path in names.items():
        tree = ast.parse(path.read_text(encoding="utf-8"))
        skip = _type_checking_only(tree)
        package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
        edges = set()
        for node in ast.walk(tree):
            if id(node) in skip:
                continue
            if isinstance(node, ast.ImportFrom):
                base = package[: len(package) - node.level + 1] if node.level else []
                module = ".".join(base + ([node.module] if node.module else [])) if node.level else node.module
                targets = [f"{module}.{a.name}" if f"{module}.{a.name}" in names else module for a in node.names]
            elif isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                continue
            edges.update(t for t in targets if t in names and t != name)
        graph[name] = edges
    return graph


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan's algorithm, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found = []
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is None:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    component = []
                    while True:
                        top = stack.pop()
                        on_stack.discard(top)
                        component.append(top)
                        if top == node:
                            break
                    if len(component) > 1:
                        found.append(sorted(component))
            elif child not in index:
                index[child] = low[child] = len(index)
                stack.append(child)
                on_stack.add(child)
                work.append((child, iter(sorted(graph[child]))))
            elif child in on_stack:
                low[node] = min(low[node], index[child])
    return found


def test_the_circle_finder_sees_a_circle_through_a_function_level_import(tmp_path):
    for folder in ("a", "b"):
        (tmp_path / folder).mkdir()
    (tmp_path / "a" / "one.py").write_text("from . import two\n")
    (tmp_path / "a" / "two.py").write_text("def f():\n    from .three import g\n")
    (tmp_path / "a" / "three.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from . import one\n")
    (tmp_path / "b" / "four.py").write_text("def f():\n    from swarmshape.b import five\n")
    (tmp_path / "b" / "five.py").write_text("import swarmshape.b.four\n")
    names = {f"swarmshape.{p.parent.name}.{p.stem}": p for p in tmp_path.rglob("*.py")}
    assert circles(import_graph(names)) == [["swarmshape.b.five", "swarmshape.b.four"]]
    (tmp_path / "a" / "three.py").write_text("from . import one\n")
    assert sorted(circles(import_graph(names))) == [
        ["swarmshape.a.one", "swarmshape.a.three", "swarmshape.a.two"],
        ["swarmshape.b.five", "swarmshape.b.four"],
    ]


def test_no_import_circle():
    """Function-level imports count (they hide a circle from Python, not from a reader)."""
    assert circles(import_graph(_module_names())) == []


def test_no_module_over_600_lines():
    long = {
        path.relative_to(ROOT).as_posix(): n
        for path in _module_names().values()
        if (n := len(path.read_text(encoding="utf-8").splitlines())) > MAX_MODULE_LINES
    }
    assert long == {}


#: Words that tell the code's history rather than what is true: someone's trial run, a work
#: session, an issue or a helper by number.
HISTORY = re.compile(r"\b(?:sessions?|trials?|issue\s+\d+|helper-\d+)\b", re.IGNORECASE)
#: pytest's fixture scope, the one use of the word "session" that is no history.
PYTEST_SCOPE = re.compile(r"""scope\s*=\s*["']session["']""")
PROSE = ("symbolic", "codegen", "sim", "verify", "swarmshape", "benchmarks", "examples", "docs")


def _prose_files() -> list[Path]:
    files = [ROOT / "README.md", ROOT / "CONTRIBUTING.md"]
    for folder in PROSE:
        for path in sorted((ROOT / folder).rglob("*")):
            parts = path.relative_to(ROOT).parts
            if path.is_file() and "__pycache__" not in parts and parts[:2] != ("docs", "_build"):
                files.append(path)
    return files


def _history_words(text: str) -> list[str]:
    return [m.group(0) for m in HISTORY.finditer(PYTEST_SCOPE.sub("", text))]


def test_the_product_states_what_is_true_now():
    """No session, trial, issue N or helper-N in the product's code, text or test names."""
    found = []
    for path in _prose_files():
        try:
            text = path.read_bytes().decode("utf-8")
        except UnicodeDecodeError:  # an image or another binary file
            continue
        for number, line in enumerate(text.splitlines(), 1):
            found += [f"{path.relative_to(ROOT)}:{number}: {w}" for w in _history_words(line)]
    for path in _modules("tests"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.name.startswith("test_"):
                words = _history_words(node.name.replace("_", " "))
                found += [f"{path.relative_to(ROOT)}:{node.lineno}: {node.name} ({w})" for w in words]
    assert found == []


def test_the_history_words_are_found_and_pytest_scope_is_not():
    said = "A trial's seed (issue 31, helper-2) from the last Session; trial_step, issues 4"
    assert _history_words(said) == ["trial", "issue 31", "helper-2", "Session"]
    assert _history_words('@pytest.fixture(scope="session")') == []
