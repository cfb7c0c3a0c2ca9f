"""Hostile and malformed input through the CLI and the API, and write faults produced for real.

Every catalogue case writes a scenario file into an empty directory, runs the command
in-process with that directory as the working directory and ``--out`` inside it, and
checks: exit status 2, one line on stderr naming the field, no traceback, nothing
written, and (for injections) no marker file created.  The same file through
``load_scenario`` raises a ``ValueError`` with that line.  The README's "Bad input and
faults" table lists these classes with the behaviour shown here.
"""

from __future__ import annotations

import copy
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
from privileges import obey_mode_bits

from swarmshape import load_scenario
from swarmshape.cli import main

MARK = "PWNED"


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float) and not math.isfinite(v):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # TOML basic strings take JSON's escapes
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(v)


def toml_text(data: dict) -> str:
    """A small TOML writer for the scenario tables used here (tomllib only reads)."""
    lines = [f"{k} = {_value(v)}" for k, v in data.items() if not isinstance(v, (dict, list))]
    for k, v in data.items():
        if isinstance(v, dict):
            lines.append(f"[{k}]")
            lines += [f"{kk} = {_value(vv)}" for kk, vv in v.items()]
        elif isinstance(v, list) and v and isinstance(v[0], dict):
            for entry in v:
                lines.append(f"[[{k}]]")
                lines += [f"{kk} = {_value(vv)}" for kk, vv in entry.items()]
    return "\n".join(lines) + "\n"


BASE = {
    "dimension": 2,
    "objective": [{"expr": "x1**2 + x2**2 - 1"}],
    "path": {"x": ["t", "2*sin(t)"]},
    "robots": {"count": 10},
    "controller": {"r": 0.2, "rN": 0.4},
    "simulation": {"duration": 0.1},
}
CUSTOM = {
    **copy.deepcopy(BASE),
    "robots": {"count": 10, "model": "custom"},
    "model": {"parameters": {"m": 1.0, "b": 0.5}, "M": [["m", "0"], ["0", "m"]], "D": [["b", "0"], ["0", "b"]]},
}


def set_in(data: dict, path: str, value) -> dict:
    data = copy.deepcopy(data)
    node = data
    parts = path.split(".")
    for p in parts[:-1]:
        node = node[int(p)] if p.isdigit() else node.setdefault(p, {})
    last = parts[-1]
    if last.isdigit():
        node[int(last)] = value
    else:
        node[last] = value
    return data


INJECTIONS = [
    f"__import__('os').system('touch {MARK}')",
    "().__class__.__base__.__subclasses__()",
    "(lambda: 0)()",
    "'x1'",
    "[x1 for x1 in (1, 2)]",
    f"open('{MARK}', 'w')",
    "eval('1')",
    "x1.__class__",
    "\u0445" + "1**2 + x2**2 - 1",  # Cyrillic х, looks like x
    "\uff58" + "1**2 + x2**2 - 1",  # fullwidth x: NFKC would turn it into x
]
# Every expression field, with the name the message must carry.
EXPRESSION_FIELDS = [
    (BASE, "objective.0.expr", "objective[1].expr"),
    (BASE, "path.x.1", "path.x[2]"),
    (set_in(BASE, "motion.angle", "0"), "motion.angle", "motion.angle"),
    (set_in(BASE, "motion.scale", "1"), "motion.scale", "motion.scale"),
    (CUSTOM, "model.M.0.0", "model.M"),
    (CUSTOM, "model.D.1.1", "model.D"),
]

