"""Scenario files (TOML): the user-facing description of a design.

A scenario is a built-in name (``paper-circle`` ...) or a path to a ``.toml`` file.
:func:`load_scenario` parses it in one validation pass: every key is checked for
spelling, type and range before anything is built, and every error is one line naming
the key, what was expected and what was given.  Expression strings go through
:func:`symbolic.parse_expression`, never ``eval`` or ``sympify``.
"""

from __future__ import annotations

import copy
import csv
import difflib
import io
import keyword
import math
import re
import tomllib
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from importlib import resources
from pathlib import Path as FsPath
from typing import TYPE_CHECKING, Any

import numpy as np
import sympy as sp
from sympy.calculus.util import singularities

from swarmshape import symbolic
from swarmshape.codegen import BACKENDS
from swarmshape.sim import Settings, Setup, alpha_values
from swarmshape.symbolic import (
    Controller,
    Gains,
    Motion,
    Path,
    Region,
    RobotModel,
    SwarmshapeError,
    body_symbols,
    parse_expression,
    robot_symbols,
)
from swarmshape.symbolic.display import readable
from swarmshape.symbolic.escape import as_label, label_problem, latex_text, shown
from swarmshape.symbolic.expr import CONSTANTS, FUNCTIONS, TIME

if TYPE_CHECKING:
    from swarmshape.sim import Result as SimResult
    from swarmshape.verify.outcome import Report

MAX_FILE_BYTES = 1_000_000


class ScenarioError(SwarmshapeError, ValueError):
    """A scenario file or name was refused; the message names the key."""


BUILTIN_SCENARIOS = (
    "paper-circle",
    "paper-circle-outside",
    "paper-ring",
    "paper-fine-ring",
    "paper-crescent",
    "paper-circle-outside-designed",
)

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
TABLE_KEYS = {
    "path": {"x"},
    "objective": {"expr", "k", "offset", "label", "potential"},
    "pair": {"potential"},
    "motion": {"angle", "scale", "axis", "feedforward"},
    "robots": {"count", "model", "mass", "damping", "parameters", "estimate", "initial", "initial_velocity", "seed", "bounds"},
    "model": {"name", "parameters", "M", "C", "D", "g"},
    "controller": {"Ks", "kp", "kij", "gamma", "alpha", "L", "r", "rN"},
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
    },
}
#: The paper's gains for the circle (docs/theory.md §9); every scenario starts from them.
DEFAULT_CONTROLLER = {"Ks": 30.0, "kp": 1.0, "kij": 1.0, "gamma": 150.0, "alpha": 70.0, "L": 0.05, "r": 0.3, "rN": 0.6}
DEFAULT_ROBOTS = {"count": 100, "model": "mass-damper", "initial": "inside", "initial_velocity": "zero", "seed": 0}
DEFAULT_DURATION = 20.0


def suggest(word: str, options: Sequence[str]) -> str:
    """`` (did you mean 'a', 'b'?)`` for the options close to a misspelt ``word``, or ``""``."""
    lower = {o.lower(): o for o in options}  # case does not make a word far: 'RKC' is 'rkc'
    close = [lower[c] for c in difflib.get_close_matches(word.lower(), list(lower), n=3, cutoff=0.6)]
    return f" (did you mean {', '.join(repr(c) for c in close)}?)" if close else ""


