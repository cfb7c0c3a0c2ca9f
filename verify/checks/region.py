"""The region and potential checks: the objectives' conditions of Section 2, the potentials P_l (4)
and Q (11), a bounded non-empty region, and its capacity for N robots at distance r."""

from __future__ import annotations

import math

import mpmath
import numpy as np
import sympy as sp
from swarmshape.symbolic import RegionError, almost_everywhere, geometry, potentials
from swarmshape.symbolic.checks import curvature_issues, smoothness_issues
from swarmshape.symbolic.numeric import can_overflow

from swarmshape import sim

from ..verdict import Verdict
from .registry import Check, Context, check, run_duration, seeded_rng


@check("objective_conditions")
def objective_conditions(ctx: Context) -> Check:
    """C¹ objectives, radially unbounded potential, bounded f ⇒ bounded ∇f, ∇²f (Section 2)."""
    region = ctx.controller.region
    notes, failed, warn = [], False, False
    kinked, unbounded, broken = set(), set(), []  # broken: the notes that fail it, for the summary
    for l, obj in enumerate(region.objectives):
        for issue in smoothness_issues(obj):
            # A kink where f < 0 is masked by max(0, f); an edge of f's domain is harmless only
            # where f rises without bound towards it (the potential keeps robots off it).
            harmless = issue.barrier if issue.edge else issue.masked
            notes.append(
                f"objective {l + 1}: {issue.description}" + (" (masked: f < 0 there)" if issue.masked and not issue.edge else "")
            )
            failed |= not harmless
            warn |= harmless
            if not harmless:
                broken.append(notes[-1])
            if not issue.masked:
                kinked.add(l)
        for issue in curvature_issues(obj):  # C¹ but not bounded in ∇²f where f ≥ 0 (Section 2)
            notes.append(f"objective {l + 1}: {issue.description}")
            broken.append(notes[-1])
            failed = True
            unbounded.add(l)  # no finite Hessian bound to sample
    try:
        geo = geometry(region)
    except RegionError as exc:
        return Check("objective_conditions", Verdict.FAILED, None, None, str(exc))
    pot = geo.potential_growth
    failed |= not pot.unbounded
    notes.append(f"the summed potential P_G is {'' if pot.unbounded else 'not '}radially unbounded ({pot.how})")
    if not pot.unbounded:
        broken.append(notes[-1])
    if pot.unbounded and not all(geo.objective_unbounded):
        notes.append("not every |f_l| -> inf, but their summed potential does: " + "; ".join(geo.bounded_objectives()))
    # Bounded f ⇒ bounded derivatives, on a box of twice the region's extent.
    worst_g = worst_h = 0.0
    undecided = 0  # sampled points where f, ∇f or ∇²f has no decided value
    rng = seeded_rng(ctx, 2)
    for l, obj in enumerate(region.objectives):
        if l in kinked or l in unbounded:  # its Hessian has DiracDelta terms, or grows without bound
            notes.append(f"objective {l + 1}: derivative bounds not sampled ({'not C¹' if l in kinked else '∇²f unbounded'})")
            continue
        z = obj.symbols
        grad = sp.Matrix([obj.expr]).jacobian(z)
        hess = almost_everywhere(sp.hessian(obj.expr, z))  # C¹ here: the kinks are a null set
        fn = sp.lambdify(z, [obj.expr, grad, hess], modules="numpy")
        slow, overflows = None, can_overflow(obj.expr)
        pts = geo.interior_point + rng.uniform(-2, 2, size=(2000, len(z))) * geo.bounding_radius + np.asarray(obj.offset)
        for p in pts:
            with np.errstate(all="ignore"):
                f, g, h = fn(*p)
                g, h = np.asarray(g, dtype=float), np.asarray(h, dtype=float)
            infinite = np.isinf(f) or np.any(np.isinf(g)) or np.any(np.isinf(h))
            if infinite or (overflows and not (np.isfinite(f) and np.all(np.isfinite(g)) and np.all(np.isfinite(h)))):
                # a ratio of underflowed exponentials (a soft union's gradient far out) is 0/0 in
                # floats: evaluated again at 30 digits, and where that does not decide, said so
                slow = slow or sp.lambdify(z, [obj.expr, grad, hess], modules="mpmath")
                f, g, h, known = _at_30_digits(slow, p, f, g, h)
                if not known:
                    undecided += 1
                    continue
            if np.isfinite(f) and abs(f) <= 10:
                worst_g = max(worst_g, float(np.linalg.norm(g)))
                worst_h = max(worst_h, float(np.linalg.norm(h)))
    bounded = math.isfinite(worst_g) and math.isfinite(worst_h)
    failed |= not bounded
    sampled = len(region.objectives) - len(kinked | unbounded)
    if sampled:  # with no objective sampled, "max |∇²f| = 0" would read as a bound
        others = " of the others" if sampled < len(region.objectives) else ""
        notes.append(
            f"where |f_l| <= 10 on a box of twice the region's extent: max |∇f|{others} = {worst_g:.3g}, max |∇²f| = {worst_h:.3g}"
        )
        if not bounded:
            broken.append(notes[-1])
    if undecided:
        notes.append(f"could not decide f, ∇f or ∇²f at {undecided} of the sampled points (not finite, nor at 30 digits)")
    status = Verdict.FAILED if failed else Verdict.INCONCLUSIVE if undecided else Verdict.WARNING if warn else Verdict.PASSED
    return Check(
        "objective_conditions",
        status,
        worst_g,
        None,
        "; ".join(notes),
        reason="; ".join(broken) or (notes[-1] if undecided else ""),
    )


