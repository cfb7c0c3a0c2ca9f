"""The parts of a scenario, each validated from its table: region, path, motion, model, potentials, run.

Each ``*_part`` function reads one part of the raw table with a :class:`~swarmshape.reading.Reader`,
checks every key's type and range, and builds the object :func:`symbolic.derive` and
:func:`sim.simulate` take; an error names the key, what was expected and what was given.
"""

from __future__ import annotations

import keyword
import warnings
from pathlib import Path as FsPath
from typing import Any

import numpy as np
import sympy as sp
from sympy.calculus.util import singularities

from swarmshape import symbolic
from swarmshape.codegen import BACKENDS
from swarmshape.sim import Settings
from swarmshape.sim.loop import MAX_RATE, MAX_SLOTS, Loop
from swarmshape.symbolic import (
    Gains,
    Motion,
    Path,
    Region,
    RobotModel,
    SwarmshapeError,
    body_symbols,
    robot_symbols,
)
from swarmshape.symbolic.expr import CONSTANTS, FUNCTIONS, TIME

from .reading import TABLE_KEYS, Reader, ScenarioError, read_positions_csv, suggest

#: The paper's gains for the circle (docs/theory.md §9); every scenario starts from them.
DEFAULT_CONTROLLER = {"Ks": 30.0, "kp": 1.0, "kij": 1.0, "gamma": 150.0, "alpha": 70.0, "L": 0.05, "r": 0.3, "rN": 0.6}
DEFAULT_ROBOTS = {"count": 100, "model": "mass-damper", "initial": "inside", "initial_velocity": "zero", "seed": 0}
DEFAULT_DURATION = 20.0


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


def defined_over_the_run(source: str, path: symbolic.Path, motion: symbolic.Motion, duration: float) -> None:
    """Refuse a path or motion that is not defined, real and finite over the run (``1/t``, ``log(t)`` at t = 0).

    x_o(t), its two derivatives, the body map and its velocity gradient are evaluated at
    :data:`PATH_CHECK_TIMES` times from 0 to ``duration``: the run evaluates them from t = 0
    on, so ``path.x = ["t", "1/t"]`` is refused here, naming the key, not by a ZeroDivisionError in the run.
    """
    # Poles between the sampled times (1/(t - 1) sampled at t = 0.99 and 1.02) are found by SymPy:
    # a run towards one spends its step budget (tens of millions of evaluations) approaching it.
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


def run_part(rd: Reader, raw: dict[str, Any], robots: dict[str, Any], n: int, model: RobotModel) -> dict[str, Any]:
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
    loop = _loop(rd, ctl, robots, n, settings)
    if settings.list_radius is not None and not settings.list_radius > gains.r:
        raise rd.fail("simulation.list_radius", f"a number > controller.r = {gains.r:g}", settings.list_radius)
    return {
        "count": count, "estimate": estimate, "initial": initial, "initial_velocity": initial_velocity, "seed": seed,
        "gains": gains, "settings": settings, "loop": loop,
    }  # fmt: skip


def _loop(rd: Reader, ctl: dict[str, Any], robots: dict[str, Any], n: int, settings: Settings) -> Loop:
    """The robot's loop: ``controller.rate``, ``.neighbours``, ``.neighbour_delay``, ``robots.max_force``."""
    rate = rd.number(ctl["rate"], "controller.rate", positive=True) if "rate" in ctl else None
    if rate is not None and rate > MAX_RATE:
        raise rd.fail("controller.rate", f"a loop rate in Hz, at most {MAX_RATE:g}", rate)
    if settings.control == "sampled" and rate is None:
        raise rd.fail(
            "simulation.control", "'continuous' or 'auto' without controller.rate (sampled control needs a rate)", "sampled"
        )
    neighbours = rd.integer(ctl["neighbours"], "controller.neighbours", 1, MAX_SLOTS) if "neighbours" in ctl else None
    delay = 0.0
    if "neighbour_delay" in ctl:
        delay = rd.number(ctl["neighbour_delay"], "controller.neighbour_delay")
        if not 0.0 <= delay < settings.duration:
            raise rd.fail(
                "controller.neighbour_delay", f"a number of seconds >= 0 and < simulation.duration = {settings.duration:g}", delay
            )
    max_force = None
    if "max_force" in robots:
        max_force = rd.vector(robots["max_force"], "robots.max_force", n, positive=True, scalar_ok=True)
    return Loop(rate=rate, max_force=max_force, neighbours=neighbours, neighbour_delay=delay)


#: The values of ``simulation.control`` (sim.setup.Settings.control).
CONTROL_MODES = ("auto", "continuous", "sampled")
#: The keys of ``[controller]`` that are gains (:class:`symbolic.Gains` fields); the others describe the robot's loop.
GAIN_KEYS = ("Ks", "kp", "kij", "gamma", "alpha", "L", "r", "rN")

