"""Definition-time checks of a region against the paper's requirements (Section 2).

* :func:`smoothness_issues`: each ``f_l`` must have continuous first partials.  The
  places where a first partial can fail to be continuous are the zero sets of the
  arguments of non-smooth atoms (``Abs``, ``Min``/``Max``, fractional powers, ``log``,
  ``atan2``).  Points on those sets are found by Newton projection and the gradient is
  compared on both sides; a jump that does not shrink with the offset, or a
  non-finite gradient, is a discontinuity.
* :func:`geometry`: the region has an interior point, is bounded, and which of
  ``|f_l| → ∞`` (per objective) and ``P_G → ∞`` (summed potential (4)) hold.

Smoothness, the interior and the extent are numeric (they sample, and say so); radial
unboundedness is decided by SymPy where it can and sampled otherwise (:mod:`symbolic.rays`),
and each verdict says which.
"""

from __future__ import annotations

import itertools
import warnings
from dataclasses import dataclass
from functools import lru_cache
from typing import NamedTuple

import numpy as np
import sympy as sp

from .errors import RegionError
from .minmax import minmax_kink
from .numeric import robust_lambdify
from .rays import Growth, polynomial_growth, radial_growth, sphere_directions
from .region import Objective, Region
from .store import stored
from .wording import kink_set_text, point_text


class RegionWarning(UserWarning):
    """A region that works but departs from a premise of the paper."""


def _lambdify(expr: sp.Expr, symbols: tuple[sp.Symbol, ...]):
    """A scalar expression as a numpy function of points ``z`` of shape (..., n); an infinite value
    (an overflow) is evaluated again (:func:`~swarmshape.symbolic.numeric.robust_lambdify`), NaN where
    that does not decide it."""
    fn = robust_lambdify(expr, symbols)

    def call(z: np.ndarray) -> np.ndarray:
        z = np.asarray(z, dtype=float)
        return np.broadcast_to(fn(*np.moveaxis(z, -1, 0)), z.shape[:-1])

    return call


def _kink_arguments(expr: sp.Expr) -> list[sp.Expr]:
    """Expressions whose zero set may carry a discontinuity of ∇f."""
    args: list[sp.Expr] = []
    for node in sp.preorder_traversal(expr):
        if isinstance(node, sp.Abs):
            args.append(node.args[0])
        elif isinstance(node, (sp.Min, sp.Max)):
            args.extend(a - b for a, b in itertools.combinations(node.args, 2))
        elif isinstance(node, sp.Pow) and node.exp.is_number and not node.exp.is_integer:
            args.append(node.base)
        elif isinstance(node, sp.Pow) and node.exp.is_number and node.exp.is_negative:
            args.append(node.base)
        elif isinstance(node, sp.log):
            args.append(node.args[0])
        elif isinstance(node, sp.atan2):
            args.append(node.args[0])
            args.append(node.args[0] ** 2 + node.args[1] ** 2)
    return [a for a in args if a.free_symbols]


class SmoothnessIssue(NamedTuple):
    """A place where f_l is not C¹ (:func:`smoothness_issues`).

    Attributes
    ----------
    description
        What is wrong, in words ("the gradient of f jumps by 0.5 (relative) where x1 = 0").
    point
        A body point on the set where it is wrong.
    masked
        Whether the terms of (7) never see it: f_l < 0 wherever the kink set was sampled
        (``max(0, f)`` hides it from Δξ), or an edge of f_l's domain.  The paper's premise
        is still broken.
    edge
        True for an edge of f_l's domain (f_l not defined beyond it: log, sqrt), False for a kink.
    barrier
        For an edge: whether f_l grows without bound towards it from the side where it is
        defined, so that the potential (4), and with it V (23), holds a robot that starts
        where f_l is defined off the edge.  False for a kink.
    """

    description: str
    point: np.ndarray
    masked: bool
    edge: bool = False
    barrier: bool = False


#: Distances from a domain edge at which f_l is evaluated to tell whether it grows without bound towards it.
EDGE_DISTANCES = (1e-3, 1e-6, 1e-9, 1e-12)