@dataclass(frozen=True)
class Scenario:
    """A parsed, validated scenario: the whole design and the run's settings.

    Loaded from TOML (:func:`load_scenario`) or built in Python (:meth:`from_region`); either
    way :meth:`simulate`, :meth:`verify` and :meth:`codegen` are what ``swarmshape simulate``,
    ``verify`` and ``codegen`` call.  ``raw`` is the TOML table it came from (after
    overrides; for a design built in Python, the table of its run settings), kept so that a
    run can record exactly what it was given.  α_i of (13) has one source, ``gains.alpha``.
    """

    name: str
    description: str
    dimension: int
    region: Region
    path: Path
    motion: Motion
    model: RobotModel
    gains: Gains
    count: int
    estimate: tuple[float, ...]
    initial: str | np.ndarray = field(compare=False)
    initial_velocity: str
    seed: int
    settings: Settings
    source: str
    raw: Mapping[str, Any] = field(compare=False, repr=False)
    bounds: tuple[tuple[str, float, float], ...] = ()  # robots.bounds: (name, lo, hi) of the projection (21)
    pair_potential: str | sp.Expr = "paper"
    base_dir: FsPath | None = field(default=None, compare=False, repr=False)  # where relative paths in raw are read from
    built: bool = field(default=False, compare=False, repr=False)  # by from_region: only the run's keys can be overridden

    @cached_property
    def controller(self) -> Controller:
        """The derived controller terms (Sections 2–6) for this design."""
        box = {name: (lo, hi) for name, lo, hi in self.bounds}
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", symbolic.BoundsWarning)
            ctrl = symbolic.derive(
                self.region, self.path, self.motion, self.model, bounds=box, pair_potential=self.pair_potential
            )
        for w in caught:  # derive() says "bounds.M" (its keyword, as from_region's); a file's key is robots.bounds.M
            renamed = issubclass(w.category, symbolic.BoundsWarning) and not self.built
            warnings.warn(f"robots.{w.message}" if renamed else w.message, w.category, stacklevel=2)
        return ctrl

    @property
    def duration(self) -> float:
        """Simulated time, s (``simulation.duration``)."""
        return self.settings.duration

    def setup(self) -> Setup:
        """What :func:`sim.simulate` needs to run this scenario (α_i from ``gains.alpha``)."""
        return Setup(
            name=self.name,
            controller=self.controller,
            gains=self.gains,
            count=self.count,
            estimate=self.estimate,
            initial=self.initial,
            initial_velocity=self.initial_velocity,
            seed=self.seed,
            alpha=self.alpha,  # gains.alpha per robot (a checked copy, as before)
            settings=self.settings,
        )

    @property
    def alpha(self) -> np.ndarray:
        """α_i for every robot (13), from ``gains.alpha``."""
        return alpha_values(self.gains.alpha, self.count)

    @classmethod
    def from_region(
        cls,
        region: Region,
        *,
        count: int,
        model: RobotModel | None = None,
        path: Path | None = None,
        motion: Motion | None = None,
        gains: Gains | None = None,
        estimate: Sequence[float] | None = None,
        initial: str | np.ndarray = "inside",
        seed: int = 0,
        duration: float = DEFAULT_DURATION,
        pair_potential: str | sp.Expr = "paper",
        bounds: Mapping[str, Sequence[float]] | None = None,
        **settings: Any,
    ) -> Scenario:
        """A scenario of a design built in Python, validated as a TOML file would be.

        Parameters
        ----------
        region
            The objectives f_l ≤ 0 (2), e.g. ``symbolic.objective(...)`` or a built-in shape.
        count
            Number of robots N.
        model, path, motion
            Robot model (1) (default the mass–damper (34)), x_o(t) (default the paper's) and
            the region's motion (33) (default none), as for :func:`symbolic.derive`.
        gains
            The gains of (4), (11), (13), (20)–(21); default the paper's (``[controller]``'s
            defaults).  ``gains.alpha`` is the only source of α_i.
        estimate, initial, seed, duration
            θ̂(0), the start (``"inside"``, ``"outside"`` or an (N, n) array), its seed and the
            simulated time: ``robots.estimate``, ``robots.initial``, ``robots.seed``,
            ``simulation.duration``.
        pair_potential, bounds
            As for :func:`symbolic.derive`: Q(d) of (11) and the projection box of (21).
        **settings
            ``name``, ``description``, ``initial_velocity`` and the other ``[simulation]``
            keys (``output_step``, ``rtol``, ``atol``, ``max_steps``, ``min_step``,
            ``backend``, ``method``).

        Raises
        ------
        ScenarioError
            On a malformed argument, naming it by its scenario key.
        """
        raw = built_raw(region, count, gains, estimate, initial, seed, duration, settings)
        return build_scenario(raw, region, path, motion, model, pair_potential, bounds)

    def with_overrides(
        self,
        *,
        robots: int | None = None,
        duration: float | None = None,
        seed: int | None = None,
        initial: str | np.ndarray | None = None,
        set: Mapping[str, Any] | Sequence[str] = (),
    ) -> Scenario:
        """This scenario with the CLI's overrides (``--robots``, ``--duration``, ``--seed``,
        ``--initial``, ``--set KEY=VALUE``), validated again; ``set`` is ``{"controller.alpha": 50}``
        or ``["controller.alpha=50"]``.  Without overrides, the scenario itself."""
        from .api import with_overrides

        return with_overrides(self, robots=robots, duration=duration, seed=seed, initial=initial, assignments=set)

    def simulate(self, *, progress: Callable[[float], None] | None = None, **overrides: Any) -> SimResult:
        """Simulate this scenario (with :meth:`with_overrides`' overrides): what ``swarmshape simulate`` runs.

        ``progress`` is called with the simulated time.  The :class:`~swarmshape.sim.Result`
        has ``metrics()``, ``save(out_dir, animate=False)`` and displays itself in a notebook.
        """
        from .api import simulate

        return simulate(self.with_overrides(**overrides), progress=progress)

    def verify(self, *, states: int = 200, **options: Any) -> Report:
        """Run the verification checks on this scenario: what ``swarmshape verify`` runs.

        Parameters
        ----------
        states
            Random states of the numeric identities (``--states``).
        **options
            :meth:`with_overrides`' overrides, and ``only``, ``skip`` (check names),
            ``budget`` (s per check, default 90 as the CLI's; None: none, in this process),
            ``configuration`` (an (N, n) array),
            ``symbolic_robots``, ``progress`` and ``done`` (callbacks of :func:`verify.run_checks`).

        Returns
        -------
        Report
            ``passed``, ``checks``, ``save(out_dir)``; displays itself in a notebook.
        """
        from .api import verify

        return verify(self, states=states, **options)

    def codegen(self, out_dir: str | FsPath, neighbours: int = 12, prefix: str = "swarmshape") -> list[FsPath]:
        """Write the C99 controller of one robot, its example and build files into ``out_dir``
        (what ``swarmshape codegen`` writes), every exported symbol and macro named after
        ``prefix``; returns the files written."""
        from .api import export

        return export(self, FsPath(out_dir), neighbours, prefix)

    def _repr_latex_(self) -> str:
        return scenario_latex(self)


