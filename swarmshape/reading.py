"""Reading a scenario: its TOML text, its key table, one-line errors and the command line's overrides.

:func:`read_toml` reads a built-in scenario or a ``.toml`` file before any validation;
:class:`Reader` is the one validation pass's field-named checks (numbers, strings, labels,
vectors, expressions); :data:`TOP_KEYS` and :data:`TABLE_KEYS` are every key the format has
(docs/guide/scenario.md is generated from them); :func:`split_key`, :func:`parse_assignment`,
:func:`apply_override` and :func:`set_key` are ``--set KEY=VALUE``'s grammar, shared with
``--vary``; :func:`read_positions_csv` reads a start of the robots from a file.
"""

from __future__ import annotations

import csv
import difflib
import io
import math
import re
import tomllib
from collections.abc import Callable, Mapping, Sequence
from importlib import resources
from pathlib import Path as FsPath
from typing import Any

import numpy as np
import sympy as sp

from swarmshape.symbolic import SwarmshapeError, parse_expression
from swarmshape.symbolic.escape import label_problem, shown

#: The largest scenario file read, bytes.
MAX_FILE_BYTES = 1_000_000


class ScenarioError(SwarmshapeError, ValueError):
    """A scenario file or name was refused; the message names the key."""


#: The scenarios shipped with the package (``swarmshape/scenarios/NAME.toml``), by name.
BUILTIN_SCENARIOS = (
    "paper-circle",
    "paper-circle-outside",
    "paper-ring",
    "paper-fine-ring",
    "paper-crescent",
    "paper-circle-outside-designed",
)

#: The top-level keys and tables of a scenario file.
TOP_KEYS = {
    "name",
    "description",
    "dimension",
    "path",
    "constants",
    "objective",
    "region",
    "motion",
    "robots",
    "model",
    "controller",
    "pair",
    "simulation",
}
#: The keys of each table of fixed keys (``[[objective]]``'s of each entry); ``[region]``'s depend on its
#: shape and ``[constants]`` names its own.
TABLE_KEYS = {
    "path": {"x"},
    "objective": {"expr", "k", "offset", "label", "potential"},
    "pair": {"potential"},
    "motion": {"angle", "scale", "axis", "feedforward"},
    "robots": {
        "count",
        "model",
        "mass",
        "damping",
        "parameters",
        "estimate",
        "initial",
        "initial_velocity",
        "seed",
        "bounds",
        "max_force",
    },
    "model": {"name", "parameters", "M", "C", "D", "g"},
    "controller": {"Ks", "kp", "kij", "gamma", "alpha", "L", "r", "rN", "rate", "neighbours", "neighbour_delay"},
    "simulation": {
        "duration",
        "output_step",
        "rtol",
        "atol",
        "max_steps",
        "min_step",
        "backend",
        "method",
        "threads",
        "parallel_from",
        "list_radius",
        "control",
    },
}


def suggest(word: str, options: Sequence[str]) -> str:
    """`` (did you mean 'a', 'b'?)`` for the options close to a misspelt ``word``, or ``""``."""
    lower = {o.lower(): o for o in options}  # case does not make a word far: 'RKC' is 'rkc'
    close = [lower[c] for c in difflib.get_close_matches(word.lower(), list(lower), n=3, cutoff=0.6)]
    return f" (did you mean {', '.join(repr(c) for c in close)}?)" if close else ""


