"""Export a self-contained C99 controller for one robot (``swarmshape codegen``).

The files: ``PREFIX_controller.h`` (the calling convention, the design it was generated for,
the limits, the control rate, θ̂, clock and neighbour data), ``PREFIX_controller.c``
(CasADi-generated terms, file-local, and the wrappers), ``main.c`` (one controller
evaluation and one sample on numbers it prints), a ``Makefile`` and a ``CMakeLists.txt``
(static library ``PREFIX_controller``, shared library ``PREFIX_controller_shared`` built as
``libPREFIX_controller.so`` (``make`` builds it too) and the program ``PREFIX_example``).
The functions: ``PREFIX_step`` (one sample of the robot's loop: the K nearest neighbours,
control (20)–(21), saturation to ``max_force``, the θ̂ update clamped to the parameter
bounds), ``PREFIX_sliding`` and ``PREFIX_lyapunov_share`` (monitoring,
:func:`~.functions.monitor_functions`), ``PREFIX_control``, ``PREFIX_region`` and
``PREFIX_pair``.  ``--prefix`` names the files, the functions and the macros
``PREFIX_DIM``... (upper case); the default ``swarmshape`` gives functions ``swarmshape_*``
and macros ``SS_*``.  Everything is generated in memory first, then the files
are written as one set (:func:`~swarmshape.symbolic.files.write_set`): an existing DIR holds
the previous export or the new one, never a mix; its other files (a build's objects, a
user's own) are kept.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

import casadi as ca
import numpy as np
import sympy as sp
from swarmshape.symbolic.display import readable
from swarmshape.symbolic.escape import c_comment
from swarmshape.symbolic.files import prepare_output_dir, write_set

from .functions import Design, controller_functions, monitor_functions
from .rate import STEPS_PER_TIME_CONSTANT, control_rate
from .templates import package_c, render
from .translate import CodegenError

CFLAGS = "-std=c99 -Wall -Wextra -Werror -O2"

TEMPLATES = (  # in codegen/c/
    "export_controller.h", "export_prologue.c", "export_wrappers.c", "export_main.c", "export_Makefile",
    "export_CMakeLists.txt",
)  # fmt: skip
DEFAULT_PREFIX = "swarmshape"
#: ``NAME_step``'s default sanity ranges: |u| before saturation, N, and each |θ̂_k| (``NAME_U_SANE``,
#: ``NAME_THETA_SANE``; a diverging sampled loop reaches 1e67 N, a design's own start 3.7e10 N).
U_SANE = 1e12
THETA_SANE = 1e12
_IDENTIFIER = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,31}")


def prefix_names(prefix: str = DEFAULT_PREFIX) -> dict[str, str]:
    """The template names for ``prefix``: ``prefix`` (functions, files, CMake targets),
    ``MACRO`` (macros: ``SS`` for the default, else ``prefix`` upper-cased) and ``PREFIX``.

    Raises
    ------
    CodegenError
        ``prefix`` is not a C identifier of 1 to 32 characters starting with a letter.
    """
    if not isinstance(prefix, str) or not _IDENTIFIER.fullmatch(prefix):
        raise CodegenError(
            f"--prefix: expected a C identifier of 1 to 32 letters, digits and _ starting with a letter, got {prefix!r}"
        )
    return {"prefix": prefix, "MACRO": "SS" if prefix == DEFAULT_PREFIX else prefix.upper(), "PREFIX": prefix.upper()}


def _template(template: str, **values: object) -> str:
    return render(package_c("swarmshape.codegen", template), **values)


def _c_list(values) -> str:
    arr = np.asarray(values, dtype=float)
    if arr.ndim == 2:
        return ", ".join("{" + _c_list(row) + "}" for row in arr)
    return ", ".join(repr(float(v)) for v in arr)


def _bounds_note(bounds: dict[str, tuple[float, float]]) -> str:
    """The header's sentence on the projected adaptation law (21); empty for the paper's law."""
    if not bounds:
        return ""
    box = c_comment(", ".join(f"{k} in [{lo:g}, {hi:g}]" for k, (lo, hi) in bounds.items()))
    return (
        "\n * theta_hat_dot is the adaptation law (21) projected onto the parameter bounds "
        f"{box}:\n * component k is 0 when theta_hat_k >= hi and -L Y^T s pushes it up, or <= lo and it pushes it down."
    )


def _expr(e: object) -> str:
    """A SymPy expression or matrix as one line of a C comment (names and expressions are user input)."""
    if isinstance(e, sp.MatrixBase):
        e = e.tolist()
    return c_comment(sp.sstr(e, full_prec=False))


def _force_limit(max_force: float | tuple[float, ...] | None, n: int) -> tuple[int, tuple[float, ...], str]:
    """``(kind, values, sentence)``: the ``FORCE_LIMIT`` code (0 none, 1 norm, 2 per axis), the
    ``MAX_FORCE`` values and the header's sentence."""
    if max_force is None:
        return 0, (0.0,), "no limit given ([robots] max_force): u is not saturated and *saturated is always 0"
    values = tuple(float(v) for v in (max_force if isinstance(max_force, tuple) else (max_force,)))
    if not values or any(not np.isfinite(v) or v <= 0 for v in values) or len(values) not in (1, n):
        raise CodegenError(f"robots.max_force: expected one positive number or {n}, got {list(values)!r}")
    if len(values) == 1:
        return 1, values, f"|u| <= {values[0]:g} N ([robots] max_force, the norm): a larger u is scaled back along its direction"
    shown = ", ".join(f"{v:g}" for v in values)
    return 2, values, f"|u_k| <= ({shown}) N per axis ([robots] max_force): each axis of u is clipped"