def scenario_latex(sc: Scenario) -> str:
    """A scenario's notebook LaTeX (its ``_repr_latex_``), as ``swarmshape show --summary``:
    objectives (2), path x_o(t), motion (33), model (1), swarm.  The derived terms are
    ``scenario.controller``'s (the egg's run to 21 kB)."""
    rows = [
        (rf"f_{{{l + 1}}}(z)", rf"{sp.latex(readable(o.expr), full_prec=False)} \le 0 \quad (k_{{{l + 1}}} = {o.k:g})")
        for l, o in enumerate(sc.region.objectives)
    ]
    rows.append((r"x_o(t)", sp.latex(sp.Matrix(sc.path.coordinates).T)))
    if not sc.motion.is_static:
        fed = r",\ \text{fed forward}" if sc.motion.feedforward else ""
        rows.append(
            (
                r"z",
                rf"R(t)^T (x - x_o(t)) / s(t),\ \text{{angle}} = {sp.latex(sc.motion.angle)},\ s = {sp.latex(sc.motion.scale)}{fed}",
            )
        )
    m = sc.model
    theta = ", ".join(f"{sp.latex(p)} = {v:g}" for p, v in zip(m.parameters, m.true_values))
    rows.append((r"M,\ D", rf"{sp.latex(m.M)},\ {sp.latex(m.D)} \quad ({theta})"))
    rows.append((r"N", rf"{sc.count},\ T = {sc.duration:g}\,\text{{s}},\ r = {sc.gains.r:g}\,\text{{m}}"))
    body = r" \\ ".join(f"{left} &= {right}" for left, right in rows)
    return rf"$${latex_text(sc.name)}\quad \begin{{aligned}} {body} \end{{aligned}}$$"


class _Reader:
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
    """tomllib's message with the line it names quoted (a trial's duplicate key said only
    "Cannot overwrite a value (at line 33, column 13)", not which key)."""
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


#: The keys of a scenario built in Python (:meth:`Scenario.from_region`): its run's, not its design's.
BUILT_KEYS = {"name", "description", "dimension", "robots", "controller", "simulation"}
BUILT_ROBOT_KEYS = {"count", "estimate", "initial", "initial_velocity", "seed"}
SOURCE_PYTHON = "Scenario.from_region"


def built_raw(
    region: Region,
    count: int,
    gains: Gains | None,
    estimate: Sequence[float] | None,
    initial: str | np.ndarray,
    seed: int,
    duration: float,
    settings: Mapping[str, Any],
) -> dict[str, Any]:
    """The scenario table of :meth:`Scenario.from_region`'s run settings (validated by :func:`build_scenario`)."""
    extra = dict(settings)
    robots: dict[str, Any] = {
        "count": count,
        "seed": seed,
        "initial": initial.tolist() if isinstance(initial, np.ndarray) else initial,
    }
    if "initial_velocity" in extra:
        robots["initial_velocity"] = extra.pop("initial_velocity")
    if estimate is not None:
        robots["estimate"] = list(estimate)
    name = extra.pop("name") if "name" in extra else as_label(region.name, "region")  # a given name is checked as given
    raw: dict[str, Any] = {"name": name, "description": extra.pop("description", "")}
    raw["dimension"] = region.dimension
    raw["robots"] = robots
    if gains is not None:
        raw["controller"] = {
            k: (v[0] if len(v) == 1 else list(v)) if isinstance(v, tuple) else v
            for k, v in ((k, getattr(gains, k)) for k in TABLE_KEYS["controller"])
        }
    raw["simulation"] = {"duration": duration}
    for k, v in extra.items():
        if k not in TABLE_KEYS["simulation"]:
            allowed = sorted({"name", "description", "initial_velocity", *TABLE_KEYS["simulation"]} - {"duration"})
            raise ScenarioError(
                f"{SOURCE_PYTHON}: unknown setting {k!r}{suggest(k, allowed)}; expected one of {', '.join(allowed)}"
            )
        raw["simulation"][k] = v
    return raw


def build_scenario(
    raw: dict[str, Any],
    region: Region,
    path: Path | None,
    motion: Motion | None,
    model: RobotModel | None,
    pair_potential: str | sp.Expr,
    bounds: Mapping[str, Sequence[float]] | None,
) -> Scenario:
    """A :class:`Scenario` of a design built in Python and the run table ``raw`` (:func:`built_raw`, with
    overrides), validated key by key as :func:`parse_scenario` validates a file."""
    rd = _Reader(SOURCE_PYTHON, None)
    for k in raw:
        if k not in BUILT_KEYS:
            raise ScenarioError(
                f"{SOURCE_PYTHON}: {k}: expected an override of the run (name, description, robots.*, controller.*, "
                f"simulation.*): the design of a scenario built in Python is changed in Python, got {k!r}"
            )
    n = region.dimension
    path, motion, model = path or Path.paper(n), motion or Motion(n), model or symbolic.mass_damper(n)
    for what, dim in (("path", path.dimension), ("motion", motion.dimension), ("model", model.dimension)):
        if dim != n:
            raise rd.fail(f"{what}.dimension", f"{n} (the region's)", dim)
    try:  # as a file's region (_region): from a trial, a half-plane or a diamond got as far as simulate()
        symbolic.check_smoothness(region)
        symbolic.geometry(region)
    except SwarmshapeError as exc:
        raise ScenarioError(f"{SOURCE_PYTHON}: {exc}") from None
    robots = {**DEFAULT_ROBOTS, **rd.table(raw.get("robots", {}), "robots", BUILT_ROBOT_KEYS)}
    run = _run_part(rd, raw, robots, n, model)
    _defined_over_the_run(SOURCE_PYTHON, path, motion, run["settings"].duration)
    box = symbolic.parameter_bounds(bounds, model, "bounds", ScenarioError)
    if isinstance(pair_potential, str):
        pair_potential = _pair_potential(rd, {"potential": pair_potential}, {}, run["gains"])
    else:
        report = symbolic.potentials.pair_conditions(pair_potential, run["gains"].r, run["gains"].kij, subject="pair_potential")
        if not report.ok:
            raise _potential_error(rd, "pair_potential", report, "Q(r) = 0, Q′(r) = 0, Q′(d) ≤ 0 on (0, r) and Q C¹ on (0, r]")
    return Scenario(
        name=rd.label(raw.get("name", as_label(region.name, "region")), "name"), description=rd.string(raw.get("description", ""), "description"),
        dimension=n, region=region, path=path, motion=motion, model=model, **run, source=SOURCE_PYTHON, raw=raw,
        bounds=tuple((k, lo, hi) for k, (lo, hi) in box.items()), pair_potential=pair_potential, built=True,
    )  # fmt: skip