class Reader:
    """One validation pass over the raw TOML table, with field-named errors."""

    def __init__(self, source: str, base_dir: FsPath | None) -> None:
        self.source = source
        self.base_dir = base_dir

    def fail(self, key: str, expected: str, given: object) -> ScenarioError:
        shown = given if isinstance(given, str) and given.startswith("<") else repr(given)
        return ScenarioError(f"{self.source}: {key}: expected {expected}, got {shown}")

    def table(self, raw: object, key: str, allowed: set[str]) -> dict[str, Any]:
        if not isinstance(raw, dict):
            raise self.fail(key, "a table", f"<{type(raw).__name__}>")
        for k in raw:
            if k not in allowed:
                raise ScenarioError(f"{self.source}: unknown key '{key + '.' if key else ''}{k}'{suggest(k, sorted(allowed))}")
        return raw

    def number(self, value: object, key: str, *, positive: bool = False) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(key, "a number", value if not isinstance(value, (dict, list)) else f"<{type(value).__name__}>")
        if math.isinf(value):  # what the user wrote may have been 1e400
            raise ScenarioError(
                f"{self.source}: {key}: expected a finite number, got {value!r} (TOML reads a number beyond ±1.8e308 as inf)"
            )
        if not math.isfinite(value):
            raise self.fail(key, "a finite number", value)
        if positive and value <= 0:
            raise self.fail(key, "a number > 0", value)
        return float(value)

    def integer(self, value: object, key: str, lo: int, hi: int | None = None) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(key, "an integer", value if not isinstance(value, (dict, list)) else f"<{type(value).__name__}>")
        if value < lo or (hi is not None and value > hi):
            raise self.fail(key, f"an integer >= {lo}" + (f" and <= {hi}" if hi is not None else ""), value)
        return value

    def string(self, value: object, key: str, choices: Sequence[str] | None = None) -> str:
        if not isinstance(value, str):
            raise self.fail(key, "a string", value if not isinstance(value, (dict, list)) else f"<{type(value).__name__}>")
        if choices is not None and value not in choices:
            raise ScenarioError(
                f"{self.source}: {key}: expected one of {', '.join(map(repr, choices))}, got {value!r}{suggest(value, choices)}"
            )
        return value

    def label(self, value: object, key: str) -> str:
        """A string that is a short label (:data:`~swarmshape.symbolic.escape.LABEL_RULE`): a name
        that becomes a folder, or appears in a report, is data."""
        problem = label_problem(self.string(value, key))
        if problem is not None:
            raise ScenarioError(f"{self.source}: {key}: expected {problem}")
        return value

    def vector(
        self, value: object, key: str, n: int | None, *, positive: bool = False, scalar_ok: bool = False
    ) -> tuple[float, ...]:
        if scalar_ok and not isinstance(value, list):
            return (self.number(value, key, positive=positive),)
        if not isinstance(value, list):
            raise self.fail(key, f"a list of {n} numbers" if n else "a list of numbers", value)
        if n is not None and len(value) != n:
            raise self.fail(key, f"{'1 number or ' if scalar_ok else ''}a list of {n} numbers", value)
        return tuple(self.number(v, f"{key}[{i}]", positive=positive) for i, v in enumerate(value, 1))

    def expression(self, value: object, key: str, names: Mapping[str, sp.Expr]) -> sp.Expr:
        try:
            return parse_expression(value, names, field=key)
        except SwarmshapeError as exc:
            raise ScenarioError(f"{self.source}: {exc}") from None


def read_toml(spec: str) -> tuple[dict[str, Any], str, FsPath | None]:
    """Read a scenario's TOML table, before any validation.

    Parameters
    ----------
    spec
        A built-in scenario name or a path to a ``.toml`` file (at most
        :data:`MAX_FILE_BYTES`, UTF-8).

    Returns
    -------
    tuple
        The raw table, the name to report it by (``spec``), and the directory that
        relative paths in it are read from (None for a built-in scenario).

    Raises
    ------
    ScenarioError
        When ``spec`` is neither, or the file cannot be read or is not TOML.
    """
    if spec in BUILTIN_SCENARIOS:
        text = resources.files("swarmshape").joinpath("scenarios", f"{spec}.toml").read_text(encoding="utf-8")
        return tomllib.loads(text), spec, None
    path = FsPath(spec)
    if path.suffix != ".toml":
        raise ScenarioError(
            f"scenario: expected a built-in name ({', '.join(BUILTIN_SCENARIOS)}) or a .toml file, got {spec!r}"
            f"{suggest(spec, BUILTIN_SCENARIOS)}"
        )
    try:
        size = path.stat().st_size
        if size > MAX_FILE_BYTES:
            raise ScenarioError(f"{spec}: expected a file of at most {MAX_FILE_BYTES} bytes, got {size}")
        data = path.read_bytes()
    except OSError as exc:
        raise ScenarioError(f"scenario: cannot read {spec!r}: {exc.strerror or exc}") from None
    try:
        text = data.decode("utf-8")
        return tomllib.loads(text), spec, path.resolve().parent
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{spec}: expected UTF-8 text, got an undecodable byte at offset {exc.start}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{spec}: invalid TOML{_toml_where(str(exc), text)}") from None


def _toml_where(message: str, text: str) -> str:
    """tomllib's message with the line it names quoted: for a duplicate key tomllib says only
    "Cannot overwrite a value (at line 33, column 13)", not which key."""
    m = re.search(r" \(at line (\d+), column (\d+)\)$", message)
    lines = text.splitlines()
    if m is None or not 1 <= int(m.group(1)) <= len(lines):
        return f": {message}"
    what = message[: m.start()]
    if what == "Cannot overwrite a value":
        what += " (a key given twice, or a table and a key of one name)"
    return f" at line {m.group(1)}, {lines[int(m.group(1)) - 1].strip()[:80]!r}: {what}"


#: A dotted scenario key: a name, then names or 1-based array indices (``objective.2.k``).
KEY_PATTERN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.([A-Za-z_][A-Za-z0-9_]*|[0-9]+))*")