def _towards_edge(f_num, p: np.ndarray, inward: np.ndarray) -> tuple[str, float]:
    """How f behaves along p + δ·inward as δ → 0 (sampled at EDGE_DISTANCES): "rises" or "falls" without
    bound, or "finite"; and its value nearest the edge.

    Without bound: monotone at every sample and by at least 10 from 1e-3 to 1e-12 (log δ moves
    by 20.7 there, δ^(-1/2) by 3·10⁴; a finite limit, sqrt(δ) − 1 → −1, by less than 0.04).
    """
    with np.errstate(all="ignore"):
        vals = np.array([float(f_num(p + d * inward)) for d in EDGE_DISTANCES])
    steps = np.diff(vals)
    if np.all(np.isfinite(vals)) and abs(vals[-1] - vals[0]) >= 10.0 and (np.all(steps > 0) or np.all(steps < 0)):
        return ("rises" if steps[0] > 0 else "falls"), float(vals[-1])
    return "finite", float(vals[-1])


def _kink_points(u: sp.Expr, z, rng: np.random.Generator, box: float, samples: int):
    """Points on the set u = 0 and a unit normal there: ``samples`` uniform points of the box
    [-box, box]^n, each moved onto the set by Newton's steps on u (those that do not reach it
    within 1e-9 are left out)."""
    u_fn = sp.lambdify(z, u, modules="numpy")
    du_fn = sp.lambdify(z, sp.Matrix([u]).jacobian(z), modules="numpy")
    for p in rng.uniform(-box, box, size=(samples, len(z))):
        with np.errstate(all="ignore"):
            for _ in range(80):
                uv = float(u_fn(*p))
                du = np.asarray(du_fn(*p), dtype=float).ravel()
                nd = float(du @ du)
                if not np.isfinite(uv) or nd == 0 or abs(uv) < 1e-13:
                    break
                p = p - uv * du / nd
            uv = float(u_fn(*p))
        if not np.isfinite(uv) or abs(uv) > 1e-9:
            continue
        if (uv == 0 and nd == 0) or not np.all(np.isfinite(du)):
            # an underflow, not a zero: Newton's steps on exp(-4 f1) + exp(-4 f2) (a log's
            # argument, positive everywhere) run far out until it reads 0; at 30 digits its
            # Newton distance |u|/|∇u| stays ~1/(4|∇f|) there, and is 0 on a true zero set
            if not _on_zero_set(u, z, p):
                continue
        normal = du / np.sqrt(nd) if nd > 0 and np.all(np.isfinite(du)) else rng.normal(size=len(z))
        yield p, normal / np.linalg.norm(normal)


def _on_zero_set(u: sp.Expr, z, p: np.ndarray) -> bool:
    """Whether ``p`` is on u = 0 at 30 digits: u is 0 there, or its Newton distance |u|/|∇u| is below 1e-9."""
    at = {s: sp.Float(float(c), 30) for s, c in zip(z, p)}
    try:
        uv = sp.N(u.xreplace(at), 30)
        if uv == 0:
            return True
        du = [sp.N(sp.diff(u, s).xreplace(at), 30) for s in z]
        norm = sp.sqrt(sum(d**2 for d in du))
        return bool(norm != 0 and abs(uv) / norm < 1e-9)
    except (TypeError, ValueError, ZeroDivisionError):
        return False


#: Distances from a kink set at which the gradient's jump across it is measured: a jump that
#: shrinks at each, by 15 % or more over the three decades (|x|^1.5: by 10^-0.5 a decade), is a
#: continuous gradient, one that keeps its size is not.  None below 1e-6: Newton's steps leave a
#: point kink (‖x‖ at the origin) ~3e-7 away, and closer offsets do not straddle it.
JUMP_DISTANCES = (1e-3, 1e-4, 1e-5, 1e-6)