def load_scenario(spec: str, overrides: Sequence[str] = ()) -> Scenario:
    """Load and validate a scenario by built-in name or ``.toml`` path.

    Parameters
    ----------
    spec
        ``paper-circle``, ``paper-circle-outside``, ``paper-ring``, ``paper-fine-ring``,
        ``paper-crescent``, or a path to a TOML file in the format of the README.
    overrides
        ``KEY=VALUE`` strings applied before validation (``--set``).

    Raises
    ------
    ScenarioError
        On the first malformed key, naming it.
    """
    raw, source, base = read_toml(spec)
    return parse_with_overrides(raw, overrides, source, base)


def parse_with_overrides(
    file_raw: dict[str, Any], overrides: Sequence[str], source: str, base_dir: FsPath | None = None
) -> Scenario:
    """:func:`parse_scenario` of ``file_raw`` (left as it is) with the ``KEY=VALUE`` overrides applied.

    A refusal says so when the command line's values, not ``source``, are why
    (:func:`command_line_error`, which parses ``file_raw`` alone to tell).
    """
    raw = copy.deepcopy(file_raw)
    for assignment in overrides:
        apply_override(raw, assignment)
    try:
        return parse_scenario(raw, source=source, base_dir=base_dir)
    except ScenarioError as exc:
        if not overrides:
            raise
        alone = lambda: parse_scenario(copy.deepcopy(file_raw), source=source, base_dir=base_dir)  # noqa: E731
        raise command_line_error(exc, source, overrides, alone) from None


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


def parse_scenario(raw: dict[str, Any], source: str = "scenario", base_dir: FsPath | None = None) -> Scenario:
    """Validate a raw TOML table and build the :class:`Scenario` (see :func:`load_scenario`)."""
    rd = _Reader(source, base_dir)
    rd.table(raw, "", TOP_KEYS)
    if "dimension" not in raw:
        raise ScenarioError(f"{source}: dimension: required key missing (expected 2 or 3)")
    n = rd.integer(raw["dimension"], "dimension", 2, 3)
    name = rd.label(raw["name"], "name") if "name" in raw else as_label(FsPath(source).stem)
    description = rd.string(raw.get("description", ""), "description")

    constants = _constants(rd, raw.get("constants", {}), n)
    region = _region(rd, raw, n, constants)
    path = _path(rd, raw.get("path", {}), n, constants)
    motion = _motion(rd, raw.get("motion", {}), n, constants)

    robots = rd.table(raw.get("robots", {}), "robots", TABLE_KEYS["robots"])
    robots = {**DEFAULT_ROBOTS, **robots}
    rd.integer(robots["count"], "robots.count", 1, 1_000_000)  # before the model, as the file reads
    model = _model(rd, raw, robots, n, constants)
    try:
        box = symbolic.parameter_bounds(robots.get("bounds"), model, "robots.bounds", ScenarioError)
    except ScenarioError as exc:
        raise ScenarioError(f"{source}: {exc}") from None
    run = _run_part(rd, raw, robots, n, model)
    _defined_over_the_run(source, path, motion, run["settings"].duration)
    pair_potential = _pair_potential(rd, raw.get("pair", {}), constants, run["gains"])
    return Scenario(
        name=name, description=description, dimension=n, region=region, path=path, motion=motion, model=model,
        **run, source=source, raw=raw, bounds=tuple((k, lo, hi) for k, (lo, hi) in box.items()),
        pair_potential=pair_potential, base_dir=base_dir,
    )  # fmt: skip


#: Times at which the region's path and motion are evaluated at load, over [0, duration].
PATH_CHECK_TIMES = 101


def _first_singularity(expr: sp.Expr, duration: float) -> float | None:
    """The first t in [0, duration] where SymPy finds ``expr`` singular (a pole, a log's zero), or None.

    None too when SymPy cannot tell (the sampled check below still runs).
    """
    if TIME not in expr.free_symbols:
        return None
    try:
        found = singularities(expr, TIME, sp.Interval(0, sp.nsimplify(duration)))
    except (NotImplementedError, ValueError, TypeError, AttributeError):
        return None
    if not isinstance(found, sp.FiniteSet) or not found:
        return None
    values = [float(v) for v in found if v.is_real]
    return min(values) if values else None