def split_key(key: str, option: str = "--set") -> tuple[str, ...]:
    """The parts of a dotted scenario key such as ``controller.alpha`` or ``objective.2.k``.

    Parameters
    ----------
    key
        The key as given (surrounding spaces are ignored).
    option
        The option named in the error (``--set``, ``--vary``).

    Raises
    ------
    ScenarioError
        When ``key`` does not match :data:`KEY_PATTERN`.
    """
    if not KEY_PATTERN.fullmatch(key.strip()):
        raise ScenarioError(f"{option}: expected a dotted key such as controller.alpha, got {key!r}")
    return tuple(key.strip().split("."))


#: The keys the shorthands set (``--robots`` in the CLI, ``robots=`` in Python, ...).
SHORTHANDS = {"robots": "robots.count", "duration": "simulation.duration", "seed": "robots.seed", "initial": "robots.initial"}


def one_value(assigned: Sequence[tuple[str, Any, str]], key: str, value: Any, written: str) -> None:
    """Refuse a shorthand (``--robots 3``, ``robots=3``) whose key an assignment also sets to another value.

    ``assigned`` holds (KEY, VALUE, how it was written) of the ``--set``/``set=`` entries;
    the shorthand is applied after them and would win silently.

    Raises
    ------
    ScenarioError
        ``robots.count: expected one value, got --robots 3 and --set robots.count=0``.
    """
    for other, given, how in assigned:
        try:
            same = split_key(other) == split_key(key)
        except ScenarioError:  # a malformed key is refused where it is applied, in its own words
            continue
        if same and not _equal(given, value):
            raise ScenarioError(f"{key}: expected one value, got {written} and {how}")


def distinct_assignments(assigned: Sequence[tuple[str, Any, str]]) -> None:
    """Refuse two assignments of one key with different values (``--set K=1 --set K=2``; the last
    would win silently), as :func:`one_value` refuses a shorthand against one."""
    for k, (key, value, written) in enumerate(assigned):
        one_value(assigned[:k], key, value, written)


def _equal(a: Any, b: Any) -> bool:
    try:
        return bool(a == b)
    except ValueError:  # arrays (robots.initial): their elements
        return bool(np.array_equal(np.asarray(a), np.asarray(b)))


def parse_toml_value(text: str) -> Any:
    """A command-line value read as a TOML value (number, string, list, boolean, table).

    Anything that is not valid TOML is taken as the string itself, so ``--set
    name=circle`` needs no quotes.  Surrounding spaces are ignored.
    """
    text = text.strip()
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def apply_override(raw: dict[str, Any], assignment: str) -> None:
    """Apply one ``KEY=VALUE`` override (``controller.alpha=50``) to a raw scenario table.

    KEY follows :func:`split_key`; VALUE is read by :func:`parse_toml_value`.  Array
    entries are addressed 1-based: ``objective.2.k=0.5``.  The result is validated with
    the rest of the file.
    """
    set_key(raw, *parse_assignment(assignment))


def parse_assignment(assignment: object) -> tuple[str, Any]:
    """``KEY=VALUE`` as (KEY, VALUE read by :func:`parse_toml_value`), for ``--set``."""
    if not isinstance(assignment, str) or "=" not in assignment:
        raise ScenarioError(f"--set: expected KEY=VALUE, got {assignment!r}")
    key, text = assignment.split("=", 1)
    return key, parse_toml_value(text)


def set_key(raw: dict[str, Any], key: str, value: Any) -> None:
    """Set the dotted ``key`` (:func:`split_key`; array entries 1-based) of a raw scenario table to ``value``,
    as ``--set KEY=VALUE`` does (the value is validated with the rest of the table)."""
    parts = split_key(key)
    node: Any = raw
    for depth, part in enumerate(parts[:-1]):
        here = ".".join(parts[: depth + 1])
        if isinstance(node, list):
            idx = int(part) - 1 if part.isdigit() else -1
            if not 0 <= idx < len(node):
                raise ScenarioError(f"--set {key}: expected an index 1..{len(node)} at {here}, got {part!r}")
            node = node[idx]
        else:
            if part not in node and parts[depth + 1].isdigit():
                raise ScenarioError(
                    f"--set {key}: expected an array of tables [[{here}]] in the scenario to index, "
                    f"got none (the scenario has no {here!r} entries)"
                )
            node = node.setdefault(part, {})
        if not isinstance(node, (dict, list)):
            raise ScenarioError(f"--set {key}: {here} is a value, not a table")
    last = parts[-1]
    if isinstance(node, list):
        raise ScenarioError(f"--set {key}: expected a key inside an entry of {'.'.join(parts[:-1])}, got an index")
    node[last] = value