def smoothness_issues(obj: Objective, *, box: float = 3.0, samples: int = 64, seed: int = 0) -> list[SmoothnessIssue]:
    """Points where ∇f_l is not continuous, or where f_l stops being defined, found by sampling the kink sets.

    Returns
    -------
    list of SmoothnessIssue
        At most one per non-smooth atom's argument: a domain edge, else a kink where f ≥ 0
        if any sample of its set has one, else the first masked kink.
    """
    z = obj.symbols
    grad = sp.Matrix([obj.expr]).jacobian(z)
    f_num = _lambdify(obj.expr, z)
    g_fast = sp.lambdify(z, grad, modules="numpy")
    g_each = [robust_lambdify(g, z) for g in grad]

    def g_fn(*p: float) -> np.ndarray:
        """∇f at p; a component that is not finite in floats evaluated again (its ratio of underflowed exponentials)."""
        with np.errstate(all="ignore"):
            g = np.asarray(g_fast(*p), dtype=float).ravel()
        bad = ~np.isfinite(g)
        for i in np.flatnonzero(bad):
            g[i] = float(g_each[i](*p))
        return g

    rng = np.random.default_rng(seed)
    issues = []
    for u in _kink_arguments(obj.expr):
        # A kink is masked only if f ≤ 0 wherever its set is sampled, not at the first sample
        # alone: a disc cut by a chord, Max(x1 + x2 − 1, ‖x‖²/R² − 1), has a kink set that also
        # runs outside the region, and its first sample can be inside.
        kink: SmoothnessIssue | None = None
        for p, normal in _kink_points(u, z, rng, box, samples):
            jumps, sizes = [], []
            finite = True
            domain_edge = False
            for eps in JUMP_DISTANCES:
                with np.errstate(all="ignore"):
                    ga = np.asarray(g_fn(*(p + eps * normal)), dtype=float).ravel()
                    gb = np.asarray(g_fn(*(p - eps * normal)), dtype=float).ravel()
                    fa, fb = float(f_num(p + eps * normal)), float(f_num(p - eps * normal))
                if np.any(np.isnan(ga)) != np.any(np.isnan(gb)) or np.isnan(fa) != np.isnan(fb):
                    domain_edge = True  # f is defined on one side only (log, sqrt of a negative)
                    break
                if not (np.all(np.isfinite(ga)) and np.all(np.isfinite(gb))):
                    finite = False
                    break
                jumps.append(np.linalg.norm(ga - gb) / (1.0 + np.linalg.norm(ga) + np.linalg.norm(gb)))
                sizes.append(max(float(np.linalg.norm(ga)), float(np.linalg.norm(gb))))
            if domain_edge:
                inward = normal if np.isfinite(fa) else -normal
                trend, near = _towards_edge(f_num, p, inward)
                barrier = trend == "rises"
                how = {
                    "rises": "f rises without bound towards it, so the potential (4) holds robots that start where f is defined off it",
                    "falls": "f falls without bound towards it: robots in the region can reach it",
                    "finite": f"f stays finite towards it ({near:.3g} at 1e-12 from it): robots can reach it",
                }[trend]
                desc = f"{obj.label or 'f'} is not defined beyond {kink_set_text(u)} = 0 (robots there make a run diverge; {how})"
                kink = SmoothnessIssue(desc, p, True, edge=True, barrier=barrier)
                break
            # continuous: no jump left, or one that shrinks towards the set (10 |x1|^1.5's, by 10
            # per step, is C¹ though its last jump reads 0.00456)
            shrinks = bool(jumps) and all(b < a for a, b in itertools.pairwise(jumps)) and jumps[-1] < 0.85 * jumps[0]
            if finite and (jumps[-1] < 1e-3 or shrinks):
                continue
            with np.errstate(all="ignore"):
                here = float(f_num(p))
            masked = bool(here < -1e-9)
            # On f = 0 itself (Max(f, f/2)) P(max(0, f)) is C¹ (P′(0) = 0), but the symbolic
            # identity's activation cases take its step H(f/2) and max(0, f) as independent and
            # call the design failed: refused, and said to be on the boundary.
            on = " (on the boundary f = 0 itself)" if abs(here) <= 1e-9 else ""
            what = "is not finite" if not finite else f"jumps by {jumps[-1]:.3g} (relative)"
            if finite and sizes[3] > 1.5 * sizes[1] and sizes[3] > 10:
                # |x|^0.7: |∇f| = 0.7 δ^-0.3 grows towards the kink (a bounded jump keeps its size):
                # a size check, else it reads as a finite "jumps by 0.987 (relative)"
                what = "is unbounded"
                on += f" (|∇f| = {sizes[1]:.3g} at 1e-4 from it, {sizes[3]:.3g} at 1e-6)"
            found = SmoothnessIssue(f"the gradient of {obj.label or 'f'} {what} where {kink_set_text(u)} = 0{on}", p, masked)
            if not masked:
                kink = found
                break
            kink = kink or found
        if kink is not None:
            issues.append(kink)
    return issues


