"""Radial unboundedness of each objective and of the summed potential (Section 2, (4)).

The paper asks ``|f_l(Δx)| → ∞`` as ``‖Δx‖ → ∞``; the argument of §6 uses it through the
summed potential P_G (4), which is radially unbounded exactly when ``max_l f_l → +∞``.
Each verdict says how it is reached, from the strongest method that applies:

1. **Polynomial f, leading form f_d of degree d** (rays ``Δx = ρ u``, ``f(ρu) = ρ^d f_d(u) + O(ρ^{d-1})``
   uniformly in ``u``):

   * d odd: ``f_d(−u) = −f_d(u)``, so f takes both signs on every large sphere, which is
     connected, and vanishes on it: |f| is *not* radially unbounded (proved).
   * d even, f_d definite on the unit sphere (minimum m > 0 of ±f_d there):
     ``|f(ρu)| ≥ m ρ^d − C ρ^{d−1}`` for every u, so |f| → ∞ uniformly (proved), f → +∞ or −∞.
     Definiteness is exact for d = 2 (the eigenvalues of f_d's symmetric matrix, by SymPy's
     Cholesky/Sylvester test on exact entries), exact in 2D (real roots of ``f_d(t, 1)``
     counted by Sturm sequences), exact for forms whose monomials are all even powers with
     positive coefficients and that hold every ``x_i^d``; otherwise sampled on the sphere.
   * f_d indefinite: as for odd d, not radially unbounded (proved by two exact witnesses).
   * d = 2 and f_d singular: along a kernel direction u, f(ρu) is affine in ρ (f is constant
     there, as the tube ``x1² + x2² − 1`` along x3, or it vanishes on a paraboloid): not
     radially unbounded (proved), and the kernel directions where f stays constant are named.
   * anything else (a semidefinite quartic): as for non-polynomials.

2. **Other f** (``exp``, ``Max``, ``Abs`` ...): the limit of f(ρu) as ρ → ∞ is found exactly
   along the 2n coordinate directions and the 2^n diagonals: ``Max``/``Min``/``Abs``/``Heaviside``
   are replaced by the branch that holds for all large ρ, then a sum of terms
   ``c ρ^k exp(q(ρ))`` (q polynomial) is ordered by growth and its dominant term read off;
   expressions of ``exp``, ``log`` and powers outside that form go to ``sympy.limit``; any
   other construct is left to sampling.  Then f is sampled along 720 (2D) or 2,000 (3D)
   rays at ρ = 10⁴, 10⁵, 10⁶ times the region's reach, in log space: a value that overflows
   a float to ±inf counts as growing, and a NaN (``0 * inf``, ``inf - inf``) is evaluated
   again with mpmath, whose exponent range is unbounded, so an ``exp`` overflow is read
   as growth, never as a bounded or undefined value.  A ray on
   which |f| does not grow over those radii (strictly, and by 25 % over two decades) is
   one along which f stays bounded, as far as sampling can tell.

The potential is proved radially unbounded when one objective is proved to tend to +∞ on
its own (P_G ≥ k_l/2 max(0, f_l)²), or when all objectives are polynomials and the leading
form of their sum is positive definite (``max_l f_l`` is at least their mean: the cylinder
``x1² + x2² − 1`` ∩ ``x3² − 1``); otherwise it is sampled along rays from the interior point.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import mpmath
import numpy as np
import sympy as sp
from sympy.polys.polyerrors import BasePolynomialError

from .growth import (
    RHO,
    Growth,
    definiteness,
    directions_in_words,
    expression_text,
    leading_form,
    number_sign,
    polynomial_growth,
    sphere_directions,
)
from .limits import STEP_SECONDS, Budget, TimeLimitReached, time_limit, within
from .numeric import MP_SECONDS
from .region import Objective, Region

#: Radii, in units of the region's reach, at which rays are sampled.
FAR = (1e4, 1e5, 1e6)
#: Growth by this factor from the first to the last of :data:`FAR` counts as growing.
GROWTH = 1.25


# ----------------------------------------------------------------------------- exact limits along one ray


def _term_scale(term: sp.Expr, rho: sp.Symbol) -> tuple[sp.Expr, tuple, sp.Expr] | None:
    """``term = c ρ^k exp(q(ρ))`` as (c, coefficients of q without constant, k), or None."""
    coeff, rest = term.as_independent(rho, as_Add=False)
    k, q = sp.Integer(0), sp.Integer(0)
    for fac in sp.Mul.make_args(rest):
        base, e = fac.as_base_exp()
        if fac == 1:
            continue
        if base == rho and e.is_Rational:
            k += e
        elif isinstance(fac, sp.exp):
            q += fac.args[0]
        elif isinstance(base, sp.exp) and not e.has(rho):
            q += base.args[0] * e
        elif base == sp.E:
            q += e
        else:
            return None
    try:
        poly = sp.Poly(q, rho)
    except BasePolynomialError:
        return None
    const = poly.coeff_monomial(1)
    return coeff * sp.exp(const), tuple(poly.all_coeffs()[:-1]), k


def _dominant(g: sp.Expr, rho: sp.Symbol) -> tuple[sp.Expr, tuple, sp.Expr] | None:
    """The fastest-growing term ``(c, q, k)`` of ``g = Σ c ρ^k e^{q(ρ)}``; (0, (), 0) for g ≡ 0; None if not of that form."""
    groups: dict[tuple, sp.Expr] = {}
    for term in sp.Add.make_args(sp.expand(g)):
        scale = _term_scale(term, rho)
        if scale is None:
            return None
        c, q, k = scale
        key = (q, k)
        groups[key] = groups.get(key, sp.Integer(0)) + c
    best = None
    for (q, k), c in groups.items():
        s = number_sign(c)
        if s is None:
            return None
        if s == 0:
            continue
        if best is None or _faster((q, k), best[1:], rho):
            best = (c, q, k)
    return best if best is not None else (sp.Integer(0), (), sp.Integer(0))


def _faster(a: tuple, b: tuple, rho: sp.Symbol) -> bool:
    """Whether ρ^k e^{q(ρ)} grows faster than the other scale as ρ → ∞."""
    diff = sp.Poly.from_list([*a[0], 0], rho) - sp.Poly.from_list([*b[0], 0], rho)
    if not diff.is_zero:
        return bool(sp.N(diff.LC()) > 0)
    return bool(a[1] > b[1])


def _eventual_sign(g: sp.Expr, rho: sp.Symbol) -> int | None:
    """Sign of g(ρ) for all large ρ (0 if g ≡ 0 there), or None."""
    r = _resolve(g, rho)
    dom = None if r is None else _dominant(r, rho)
    return None if dom is None else number_sign(dom[0])


def _resolve(expr: sp.Expr, rho: sp.Symbol) -> sp.Expr | None:
    """``expr`` with Max, Min, Abs, sign and Heaviside replaced by the branch that holds for all large ρ."""
    if not expr.has(rho) or expr.is_Atom:
        return expr
    args = [_resolve(a, rho) for a in expr.args]
    if any(a is None for a in args):
        return None
    if isinstance(expr, (sp.Max, sp.Min)):
        best = args[0]
        for a in args[1:]:
            s = _eventual_sign(a - best, rho)
            if s is None:
                return None
            if s != 0 and (s > 0) == isinstance(expr, sp.Max):
                best = a
        return best
    if isinstance(expr, (sp.Abs, sp.sign, sp.Heaviside)):
        s = _eventual_sign(args[0], rho)
        if s is None or (s == 0 and not isinstance(expr, sp.Abs)):
            return None
        if isinstance(expr, sp.Abs):
            return s * args[0]
        return sp.Integer(s) if isinstance(expr, sp.sign) else sp.Integer(int(s > 0))
    return expr.func(*args)


def ray_limit(g: sp.Expr, rho: sp.Symbol = RHO) -> sp.Expr | None:
    """lim_{ρ→∞} g(ρ) (a number, ``oo`` or ``-oo``), or None when it is not found exactly.

    Sums of ``c ρ^k exp(q(ρ))`` after resolving Max/Min/Abs/Heaviside are read off their
    dominant term; other expressions of exp, log and powers go to :func:`sympy.limit`.
    """
    r = _resolve(g, rho)
    if r is None:
        return None
    dom = _dominant(r, rho)
    if dom is not None:
        c, q, k = dom
        s = number_sign(c)
        grows = bool(sp.N(q[0]) > 0) if q else k > 0
        if s == 0 or (q and not grows) or (not q and k < 0):
            return sp.Integer(0)
        return s * sp.oo if grows else c
    if any(not isinstance(f, (sp.exp, sp.log)) for f in r.atoms(sp.Function)):
        return None
    try:
        lim = sp.limit(r, rho, sp.oo)
    except (NotImplementedError, ValueError, TypeError, RecursionError):
        return None
    return lim if lim in (sp.oo, -sp.oo) or (lim.is_number and lim.is_finite and lim.is_real) else None


def _real_far(g: sp.Expr, rho: sp.Symbol = RHO) -> bool:
    """Whether g(ρ) has a real value at ρ = 10⁶ (False for log or sqrt of a negative number there)."""
    try:
        # evaluated, not substituted: rho**(rho**100) at an Integer 10**6 is an exact power of 600-digit exponent
        v = complex(sp.N(g, 30, subs={rho: sp.Integer(10**6)}))
    except (TypeError, ValueError, ZeroDivisionError, OverflowError):
        return True  # not evaluable here: ray_limit decides, or leaves it to the sampling
    return abs(v.imag) <= 1e-12 * max(1.0, abs(v.real)) if math.isfinite(v.real) and math.isfinite(v.imag) else True


def exact_directions(n: int) -> list[tuple[int, ...]]:
    """The 2n coordinate directions and the 2^n diagonals, as integer vectors."""
    axes = [tuple(s if j == i else 0 for j in range(n)) for i in range(n) for s in (1, -1)]
    return axes + list(itertools.product((1, -1), repeat=n))


# ----------------------------------------------------------------------------- sampling in log space


class LogValues:
    """log|f_l| and sign f_l at points, overflow-safe.

    A value that is not finite is evaluated again in mpmath, whose exponent range is
    unbounded: a NaN, which overflow makes of ``0 * inf`` or ``inf - inf`` (``x2² e^{x1}``
    on the x1 axis), and ±inf, whose sign an overflow inside the expression can turn
    (``f1 − log(1 + exp(−16 x2))/4`` reads −inf far along −x2, where it grows to +inf);
    ±inf is kept (it grows) where mpmath cannot evaluate either.
    """

    def __init__(self, objectives: Sequence[Objective]) -> None:
        self.objectives = tuple(objectives)
        z = self.objectives[0].symbols
        self.fast = [sp.lambdify(z, o.expr, modules="numpy") for o in self.objectives]
        self.slow = [sp.lambdify(z, o.expr, modules="mpmath") for o in self.objectives]
        self.budget = Budget(MP_SECONDS)  # x1**(x2**100) far out takes mpmath minutes a point

    def __call__(self, pts: np.ndarray, offsets: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """(log|f|, sign f), each of shape ``pts.shape[:-1] + (M,)``; ``offsets``: f_l(z − c_l) at body points z."""
        logs = np.empty((*pts.shape[:-1], len(self.objectives)))
        signs = np.empty_like(logs)
        for l, (fast, slow, o) in enumerate(zip(self.fast, self.slow, self.objectives)):
            p = pts - np.asarray(o.offset) if offsets else pts
            with np.errstate(all="ignore"):
                v = np.broadcast_to(np.asarray(fast(*np.moveaxis(p, -1, 0)), dtype=float), p.shape[:-1]).copy()
                logs[..., l], signs[..., l] = np.log(np.abs(v)), np.sign(v)
            for idx in zip(*np.nonzero(~np.isfinite(v))):  # ±inf too: exp's overflow in log(1 + exp(·)) reads −inf
                spent = _float_verdict(float(v[idx]))
                logs[(*idx, l)], signs[(*idx, l)] = self.budget.run(_mp_log_abs, slow, p[idx], v[idx], default=spent)
        return logs, signs


def _mp_log_abs(fn, point: np.ndarray, float_value: float) -> tuple[float, float]:
    """(log|f|, sign f) in mpmath; +inf stays "grows" when mpmath cannot evaluate either."""
    try:
        v = fn(*(mpmath.mpf(float(c)) for c in point))
        if isinstance(v, mpmath.mpc):
            v = v.real if abs(v.imag) <= 1e-30 * max(1, abs(v.real)) else mpmath.nan
        if mpmath.isnan(v):
            return math.nan, math.nan
        return (float(mpmath.log(abs(v))) if v != 0 else -math.inf), float(mpmath.sign(v))
    except (ValueError, TypeError, ZeroDivisionError, OverflowError):
        return _float_verdict(float_value)


def _float_verdict(float_value: float) -> tuple[float, float]:
    """(log|f|, sign f) from a value that is not finite: ±inf grows, NaN says nothing."""
    return (math.inf, math.copysign(1, float_value)) if math.isinf(float_value) else (math.nan, math.nan)


def growing(logs: np.ndarray) -> np.ndarray:
    """Whether log-magnitudes sampled at the radii :data:`FAR` (last axis) grow: strictly, and by :data:`GROWTH` overall."""
    with np.errstate(invalid="ignore"):
        up = lambda a, b: (b > a) | (b == np.inf)  # noqa: E731
        grew = (logs[..., 2] > logs[..., 0] + math.log(GROWTH)) | (logs[..., 2] == np.inf)
        return up(logs[..., 0], logs[..., 1]) & up(logs[..., 1], logs[..., 2]) & grew


def _far_points(origin: np.ndarray, dirs: np.ndarray, reach: float) -> np.ndarray:
    return origin + (np.asarray(FAR) * reach)[None, :, None] * dirs[:, None, :]


# ----------------------------------------------------------------------------- verdicts


def objective_growth(obj: Objective, dirs: np.ndarray, reach: float, logv: LogValues | None = None) -> Growth:
    """Whether |f_l(Δx)| → ∞ as ‖Δx‖ → ∞ (Section 2), by the methods of the module docstring.

    Parameters
    ----------
    obj
        The objective; rays start at its own centre (Δx = 0).
    dirs
        Unit directions sampled when no exact method decides.
    reach
        Length scale of the region; rays are sampled at :data:`FAR` times it.
    """
    z = obj.symbols
    poly = polynomial_growth(obj.expr, z)
    if poly is not None:
        return poly
    logv = logv or LogValues((obj,))
    exact: dict[tuple[int, ...], sp.Expr] = {}
    for u in exact_directions(len(z)):
        ray = obj.expr.subs(dict(zip(z, (c * RHO for c in u))), simultaneous=True)
        try:
            with time_limit(STEP_SECONDS):
                if not _real_far(ray):
                    continue  # log(1 − ρ): SymPy's limit is oo (of a complex value); the sampling says it has none
                lim = ray_limit(ray)
        except TimeLimitReached:
            break  # SymPy cannot decide this direction within the limit: this and the rest are sampled
        if lim is not None:
            exact[u] = lim
    finite = [u for u, lim in exact.items() if lim not in (sp.oo, -sp.oo)]
    logs, signs = logv(_far_points(np.zeros(len(z)), dirs, reach))
    grows = growing(logs[..., 0])
    units = lambda us: tuple(tuple(np.asarray(u, dtype=float) / np.linalg.norm(u)) for u in us)  # noqa: E731
    found = (
        f"SymPy finds |f_l| -> inf along {len(exact)} of the {len(exact_directions(len(z)))} axis and diagonal directions"
        if exact
        else "SymPy decides none of the axis and diagonal directions"
    )
    if finite:
        lims = ", ".join(f"{exact[u]} along {directions_in_words(units([u]))}" for u in finite[:3])
        how = f"proved by SymPy: f_l tends to {lims}"
        return Growth(unbounded=False, sign=0, proved=True, how=how, bounded_along=units(finite))
    sampled = f"sampled along {len(dirs):,} rays up to ρ = {FAR[-1] * reach:.2g}"
    undefined = np.any(np.isnan(logs[..., 0]), axis=1)
    if undefined.any():
        bad = dirs[undefined]
        how = f"{sampled}: f_l has no real value far along {len(bad)} of them, e.g. {directions_in_words(bad[:1])} ({found})"
        return Growth(unbounded=False, sign=0, proved=False, how=how, bounded_along=tuple(map(tuple, bad)), undefined=True)
    if not grows.all():
        bad = dirs[~grows]
        how = f"{sampled}: |f_l| does not grow along {len(bad)} of them ({found})"
        return Growth(unbounded=False, sign=0, proved=False, how=how, bounded_along=tuple(map(tuple, bad)))
    far_sign = signs[:, -1, 0]
    sign = 1 if np.all(far_sign > 0) and all(v == sp.oo for v in exact.values()) else -1 if np.all(far_sign < 0) else 0
    return Growth(unbounded=True, sign=sign, proved=False, how=f"{sampled}: |f_l| grows along each ({found})")


def potential_growth(
    region: Region, objectives: Sequence[Growth], centre: np.ndarray, dirs: np.ndarray, reach: float, logv: LogValues
) -> Growth:
    """Whether the summed potential P_G (4) → ∞ as ‖x − x_o‖ → ∞, i.e. max_l f_l → +∞."""
    for l, g in enumerate(objectives):
        if g.proved and g.unbounded and g.sign > 0:
            return Growth(unbounded=True, sign=1, proved=True, how=f"proved: objective {l + 1} tends to +∞ on its own")
    leads = [leading_form(o.expr, o.symbols) for o in region.objectives]
    if len(leads) > 1 and all(x is not None for x in leads):
        top = max(d for _, d in leads)
        total = sum((f for f, d in leads if d == top), sp.Poly(0, *region.objectives[0].symbols))
        if top % 2 == 0 and not total.is_zero and total.total_degree() == top:
            kind, exact, method = within(STEP_SECONDS, definiteness, total, default=("undecided", False, ""))
            if kind == "positive":
                how = (
                    f"{'proved by SymPy' if exact else 'sampled'}: the leading term of the objectives' sum, {expression_text(total.as_expr())}, "
                    f"is positive definite ({method}), and max_l f_l is at least their mean"
                )
                return Growth(unbounded=True, sign=1, proved=exact, how=how)
    common = _bounded_together(region, objectives)
    if common:
        # rays that miss these directions by any angle see P_G grow (the tube x1² + x2² − 1 in
        # 3D grows like ρ² sin²θ off its axis): sampling alone passed it as unbounded
        how = f"proved: every objective stays bounded along {directions_in_words(common)}, and so does P_G"
        return Growth(unbounded=False, sign=0, proved=True, how=how, bounded_along=common)
    ks = np.array([o.k for o in region.objectives])
    logs, signs = logv(_far_points(centre, dirs, reach), offsets=True)
    with np.errstate(all="ignore"):
        terms = np.where(signs > 0, np.log(ks / 2) + 2 * logs, -np.inf)
        log_pot = np.logaddexp.reduce(terms, axis=-1)
    grows = growing(log_pot)
    sampled = f"sampled along {len(dirs):,} rays from the interior point up to ρ = {FAR[-1] * reach:.2g}"
    # an f_l with no real value far out (log(x1 + 1) where x1 < -1) is not a potential that stays bounded
    undefined = np.any(np.isnan(logs), axis=(1, 2))
    if undefined.any():
        bad = dirs[undefined]
        how = (
            f"{sampled}: P_G has no value far along {len(bad)} of them, e.g. {directions_in_words(bad[:1])}, "
            "where an f_l has no real value"
        )
        return Growth(unbounded=False, sign=0, proved=False, how=how, bounded_along=tuple(map(tuple, bad)), undefined=True)
    if grows.all():
        return Growth(unbounded=True, sign=1, proved=False, how=f"{sampled}: P_G grows along each")
    bad = dirs[~grows]
    how = f"{sampled}: P_G does not grow along {len(bad)} of them, e.g. {directions_in_words(bad[:1])}"
    return Growth(unbounded=False, sign=0, proved=False, how=how, bounded_along=tuple(map(tuple, bad)))


def _bounded_together(region: Region, objectives: Sequence[Growth]) -> tuple[tuple[float, ...], ...]:
    """Directions u along which every objective is proved to stay bounded, on one common line: then P_G is too.

    A polynomial objective's :attr:`Growth.bounded_along` are directions along which it is
    constant on every parallel line (an affine f's level directions, a singular quadratic's
    kernel where it has no slope); another's are limits along rays from its own centre, so
    those count only when every objective has the same centre.
    """
    if not objectives or not all(g.proved and g.bounded_along for g in objectives):
        return ()
    one_centre = len({tuple(o.offset) for o in region.objectives}) == 1
    if not one_centre and not all(polynomial_growth(o.expr, o.symbols) is not None for o in region.objectives):
        return ()
    return tuple(
        u
        for u in objectives[0].bounded_along
        if all(any(np.allclose(u, w, atol=1e-9) for w in g.bounded_along) for g in objectives[1:])
    )


def radial_growth(
    region: Region, *, centre: Sequence[float] | None = None, reach: float = 1.0, dirs: np.ndarray | None = None
) -> tuple[tuple[Growth, ...], Growth]:
    """Radial unboundedness of each objective and of the summed potential (Section 2, (4)).

    Parameters
    ----------
    region
        The region; it need not be bounded (a half-plane is analysed as well).
    centre
        Body point the potential's rays start from (default: the origin).
    reach
        Length scale of the region: rays are sampled at :data:`FAR` times it.
    dirs
        Unit directions to sample (default: 720 in 2D, 2,000 in 3D).

    Returns
    -------
    (per-objective growths, potential growth)
    """
    n = region.dimension
    dirs = sphere_directions(n, 720 if n == 2 else 2000) if dirs is None else np.asarray(dirs, dtype=float)
    logv = LogValues(region.objectives)
    per = tuple(objective_growth(o, dirs, reach, LogValues((o,))) for o in region.objectives)
    c = np.zeros(n) if centre is None else np.asarray(centre, dtype=float)
    return per, potential_growth(region, per, c, dirs, reach, logv)