def _gravity(model) -> str:
    """What the controller's g(x; θ̂) cancels: the axes along which the model's g pulls."""
    g = sp.Matrix(model.g)
    if all(sp.simplify(e) == 0 for e in g):
        return "g = 0: it cancels no gravity (a robot under gravity needs a model with g, or gravity cancelled below it)."
    true = dict(zip(model.parameters, model.true_values))
    pulls = []
    for k, e in enumerate(g):
        if sp.simplify(e) == 0:
            continue
        if e.free_symbols <= set(model.parameters):
            value = float(e.xreplace(true))
            pulls.append(f"{'-' if value > 0 else '+'}x{k + 1}" if value else f"x{k + 1} (0 at the true parameters)")
        else:
            pulls.append(f"x{k + 1} (depending on x)")
    along = ", ".join(pulls)
    return (
        f"it cancels gravity along {along}: the model's g pulls along {along} at its true parameters, and u holds"
        " g(x; theta_hat), exact once theta_hat = theta."
    )


def _rate_text(
    rate, run_rate: float | None, run_duration: float | None, run_detail: str, scenario_rate: float | None
) -> dict[str, str]:
    """The header's control-rate values: 10 λ, λ the boundary estimate or, when given, λ over the design's run."""
    if run_rate is None:
        lam = rate.fastest
        hz = STEPS_PER_TIME_CONSTANT * lam
        basis = " (10 times the boundary estimate below)"
        run = (
            "\n *   lambda over a run of the design is not measured in this export (swarmshape codegen --rate-run T):"
            " the rate stands on the boundary estimate alone."
        )
    else:
        lam = float(run_rate)
        hz = STEPS_PER_TIME_CONSTANT * lam
        basis = (
            f" (10 times lambda over the design's run: it keeps the sampled loop close to the continuous one; {lam:.0f} Hz"
            f" keeps lambda dt < 1, no oscillation, and {lam / 2:.0f} Hz, lambda dt < 2, is the stability limit)"
        )
        during = f"a continuous run of {run_duration:g} s" if run_duration is not None else "a continuous run"
        detail = f", {c_comment(run_detail)}" if run_detail else ""
        run = (
            f"\n *   lambda over the design's run ({during}: the largest |eigenvalue| of M^-1 (K_s + M_hat A) over its"
            f"\n *   saved states, A the region and pair Jacobians above, codegen.rate.run_rate): {lam:.3g} 1/s{detail};"
            f"\n *   the boundary estimate: {rate.fastest:.3g} 1/s."
        )
    if scenario_rate is None:
        given = "The scenario's rate: none given ([controller] rate)."
    else:
        ldt = lam / scenario_rate
        verdict = "not oscillating" if ldt < 1 else "stable but oscillating" if ldt < 2 else "UNSTABLE"
        given = (
            f"The scenario's rate: {scenario_rate:g} Hz ([controller] rate): lambda dt = {ldt:.3g} with the lambda below,"
            f" {verdict} (stable for lambda dt < 2)."
        )
    return {"hz": f"{hz:.0f}", "rate_basis": basis, "run_rate": run, "scenario_rate": given}


