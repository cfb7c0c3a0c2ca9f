"""Bounded work for any input, and the potential's and the start's conditions proved or refused.

Each case is an input that can make a definition-time step hang, eat gigabytes or end in a
traceback: it ends in one line naming the field, in bounded time and memory.  The slow
and the memory-hungry ones run in a child process (a hang there is a failed test, not a
stuck suite), measured with ``RUSAGE_CHILDREN``.
"""

from __future__ import annotations

import os
import resource
import socket
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
import swarmshape.symbolic as S
from swarmshape.symbolic import limits
from swarmshape.symbolic import potentials as P
from swarmshape.symbolic.expr import MAX_DEGREE, MAX_TERMS, expansion_bound, parse_expression
from test_hardening import BASE, set_in, toml_text

from swarmshape import load_scenario
from swarmshape.cli import main

#: Seconds and bytes no input may take (the catalogue's bound), with room for a loaded machine.
SECONDS = 30
BYTES = 2 * 1024**3


def _child(code: str, cwd, args: list[str] | None = None, timeout: float = 90) -> tuple[subprocess.CompletedProcess, float, int]:
    """Run ``code`` in a fresh interpreter: (its result, wall seconds, peak resident bytes of the largest child so far)."""
    start = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-P", "-c", textwrap.dedent(code), *(args or [])],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    elapsed = time.perf_counter() - start
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024  # the largest child so far: an upper bound
    return proc, elapsed, peak


LOAD = """
    import sys
    from swarmshape import load_scenario
    try:
        load_scenario("s.toml")
    except ValueError as exc:
        print(exc)
        sys.exit(2)
    print("accepted")
"""


# ----------------------------------------------------------------------------- expressions and potentials

BOMBS = [
    # (case, scenario, fragment of the one line)
    (
        "degree 1e8 by nested powers",
        set_in(BASE, "objective.0.expr", "((((x1**100)**100)**100)**100) + x2**2 - 1"),
        "objective[1].expr: expected a polynomial degree at most 1000, got 100,000,000",
    ),
    (
        "region potential exp(exp(exp(f)))",
        set_in(BASE, "objective.0.potential", "k*(exp(exp(exp(f))) - exp(exp(1)))*f"),
        "objective[1].potential: expected P(0) = 0",
    ),
]


@pytest.mark.parametrize(("case", "data", "fragment"), BOMBS, ids=[c[0] for c in BOMBS])
def test_a_bomb_is_refused_in_bounded_time_and_memory(tmp_path, case, data, fragment):
    """Unbounded, the degree 1e8 reaches 5.3 GB in 60 s in the radial test, the potential runs
    past 120 s in mpmath (exp at a precision growing with the argument)."""
    (tmp_path / "s.toml").write_text(toml_text(data), encoding="utf-8")
    proc, elapsed, peak = _child(LOAD, tmp_path)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = proc.stdout.strip().splitlines()
    assert len(lines) == 1 and fragment in lines[0], proc.stdout
    assert "Traceback" not in proc.stderr
    assert elapsed < SECONDS and peak < BYTES, (elapsed, peak)


@pytest.mark.parametrize(
    "text",
    ["x1**(x2**100) + x2**2 - 1", "((x1 + x2)**100)**10 - 1"],
    ids=["symbolic-exponent", "degree-1000-in-two-variables"],
)
def test_an_objective_sympy_is_slow_on_is_decided_in_bounded_time(tmp_path, text):
    """x1**(x2**100): SymPy's subs of ρ = 10**6 computes an exact power with a 600-digit exponent
    (more than 120 s); ((x1 + x2)**100)**10, within the degree limit, expands for minutes in the
    leading-form test.  So ρ is evaluated, and each SymPy step has a limit past which sampling decides."""
    (tmp_path / "s.toml").write_text(toml_text(set_in(BASE, "objective.0.expr", text)), encoding="utf-8")
    proc, elapsed, peak = _child(LOAD, tmp_path)
    assert proc.returncode in (0, 2) and len(proc.stdout.strip().splitlines()) == 1, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr
    assert elapsed < SECONDS and peak < BYTES, (elapsed, peak)