def _at_30_digits(fn, p: np.ndarray, f, g: np.ndarray, h: np.ndarray) -> tuple[float, np.ndarray, np.ndarray, bool]:
    """(f, ∇f, ∇²f, known) at ``p`` in mpmath: an infinite float value stays (a true pole) where mpmath
    cannot evaluate it, a NaN is not known."""
    try:
        with mpmath.workdps(30):
            vals = fn(*(mpmath.mpf(float(c)) for c in p))
            flat = [vals[0], *np.asarray(vals[1], dtype=object).ravel(), *np.asarray(vals[2], dtype=object).ravel()]
            if any(isinstance(v, mpmath.mpc) and abs(v.imag) > 1e-25 * max(1, abs(v.real)) for v in flat):
                return math.nan, g, h, True  # no real value here (log of a negative number): not sampled
            flat = [float(mpmath.re(v)) for v in flat]
        f2, g2, h2 = flat[0], np.array(flat[1 : 1 + g.size]).reshape(g.shape), np.array(flat[1 + g.size :]).reshape(h.shape)
    except (ZeroDivisionError, ValueError, TypeError, OverflowError):
        nan = np.isnan(f) or np.any(np.isnan(g)) or np.any(np.isnan(h))
        return float(f), g, h, not nan
    known = not (math.isnan(f2) or np.any(np.isnan(g2)) or np.any(np.isnan(h2)))
    return f2, g2, h2, known


@check("potential_conditions")
def potential_conditions(ctx: Context) -> Check:
    """The region potentials P_l (4) and the pair potential Q (11) meet the conditions (23)–(29) use.

    P_l(0) = 0, P_l′(0⁺) = 0, P_l′ > 0 on f > 0, P_l C¹ with P_l″ a.e.; Q(r) = 0, Q′(r) = 0,
    Q′ ≤ 0 on (0, r), Q C¹ on (0, r] (:mod:`~swarmshape.symbolic.potentials`), with the
    design's k_l, r and k_ij; one line per potential saying what was proved and what sampled.
    """
    c = ctx.controller
    values = c.values(ctx.gains)
    reports = [
        potentials.region_conditions(
            P.xreplace({c.k[l]: potentials.K}), values[c.k[l]], subject=f"objective {l + 1} ({obj.label or 'f'}) P(f)"
        )
        for l, (obj, P) in enumerate(zip(c.region.objectives, c.regional.objective_potentials))
    ]
    reports.append(potentials.pair_conditions(c.pair.distance_potential, ctx.gains.r, ctx.gains.kij, subject="pair Q(d)"))
    failed = [rep for rep in reports if not rep.ok]
    sampled = sum(1 for rep in reports for cond in rep.conditions if cond.how != "proved")
    return Check(
        "potential_conditions",
        Verdict.FAILED if failed else Verdict.PASSED,
        float(len(failed)),
        0.0,
        "; ".join(rep.describe() for rep in reports)
        + f" ({sampled} condition{'' if sampled == 1 else 's'} sampled, the others proved)",
    )


@check("region_nonempty_bounded")
def region_nonempty_bounded(ctx: Context) -> Check:
    try:
        geo = geometry(ctx.controller.region)
    except RegionError as exc:
        return Check("region_nonempty_bounded", Verdict.FAILED, None, None, str(exc))
    return Check("region_nonempty_bounded", Verdict.PASSED, geo.bounding_radius, None, geo.summary())


def _smallest_scale(ctx: Context) -> tuple[float, float]:
    """(t, s): where over [0, duration] the region's world scale s(t) = |det A(t)|^(-1/n) (33) is smallest (201 samples)."""
    duration = run_duration(ctx)
    if ctx.controller.motion.is_static or not duration > 0:
        return 0.0, 1.0
    ts = np.linspace(0.0, duration, 201)
    scales = [sim.diagnose.world_scale(ctx.controller, float(t)) for t in ts]
    k = int(np.argmin(scales))
    return float(ts[k]), float(scales[k])


@check("capacity")
def capacity(ctx: Context) -> Check:
    """Can N robots keep pairwise distance r in the region? (hexagonal / FCC packing bound)"""
    r, n, N = ctx.gains.r, ctx.controller.dimension, ctx.count
    cell = sim.diagnose.packing_cell(r, n)  # area (volume) per robot in the densest packing
    # A scaling region (33) is judged where it is smallest over the run, so a shrinking circle
    # that is over capacity at the run's end is not passed on its starting size.
    t, s = _smallest_scale(ctx)
    # One area for the region, the one region_nonempty_bounded states; the grown one as the simulator's warnings count it.
    area, grown = s**n * ctx.geometry.area, s**n * sim.diagnose.grown_measure(ctx.controller.region, r / (2 * s))
    low, high = area / cell, grown / cell
    what = "area" if n == 2 else "volume"
    when = "" if abs(s - 1) < 1e-12 else f" at its smallest over the run (t = {t:g} s, scaled by {s:.3g})"
    detail = (
        f"{N} robots at distance >= {r:g} m; {what} {area:.4g}{when} holds about {low:.0f} by "
        f"{'hexagonal' if n == 2 else 'FCC'} packing of the centres, {high:.0f} counting the half-distance margin around it"
    )
    if N > high:
        return Check("capacity", Verdict.WARNING, N / high, 1.0, f"infeasible: {detail}; the robots cannot all keep r")
    if N > 0.9 * low:
        return Check("capacity", Verdict.WARNING, N / low, 0.9, f"tight: {detail}")
    return Check("capacity", Verdict.PASSED, N / low, 0.9, detail)
