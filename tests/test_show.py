"""Rough edges of `swarmshape show`, `shapes` and the expression parser."""

from __future__ import annotations

import subprocess
import sys

import pytest
import swarmshape.symbolic as S
import sympy as sp
from swarmshape.symbolic.display import display_terms
from swarmshape.symbolic.expr import ExpressionError, parse_expression

from swarmshape.cli import main


def test_show_wraps_to_columns_and_summary_drops_the_derived_terms(capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "70")
    assert main(["show", "paper-crescent"]) == 0
    full = capsys.readouterr().out
    assert "Derived terms for robot i" in full
    assert max(len(line) for line in full.splitlines()) <= 70
    assert main(["show", "paper-crescent", "--summary"]) == 0
    short = capsys.readouterr().out
    assert "Derived terms" not in short and "Robot model" in short


def test_heaviside_is_printed_as_h_everywhere():
    """SymPy prints Heaviside as θ(·), the parameter vector's letter; the derived terms never do."""
    assert "θ(" in sp.pretty(sp.Heaviside(sp.Symbol("f")))  # the clash the display removes
    for ctrl in (S.derive(S.circle()), S.derive(S.crescent()), S.derive(S.ball())):
        text = " ".join(t for _, t in display_terms(ctrl, width=60))
        assert "θ(" not in text and "Heaviside" not in text
        assert "H(" in text


def test_show_survives_a_closed_pipe():
    cmd = f"{sys.executable} -P -m swarmshape show paper-crescent | head -1"
    proc = subprocess.run(["bash", "-c", cmd], capture_output=True, text=True, check=False)
    assert proc.stdout.startswith("Scenario paper-crescent")
    assert "Traceback" not in proc.stderr and "BrokenPipe" not in proc.stderr


def test_x3_in_a_2d_design_names_the_dimension_and_caret_suggests_power():
    names = {"x1": sp.Symbol("x1"), "x2": sp.Symbol("x2")}
    with pytest.raises(
        ExpressionError, match=r"region.expr: unknown name 'x3': the design is 2-dimensional \(coordinates x1, x2 only\)"
    ):
        parse_expression("x1**2 + x3**2 - 1", names, field="region.expr")
    with pytest.raises(
        ExpressionError,
        match=r"region.expr: the operator \^ \(BitXor\) is not allowed \(col 3\); write a power with \*\*: 'x1\*\*2 - 1'$",
    ):
        parse_expression("x1^2 - 1", names, field="region.expr")
    with pytest.raises(ExpressionError, match=r"unknown name 'y'; expected one of"):
        parse_expression("y - 1", names, field="region.expr")


def test_shapes_prints_whole_descriptions(capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "200")
    assert main(["shapes"]) == 0
    raw = capsys.readouterr().out
    out = " ".join(raw.split())
    doc = " ".join(S.crescent.__doc__.strip().split("\n\n")[0].split()).replace("``", "")
    assert doc in out and doc.endswith(".") and "``" not in raw  # reST literals read as plain text
    # the scenarios' descriptions start in one column, the longest name included
    from swarmshape import BUILTIN_SCENARIOS, load_scenario

    starts = {
        line.index(load_scenario(n).description)
        for n in BUILTIN_SCENARIOS
        for line in raw.splitlines()
        if line.startswith(f"  {n} ")
    }
    assert len(starts) == 1