def curvature_issues(obj: Objective, *, box: float = 3.0, samples: int = 64, seed: int = 0) -> list[SmoothnessIssue]:
    """A kink set where ∇²f_l grows without bound where f_l ≥ 0 (the first found; none: an empty list).

    Section 2 asks ∇²f_l bounded where f_l is: Δξ̇ and ẍ_r (13) carry P′(f)∇²f ẋ, which is
    unbounded there.  10 |x1|^1.5 + x2² − 1 is C¹ (its gradient 15 |x1|^0.5 sign(x1) is
    continuous) but ∂²f/∂x1² = 7.5 |x1|^-0.5 is unbounded on x1 = 0, also where |x2| ≥ 1 and
    f ≥ 0; the sampled max |∇²f| of ``objective_conditions`` reads a finite 13.7 there.
    Its size at 1e-4 and 1e-6 from the set: growing by 1.5 and past 10 is unbounded.
    """
    z = obj.symbols
    kinks = _kink_arguments(obj.expr)
    if not kinks:  # a smooth f: nothing to differentiate twice here
        return []
    hess = sp.hessian(obj.expr, z).applyfunc(lambda e: e.replace(sp.DiracDelta, lambda *a: sp.Integer(0)))
    f_num = _lambdify(obj.expr, z)
    h_fn = sp.lambdify(z, hess, modules="numpy")
    rng = np.random.default_rng(seed)
    for u in kinks:
        for p, normal in _kink_points(u, z, rng, box, samples):
            with np.errstate(all="ignore"):
                if not float(f_num(p)) >= -1e-9:  # where f < 0, P′(f) = 0 masks ∇²f
                    continue
                near = [float(f_num(p + sign * eps * normal)) for sign in (1, -1) for eps in (1e-4, 1e-6)]
                # an edge of f's domain (log(x1 + 2)) is smoothness_issues'; where f itself
                # moves by more than 1 towards the set it is not bounded there, and the premise
                # is about bounded f
                if not np.all(np.isfinite(near)) or max(near) - min(near) > 1.0:
                    continue
                sizes = [
                    max(float(np.linalg.norm(np.asarray(h_fn(*(p + sign * eps * normal)), dtype=float))) for sign in (1, -1))
                    for eps in (1e-4, 1e-6)
                ]
            if np.all(np.isfinite(sizes)) and sizes[1] > 1.5 * sizes[0] and sizes[1] > 10:
                where = point_text(p)
                desc = (
                    f"∇²{obj.label or 'f'} grows without bound towards {kink_set_text(u)} = 0 where f >= 0 (|∇²f| = {sizes[0]:.3g} "
                    f"at 1e-4 from it, {sizes[1]:.3g} at 1e-6), e.g. at body point {where}"
                )
                return [SmoothnessIssue(desc, p, False)]  # one is enough: Abs(x1) and x1 say the same
    return []


def check_smoothness(region: Region, *, strict: bool = True) -> None:
    """Refuse (or warn on) objectives whose first partials are not continuous (Section 2).

    Raises
    ------
    RegionError
        When ``strict`` and a discontinuity lies where f ≥ 0 (where it reaches Δξ).
    """

    for l, obj in enumerate(region.objectives):
        # Min/Max/Abs kinks first, numerically: a nest's symbolic derivatives take minutes or fail
        kink = minmax_kink(obj) if strict else None
        if kink is not None:
            raise RegionError(kink.message(f"objective[{l + 1}].expr", obj.label or "f"))
        for issue in smoothness_issues(obj):
            where = point_text(issue.point)
            expected = "an objective defined everywhere" if issue.edge else "continuous first partials (C¹)"
            msg = f"objective[{l + 1}].expr: expected {expected}, but {issue.description}, e.g. at body point {where}"
            if strict and not issue.masked:
                raise RegionError(msg)
            note = " (inside, where max(0, f) masks it)" if issue.masked and not issue.edge else ""
            warnings.warn(msg + note, RegionWarning, stacklevel=2)