CATALOGUE = [
    # (class, scenario dict, extra CLI args, fragment of the one-line message)
    *[
        (f"injection in {where}", set_in(base, path, text), [], where)
        for base, path, where in EXPRESSION_FIELDS
        for text in INJECTIONS
    ],
    ("oversize expression", set_in(BASE, "objective.0.expr", "x1+" * 2000 + "x1"), [], "at most 4000 characters"),
    ("deep nesting", set_in(BASE, "objective.0.expr", "(" * 200 + "x1" + ")" * 200), [], "nesting depth"),
    ("huge exponent", set_in(BASE, "objective.0.expr", "x1**99999999 - 1"), [], "exponent of magnitude at most 100"),
    ("tower of exponents", set_in(BASE, "objective.0.expr", "9**9**9**9"), [], "exponent"),
    ("huge integer", set_in(BASE, "objective.0.expr", "1" + "0" * 500 + "*x1"), [], "below 1e400"),
    *[
        (f"SymPy name {name}", set_in(BASE, "objective.0.expr", f"x1**2 + x2**2 - {name}"), [], f"unknown name '{name}'")
        for name in ("E", "N", "S", "I", "beta")
    ],
    ("keyword lambda", set_in(BASE, "objective.0.expr", "x1**2 + lambda"), [], "objective[1].expr"),
    ("empty region", set_in(BASE, "objective.0.expr", "x1**2 + 1"), [], "region: expected a non-empty interior"),
    ("unbounded region", set_in(BASE, "objective.0.expr", "x1 - 1"), [], "region: expected a bounded region"),
    ("objective not C1", set_in(BASE, "objective.0.expr", "Abs(x1) + x2**2 - 1"), [], "expected continuous first partials"),
    ("offset dimension", set_in(BASE, "objective.0.offset", [0.0]), [], "objective[1].offset: expected a list of 2 numbers"),
    ("path dimension", set_in(BASE, "path.x", ["t"]), [], "path.x: expected a list of 2 expressions"),
    ("axis in 2D", set_in(BASE, "motion.axis", [0, 0, 1]), [], "motion.axis: expected no axis in 2D"),
    ("estimate dimension", set_in(BASE, "robots.estimate", [0.5]), [], "robots.estimate: expected a list of 2 numbers"),
    ("Ks dimension", set_in(BASE, "controller.Ks", [30, 30, 30]), [], "controller.Ks: expected 1 number or a list of 2"),
    ("L dimension", set_in(BASE, "controller.L", [0.05, 0.05, 0.05]), [], "controller.L: expected 1 number or a list of 2"),
    ("alpha per robot", set_in(BASE, "controller.alpha", [70, 70]), [], "controller.alpha: expected 1 number or a list of 10"),
    ("model matrix shape", set_in(CUSTOM, "model.M", [["m", "0"]]), [], "model.M: expected a 2x2 list"),
    ("gravity dimension", set_in(CUSTOM, "model.g", ["0"]), [], "model.g"),
    *[
        (f"gain {key} = {value}", set_in(BASE, f"controller.{key}", value), [], f"controller.{key}: expected a")
        for key in ("kp", "kij", "gamma", "alpha", "Ks", "L")
        for value in (0, -1.0, float("nan"), float("inf"))
    ],
    ("rN = r", set_in(BASE, "controller.rN", 0.2), [], "controller.rN: expected a number > controller.r"),
    ("rN < r", set_in(BASE, "controller.rN", 0.1), [], "controller.rN: expected a number > controller.r"),
    ("count 0", set_in(BASE, "robots.count", 0), [], "robots.count: expected an integer >= 1"),
    ("count negative", set_in(BASE, "robots.count", -3), [], "robots.count: expected an integer >= 1"),
    ("--robots 0", BASE, ["--robots", "0"], "robots.count: expected an integer >= 1"),
    ("count not an integer", set_in(BASE, "robots.count", 2.5), [], "robots.count: expected an integer"),
    (
        "model not linear in its parameters",
        set_in(CUSTOM, "model.M", [["m**2", "0"], ["0", "m"]]),
        [],
        "linear in the parameters",
    ),
    ("misspelt key", set_in(BASE, "controler", {"kp": 1}), [], "did you mean 'controller'"),
    ("misspelt nested key", set_in(BASE, "robots.cuont", 3), [], "did you mean 'count'"),
    ("unknown key", set_in(BASE, "simulation.steps", 10), [], "unknown key 'simulation.steps'"),
    (
        "unknown method",
        set_in(BASE, "simulation.method", "rk4"),
        [],
        "simulation.method: expected one of 'auto', 'dopri5', 'rkc', 'multirate'",
    ),
    ("misspelt method", set_in(BASE, "simulation.method", "multirat"), [], "did you mean 'multirate'"),
    ("method not a string", set_in(BASE, "simulation.method", 3), [], "simulation.method: expected a string"),
    (
        "unknown shape",
        {**{k: v for k, v in BASE.items() if k != "objective"}, "region": {"shape": "circel"}},
        [],
        "did you mean 'circle'",
    ),
    ("unknown model", set_in(BASE, "robots.model", "mass-dampr"), [], "did you mean 'mass-damper'"),
    ("--set to a misspelt key", BASE, ["--set", "controller.alhpa=5"], "controller.alhpa"),
    ("--set malformed", BASE, ["--set", "controller.alpha"], "expected KEY=VALUE"),
]


@pytest.mark.parametrize(("case", "data", "extra", "fragment"), CATALOGUE, ids=[c[0] for c in CATALOGUE])
def test_bad_input_catalogue(tmp_path, monkeypatch, capsys, case, data, extra, fragment):
    monkeypatch.chdir(tmp_path)
    scenario = tmp_path / "s.toml"
    scenario.write_text(toml_text(data), encoding="utf-8")
    overrides = {"--set": extra[1:], "--robots": [f"robots.count={extra[-1]}"]}.get(extra[0], []) if extra else []
    with pytest.raises(ValueError) as info:  # the API: a ValueError subclass, one line
        load_scenario(str(scenario), overrides)
    assert fragment in str(info.value) and "\n" not in str(info.value)
    assert main(["simulate", str(scenario), "--out", str(tmp_path / "out"), *extra]) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("swarmshape: error: ") and fragment in lines[0], err
    assert "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.toml"], "nothing written, nothing executed"