def command_line_error(
    exc: ScenarioError, source: str, overrides: Sequence[str], alone: Callable[[], object], *, python: bool = False
) -> ScenarioError:
    """``exc`` saying so when the command line's values, not ``source``, are why it was refused.

    The key the error names was set on the command line; or the error is about how keys
    fit together (r_N against r, α's length against the count, a region left empty) and
    ``alone()``, the scenario without the command line's values, is accepted.  ``python``:
    the values came from ``Scenario.simulate(set=...)`` and the other overrides in Python.
    """
    set_on, with_ = ("in Python", "the overrides'") if python else ("on the command line", "the command line's")
    message, head = str(exc), f"{source}: "
    unknown = re.match(r"unknown key '([^']+)'", message[len(head) :]) if message.startswith(head) else None
    if unknown or (message.startswith(head) and ": " in message[len(head) :]):
        field = unknown.group(1) if unknown else message[len(head) :].split(": ", 1)[0]
        dotted = re.sub(r"\[(\d+)\]", r".\1", field)  # objective[2].k is what --set calls objective.2.k
        for assignment in overrides:
            key = assignment.split("=", 1)[0]
            if dotted == key or dotted.startswith(key + ".") or key.startswith(dotted + "."):
                how = assignment if assignment.isprintable() and len(assignment) <= 80 else shown(assignment, 80)
                return ScenarioError(f"{message} (set {set_on}: {how})")
    try:
        alone()
    except ScenarioError:
        return exc  # the file is refused on its own too
    return ScenarioError(f"{message} (with {with_} {', '.join(overrides)}; the scenario alone is accepted)")


def _is_number(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True


def read_positions_csv(path: FsPath, n: int, count: int | None, key: str = "initial") -> np.ndarray:
    """Read ``count`` rows of ``x1,..,xn`` (an optional header row of names is skipped).

    The file must be a regular file of at most 50 MB (:func:`sim.initial.read_start_text`), each
    value a decimal number within ±1e6 m (:func:`sim.initial.start_value`).
    """
    from swarmshape.sim.initial import StartFileError, read_start_text, start_value

    try:
        reader = csv.reader(io.StringIO(read_start_text(path), newline=""))
        # each row with its line in the file: blank and comment lines and the header are not robots
        kept = [(reader.line_num, r) for r in reader if r and not r[0].lstrip().startswith("#")]
        lines, rows = [k for k, _ in kept], [r for _, r in kept]
    except StartFileError as exc:
        raise ScenarioError(f"{key}: {exc}") from None
    except csv.Error as exc:  # a cell over the csv module's field limit (131,072 characters), a NUL
        raise ScenarioError(f"{key}: expected a CSV of numbers in {path.name}, got line {reader.line_num}: {exc}") from None
    except OSError as exc:
        raise ScenarioError(f"{key}: cannot read {str(path)!r}: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise ScenarioError(f"{key}: expected UTF-8 text in {str(path)!r}") from None
    header = [f"x{k + 1}" for k in range(n)]
    if rows and not any(_is_number(c) for c in rows[0]):  # a header row (no number in it) must name the n coordinates
        names = [c.strip() for c in rows[0]]
        if names != header:
            raise ScenarioError(
                f"{key}: expected the header {','.join(header)} (or none) in {path.name} for {n}D positions, "
                f"got {','.join(names)}"
            )
        lines, rows = lines[1:], rows[1:]

    def where(i: int) -> str:
        return f"{path.name} line {lines[i]} (robot {i + 1})"

    for i, row in enumerate(rows):  # columns before rows: a 2D file given to a 3D scenario says so
        if len(row) != n:
            raise ScenarioError(f"{key}: expected {n} columns in {where(i)}, got {len(row)}")
    if count is not None and len(rows) != count:
        raise ScenarioError(
            f"{key}: expected {count} rows of {n} numbers in {path.name}, one per robot (robots.count = {count}, "
            f"which --robots sets), got {len(rows)} rows"
        )
    if not rows:
        raise ScenarioError(f"{key}: expected rows of {n} numbers in {path.name}, got none")
    out = np.empty((len(rows), n))
    for i, row in enumerate(rows):
        for j, cell in enumerate(row):
            try:
                out[i, j] = start_value(cell)
            except StartFileError as exc:
                raise ScenarioError(f"{key}: expected {exc.expected} in {where(i)} column {j + 1}, got {exc.given}") from None
    # two robots at one point: the pair force's direction Δx_ij is 0 there, so they never part
    _, first, counts = np.unique(out, axis=0, return_index=True, return_counts=True)
    if np.any(counts > 1):
        i = int(first[np.argmax(counts > 1)])
        j = next(k for k in range(i + 1, len(out)) if np.array_equal(out[k], out[i]))
        raise ScenarioError(f"{key}: expected distinct positions, got {where(i)} and line {lines[j]} (robot {j + 1}) equal")
    return out
