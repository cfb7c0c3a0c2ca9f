"""Module boundaries: no module reaches into another's private names.

Read with ``ast`` from the source folders (the text of the code, not the installed
package's behaviour).  Three things are refused:

- ``from X import _name`` and ``import X._name`` (or ``from X._mod import ...``) where X
  is a project module: swarmshape's packages, a relative import, or a local module of
  tests/ or benchmarks/ (``designs``, ``bench_sim`` ...);
- ``something._name`` on anything but ``self`` or ``cls``: an imported module's private
  name (``scenario._read_toml``), or an object's private state (``result._region_fn``),
  which only the object's own methods read.

Dunder names (``__init__``, ``__version__``) are public by Python's convention.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
FOLDERS = ("symbolic", "codegen", "sim", "verify", "swarmshape", "tests", "benchmarks")
#: Import roots of the project besides relative imports: the installed package, the
#: pre-namespace folder names, and the local modules that tests and benchmarks import.
PROJECT_ROOTS = {"swarmshape", "symbolic", "codegen", "sim", "verify"} | {
    p.stem for folder in ("tests", "benchmarks") for p in (ROOT / folder).glob("*.py")
}
#: Documented public API that happens to start with an underscore: namedtuple's methods,
#: os._exit, IPython's rich display hooks, and SymPy's printer entry point for a custom
#: function's ``_latex``/``_sympystr`` (its printing guide calls ``printer._print(arg)``).
PUBLIC_UNDERSCORE = {"_replace", "_asdict", "_fields", "_make", "_exit", "_repr_html_", "_repr_latex_", "_print"}


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__")) and name not in PUBLIC_UNDERSCORE


def _is_project(module: str | None, level: int) -> bool:
    return level > 0 or (module is not None and module.split(".")[0] in PROJECT_ROOTS)


def violations(source: str, filename: str) -> list[str]:
    """Every private name that ``source`` takes from another module or object, as "line: text"."""
    tree = ast.parse(source, filename)
    found: list[str] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if not _is_project(alias.name, 0):
                    continue
                if any(_private(part) for part in alias.name.split(".")):
                    found.append(f"{node.lineno}: import {alias.name}")
        elif isinstance(node, ast.ImportFrom) and _is_project(node.module, node.level):
            if node.module and any(_private(part) for part in node.module.split(".")):
                found.append(f"{node.lineno}: from {'.' * node.level}{node.module} import ...")
            for alias in node.names:
                if _private(alias.name):
                    found.append(f"{node.lineno}: from {'.' * node.level}{node.module or ''} import {alias.name}")
        elif isinstance(node, ast.Attribute) and _private(node.attr):
            base = node.value
            if isinstance(base, ast.Name) and base.id in ("self", "cls"):
                continue
            found.append(f"{node.lineno}: {ast.unparse(node)}")
    return sorted(found, key=lambda v: int(v.split(":", 1)[0]))


def _files() -> list[Path]:
    return sorted(p for folder in FOLDERS for p in (ROOT / folder).rglob("*.py"))


def test_the_checker_sees_each_kind_of_reach():
    src = (
        "from swarmshape.scenario import _read_toml, load_scenario\n"
        "from .checks import _helper\n"
        "import swarmshape.sim._private\n"
        "from swarmshape import sim\n"
        "from bench_sim import scaled_circle as _alias\n"
        "sim._cache\n"
        "result._region_fn = 1\n"
        "self._ok, cls._ok, obj.__dict__, row._replace(a=1)\n"
        "from numpy import _private_but_not_ours\n"
    )
    got = [v.split(": ", 1)[1] for v in violations(src, "<test>")]
    assert got == [
        "from swarmshape.scenario import _read_toml",
        "from .checks import _helper",
        "import swarmshape.sim._private",
        "sim._cache",
        "result._region_fn",
    ]


def test_there_are_files_to_check():
    names = {p.relative_to(ROOT).as_posix() for p in _files()}
    assert {"symbolic/files.py", "sim/output.py", "swarmshape/campaign.py", "tests/test_structure.py"} <= names


@pytest.mark.parametrize("path", _files(), ids=lambda p: p.relative_to(ROOT).as_posix())
def test_no_private_name_crosses_a_module(path):
    rel = path.relative_to(ROOT).as_posix()
    found = violations(path.read_text(encoding="utf-8"), rel)
    assert not found, f"{rel} reaches into private names:\n" + "\n".join(found)