OVERFLOWS = [
    ("400-digit literal", "x1**2 + x2**2 - 1" + "0" * 399, "got -1.000e+399"),
    ("product beyond a float", "x1**2 + x2**2 - 1e308*1e308", "got -1.000e+616"),
    ("exp tower", "x1**2 + x2**2 - exp(exp(exp(exp(9))))", "got -exp(exp(exp(exp(9))))"),
    ("coefficient beyond a float", "1e200*1e200*x1**2 + x2**2 - 1", "got 1.000e+400"),
]


@pytest.mark.parametrize(("case", "text", "given"), OVERFLOWS, ids=[c[0] for c in OVERFLOWS])
def test_a_constant_beyond_a_float_is_refused_where_it_is_read(tmp_path, monkeypatch, capsys, case, text, given):
    """Refused where it is read, not as an OverflowError from lambdify in the interior-point search."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "s.toml").write_text(toml_text(set_in(BASE, "objective.0.expr", text)), encoding="utf-8")
    assert main(["simulate", "s.toml", "--out", "out"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "objective[1].expr: expected constants within a float's range" in err[0], err
    assert given in err[0], err


@pytest.mark.parametrize(
    ("text", "refused"),
    [
        ("(x1**100)**11 + x2**2 - 1", "polynomial degree at most 1000, got 1,100"),
        ("((x1 + x2 + 1)**100)**3 - 1", "at most 20,000 terms once expanded, got 45,452"),  # 45,451 and the -1
        ("exp((x1**50)**50) - 1", "polynomial degree at most 1000, got 2,500"),  # inside a function too
    ],
)
def test_degree_and_expanded_size_are_bounded_before_expanding(text, refused):
    names = {str(s): s for s in S.body_symbols(2)}
    start = time.perf_counter()
    with pytest.raises(S.ExpressionError, match=refused):
        parse_expression(text, names, field="objective[1].expr")
    assert time.perf_counter() - start < 0.5
    parse_expression("(x1**100)**10 + x2**2 - 1", names)  # degree 1000: the limit itself
    parse_expression("(x1 + x2 + 1)**100 - 1", names)  # 5,151 terms expanded


def test_the_expansion_bound_is_the_count_of_the_expansion():
    x1, x2 = S.body_symbols(2)
    for e in [(x1 + x2 + 1) ** 7, (x1 + 1) ** 3 * (x2 + 2) ** 4, x1**3 * x2**5 + x1]:
        degree, terms = expansion_bound(e)
        expanded = sp_expand(e)
        assert degree == sp_degree(expanded) and terms == len(expanded.as_ordered_terms())
    assert MAX_DEGREE == 1000 and MAX_TERMS == 20_000


def sp_expand(e):
    import sympy as sp

    return sp.expand(e)


def sp_degree(e):
    import sympy as sp

    return sp.Poly(e).total_degree()


def test_a_pole_of_the_pair_potential_inside_0_r_fails_the_load(tmp_path):
    """kij*(r - d)**2/(d - r/2) has Q(r) = Q′(r) = 0 and Q′ ≤ 0, and a pole at d = r/2 = 0.1:
    refused, where a run would diverge with remedies that blame the gains."""
    (tmp_path / "s.toml").write_text(toml_text(set_in(BASE, "pair", {"potential": "kij*(r-d)**2/(d-r/2)"})), encoding="utf-8")
    with pytest.raises(
        ValueError, match=r"pair\.potential: .*C¹ on \(0, r\] FAILS: the potential is not continuous .* at d = 1/10"
    ):
        load_scenario(str(tmp_path / "s.toml"))


def test_a_pole_sympy_cannot_place_is_found_by_the_dense_scan(monkeypatch):
    """Where SymPy's continuity domain gives no answer, the uniform scan finds the denominator's root."""
    monkeypatch.setattr(P, "_discontinuity", lambda *a: "")
    monkeypatch.setattr(P, "_smooth_on", lambda *a: False)
    Q = P.pair_potential("kij*(r-d)**2/(d-r/2)")[1]
    rep = P.pair_conditions(Q, 0.2, 1.0)
    (c1,) = [c for c in rep.conditions if c.name.startswith("C¹")]
    assert not c1.holds and "denominator vanishes at d = 1/10" in c1.detail, c1


def test_conditions_not_decided_within_the_limit_are_refused_saying_so(monkeypatch):
    monkeypatch.setattr(P, "CONDITIONS_SECONDS", 0.01)
    rep = P.region_conditions(P.region_potential("k*f**2/2 + k*f**4")[1], 1.0)
    assert not rep.ok and "could not decide the conditions within 0.01 s" in rep.failure(), rep.failure()


def _spin(seconds: float) -> str:
    """Busy for up to ``seconds`` of wall time (processor time is what a limit counts)."""
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        sum(range(1000))
    return "spun"


def test_a_time_limit_stops_a_step_and_nests():
    start = time.perf_counter()
    assert limits.within(0.3, _spin, 5, default="undecided") == "undecided"
    assert time.perf_counter() - start < 4
    start = time.perf_counter()
    with pytest.raises(limits.TimeLimitReached):
        with limits.time_limit(0.2):
            assert limits.within(10, _spin, 5, default="cut") == "cut"  # the outer, shorter limit wins
            assert time.perf_counter() - start < 4
            _spin(5)  # and the outer block is stopped too
    assert time.perf_counter() - start < 4
    assert limits.within(5, lambda: 7) == 7


def test_a_time_limit_counts_processor_time_not_waiting():
    """A step that waits (a loaded machine: the process is not scheduled) is not cut short."""
    assert limits.within(0.2, lambda: time.sleep(0.5) or "waited") == "waited"


def test_the_remedy_names_the_pair_potential_whose_force_blew_up(tmp_path):
    from swarmshape.sim.collapse import force_culprit

    (tmp_path / "s.toml").write_text(toml_text(set_in(BASE, "pair", {"potential": "barrier"})), encoding="utf-8")
    ctrl = load_scenario(str(tmp_path / "s.toml")).controller
    said = force_culprit(ctrl, np.array([1.0, 0.0]), np.array([1e9, 0.0]))
    assert "the pair potential Q(d) =" in said and "'barrier'" in said, said
    assert force_culprit(ctrl, np.array([1e9, 0.0]), np.array([1.0, 0.0])) == ""  # the region term: the gains' remedies


# ----------------------------------------------------------------------------- start files

START = """
    import sys
    from swarmshape.cli import main
    sys.exit(main(sys.argv[1:]))
