"""The documentation's generated parts: every scenario key and every check, from the code's own tables."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import pytest
from swarmshape.verify.checks import REGISTRY

from swarmshape import scenario

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def ext():
    spec = importlib.util.spec_from_file_location("swarmshape_docs", ROOT / "docs" / "_ext" / "swarmshape_docs.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _page(ext, name: str) -> str:
    return ext.expand((ROOT / "docs" / "guide" / name).read_text(encoding="utf-8"))


def test_every_scenario_key_has_a_row_on_the_format_page(ext):
    page = _page(ext, "scenario.md")
    rows = re.findall(r"^\| `([^`]+)` \|", page, flags=re.M)
    for top in scenario.TOP_KEYS:
        subs = scenario.TABLE_KEYS.get(top)
        if subs is None:
            assert any(r == top or r.startswith((f"[{top}]", f"[[{top}]]")) for r in rows), top
        for sub in subs or ():
            table = f"[[{top}]]" if top == "objective" else f"[{top}]"
            assert f"{table} {sub}" in rows, (top, sub)
    assert len(rows) == len(set(rows)) == len(ext.code_keys())


def test_a_key_without_a_row_stops_the_build(ext, monkeypatch):
    monkeypatch.setitem(scenario.TABLE_KEYS, "robots", {*scenario.TABLE_KEYS["robots"], "colour"})
    with pytest.raises(ValueError, match=r"got none for \['\[robots\] colour'\]"):
        ext.scenario_keys_table()


def test_every_check_has_a_section_in_the_registry_order(ext):
    page = _page(ext, "verification.md")
    assert re.findall(r"^### `(\w+)`$", page, flags=re.M) == [name for name, _ in REGISTRY]


def test_a_check_without_a_section_stops_the_build(ext, monkeypatch):
    monkeypatch.setattr("swarmshape.verify.checks.REGISTRY", [*REGISTRY, ("new_check", None)])
    with pytest.raises(ValueError, match=r"got none for \['new_check'\]"):
        ext.checks_sections()


def test_every_built_in_shape_and_model_is_listed(ext):
    import swarmshape.symbolic as S

    page = _page(ext, "shapes.md")
    for name in [*S.SHAPES, *S.MODELS]:
        assert f"| `{name}` |" in page, name


def test_every_test_the_docs_cite_exists():
    """The faults table and the guides name their tests as ``test_file.py::test_name``."""
    import ast

    pages = [p for p in (ROOT / "docs").rglob("*.md") if "_build" not in p.parts]
    cited = {m for p in pages for m in re.findall(r"(test_\w+\.py)::(\w+)", p.read_text(encoding="utf-8"))}
    assert len(cited) > 20
    missing = []
    for file, name in sorted(cited):
        path = ROOT / "tests" / file
        tree = ast.parse(path.read_text(encoding="utf-8")) if path.exists() else ast.Module(body=[], type_ignores=[])
        names = {n.name for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)}
        if name not in names:
            missing.append(f"{file}::{name}")
    assert missing == []