def _header(
    design: Design, neighbours: int, name: str, names: dict[str, str], *, estimate: Sequence[float] | None,
    max_force: float | tuple[float, ...] | None, rate: float | None, run_rate: float | None, run_duration: float | None,
    run_detail: str, slots: str, u_sane: float, theta_sane: float,
) -> str:  # fmt: skip
    """The header: calling convention, the design, limits, control rate (:mod:`.rate`), θ̂, clock, neighbours.

    Every text that is not a number or a C identifier reaches the header's comment through
    :func:`~swarmshape.symbolic.escape.c_comment`.
    """
    c = design.controller
    gains = c_comment(", ".join(f"{k} = {v:g}" for k, v in c.values(design.gains).items()))
    boundary = control_rate(design, neighbours)
    params = [str(s) for s in c.model.parameters]
    alpha = design.gains.alpha
    alphas = (
        f"alpha_i = {alpha[0]:g} for every robot" if len(set(alpha)) == 1 else "alpha_1.. = " + ", ".join(f"{a:g}" for a in alpha)
    )
    theta0 = tuple(float(v) for v in estimate) if estimate is not None else (0.0,) * design.p
    if len(theta0) != design.p:
        raise CodegenError(f"robots.estimate: expected {design.p} numbers ({', '.join(params)}), got {list(theta0)!r}")
    estimate_text = ", ".join(f"{k} = {v:g}" for k, v in zip(params, theta0)) + ("" if estimate is not None else " (none given)")
    kind, force_values, force_text = _force_limit(max_force, design.n)
    lo = [c.bounds.get(k, (0.0, 0.0))[0] for k in params]
    hi = [c.bounds.get(k, (0.0, 0.0))[1] for k in params]
    motion = c.motion
    motion_text = (
        "" if motion.is_static else f"\n * Motion (33): angle(t) = {_expr(motion.angle)}, scale(t) = {_expr(motion.scale)}."
    )
    region = "; ".join(
        f"f_{l + 1}{' [' + o.label + ']' if o.label else ''} = {sp.sstr(readable(o.expr), full_prec=False)} <= 0 (k = {o.k:g})"
        for l, o in enumerate(c.region.objectives)
    )
    region_potentials = "; ".join(
        f"f_{l + 1}: {o.potential_name}, P(f) = {sp.sstr(P, full_prec=False)} for f > 0 (0 for f <= 0)"
        for l, (o, P) in enumerate(zip(c.region.objectives, c.regional.objective_potentials))
    )
    pair = c.pair
    pair_text = (
        f"{pair.potential_name}, Q(d) = {sp.sstr(pair.distance_potential, full_prec=False)} for d = |x_i - x_j| < r (0 beyond)"
    )
    projected = ", projected onto the parameter bounds" if c.bounds else ""
    return _template(
        "export_controller.h", name=c_comment(name), n=design.n, p=design.p, m=design.m, K=neighbours,
        rN=f"{design.gains.rN:g}", r=f"{design.gains.r:g}",
        params=c_comment(", ".join(params)), gains=gains, bounds=_bounds_note(c.bounds),
        region_rate="not estimated (no interior point at t = 0)" if np.isnan(boundary.region) else f"{boundary.region:.3g}",
        pair_rate=f"{boundary.pair:.3g}", contacts=boundary.contacts, fastest=f"{boundary.fastest:.3g}",
        **_rate_text(boundary, run_rate, run_duration, run_detail, rate),
        alpha=c_comment(alphas), alpha_value=repr(alpha[0]), estimate=c_comment(estimate_text), theta_hat_0=_c_list(theta0),
        path=c_comment("x_o(t) = (" + ", ".join(sp.sstr(e, full_prec=False) for e in c.path.coordinates) + ")"),
        motion=motion_text, region=c_comment(f"{c.region.name}: {region}"), region_potentials=c_comment(region_potentials),
        pair_potential=c_comment(pair_text), model=c_comment(c.model.name), M=_expr(c.model.M), C=_expr(c.model.C),
        D=_expr(c.model.D), g=_expr(c.model.g), gravity=c_comment(_gravity(c.model)),
        force=c_comment(force_text), force_kind=kind, max_force=_c_list(force_values), slots=c_comment(slots),
        theta_bounded=", ".join("1" if k in c.bounds else "0" for k in params), theta_lo=_c_list(lo), theta_hi=_c_list(hi),
        projected=projected, rate_value=repr(float(rate)) if rate is not None else "0.0",
        u_sane=repr(float(u_sane)), theta_sane=repr(float(theta_sane)), u_sane_text=f"{u_sane:g}", theta_sane_text=f"{theta_sane:g}",
        **names,
    )  # fmt: skip