"""


def _start_commands(where: str) -> list[list[str]]:
    commands = [
        ["verify", "s.toml", "--configuration", where, "--out", "out"],
        ["simulate", "t.toml", "--out", "out"],  # robots.initial in the scenario
    ]
    if where.endswith(".csv"):  # --initial takes the resolved path, which must end in .csv
        commands.append(["simulate", "s.toml", "--initial", where, "--out", "out"])
    return commands


def _special(tmp_path, kind: str) -> str:
    if kind == "fifo":
        path = tmp_path / "start.csv"
        os.mkfifo(path)
        return str(path)
    if kind == "socket":
        path = tmp_path / "start.csv"
        with socket.socket(socket.AF_UNIX) as sock:
            sock.bind(str(path))  # the socket file stays when it is closed
        return str(path)
    return "/dev/zero"


@pytest.mark.parametrize(
    ("kind", "said"),
    [("fifo", "a FIFO (named pipe)"), ("dev-zero", "a character device"), ("socket", "a socket")],
)
def test_a_start_file_must_be_a_regular_file(tmp_path, kind, said):
    """A FIFO can hang the open for ever; /dev/zero (size 0 to stat, so it passes the 50 MB
    check) reads on to a MemoryError at 2.75 GB."""
    where = _special(tmp_path, kind)
    named = where
    if not where.endswith(".csv"):  # robots.initial names a .csv file
        named = str(tmp_path / "zero.csv")
        os.symlink(where, named)
    (tmp_path / "s.toml").write_text(toml_text(BASE), encoding="utf-8")
    (tmp_path / "t.toml").write_text(toml_text(set_in(BASE, "robots.initial", named)), encoding="utf-8")
    for command in _start_commands(where):
        proc, elapsed, peak = _child(START, tmp_path, command, timeout=60)
        lines = proc.stderr.strip().splitlines()
        assert proc.returncode == 2 and len(lines) == 1, (command, proc.stderr)
        assert "expected a regular file" in lines[0] and said in lines[0], lines[0]
        assert elapsed < SECONDS and peak < BYTES, (elapsed, peak)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("content", "fragment"),
    [
        (
            "\n".join(["1,2"] * 9 + ["1," + "9" * 200_000]),
            "expected a CSV of numbers in start.csv, got line 10: field larger than",
        ),
        (
            "\n".join(["1,2"] * 9 + ["1," + "9" * 100]),
            "expected a number of at most 64 characters in start.csv line 10 (robot 10) column 2, got 100",
        ),
        (
            "\n".join(["1,2"] * 9 + ["1e308,2"]),
            "expected a coordinate within ±1e+06 m in start.csv line 10 (robot 10) column 1, got '1e308'",
        ),
        (
            "\n".join(["1,2"] * 9 + ["1_0,2"]),
            "expected a decimal number (digits, '.', an exponent; no '_') in start.csv line 10 (robot 10) column 1, got '1_0'",
        ),
    ],
    ids=["cell-over-csv-limit", "long-cell", "coordinate-1e308", "underscore"],
)
def test_start_values_are_range_checked(tmp_path, monkeypatch, capsys, content, fragment):
    """A cell over 131,072 characters gave _csv.Error, 1e308 a ValueError from the KD-tree, and
    1_0 read as 10 (Python's float() takes underscores)."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "s.toml").write_text(toml_text(BASE), encoding="utf-8")
    (tmp_path / "start.csv").write_text(content)
    assert main(["simulate", "s.toml", "--initial", "start.csv", "--out", "out"]) == 2
    assert main(["verify", "s.toml", "--configuration", "start.csv", "--out", "out"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(fragment in line for line in err), err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.toml", "start.csv"]


@pytest.mark.parametrize("gap", [1e-300, 1e-11])
def test_near_coincident_robots_in_a_start_are_refused_with_both_numbers(tmp_path, monkeypatch, capsys, gap):
    """Two robots 1e-300 apart ran "ok" and never parted (the pair force vanishes as Δx → 0)."""
    monkeypatch.chdir(tmp_path)
    rows = [f"{k * 0.5},{k * 0.25}" for k in range(10)]
    rows[6] = f"{gap!r},0"  # robot 7 beside robot 1 at the origin
    (tmp_path / "start.csv").write_text("\n".join(rows))
    (tmp_path / "s.toml").write_text(toml_text(BASE), encoding="utf-8")
    assert main(["simulate", "s.toml", "--initial", "start.csv", "--out", "out"]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert "robots.initial: expected robots at least 1e-09 r = 2e-10 m apart" in line and "got robots 1 and 7" in line, line
    rows[6] = "0.0000001,0"  # 1e-7 apart: close, but 500 times the threshold
    (tmp_path / "start.csv").write_text("\n".join(rows))
    (tmp_path / "t.toml").write_text(toml_text(set_in(BASE, "robots.initial", "start.csv")), encoding="utf-8")
    assert load_scenario(str(tmp_path / "t.toml")).initial.shape == (10, 2)