def _defined_over_the_run(source: str, path: symbolic.Path, motion: symbolic.Motion, duration: float) -> None:
    """Refuse a path or motion that is not defined, real and finite over the run (``1/t``, ``log(t)`` at t = 0).

    x_o(t), its two derivatives, the body map and its velocity gradient are evaluated at
    :data:`PATH_CHECK_TIMES` times from 0 to ``duration``: the run evaluates them from t = 0
    on, and a trial's ``path.x = ["t", "1/t"]`` ended in a ZeroDivisionError's traceback.
    """
    # Poles between the sampled times (1/(t - 1) sampled at t = 0.99 and 1.02) are found by SymPy:
    # a trial's run went 30 million evaluations into the step budget towards one.
    exprs = [("path.x", e) for e in path.coordinates] + [("motion", e) for e in (motion.angle, motion.scale)]
    for key, e in exprs:
        if (pole := _first_singularity(e, duration)) is not None:
            raise ScenarioError(
                f"{source}: {key}: expected a path and motion defined, real and finite for t in [0, {duration:g}] s, "
                f"got a singularity of {sp.sstr(e)} at t = {pole:g} s"
            )
        # ẍ_o (15) and the motion's rates must exist: a kink (Abs, Max, Min) makes the velocity jump
        if kinks := symbolic.time_kinks([e], duration):
            raise ScenarioError(
                f"{source}: {key}: expected a path and motion with a continuous velocity for t in [0, {duration:g}] s, "
                f"got a kink of {sp.sstr(e)} at t = {kinks[0][1]:g} s (its velocity jumps there)"
            )
    if motion.scales:  # A = Rᵀ/s (33): s must stay positive (a zero is a pole of A, a sign change a reflection)
        zero = _first_singularity(1 / motion.scale, duration)
        ts = np.linspace(0.0, duration, 10 * PATH_CHECK_TIMES + 1)
        with np.errstate(all="ignore"):
            sampled = np.asarray(sp.lambdify(TIME, motion.scale, modules="numpy")(ts), dtype=float) * np.ones_like(ts)
        bad = np.flatnonzero(~(sampled > 0))
        if zero is not None or len(bad):
            pole = zero is not None and (not len(bad) or zero <= ts[bad[0]])
            at, value = (zero, "0") if pole else (float(ts[bad[0]]), f"{sampled[bad[0]]:.3g}")
            raise ScenarioError(
                f"{source}: motion.scale: expected a scale > 0 for t in [0, {duration:g}] s, got "
                f"{sp.sstr(motion.scale)} = {value} at t = {at:g} s"
            )
    parts = [("path.x", path.at)]
    if not motion.is_static:
        parts += [("motion", motion.body_map_at), ("motion", motion.velocity_gradient_at)]
    for t in np.linspace(0.0, duration, PATH_CHECK_TIMES):
        for key, at in parts:
            try:
                with np.errstate(all="ignore"), warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    values = at(float(t))
                    finite = all(np.all(np.isfinite(np.asarray(v, dtype=float))) for v in values)
            except ZeroDivisionError:
                finite, why = False, "a division by zero"
            except (ArithmeticError, TypeError, ValueError) as exc:  # float() of a complex value: a TypeError
                finite, why = False, "a complex value" if "complex" in str(exc) else f"{type(exc).__name__}: {exc}"
            else:
                why = "a value that is not finite"
            if not finite:
                raise ScenarioError(
                    f"{source}: {key}: expected a path and motion defined, real and finite for t in [0, {duration:g}] s "
                    f"(with their first two derivatives), got {why} at t = {t:g} s"
                )


def _run_part(rd: _Reader, raw: dict[str, Any], robots: dict[str, Any], n: int, model: RobotModel) -> dict[str, Any]:
    """The run's keys of a scenario (robots' count, start and seed, ``[controller]``, ``[simulation]``), validated."""
    count = rd.integer(robots["count"], "robots.count", 1, 1_000_000)
    p = len(model.parameters)
    if "estimate" in robots:
        estimate = rd.vector(robots["estimate"], "robots.estimate", p)
    else:
        estimate = (0.5, 0.0) if model.name == "mass-damper" else (0.0,) * p
    if isinstance(robots["initial"], (np.ndarray, list)):
        initial = _initial_array(rd, robots["initial"], n, count)
    else:
        initial = _initial(rd, robots["initial"], n, count)
    initial_velocity = rd.string(robots["initial_velocity"], "robots.initial_velocity", ("zero", "path"))
    seed = rd.integer(robots["seed"], "robots.seed", 0, 2**63 - 1)

    ctl = rd.table(raw.get("controller", {}), "controller", TABLE_KEYS["controller"])
    ctl = {**DEFAULT_CONTROLLER, **ctl}
    Ks = rd.vector(ctl["Ks"], "controller.Ks", n, positive=True, scalar_ok=True)
    L = rd.vector(ctl["L"], "controller.L", p, positive=True, scalar_ok=True)
    alpha = rd.vector(ctl["alpha"], "controller.alpha", count, positive=True, scalar_ok=True)
    scalars = {k: rd.number(ctl[k], f"controller.{k}", positive=True) for k in ("kp", "kij", "gamma", "r", "rN")}
    try:
        gains = Gains(Ks=Ks, L=L, alpha=alpha, **scalars)  # checks r_N > r
    except SwarmshapeError as exc:
        raise ScenarioError(f"{rd.source}: {exc}") from None
    if isinstance(initial, np.ndarray):
        _refuse_coincident(rd, initial, gains.r)
    settings = _settings(rd, raw)
    if settings.list_radius is not None and not settings.list_radius > gains.r:
        raise rd.fail("simulation.list_radius", f"a number > controller.r = {gains.r:g}", settings.list_radius)
    return {
        "count": count, "estimate": estimate, "initial": initial, "initial_velocity": initial_velocity, "seed": seed,
        "gains": gains, "settings": settings,
    }  # fmt: skip


#: The values of ``simulation.method`` (sim.simulate.Settings.method).
METHODS = ("auto", "dopri5", "rkc", "multirate", "rosenbrock", "dopri5-scipy")