def _far_extent(values, centre: np.ndarray, dirs: np.ndarray, radii: np.ndarray) -> float:
    """Largest distance from ``centre`` at which a sampled ray is still inside the region.

    A ray may leave and re-enter a non-convex region (a ring seen from inside its
    wall), and a thin wall can fall between coarse samples.  Beyond the radius from
    which the potential P_G grows monotonically on every coarse ray there is no more
    region; up to it the rays are sampled densely (spacing 1/3000 of that radius).
    """
    with np.errstate(all="ignore"):
        pts = centre + radii[None, :, None] * dirs[:, None, :]
        v = values(pts)
        pot = np.sum(np.maximum(0, v) ** 2, axis=-1)
        rising = np.all(np.diff(pot, axis=1) > 0, axis=0)  # per radius step, on every ray
        outside = np.all(~np.all(v <= 0, axis=-1), axis=0)

    def first_from(mask: np.ndarray) -> int:
        """First index from which ``mask`` holds to the end (len - 1 if nowhere)."""
        tail = np.flip(np.cumprod(np.flip(mask)))
        return int(np.argmax(tail > 0)) if tail.any() else len(mask) - 1

    # Every coarse sample outside from r_out on; P rising from r_rise on.  A thin wall
    # re-entered beyond r_out (the fine ring) lies below r_rise; a potential that dips
    # far out without re-entering (f = x1² + x2² e^{x1}) would push r_rise to the end
    # of the grid, so the dense search stops at 100 r_out.
    r_out = float(radii[first_from(outside[1:]) + 1])
    r_rise = float(radii[first_from(rising & outside[1:]) + 1])
    r_far = min(r_rise, 100 * r_out)
    dense = np.linspace(0, r_far, 3000)
    sub = dirs[:: max(1, len(dirs) // 360)]
    with np.errstate(all="ignore"):
        inside = np.all(values(centre + dense[None, :, None] * sub[:, None, :]) <= 0, axis=-1)
    last = np.where(inside.any(axis=1), inside.shape[1] - 1 - np.argmax(inside[:, ::-1], axis=1), 0)
    return float(dense[min(int(last.max()) + 1, len(dense) - 1)])


@dataclass(frozen=True, kw_only=True)
class Geometry:
    """What :func:`geometry` found about a region: interior and extent by sampling, radial
    unboundedness by the methods of :mod:`symbolic.rays` (each verdict says which)."""

    interior_point: np.ndarray  # body frame, max_l f_l < 0 there
    interior_margin: float  # -max_l f_l at that point
    bounding_radius: float  # max distance from the interior point to the boundary, sampled
    area: float  # Monte Carlo area (2D) or volume (3D) of the region
    objective_growth: tuple[Growth, ...]  # |f_l| -> infinity as |Δx| -> infinity, and how that was decided
    potential_growth: Growth  # P_G (4) -> infinity, and how

    @property
    def objective_unbounded(self) -> tuple[bool, ...]:
        """|f_l| → ∞ along every ray, per objective (Section 2)."""
        return tuple(g.unbounded for g in self.objective_growth)

    @property
    def potential_unbounded(self) -> bool:
        """P_G (4) → ∞ along every ray."""
        return self.potential_growth.unbounded

    def bounded_objectives(self) -> list[str]:
        """One plain sentence per objective that is not radially unbounded, with where and how."""
        out = []
        for l, g in enumerate(self.objective_growth):
            if g.unbounded:
                continue
            where = g.where_bounded()
            lead = (
                f"objective {l + 1} has no real value far along {where}"
                if g.undefined
                else f"objective {l + 1} stays bounded along {where}"
                if where
                else f"|f| of objective {l + 1} does not tend to infinity"
            )
            out.append(f"{lead} ({g.how})")
        return out

    def summary(self) -> str:
        """One paragraph: interior, bound, radial unboundedness (with how each was decided), area."""
        if all(self.objective_unbounded):
            hows = [f"objective {l + 1}: {g.how}" for l, g in enumerate(self.objective_growth)]
            each = "|f_l| -> inf for each objective (" + "; ".join(hows) + ")"
        else:
            each = "not every |f_l| -> inf: " + "; ".join(self.bounded_objectives())
        pot = self.potential_growth
        return (
            f"interior point {(np.round(self.interior_point, 4) + 0.0).tolist()} (max_l f_l = {-self.interior_margin:.3g} there), "  # + 0.0: no -0.0
            f"bounded within {self.bounding_radius:.3g} of it, {each}; "
            f"summed potential radially unbounded: {'yes' if pot.unbounded else 'no'} ({pot.how}), "
            f"{'area' if len(self.interior_point) == 2 else 'volume'} ~ {self.area:.4g}"
        )


def region_values(region: Region):
    """Vectorised f_l(z - c_l) for all objectives, on body points z (... , n)."""
    fns = [(_lambdify(o.expr, o.symbols), np.asarray(o.offset)) for o in region.objectives]

    def values(z: np.ndarray) -> np.ndarray:
        return np.stack([fn(z - c) for fn, c in fns], axis=-1)

    return values


@lru_cache(maxsize=64)
def geometry(region: Region, *, seed: int = 0, r_max: float = 1e6) -> Geometry:
    """Interior, boundedness and radial unboundedness of a region (Section 2).

    The interior point, the bound and the area are sampled; radial unboundedness of each
    objective and of P_G (4) is decided by SymPy where it can and sampled otherwise
    (:func:`symbolic.rays.radial_growth`; each verdict says which).  Deterministic for a
    region and seed, so it is computed once per region and cached in memory (scenario
    loading, initial placement, plots and reports all ask for it) and on disk
    (:func:`symbolic.store.stored`: a warm run does not sample again; 0.3 s for the paper's
    circle).

    Raises
    ------
    RegionError
        If no interior point is found (empty region) or some sampled ray never leaves
        the region up to ``r_max`` (unbounded region).
    """
    return stored("geometry", (region, seed, r_max), lambda: _sampled_geometry(region, seed, r_max))


def _sampled_geometry(region: Region, seed: int, r_max: float) -> Geometry:
    n = region.dimension
    values = region_values(region)
    rng = np.random.default_rng(seed)
    scale = 1.0 + max(float(np.linalg.norm(o.offset)) for o in region.objectives)
    centre, worst = _interior_point(region, values, rng, scale)
    dirs = sphere_directions(n, 720 if n == 2 else 2000)
    radii = np.geomspace(1e-3, r_max, 400)
    # Directions along which a polynomial objective is constant on every line (a tube's axis,
    # a half-plane's edge): the sampled rays miss them by some angle and exit at 1/sin of it,
    # so an infinite 3D tube read as bounded within 263; they are tried exactly as well.
    lines = [u for o in region.objectives if (g := polynomial_growth(o.expr, o.symbols)) is not None for u in g.bounded_along]
    dirs = _check_bounded(values, centre, dirs, radii, rng, r_max, np.array(lines).reshape(-1, n))
    bound = _far_extent(values, centre, dirs, radii)
    per, pot = radial_growth(region, centre=centre, reach=max(bound, scale), dirs=dirs)
    area = _monte_carlo_volume(values, centre, bound, rng)
    return Geometry(
        interior_point=centre,
        interior_margin=-worst,
        bounding_radius=bound,
        area=area,
        objective_growth=per,
        potential_growth=pot,
    )


def _interior_point(region: Region, values, rng: np.random.Generator, scale: float) -> tuple[np.ndarray, float]:
    """A body point with every f_l < 0, as far inside as Nelder–Mead finds, and max_l f_l there.

    Raises
    ------
    RegionError
        If no start point leads to max_l f_l < 0 (an empty region).
    """
    n = region.dimension

    def worst(z: np.ndarray) -> float:
        v = values(z[None, :])[0]
        return float(np.max(v)) if np.all(np.isfinite(v)) else 1e300

    starts = [np.zeros(n)] + [np.asarray(o.offset) for o in region.objectives]
    starts += list(rng.normal(scale=scale, size=(24, n)))
    grid = rng.uniform(-4 * scale, 4 * scale, size=(4000, n))
    with np.errstate(all="ignore"):
        gv = np.max(values(grid), axis=1)
    gv = np.where(np.isfinite(gv), gv, np.inf)
    starts += list(grid[np.argsort(gv)[:8]])
    best_z, best = None, np.inf
    # The box keeps the search finite on unbounded regions, which the ray test reports.
    bounds = [(-1e3 * scale, 1e3 * scale)] * n

    from scipy.optimize import minimize  # here: importing scipy.optimize costs ~1 s, and only this check needs it

    def search(z0: np.ndarray):
        with np.errstate(all="ignore"):
            return minimize(
                worst, z0, method="Nelder-Mead", bounds=bounds, options={"xatol": 1e-10, "fatol": 1e-12, "maxiter": 4000}
            )

    for z0 in starts:
        res = search(z0)
        if res.fun < best:
            best_z, best = np.asarray(res.x), float(res.fun)
        if best < 0:
            break
    if best_z is None or not best < 0:
        raise RegionError(
            f"region: expected a non-empty interior (some point with every f_l < 0), "
            f"got max_l f_l >= {best:.4g} at best point found"
        )
    # Move to the most interior point so rays start well inside.
    res = search(best_z)
    if res.fun < best:
        best_z, best = np.asarray(res.x), float(res.fun)
    return best_z, best


def _check_bounded(
    values, centre: np.ndarray, dirs: np.ndarray, radii: np.ndarray, rng: np.random.Generator, r_max: float,
    lines: np.ndarray | None = None,
) -> np.ndarray:  # fmt: skip
    """``dirs`` with the refined farthest-reaching directions appended, once every ray leaves the region.

    ``lines`` are further directions tried (not appended): those along which an objective is
    constant, where the region, if it holds the centre's line, is unbounded.

    Raises
    ------
    RegionError
        If some ray from ``centre`` is still inside at ``r_max`` (an unbounded region).
    """
    n = len(centre)

    def exit_radius(d: np.ndarray) -> np.ndarray:
        pts = centre + radii[None, :, None] * d[:, None, :]
        with np.errstate(all="ignore"):
            out = ~np.all(values(pts) <= 0, axis=-1)  # NaN (f undefined) is outside
        first = np.where(out.any(axis=1), out.argmax(axis=1), -1)
        return np.where(first >= 0, radii[np.maximum(first, 0)], np.inf)

    if lines is not None and len(lines):
        along = exit_radius(lines)
        if not np.all(np.isfinite(along)):
            d = lines[int(np.argmax(along))]
            raise _extends_beyond(r_max, d, centre)
    ex = exit_radius(dirs)
    # Refine around the directions that reach farthest: a thin unbounded strip is found
    # by climbing the exit radius, which grows without bound towards the strip's axis.
    for idx in np.argsort(-ex)[:6]:
        d = dirs[idx]
        step = 2 * np.pi / len(dirs)
        for _ in range(60):
            cand = d + rng.normal(scale=step, size=(32, n))
            cand /= np.linalg.norm(cand, axis=1, keepdims=True)
            ec = exit_radius(cand)
            j = int(np.argmax(ec))
            if ec[j] >= exit_radius(d[None])[0]:
                d = cand[j]
            step *= 0.8
        ex = np.append(ex, exit_radius(d[None]))
        dirs = np.vstack([dirs, d])
    if not np.all(np.isfinite(ex)):
        d = dirs[int(np.argmax(ex))]
        raise _extends_beyond(r_max, d, centre)
    # A ray that leaves the region and comes back in is not bounded either:
    # x1² + 2 x2² + 0.2 x1³ − 1.5 ≤ 0 leaves at x1 ≈ −1.1 and is inside again from x1 ≈ −5 on.
    with np.errstate(all="ignore"):
        back = np.all(values(centre + r_max * dirs) <= 0, axis=-1)
    if back.any():
        d = dirs[int(np.argmax(back))]
        raise RegionError(
            f"region: expected a bounded region, got one that is inside again at {r_max:g} along direction "
            f"{(np.round(d, 4) + 0.0).tolist()} from {(np.round(centre, 4) + 0.0).tolist()}, after leaving it"
        )
    return dirs


def _extends_beyond(r_max: float, d: np.ndarray, centre: np.ndarray) -> RegionError:
    return RegionError(
        f"region: expected a bounded region, got one that extends beyond {r_max:g} along direction "
        f"{(np.round(d, 4) + 0.0).tolist()} from {(np.round(centre, 4) + 0.0).tolist()}"
    )


def _monte_carlo_volume(values, centre: np.ndarray, bound: float, rng: np.random.Generator) -> float:
    """Area (2D) or volume (3D) of the region, from 200 000 samples in a box around it."""
    n = len(centre)
    box = bound * 1.05
    mc = centre + rng.uniform(-box, box, size=(200_000, n))
    with np.errstate(all="ignore"):
        inside = np.all(values(mc) <= 0, axis=1)
    return float(inside.mean() * (2 * box) ** n)
