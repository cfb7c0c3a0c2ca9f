"""Scenarios: the user-facing description of a design, from a TOML file or built in Python.

A scenario is a built-in name (``paper-circle`` ...) or a path to a ``.toml`` file.
:func:`load_scenario` parses it in one validation pass: every key is checked for
spelling, type and range before anything is built, and every error is one line naming
the key, what was expected and what was given.  Expression strings go through
:func:`symbolic.parse_expression`, never ``eval`` or ``sympify``.

This module holds the :class:`Scenario` and the entry points; the reading of the TOML text,
the key table and the overrides live in :mod:`swarmshape.reading`, the validation of each
part in :mod:`swarmshape.parts`, and what a scenario runs in :mod:`swarmshape.api`.  The
names of reading and parts that other code uses are importable from here too (``__all__``).
"""

from __future__ import annotations

import copy
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path as FsPath
from typing import TYPE_CHECKING, Any

import numpy as np
import sympy as sp

from swarmshape import symbolic
from swarmshape.sim import Settings, Setup, alpha_values
from swarmshape.sim.loop import Loop
from swarmshape.symbolic import Controller, Gains, Motion, Path, Region, RobotModel, SwarmshapeError
from swarmshape.symbolic.display import readable
from swarmshape.symbolic.escape import as_label, latex_text

from . import api
from .parts import (
    DEFAULT_CONTROLLER,
    DEFAULT_DURATION,
    DEFAULT_ROBOTS,
    GAIN_KEYS,
    METHODS,
    PATH_CHECK_TIMES,
    constants_part,
    defined_over_the_run,
    model_part,
    motion_part,
    pair_potential_part,
    path_part,
    potential_error,
    region_part,
    run_part,
)
from .reading import (
    BUILTIN_SCENARIOS,
    KEY_PATTERN,
    MAX_FILE_BYTES,
    SHORTHANDS,
    TABLE_KEYS,
    TOP_KEYS,
    Reader,
    ScenarioError,
    apply_override,
    command_line_error,
    distinct_assignments,
    one_value,
    parse_assignment,
    parse_toml_value,
    read_positions_csv,
    read_toml,
    set_key,
    split_key,
    suggest,
)

if TYPE_CHECKING:
    from swarmshape.sim import Result as SimResult
    from swarmshape.verify.outcome import Report