def _settings(rd: _Reader, raw: dict[str, Any]) -> Settings:
    """``[simulation]``, validated."""
    sim = rd.table(raw.get("simulation", {}), "simulation", TABLE_KEYS["simulation"])
    duration = rd.number(sim.get("duration", DEFAULT_DURATION), "simulation.duration", positive=True)
    defaults = Settings()
    output_step = rd.number(sim.get("output_step", min(defaults.output_step, duration)), "simulation.output_step", positive=True)
    if output_step > duration:
        raise rd.fail("simulation.output_step", f"a number <= simulation.duration = {duration:g}", output_step)
    if duration / output_step > 1_000_000:
        raise rd.fail("simulation.output_step", "at most 1,000,000 samples per run", output_step)
    min_step = rd.number(sim.get("min_step", defaults.min_step), "simulation.min_step", positive=True)
    if min_step >= duration:  # every step would be below the floor (a trial's min_step = 10 on a 2 s run)
        raise rd.fail("simulation.min_step", f"a number < simulation.duration = {duration:g}", min_step)
    rtol = rd.number(sim.get("rtol", defaults.rtol), "simulation.rtol", positive=True)
    if rtol >= 1.0:  # an error of the size of the state itself: no accuracy at all (a trial's rtol = 2 "diverged")
        raise rd.fail("simulation.rtol", "a number > 0 and < 1 (a relative tolerance)", rtol)
    return Settings(
        duration=duration,
        output_step=output_step,
        rtol=rtol,
        atol=rd.number(sim.get("atol", defaults.atol), "simulation.atol", positive=True),
        max_steps=rd.integer(sim.get("max_steps", defaults.max_steps), "simulation.max_steps", 1),
        min_step=min_step,
        backend=rd.string(sim.get("backend", defaults.backend), "simulation.backend", BACKENDS),
        method=rd.string(sim.get("method", defaults.method), "simulation.method", METHODS),
        threads=rd.integer(sim["threads"], "simulation.threads", 1, 1024) if "threads" in sim else None,
        parallel_from=rd.integer(sim.get("parallel_from", defaults.parallel_from), "simulation.parallel_from", 1, 1024),
        list_radius=rd.number(sim["list_radius"], "simulation.list_radius", positive=True) if "list_radius" in sim else None,
    )


def _potential_error(rd: _Reader, key: str, report: symbolic.potentials.PotentialReport, expected: str) -> ScenarioError:
    return ScenarioError(f"{rd.source}: {key}: expected {expected}, got {sp.sstr(report.expression)}: {report.failure()}")


def _region_potential(rd: _Reader, value: object, key: str, k: float, constants: dict[str, sp.Expr]) -> str | sp.Expr:
    """A region potential (4) by name or expression in f and k, its conditions checked with weight k."""
    if not isinstance(value, str):
        raise rd.fail(key, "'paper', 'bounded' or an expression in f and k", value)
    try:
        name, P = symbolic.potentials.region_potential(value, field=key, constants=constants)
    except SwarmshapeError as exc:
        raise ScenarioError(f"{rd.source}: {exc}") from None
    if name != "expression":
        return name
    report = symbolic.potentials.region_conditions(P, k, subject=key)
    if not report.ok:
        raise _potential_error(rd, key, report, "P(0) = 0, P′(0⁺) = 0, P′(f) > 0 for f > 0 and P C¹")
    return P


def _pair_potential(rd: _Reader, raw: object, constants: dict[str, sp.Expr], gains: Gains) -> str | sp.Expr:
    """``[pair] potential`` (11), its conditions checked with the scenario's r and k_ij."""
    table = rd.table(raw, "pair", TABLE_KEYS["pair"])
    value = table.get("potential", "paper")
    if not isinstance(value, str):
        raise rd.fail("pair.potential", "'paper', 'barrier' or an expression in d, r and kij", value)
    try:
        name, Q = symbolic.potentials.pair_potential(value, field="pair.potential", constants=constants)
    except SwarmshapeError as exc:
        raise ScenarioError(f"{rd.source}: {exc}") from None
    if name != "expression":
        return name
    report = symbolic.potentials.pair_conditions(Q, gains.r, gains.kij, subject="pair.potential")
    if not report.ok:
        raise _potential_error(rd, "pair.potential", report, "Q(r) = 0, Q′(r) = 0, Q′(d) ≤ 0 on (0, r) and Q C¹ on (0, r]")
    return Q


_RESERVED = set(FUNCTIONS) | set(CONSTANTS) | {"t"}


def _identifier(rd: _Reader, name: str, key: str, n: int) -> None:
    reserved = _RESERVED | {f"x{k + 1}" for k in range(n)} | {f"v{k + 1}" for k in range(n)}
    if not (name.isascii() and name.isidentifier()) or keyword.iskeyword(name):
        raise rd.fail(key, "an ASCII identifier that is not a Python keyword", name)
    if name in reserved:
        raise rd.fail(key, "a name other than t, x1.., v1.., pi and the function names", name)


def _constants(rd: _Reader, raw: object, n: int) -> dict[str, sp.Expr]:
    if not isinstance(raw, dict):
        raise rd.fail("constants", "a table of name = number", f"<{type(raw).__name__}>")
    out = {}
    for name, value in raw.items():
        _identifier(rd, name, f"constants.{name}", n)
        out[name] = symbolic.region.exact(rd.number(value, f"constants.{name}"))
    return out


_SHAPE_FN_NAMES = {"half-plane": "half_plane"}