def export_sources(
    design: Design, neighbours: int, name: str, seed: int = 0, *, prefix: str = DEFAULT_PREFIX,
    estimate: Sequence[float] | None = None, max_force: float | tuple[float, ...] | None = None,
    rate: float | None = None, run_rate: float | None = None, run_duration: float | None = None, run_detail: str = "",
    slots: str = "--neighbours", u_sane: float = U_SANE, theta_sane: float = THETA_SANE,
) -> dict[str, str]:  # fmt: skip
    """The exported files' contents, by file name (nothing is written).

    Parameters
    ----------
    design
        The exported design.
    neighbours
        K, the neighbour slots (``NAME_MAX_NEIGHBOURS``).
    name
        The scenario's name (in comments).
    seed
        The example state of ``main.c``.
    prefix
        As :func:`prefix_names`.
    estimate
        θ̂(0), the scenario's estimate (stated in the header, ``NAME_THETA_HAT_0``).
    max_force
        The actuator limit, N: one number for the norm of u, ``n`` per axis, or None.
    rate
        The scenario's control rate, Hz, or None.
    run_rate
        λ over a simulated run of the design, 1/s (:func:`~.rate.run_rate`): when given, the
        header asks for λ Hz (λ dt < 1) and states the boundary estimate next to it; otherwise
        it asks for 10 times the boundary estimate (:func:`~.rate.control_rate`).
    run_duration, run_detail
        That run's duration, s, and where λ was reached, in words (stated in the header).
    slots
        Where K comes from, in words (stated in the header).
    u_sane, theta_sane
        ``NAME_step``'s sanity ranges: |u| before saturation, N, and each |θ̂_k|.
    """
    if isinstance(neighbours, bool) or not isinstance(neighbours, int) or neighbours < 1 or neighbours > 10_000:
        raise CodegenError(f"--neighbours: expected an integer from 1 to 10000, got {neighbours!r}")
    names = prefix_names(prefix)
    control, region = controller_functions(design)
    sliding, share, pair_share = monitor_functions(design)
    fns = (design.pair, region, control, sliding, share, pair_share)
    cg = ca.CodeGenerator(f"{prefix}_controller", {"with_header": False, "casadi_int": "long long int"})
    for fn in fns:
        cg.add(fn)
    sizes = {
        "sz_arg": max(f.sz_arg() for f in fns),
        "sz_res": max(f.sz_res() for f in fns),
        "sz_iw": max(max(f.sz_iw() for f in fns), 1),
        "sz_w": max(max(f.sz_w() for f in fns), 1),
    }
    source = (
        _template("export_prologue.c", name=c_comment(name), prefix=prefix)
        + cg.dump()
        + _template("export_wrappers.c", **sizes, prefix=prefix, MACRO=names["MACRO"])
    )
    c = design.controller
    rng = np.random.default_rng(seed)
    t = 0.5
    xo = c.path.at(t)[0]
    x = xo + rng.normal(scale=1.5, size=design.n)
    count = min(neighbours, 3)
    nx = x + rng.normal(scale=0.2, size=(count, design.n))
    nv = rng.normal(size=(count, design.n))
    main = _template(
        "export_main.c", t=repr(t), x=_c_list(x), v=_c_list(rng.normal(size=design.n)), th=_c_list(rng.uniform(0, 1, size=design.p)),
        alpha=repr(float(design.gains.alpha[0])), count=count, kk=count, nx=_c_list(nx), nv=_c_list(nv),
        prefix=prefix, MACRO=names["MACRO"], dt=repr(1.0 / rate if rate else 1e-3),
        dt_said="1/rate, [controller] rate" if rate else "1 ms: no [controller] rate given",
    )  # fmt: skip
    header = _header(
        design, neighbours, name, names, estimate=estimate, max_force=max_force, rate=rate, run_rate=run_rate,
        run_duration=run_duration, run_detail=run_detail, slots=slots, u_sane=u_sane, theta_sane=theta_sane,
    )  # fmt: skip
    return {
        f"{prefix}_controller.h": header,
        f"{prefix}_controller.c": source,
        "main.c": main,
        "Makefile": _template("export_Makefile", cflags=CFLAGS, prefix=prefix),
        "CMakeLists.txt": _template("export_CMakeLists.txt", prefix=prefix, PREFIX=names["PREFIX"]),
    }


def export_controller(
    design: Design, out_dir: Path, neighbours: int, name: str, *, prefix: str = DEFAULT_PREFIX, **options: object
) -> list[Path]:
    """Write the C99 controller for ``design`` into ``out_dir`` (see module docstring);
    ``options`` are :func:`export_sources`' keywords (estimate, max_force, rate, run_rate, ...).

    Every file is generated before anything is written, then the set is written with
    :func:`~swarmshape.symbolic.files.write_set` (each file mode 0666 less the umask).

    Raises
    ------
    CodegenError
        When ``out_dir`` is a file or cannot be written, naming ``--out``; a bad ``prefix``
        (:func:`prefix_names`).
    """
    files = export_sources(design, neighbours, name, prefix=prefix, **options)
    directory = prepare_output_dir(out_dir, error=CodegenError)
    try:
        return write_set(directory, files)
    except OSError as exc:
        raise CodegenError(f"--out: cannot write to {str(directory)!r}: {exc.strerror or exc}") from None