__all__ = [
    "BUILTIN_SCENARIOS",
    "BUILT_KEYS",
    "BUILT_ROBOT_KEYS",
    "DEFAULT_CONTROLLER",
    "DEFAULT_DURATION",
    "DEFAULT_ROBOTS",
    "KEY_PATTERN",
    "MAX_FILE_BYTES",
    "METHODS",
    "PATH_CHECK_TIMES",
    "SHORTHANDS",
    "SOURCE_PYTHON",
    "TABLE_KEYS",
    "TOP_KEYS",
    "Scenario",
    "ScenarioError",
    "apply_override",
    "build_scenario",
    "built_raw",
    "command_line_error",
    "distinct_assignments",
    "load_scenario",
    "one_value",
    "parse_assignment",
    "parse_scenario",
    "parse_toml_value",
    "parse_with_overrides",
    "read_positions_csv",
    "read_toml",
    "scenario_latex",
    "set_key",
    "split_key",
    "suggest",
    "with_overrides",
]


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
    loop: Loop = field(default_factory=Loop)  # controller.rate, .neighbours, .neighbour_delay, robots.max_force
    bounds: tuple[tuple[str, float, float], ...] = ()  # robots.bounds: (name, lo, hi) of the projected law (21)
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
            alpha=self.alpha,  # gains.alpha per robot (a checked copy)
            settings=self.settings,
            loop=self.loop,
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
            ``name``, ``description``, ``initial_velocity``, the robot's loop (``rate``,
            ``neighbours``, ``neighbour_delay``: ``[controller]``'s keys; ``max_force``:
            ``robots.max_force``) and the other ``[simulation]`` keys (``output_step``,
            ``rtol``, ``atol``, ``max_steps``, ``min_step``, ``backend``, ``method``, ``control``).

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
        return with_overrides(self, robots=robots, duration=duration, seed=seed, initial=initial, assignments=set)

    def simulate(self, *, progress: Callable[[float], None] | None = None, **overrides: Any) -> SimResult:
        """Simulate this scenario (with :meth:`with_overrides`' overrides): what ``swarmshape simulate`` runs.

        ``progress`` is called with the simulated time.  The :class:`~swarmshape.sim.Result`
        has ``metrics()``, ``save(out_dir, animate=False)`` and displays itself in a notebook.
        """
        return api.simulate(self.with_overrides(**overrides), progress=progress)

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
        return api.verify(self, states=states, **options)

    def design(
        self,
        *,
        rate: float | None = None,
        max_force: float | None = None,
        separation: float | None = None,
        outside: float | None = None,
        settle: float | None = None,
        out: str | FsPath,
        verify: bool = True,
        checks: Sequence[str] | None = None,
    ):
        """Choose the gains that meet the specification, then simulate and verify them: what ``swarmshape design`` runs.

        Parameters
        ----------
        rate, max_force, separation, outside, settle
            The loop rate (Hz; default ``[controller] rate``), the start's force limit (N), the
            certified closest pair (m), the certified distance outside the region (m) and the
            time to settle (s); each left out is not asked (docs/guide/design-spec.md).
        out
            Folder of ``design.toml``, ``design.md`` and ``design.json``.
        verify, checks
            Run ``verify`` on the designed scenario (only ``checks``, when given).

        Returns
        -------
        swarmshape.design_check.Outcome
            ``passed``, ``rows`` (requested, certified, measured per specification), ``gains``.

        Raises
        ------
        swarmshape.design.DesignError
            A malformed specification, or one no gains meet (one line naming the binding ones).
        """
        from .design_check import design_scenario

        return design_scenario(self, rate, max_force, separation, outside, settle, out, verify, checks)

    def codegen(
        self, out_dir: str | FsPath, neighbours: int | None = None, prefix: str = "swarmshape", rate_run: float | None = None
    ) -> list[FsPath]:
        """Write the C99 controller of one robot, its example and build files into ``out_dir``
        (what ``swarmshape codegen`` writes), every exported symbol and macro named after
        ``prefix``; returns the files written.  The scenario's loop is built in: K =
        ``neighbours`` when given, else :meth:`Loop.slots <swarmshape.sim.loop.Loop.slots>`
        (``[controller] neighbours`` or the design's packing), ``max_force`` and the rate;
        ``rate_run`` (s): the control rate from λ over a continuous run that long
        (:func:`api.export <swarmshape.api.export>`)."""
        return api.export(self, FsPath(out_dir), neighbours, prefix, rate_run)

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


#: The keys of a scenario built in Python (:meth:`Scenario.from_region`): its run's, not its design's.
BUILT_KEYS = {"name", "description", "dimension", "robots", "controller", "simulation"}
BUILT_ROBOT_KEYS = {"count", "estimate", "initial", "initial_velocity", "seed", "max_force"}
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
            for k, v in ((k, getattr(gains, k)) for k in GAIN_KEYS)
        }
    for k in ("rate", "neighbours", "neighbour_delay"):
        if k in extra:
            raw.setdefault("controller", {})[k] = extra.pop(k)
    if "max_force" in extra:
        mf = extra.pop("max_force")
        robots["max_force"] = list(mf) if isinstance(mf, (tuple, list, np.ndarray)) else mf
    raw["simulation"] = {"duration": duration}
    for k, v in extra.items():
        if k not in TABLE_KEYS["simulation"]:
            allowed = sorted(
                {
                    "name",
                    "description",
                    "initial_velocity",
                    "rate",
                    "neighbours",
                    "neighbour_delay",
                    "max_force",
                    *TABLE_KEYS["simulation"],
                }
                - {"duration"}
            )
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
    rd = Reader(SOURCE_PYTHON, None)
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
    try:  # as a file's region (region_part): an unbounded or non-smooth region is refused here, not in simulate()
        symbolic.check_smoothness(region)
        symbolic.geometry(region)
    except SwarmshapeError as exc:
        raise ScenarioError(f"{SOURCE_PYTHON}: {exc}") from None
    robots = {**DEFAULT_ROBOTS, **rd.table(raw.get("robots", {}), "robots", BUILT_ROBOT_KEYS)}
    run = run_part(rd, raw, robots, n, model)
    defined_over_the_run(SOURCE_PYTHON, path, motion, run["settings"].duration)
    box = symbolic.parameter_bounds(bounds, model, "bounds", ScenarioError)
    if isinstance(pair_potential, str):
        pair_potential = pair_potential_part(rd, {"potential": pair_potential}, {}, run["gains"])
    else:
        report = symbolic.potentials.pair_conditions(pair_potential, run["gains"].r, run["gains"].kij, subject="pair_potential")
        if not report.ok:
            raise potential_error(rd, "pair_potential", report, "Q(r) = 0, Q′(r) = 0, Q′(d) ≤ 0 on (0, r) and Q C¹ on (0, r]")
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
        ``paper-crescent``, or a path to a TOML file in the format of docs/guide/scenario.md.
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