def _region(rd: _Reader, raw: dict[str, Any], n: int, constants: dict[str, sp.Expr]) -> Region:
    objectives: list[symbolic.Objective] = []
    notes: list[str] = []
    regions = raw.get("region", [])
    regions = [regions] if isinstance(regions, dict) else regions
    if not isinstance(regions, list):
        raise rd.fail("region", "a table", f"<{type(regions).__name__}>")
    for idx, entry in enumerate(regions):
        key = "region" if len(regions) == 1 else f"region[{idx + 1}]"
        if not isinstance(entry, dict):
            raise rd.fail(key, "a table", f"<{type(entry).__name__}>")
        if "shape" not in entry:
            raise ScenarioError(f"{rd.source}: {key}.shape: required key missing (expected one of {', '.join(symbolic.SHAPES)})")
        shape_name = rd.string(entry["shape"], f"{key}.shape", tuple(symbolic.SHAPES))
        shape = symbolic.SHAPES[shape_name]
        rd.table(entry, key, {"shape", "potential", *shape.parameters})
        params = {k: v for k, v in entry.items() if k not in ("shape", "potential")}
        for k, v in params.items():
            default = shape.parameters[k]
            if isinstance(default, list):
                if not isinstance(v, list):
                    raise rd.fail(f"{key}.{k}", "a list", v)
                if default and isinstance(default[0], list):
                    params[k] = [list(rd.vector(row, f"{key}.{k}[{i}]", len(default[0]))) for i, row in enumerate(v, 1)]
                else:
                    params[k] = list(rd.vector(v, f"{key}.{k}", None))
            else:
                params[k] = rd.number(v, f"{key}.{k}", positive=(k != "angle" and k != "distance"))
        try:
            reg = shape.build(**params)
        except SwarmshapeError as exc:
            fn = _SHAPE_FN_NAMES.get(shape_name, shape_name)
            raise ScenarioError(f"{rd.source}: {str(exc).replace(f'{fn}.', f'{key}.', 1)}") from None
        if reg.dimension != n:
            raise rd.fail(f"{key}.shape", f"a shape of dimension {n}", f"{shape_name} (dimension {reg.dimension})")
        if "potential" in entry:
            k = reg.objectives[0].k
            reg = reg.with_potential(_region_potential(rd, entry["potential"], f"{key}.potential", k, constants))
        objectives.extend(reg.objectives)
        notes.extend(reg.notes)
    objs = raw.get("objective", [])
    if not isinstance(objs, list):
        raise rd.fail("objective", "an array of tables [[objective]]", f"<{type(objs).__name__}>")
    names = {**dict(zip((f"x{k + 1}" for k in range(n)), body_symbols(n))), **constants}
    for idx, entry in enumerate(objs):
        key = f"objective[{idx + 1}]"
        rd.table(entry, key, TABLE_KEYS["objective"])
        if "expr" not in entry:
            raise ScenarioError(f"{rd.source}: {key}.expr: required key missing (expected an expression in x1..x{n})")
        expr = rd.expression(entry["expr"], f"{key}.expr", names)
        k = rd.number(entry.get("k", 1.0), f"{key}.k", positive=True)
        offset = rd.vector(entry.get("offset", [0.0] * n), f"{key}.offset", n)
        label = rd.label(entry.get("label", f"f{len(objectives) + 1}"), f"{key}.label")
        potential = _region_potential(rd, entry.get("potential", "paper"), f"{key}.potential", k, constants)
        try:
            objectives.append(symbolic.Objective(expr, n, k, offset, label, potential))
        except SwarmshapeError as exc:
            raise ScenarioError(f"{rd.source}: {str(exc).replace('objective.', f'{key}.', 1)}") from None
    if not objectives:
        raise ScenarioError(f"{rd.source}: region: required key missing (expected [region] or at least one [[objective]])")
    region = Region(tuple(objectives), name=str(raw.get("name", "region")), notes=tuple(notes))
    try:
        symbolic.check_smoothness(region)
        symbolic.geometry(region)
    except SwarmshapeError as exc:
        raise ScenarioError(f"{rd.source}: {exc}") from None
    return region


def _path(rd: _Reader, raw: object, n: int, constants: dict[str, sp.Expr]) -> Path:
    table = rd.table(raw, "path", TABLE_KEYS["path"])
    if "x" not in table:
        return Path.paper(n)
    xs = table["x"]
    if not isinstance(xs, list) or len(xs) != n:
        raise rd.fail("path.x", f"a list of {n} expressions in t", xs)
    names = {"t": TIME, **constants}
    return Path(tuple(rd.expression(e, f"path.x[{i}]", names) for i, e in enumerate(xs, 1)))


def _motion(rd: _Reader, raw: object, n: int, constants: dict[str, sp.Expr]) -> Motion:
    table = rd.table(raw, "motion", TABLE_KEYS["motion"])
    names = {"t": TIME, **constants}
    angle = rd.expression(table.get("angle", 0), "motion.angle", names)
    scale = rd.expression(table.get("scale", 1), "motion.scale", names)
    if scale.is_number and not scale > 0:
        raise rd.fail("motion.scale", "a positive scale", str(scale))
    if "axis" in table and n == 2:
        raise rd.fail("motion.axis", "no axis in 2D (rotation is in the plane)", table["axis"])
    axis = rd.vector(table.get("axis", [0.0, 0.0, 1.0]), "motion.axis", 3)
    if all(a == 0 for a in axis):
        raise rd.fail("motion.axis", "a non-zero vector", list(axis))
    feedforward = table.get("feedforward", False)
    if not isinstance(feedforward, bool):
        raise rd.fail("motion.feedforward", "true or false", feedforward)
    return Motion(n, angle, scale, axis, feedforward=feedforward)