@pytest.mark.parametrize(
    "command", [["show"], ["verify"], ["codegen", "--out", "c"], ["campaign", "--runs", "2", "--vary", "seed"]]
)
def test_every_command_refuses_an_injection_before_doing_anything(tmp_path, monkeypatch, capsys, command):
    monkeypatch.chdir(tmp_path)
    scenario = tmp_path / "s.toml"
    scenario.write_text(toml_text(set_in(BASE, "objective.0.expr", INJECTIONS[0])), encoding="utf-8")
    assert main([command[0], str(scenario), *command[1:]]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "objective[1].expr" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.toml"]


@pytest.mark.parametrize(
    ("content", "fragment", "any_rows"),
    [
        # A configuration for verify may have any number of robots; initial positions may not.
        ("1,2\n3,4\n", "expected 10 rows of 2 numbers", False),
        ("\n".join(["1,2,3"] * 10), "expected 2 columns", True),
        ("\n".join(["1,2"] * 9 + ["1,abc"]), "expected a number in start.csv line 10 (robot 10) column 2, got 'abc'", True),
        ("\n".join(["1,2"] * 9 + ["1,inf"]), "expected a finite number", True),
    ],
)
def test_bad_csv_through_the_cli(tmp_path, monkeypatch, capsys, content, fragment, any_rows):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "s.toml").write_text(toml_text(BASE), encoding="utf-8")
    (tmp_path / "start.csv").write_text(content)
    assert main(["simulate", "s.toml", "--initial", "start.csv", "--out", "out"]) == 2
    commands = 1
    if any_rows:
        assert main(["verify", "s.toml", "--configuration", "start.csv", "--out", "out"]) == 2
        commands = 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == commands and all(fragment in line for line in err), err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.toml", "start.csv"]


# ----------------------------------------------------------------------------- write faults


def _simulate_cmd(out: Path, seed: int) -> list[str]:
    base = [sys.executable, "-m", "swarmshape", "simulate", "paper-circle", "--robots", "20", "--duration", "0.5"]
    return [*base, "--seed", str(seed), "--out", str(out)]


def _snapshot(out: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(out.iterdir())}


@pytest.mark.slow
def test_write_failure_keeps_the_earlier_result(tmp_path):
    """A file-size limit (RLIMIT_FSIZE, the kernel refusing to grow a file: EFBIG, as a
    full disk refuses with ENOSPC) makes the second run's writes fail for real."""
    import resource
    import signal

    out = tmp_path / "out"
    subprocess.run(_simulate_cmd(out, 0), check=True, capture_output=True)
    before = _snapshot(out)
    assert {"result.json", "trajectory.npz", "snapshots.png", "lyapunov.png"} <= set(before)

    def limit() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # get EFBIG instead of being killed
        resource.setrlimit(resource.RLIMIT_FSIZE, (4096, 4096))

    proc = subprocess.run(_simulate_cmd(out, 1), capture_output=True, text=True, preexec_fn=limit)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert lines[-1].startswith("swarmshape: error: --out: cannot write to") and "File too large" in lines[-1], proc.stderr
    assert "Traceback" not in proc.stderr
    assert _snapshot(out) == before, "the earlier result is intact and no temporary file is left"


@pytest.mark.slow
def test_permission_denied_on_write_is_a_clear_error(tmp_path):
    out = tmp_path / "out"
    subprocess.run(_simulate_cmd(out, 0), check=True, capture_output=True)
    before = _snapshot(out)
    out.chmod(0o555)
    try:
        proc = subprocess.run(_simulate_cmd(out, 1), capture_output=True, text=True, preexec_fn=obey_mode_bits())
    finally:
        out.chmod(0o755)
    assert proc.returncode == 2, proc.stderr
    (line,) = proc.stderr.strip().splitlines()
    assert line.startswith(f"swarmshape: error: --out: cannot write to {str(out)!r}: ") and "ermission denied" in line, line
    assert _snapshot(out) == before


@pytest.mark.parametrize(
    "text",
    ["x1+" * 200_000, "(" * 200 + "x1" + ")" * 200, "x1**99999999 - 1", "9**9**9**9", "1" + "0" * 500 + "*x1", "-" * 3000 + "x1"],
    ids=["600k-chars", "nesting", "exponent", "tower", "integer", "unary-chain"],
)
def test_oversize_expressions_are_refused_in_bounded_memory(text):
    """The limits act on the text and the syntax tree before SymPy builds anything: the
    refusal allocates (traced) under 1 MB whatever the input asks for (measured: ~10 kB,
    about a millisecond)."""
    import tracemalloc

    import swarmshape.symbolic as S
    from swarmshape.symbolic.expr import parse_expression

    names = {str(s): s for s in S.body_symbols(2)}
    tracemalloc.start()
    try:
        with pytest.raises(S.ExpressionError):
            parse_expression(text, names, field="objective[1].expr")
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 1_000_000