def parse_scenario(raw: dict[str, Any], source: str = "scenario", base_dir: FsPath | None = None) -> Scenario:
    """Validate a raw TOML table and build the :class:`Scenario` (see :func:`load_scenario`)."""
    rd = Reader(source, base_dir)
    rd.table(raw, "", TOP_KEYS)
    if "dimension" not in raw:
        raise ScenarioError(f"{source}: dimension: required key missing (expected 2 or 3)")
    n = rd.integer(raw["dimension"], "dimension", 2, 3)
    name = rd.label(raw["name"], "name") if "name" in raw else as_label(FsPath(source).stem)
    description = rd.string(raw.get("description", ""), "description")

    constants = constants_part(rd, raw.get("constants", {}), n)
    region = region_part(rd, raw, n, constants)
    path = path_part(rd, raw.get("path", {}), n, constants)
    motion = motion_part(rd, raw.get("motion", {}), n, constants)

    robots = rd.table(raw.get("robots", {}), "robots", TABLE_KEYS["robots"])
    robots = {**DEFAULT_ROBOTS, **robots}
    rd.integer(robots["count"], "robots.count", 1, 1_000_000)  # before the model, as the file reads
    model = model_part(rd, raw, robots, n, constants)
    try:
        box = symbolic.parameter_bounds(robots.get("bounds"), model, "robots.bounds", ScenarioError)
    except ScenarioError as exc:
        raise ScenarioError(f"{source}: {exc}") from None
    run = run_part(rd, raw, robots, n, model)
    defined_over_the_run(source, path, motion, run["settings"].duration)
    pair_potential = pair_potential_part(rd, raw.get("pair", {}), constants, run["gains"])
    return Scenario(
        name=name, description=description, dimension=n, region=region, path=path, motion=motion, model=model,
        **run, source=source, raw=raw, bounds=tuple((k, lo, hi) for k, (lo, hi) in box.items()),
        pair_potential=pair_potential, base_dir=base_dir,
    )  # fmt: skip


def _assignments(assignments: Mapping[str, Any] | Sequence[str]) -> list[tuple[str, Any]]:
    if isinstance(assignments, Mapping):
        return list(assignments.items())
    if isinstance(assignments, str):
        assignments = [assignments]
    return [parse_assignment(a) for a in assignments]


def with_overrides(
    sc: Scenario,
    *,
    robots: int | None = None,
    duration: float | None = None,
    seed: int | None = None,
    initial: str | np.ndarray | None = None,
    assignments: Mapping[str, Any] | Sequence[str] = (),
) -> Scenario:
    """``sc`` with the command's overrides (``--set`` first, then the shorthands), validated again.

    Raises
    ------
    ScenarioError
        Naming the key of a malformed override, or of a shorthand that ``assignments``
        sets to another value (``robots=7`` with ``{"robots.count": 3}``), as the CLI.
    """
    pairs = _assignments(assignments)
    assigned = [(key, value, f"set {key}={value!r}") for key, value in pairs]
    distinct_assignments(assigned)
    if isinstance(duration, int):
        duration = float(duration)
    if initial is not None:
        if isinstance(initial, np.ndarray):
            initial = initial.tolist()
        elif initial not in ("inside", "outside"):  # a start file, read from where the call is made
            initial = str(FsPath(initial).resolve())
    given = {"robots": robots, "duration": duration, "seed": seed, "initial": initial}
    for name, key in SHORTHANDS.items():
        if (value := given[name]) is not None:  # as the CLI: a shorthand must not silently win over set=
            one_value(assigned, key, value, f"{name}={value!r}")
            pairs.append((key, value))
    if not pairs:
        return sc
    raw = copy.deepcopy(dict(sc.raw))
    for key, value in pairs:
        set_key(raw, key, value)
    try:
        if sc.built:
            box = {name: (lo, hi) for name, lo, hi in sc.bounds}
            return build_scenario(raw, sc.region, sc.path, sc.motion, sc.model, sc.pair_potential, box)
        return parse_scenario(raw, source=sc.source, base_dir=sc.base_dir)
    except ScenarioError as exc:  # sc itself was accepted: the overrides are why, said as the CLI says it
        said = [f"{key}={value!r}" for key, value in pairs]
        raise command_line_error(exc, sc.source, said, lambda: sc, python=True) from None