def _model(rd: _Reader, raw: dict[str, Any], robots: dict[str, Any], n: int, constants: dict[str, sp.Expr]) -> RobotModel:
    choices = (*symbolic.MODELS, "custom")
    kind = rd.string(robots["model"], "robots.model", choices)
    overrides = rd.table(robots.get("parameters", {}), "robots.parameters", set(robots.get("parameters", {})))
    if kind != "mass-damper":
        for k in ("mass", "damping"):
            if k in robots:
                raise rd.fail(f"robots.{k}", "no mass/damping for this model (use robots.parameters)", robots[k])
    if kind == "custom":
        if "model" not in raw:
            raise ScenarioError(f"{rd.source}: model: required key missing (robots.model = 'custom' needs a [model] table)")
        model = _custom_model(rd, raw["model"], n, constants)
    else:
        if "model" in raw:
            raise rd.fail("model", f"no [model] table with robots.model = {kind!r} (set robots.model = 'custom')", "<table>")
        if kind == "mass-damper":
            model = symbolic.mass_damper(
                n,
                rd.number(robots.get("mass", 1.0), "robots.mass", positive=True),
                rd.number(robots.get("damping", 0.5), "robots.damping", positive=True),
            )
        else:
            model = symbolic.MODELS[kind](n)
    if overrides:
        names = [str(s) for s in model.parameters]
        values = dict(zip(names, model.true_values))
        for k, v in overrides.items():
            if k not in values:
                raise ScenarioError(
                    f"{rd.source}: unknown key 'robots.parameters.{k}' (model {model.name} has {', '.join(names)}){suggest(k, names)}"
                )
            values[k] = rd.number(v, f"robots.parameters.{k}")
        model = RobotModel(model.name, n, model.parameters, tuple(values.values()), model.M, model.C, model.D, model.g)
    return model


def _custom_model(rd: _Reader, raw: object, n: int, constants: dict[str, sp.Expr]) -> RobotModel:
    table = rd.table(raw, "model", TABLE_KEYS["model"])
    for req in ("parameters", "M", "D"):
        if req not in table:
            raise ScenarioError(f"{rd.source}: model.{req}: required key missing")
    params = table["parameters"]
    if not isinstance(params, dict) or not params:
        raise rd.fail("model.parameters", "a non-empty table of name = true value", params)
    values = {}
    for k, v in params.items():
        _identifier(rd, k, f"model.parameters.{k}", n)
        if k in constants:
            raise rd.fail(f"model.parameters.{k}", "a name not also declared under [constants]", k)
        values[k] = rd.number(v, f"model.parameters.{k}")
    x, v = robot_symbols(n)
    names: dict[str, sp.Expr] = {**constants}
    names.update({f"x{k + 1}": x[k] for k in range(n)})
    names.update({f"v{k + 1}": v[k] for k in range(n)})
    names.update({k: sp.Symbol(k, real=True) for k in values})

    def matrix(key: str, rows: int, cols: int) -> sp.Matrix:
        val = table[key]
        if cols == 1:
            if not isinstance(val, list) or len(val) != rows:
                raise rd.fail(f"model.{key}", f"a list of {rows} expressions", val)
            return sp.Matrix([rd.expression(e, f"model.{key}[{i}]", names) for i, e in enumerate(val, 1)])
        if not isinstance(val, list) or len(val) != rows or not all(isinstance(r, list) and len(r) == cols for r in val):
            raise rd.fail(f"model.{key}", f"a {rows}x{cols} list of lists of expressions", val)
        return sp.Matrix(
            [[rd.expression(e, f"model.{key}[{i}][{j}]", names) for j, e in enumerate(row, 1)] for i, row in enumerate(val, 1)]
        )

    M = matrix("M", n, n)
    D = matrix("D", n, n)
    g = matrix("g", n, 1) if "g" in table else sp.zeros(n, 1)
    C = matrix("C", n, n) if "C" in table else None
    name = rd.label(table.get("name", "custom"), "model.name")
    try:
        return symbolic.model_from_matrices(name, n, values, M, D, g, C)
    except SwarmshapeError as exc:
        raise ScenarioError(f"{rd.source}: {exc}") from None


def _initial(rd: _Reader, value: object, n: int, count: int) -> str | np.ndarray:
    text = rd.string(value, "robots.initial")
    if text in ("inside", "outside"):
        return text
    if not text.endswith(".csv"):
        raise rd.fail("robots.initial", "'inside', 'outside' or a .csv file", text)
    path = FsPath(text)
    if not path.is_absolute() and rd.base_dir is not None:
        path = rd.base_dir / path
    return read_positions_csv(path, n, count, key=f"{rd.source}: robots.initial")


def _refuse_coincident(rd: _Reader, initial: np.ndarray, r: float) -> None:
    """Refuse a start with two robots closer than :data:`sim.initial.COINCIDENT` r (numbered from 1)."""
    from swarmshape.sim.initial import COINCIDENT, closest_pair

    pair = closest_pair(initial, COINCIDENT * r)
    if pair is not None:
        i, j, dist = pair
        raise ScenarioError(
            f"{rd.source}: robots.initial: expected robots at least {COINCIDENT:g} r = {COINCIDENT * r:.3g} m apart "
            f"(the pair force vanishes as they meet, so they would never part), got robots {i + 1} and {j + 1} "
            f"{dist:.3g} m apart"
        )


def _initial_array(rd: _Reader, value: np.ndarray, n: int, count: int) -> np.ndarray:
    a = np.asarray(value, dtype=float)
    if a.shape != (count, n):
        raise rd.fail("robots.initial", f"an array of shape (count, n) = ({count}, {n})", f"<array of shape {a.shape}>")
    if not np.all(np.isfinite(a)):
        raise rd.fail("robots.initial", "finite positions", "<an array with a non-finite entry>")
    return a.copy()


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
    # two robots at one point: the pair force's direction Δx_ij is 0 there, so they never part (from a trial)
    _, first, counts = np.unique(out, axis=0, return_index=True, return_counts=True)
    if np.any(counts > 1):
        i = int(first[np.argmax(counts > 1)])
        j = next(k for k in range(i + 1, len(out)) if np.array_equal(out[k], out[i]))
        raise ScenarioError(f"{key}: expected distinct positions, got {where(i)} and line {lines[j]} (robot {j + 1}) equal")
    return out