#: The values of ``simulation.method`` (sim.simulate.Settings.method).
METHODS = ("auto", "dopri5", "rkc", "multirate", "rosenbrock", "dopri5-scipy")


def _settings(rd: Reader, raw: dict[str, Any]) -> Settings:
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
    if min_step >= duration:  # every step would be below the floor
        raise rd.fail("simulation.min_step", f"a number < simulation.duration = {duration:g}", min_step)
    rtol = rd.number(sim.get("rtol", defaults.rtol), "simulation.rtol", positive=True)
    if rtol >= 1.0:  # an error of the size of the state itself: no accuracy at all (with rtol = 2 a run reports a divergence)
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
        control=rd.string(sim.get("control", defaults.control), "simulation.control", CONTROL_MODES),
    )


def potential_error(rd: Reader, key: str, report: symbolic.potentials.PotentialReport, expected: str) -> ScenarioError:
    return ScenarioError(f"{rd.source}: {key}: expected {expected}, got {sp.sstr(report.expression)}: {report.failure()}")


def _region_potential(rd: Reader, value: object, key: str, k: float, constants: dict[str, sp.Expr]) -> str | sp.Expr:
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
        raise potential_error(rd, key, report, "P(0) = 0, P′(0⁺) = 0, P′(f) > 0 for f > 0 and P C¹")
    return P


def pair_potential_part(rd: Reader, raw: object, constants: dict[str, sp.Expr], gains: Gains) -> str | sp.Expr:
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
        raise potential_error(rd, "pair.potential", report, "Q(r) = 0, Q′(r) = 0, Q′(d) ≤ 0 on (0, r) and Q C¹ on (0, r]")
    return Q


_RESERVED = set(FUNCTIONS) | set(CONSTANTS) | {"t"}


def _identifier(rd: Reader, name: str, key: str, n: int) -> None:
    reserved = _RESERVED | {f"x{k + 1}" for k in range(n)} | {f"v{k + 1}" for k in range(n)}
    if not (name.isascii() and name.isidentifier()) or keyword.iskeyword(name):
        raise rd.fail(key, "an ASCII identifier that is not a Python keyword", name)
    if name in reserved:
        raise rd.fail(key, "a name other than t, x1.., v1.., pi and the function names", name)


def constants_part(rd: Reader, raw: object, n: int) -> dict[str, sp.Expr]:
    if not isinstance(raw, dict):
        raise rd.fail("constants", "a table of name = number", f"<{type(raw).__name__}>")
    out = {}
    for name, value in raw.items():
        _identifier(rd, name, f"constants.{name}", n)
        out[name] = symbolic.region.exact(rd.number(value, f"constants.{name}"))
    return out


_SHAPE_FN_NAMES = {"half-plane": "half_plane"}


def region_part(rd: Reader, raw: dict[str, Any], n: int, constants: dict[str, sp.Expr]) -> Region:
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


def path_part(rd: Reader, raw: object, n: int, constants: dict[str, sp.Expr]) -> Path:
    table = rd.table(raw, "path", TABLE_KEYS["path"])
    if "x" not in table:
        return Path.paper(n)
    xs = table["x"]
    if not isinstance(xs, list) or len(xs) != n:
        raise rd.fail("path.x", f"a list of {n} expressions in t", xs)
    names = {"t": TIME, **constants}
    return Path(tuple(rd.expression(e, f"path.x[{i}]", names) for i, e in enumerate(xs, 1)))


def motion_part(rd: Reader, raw: object, n: int, constants: dict[str, sp.Expr]) -> Motion:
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


def model_part(rd: Reader, raw: dict[str, Any], robots: dict[str, Any], n: int, constants: dict[str, sp.Expr]) -> RobotModel:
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


def _custom_model(rd: Reader, raw: object, n: int, constants: dict[str, sp.Expr]) -> RobotModel:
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


def _initial(rd: Reader, value: object, n: int, count: int) -> str | np.ndarray:
    text = rd.string(value, "robots.initial")
    if text in ("inside", "outside"):
        return text
    if not text.endswith(".csv"):
        raise rd.fail("robots.initial", "'inside', 'outside' or a .csv file", text)
    path = FsPath(text)
    if not path.is_absolute() and rd.base_dir is not None:
        path = rd.base_dir / path
    return read_positions_csv(path, n, count, key=f"{rd.source}: robots.initial")


def _refuse_coincident(rd: Reader, initial: np.ndarray, r: float) -> None:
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


def _initial_array(rd: Reader, value: np.ndarray, n: int, count: int) -> np.ndarray:
    a = np.asarray(value, dtype=float)
    if a.shape != (count, n):
        raise rd.fail("robots.initial", f"an array of shape (count, n) = ({count}, {n})", f"<array of shape {a.shape}>")
    if not np.all(np.isfinite(a)):
        raise rd.fail("robots.initial", "finite positions", "<an array with a non-finite entry>")
    return a.copy()
