"""User-chosen region potentials P_l(f) (4) and pair potentials Q(d) (11), and their conditions.

The paper fixes the region potential ``(k_l/2) max(0, f_l)²`` (4) and the pair potential
``(k_ij/2) max(0, r² − ‖Δx_ij‖²)²`` (11).  Its stability argument (23)–(29) needs less:

* a region potential P(f), taken as P(max(0, f)), with P(0) = 0 and P′(0⁺) = 0 (so Δξ (7)
  is continuous on the boundary f = 0), P′(f) > 0 for f > 0 (so Δξ = P′(f) ∇f points out
  of the region wherever f > 0) and P continuously differentiable, with P″ existing almost
  everywhere and finite at 0 (Δξ̇ (15) is P″(f) ḟ ∇f + P′(f) d∇f/dt);
* a pair potential Q(d) of the distance d = ‖x_i − x_j‖, taken for d < r and 0 beyond,
  with Q(r) = 0 and Q′(r) = 0 (so the force is continuous at d = r), Q′(d) ≤ 0 on (0, r)
  (repulsive) and Q continuously differentiable on (0, r].

:func:`region_conditions` and :func:`pair_conditions` check these, proving each with SymPy
where they can and otherwise sampling it (exactly, with mpmath at :data:`DIGITS` digits,
so no overflow) on a logarithmic grid; each :class:`Condition` says which.  Expressions
are written in :data:`F` (f) and :data:`K` (k_l), or in :data:`D` (d), :data:`R` (r) and
:data:`KIJ` (k_ij).
"""

from __future__ import annotations

import difflib
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import mpmath
import numpy as np
import sympy as sp
from sympy.calculus.util import continuous_domain

from .errors import DesignError, RegionError, SwarmshapeError
from .expr import parse_expression
from .limits import STEP_SECONDS, TimeLimitReached, time_limit, within

F = sp.Symbol("f", positive=True)
"""The objective value f_l > 0 in a region potential P(f)."""
K = sp.Symbol("k", positive=True)
"""The objective's weight k_l in a region potential (replaced by the controller's k_l)."""
D = sp.Symbol("d", positive=True)
"""The distance d = ‖x_i − x_j‖ in a pair potential Q(d)."""
R = sp.Symbol("r", positive=True)
"""The minimum distance r (8): the controller's symbol ``r``."""
KIJ = sp.Symbol("k_ij", positive=True)
"""The pair gain k_ij (11): the controller's symbol ``k_ij``."""

REGION_POTENTIALS: dict[str, sp.Expr] = {
    # The paper's (4): (k/2) f².
    "paper": K / 2 * F**2,
    # Bounded slope: P′(f) = k f / sqrt(1 + f²) < k, so Δξ (7) is at most k |∇f| however far
    # outside a robot starts; P(f) = k f²/2 + O(f⁴) near 0, the paper's to second order.
    "bounded": K * (sp.sqrt(1 + F**2) - 1),
}
"""Built-in region potentials P(f) for f > 0, by name."""

PAIR_POTENTIALS: dict[str, sp.Expr] = {
    # The paper's (11): (k_ij/2)(r² − d²)².
    "paper": KIJ / 2 * (R**2 - D**2) ** 2,
    # The paper's times r²/d².  By hand, with u = d²: Q = (k_ij/2) r² (r² − u)²/u, so
    # dQ/du = −(k_ij/2) r² (r² − u)(r² + u)/u² and Q′(d) = 2d dQ/du = −k_ij r² (r⁴ − d⁴)/d³:
    # Q(r) = 0 and Q′(r) = 0 (the factor r² − d²); Q′ < 0 on (0, r) (every factor is positive
    # there), so Q decreases; Q ≥ k_ij r² (r² − d²)²/(2 d²) → ∞ as d → 0; and near d = r,
    # r²/d² = 1 + O(r − d), so the force Q′(d)/d Δx = −2 k_ij (r² − d²)(1 + O(r − d)) Δx
    # matches the paper's −2 k_ij (r² − d²) Δx to first order in r − d.
    "barrier": KIJ / 2 * (R**2 - D**2) ** 2 * R**2 / D**2,
}
"""Built-in pair potentials Q(d) for 0 < d < r, by name."""

REGION_NAMES: dict[str, sp.Symbol] = {"f": F, "k": K}
PAIR_NAMES: dict[str, sp.Symbol] = {"d": D, "r": R, "kij": KIJ}

#: Sample points of a sampled condition, and the digits they are evaluated at (mpmath).
SAMPLES = 2000
DIGITS = 50
#: A jump of P′ (Q′) across a kink larger than this, relative to |P′| + 1, is a discontinuity.
JUMP_TOL = 1e-8

_NONSMOOTH = (sp.Abs, sp.Max, sp.Min, sp.Heaviside, sp.sign, sp.Piecewise, sp.DiracDelta)
#: Largest |argument| of exp, sinh and cosh evaluated when sampling: mpmath works at a precision
#: that grows with log2 of the argument, so exp(exp(exp(f))) at f = 1e9 asks for 10^8-digit
#: arithmetic (minutes, gigabytes); beyond it the value is +inf (e^(1.8e19), far beyond a float).
EXP_ARGUMENT = 2.0**64
#: Seconds the conditions of one potential may take in all (symbolic steps and sampling).
CONDITIONS_SECONDS = 20.0


def _capped(fn: Callable, odd: bool) -> Callable:
    def call(x):
        x = mpmath.mpmathify(x)
        if isinstance(x, mpmath.mpf) and abs(x) > EXP_ARGUMENT:
            return mpmath.inf if x > 0 or not odd else -mpmath.inf
        return fn(x)

    return call


_MPMATH = {
    "exp": lambda x: mpmath.mpf(0) if isinstance(x, mpmath.mpf) and x < -EXP_ARGUMENT else _capped(mpmath.exp, False)(x),
    "sinh": _capped(mpmath.sinh, True),
    "cosh": _capped(mpmath.cosh, False),
    "Heaviside": lambda u, h=None: mpmath.mpf(u > 0) if u != 0 else mpmath.mpf(h if h is not None else 0.5),
    "DiracDelta": lambda *a: mpmath.mpf(0),
    "sign": mpmath.sign,
    "Max": max,
    "Min": min,
}


@dataclass(frozen=True, kw_only=True)
class Condition:
    """One condition on a potential: whether it holds and how that was decided.

    ``how`` is ``"proved"`` (by SymPy, either way) or ``"sampled at K points"``.
    """

    name: str
    holds: bool
    how: str
    detail: str = ""

    def describe(self) -> str:
        """``name: holds (how)`` or ``name: FAILS, detail (how)``."""
        if self.holds:
            return f"{self.name} ({self.how})"
        return f"{self.name} FAILS: {self.detail} ({self.how})"


@dataclass(frozen=True, kw_only=True)
class PotentialReport:
    """The conditions of one potential (module docstring), for errors and the verify check."""

    subject: str
    expression: sp.Expr
    conditions: tuple[Condition, ...]

    @property
    def ok(self) -> bool:
        return all(c.holds for c in self.conditions)

    def describe(self) -> str:
        """One line: the potential and every condition with how it was decided."""
        return f"{self.subject} = {sp.sstr(self.expression)}: " + ", ".join(c.describe() for c in self.conditions)

    def failure(self) -> str:
        """The failed conditions in words ('' when every one holds)."""
        return "; ".join(c.describe() for c in self.conditions if not c.holds)


def _resolve(
    spec: object, builtins: Mapping[str, sp.Expr], names: Mapping[str, sp.Expr], field: str, cls: type[SwarmshapeError]
) -> tuple[str, sp.Expr]:
    if isinstance(spec, str) and spec in builtins:
        return spec, builtins[spec]
    if isinstance(spec, str) and spec.strip().isidentifier() and spec.strip() not in names:
        # a lone word that is neither a built-in nor a declared name: a misspelt built-in ("barier")
        close = difflib.get_close_matches(spec.strip(), list(builtins), n=2, cutoff=0.6)
        hint = f" (did you mean {', '.join(map(repr, close))}?)" if close else ""
        raise cls(
            f"{field}: expected one of {', '.join(map(repr, builtins))} or an expression in "
            f"{', '.join(k for k, v in names.items() if isinstance(v, sp.Symbol))}, got {spec!r}{hint}"
        )
    if isinstance(spec, sp.Expr):
        expr = spec
    elif isinstance(spec, str):
        expr = parse_expression(spec, names, field=field)
    else:
        raise cls(f"{field}: expected one of {', '.join(map(repr, builtins))} or an expression, got {spec!r}")
    allowed = {s for s in names.values() if isinstance(s, sp.Symbol)}
    extra = expr.free_symbols - allowed
    if extra:
        raise cls(
            f"{field}: expected an expression in {', '.join(k for k, s in names.items() if s in allowed)} only, "
            f"got also {', '.join(sorted(map(str, extra)))}"
        )
    return "expression", expr


def region_potential(
    spec: object, *, field: str = "objective.potential", constants: Mapping[str, sp.Expr] | None = None
) -> tuple[str, sp.Expr]:
    """(name, P) for a built-in name (:data:`REGION_POTENTIALS`) or an expression in f and k.

    A string that is not a built-in name is parsed by the safe parser with only ``f``,
    ``k`` and ``constants`` declared; a SymPy expression must be in :data:`F` and :data:`K`.
    The name is ``"expression"`` for anything but a built-in.  Conditions are not checked
    here (:func:`region_conditions`).
    """
    return _resolve(spec, REGION_POTENTIALS, {**(constants or {}), **REGION_NAMES}, field, RegionError)


def pair_potential(
    spec: object, *, field: str = "pair.potential", constants: Mapping[str, sp.Expr] | None = None
) -> tuple[str, sp.Expr]:
    """(name, Q) for a built-in name (:data:`PAIR_POTENTIALS`) or an expression in d, r and kij (11)."""
    return _resolve(spec, PAIR_POTENTIALS, {**(constants or {}), **PAIR_NAMES}, field, DesignError)


def _is_zero(value: sp.Expr) -> bool | None:
    """True/False when SymPy decides ``value == 0``, None when it cannot."""
    if value.has(sp.nan, sp.zoo, sp.oo, -sp.oo):
        return False
    simplified = within(STEP_SECONDS, sp.simplify, value)
    if simplified is None:  # not decided within the limit: sampled instead
        return None
    if simplified == 0:
        return True
    if simplified.is_number:
        return False
    return simplified.is_zero


def _sampler(exprs: list[sp.Expr], var: sp.Symbol) -> Callable[[mpmath.mpf], list]:
    fn = sp.lambdify([var], exprs, modules=[_MPMATH, "mpmath"])

    def call(x: mpmath.mpf) -> list:
        try:
            return [mpmath.mpmathify(v) for v in fn(x)]
        except (ZeroDivisionError, ValueError, OverflowError, TypeError):
            return [mpmath.nan] * len(exprs)

    return call


def _real(v) -> bool:
    return isinstance(v, mpmath.mpf) and mpmath.isfinite(v)


def _value_at(expr: sp.Expr, var: sp.Symbol, at: sp.Expr, what: str, sample: Callable, index: int) -> Condition:
    """``expr(at) = 0``, proved by SymPy or evaluated at DIGITS digits."""
    decided = _is_zero(expr.xreplace({var: at}))
    if decided is not None:
        value = expr.xreplace({var: at})
        return Condition(
            name=what,
            holds=decided,
            how="proved",
            detail=f"it is {sp.sstr(within(STEP_SECONDS, sp.simplify, value, default=value))}",
        )
    with mpmath.workdps(DIGITS):
        v = sample(mpmath.mpmathify(float(at)))[index]
        ok = _real(v) and abs(v) <= mpmath.mpf(10) ** (-DIGITS // 2)
    return Condition(name=what, holds=ok, how="sampled at 1 point", detail=f"it is {mpmath.nstr(v, 6)}")


def _limit_zero(expr: sp.Expr, var: sp.Symbol, at: sp.Expr, what: str) -> Condition:
    try:
        with time_limit(STEP_SECONDS):
            lim = sp.limit(expr, var, at, "+" if at == 0 else "-")
    except (NotImplementedError, ValueError, TypeError, TimeLimitReached):
        lim = None
    if lim is not None and lim.is_number:
        return Condition(name=what, holds=bool(lim == 0), how="proved", detail=f"the limit is {sp.sstr(lim)}")
    return Condition(name=what, holds=True, how="not decided by SymPy; the value there is checked", detail="")


def _smooth_on(exprs: list[sp.Expr], var: sp.Symbol, domain: sp.Interval) -> bool:
    """Whether SymPy shows every expression continuous on ``domain`` (False when it cannot)."""
    if any(e.has(*_NONSMOOTH) for e in exprs):
        return False
    try:
        with time_limit(STEP_SECONDS):
            return all(domain.is_subset(continuous_domain(e, var, domain)) for e in exprs)
    except (NotImplementedError, ValueError, TypeError, TimeLimitReached):
        return False


#: Points of the uniform scan of (0, r] for a pole where SymPy cannot show Q continuous.
DENSE = 4000


def _discontinuity(exprs: list[sp.Expr], var: sp.Symbol, domain: sp.Interval, name: str) -> str:
    """Where in ``domain`` SymPy finds an expression not continuous (a pole, a jump), in words; '' when
    it finds none or cannot tell (within :data:`STEP_SECONDS` each)."""
    for label, e in zip(("the potential", "its derivative"), exprs):
        if e.has(*_NONSMOOTH):  # continuous_domain does not take Max, Abs...: the sampling's kink test does
            continue
        try:
            with time_limit(STEP_SECONDS):
                gap = domain - continuous_domain(e, var, domain)
                empty = gap.is_empty
        except (NotImplementedError, ValueError, TypeError, AttributeError, TimeLimitReached):
            continue
        if empty is False:
            where = sp.sstr(gap) if not isinstance(gap, sp.FiniteSet) else ", ".join(sp.sstr(p) for p in list(gap)[:3])
            return f"{label} is not continuous (a pole or a jump) at {name} = {where}, inside where it acts"
    return ""


def _dense_scan(Qn: sp.Expr, var: sp.Symbol, points: list, passed: Condition) -> Condition:
    """``passed`` unless Q, Q′ or a real root of a denominator is not finite on the uniform ``points``:
    a pole between the logarithmic grid's points (d = r/2) is missed by it."""
    exprs = [Qn, sp.diff(Qn, var)]
    for e in exprs:
        den = sp.fraction(within(STEP_SECONDS, sp.together, e, default=e))[1]
        roots = within(STEP_SECONDS, lambda den=den: sp.Poly(den, var).real_roots() if den.is_polynomial(var) else [], default=[])
        inside = [x for x in roots or [] if 0 < float(x) <= float(points[-1])]
        if inside:
            return Condition(
                name=passed.name, holds=False, how="proved",
                detail=f"a denominator vanishes at {var} = {sp.sstr(inside[0])}, inside where it acts (a pole)",
            )  # fmt: skip
    sample = _sampler(exprs, var)
    with mpmath.workdps(DIGITS):
        for x in points:
            if not all(_real(v) for v in sample(x)):
                return Condition(
                    name=passed.name, holds=False, how=f"sampled at {len(points)} uniform points",
                    detail=f"the potential or its derivative is not a finite real at {var} = {mpmath.nstr(x, 6)}",
                )  # fmt: skip
    return passed


def _kinks(exprs: list[sp.Expr]) -> list[sp.Expr]:
    """Arguments whose zeros may carry a jump of the derivative."""
    out: list[sp.Expr] = []
    for e in exprs:
        for node in sp.preorder_traversal(e):
            if isinstance(node, (sp.Abs, sp.Heaviside, sp.sign)):
                out.append(node.args[0])
            elif isinstance(node, (sp.Max, sp.Min)):
                out.extend(a - b for i, a in enumerate(node.args) for b in node.args[i + 1 :])
    return [u for u in out if u.free_symbols]


def _jump_at_kinks(P1: sp.Expr, var: sp.Symbol, grid: list, kinks: list[sp.Expr]) -> str:
    """'' or where P1 jumps: each kink argument's sign changes on the grid, bisected."""
    d1 = _sampler([P1], var)
    for u in kinks:
        us = _sampler([u], var)
        vals = [us(x)[0] for x in grid]
        for a, b, ua, ub in zip(grid, grid[1:], vals, vals[1:]):
            if not (_real(ua) and _real(ub)) or ua * ub > 0:
                continue
            lo, hi = a, b
            for _ in range(200):
                mid = (lo + hi) / 2
                um = us(mid)[0]
                if not _real(um) or um == 0 or hi - lo < mpmath.mpf(10) ** (-DIGITS + 10) * abs(mid):
                    break
                lo, hi = (lo, mid) if ua * um < 0 else (mid, hi)
            root = (lo + hi) / 2
            eps = mpmath.mpf(10) ** (-DIGITS // 2) * max(abs(root), 1)
            left, right = d1(root - eps)[0], d1(root + eps)[0]
            if not (_real(left) and _real(right)):
                return f"the derivative is not finite near {mpmath.nstr(root, 6)}"
            if abs(left - right) > JUMP_TOL * (abs(left) + abs(right) + 1):
                return f"the derivative jumps from {mpmath.nstr(left, 6)} to {mpmath.nstr(right, 6)} at {mpmath.nstr(root, 6)}"
    return ""


def _sampled_smoothness(P: sp.Expr, var: sp.Symbol, grid: list, deriv_name: str) -> Condition:
    P1, P2 = sp.diff(P, var), sp.diff(P, var, 2)
    sample = _sampler([P, P1, P2], var)
    with mpmath.workdps(DIGITS):
        for x in grid:
            vals = sample(x)
            if not all(_real(v) for v in vals):
                return Condition(
                    name=f"C¹ with {deriv_name} a.e.",
                    holds=False,
                    how=f"sampled at {len(grid)} points",
                    detail=f"the potential or a derivative is not a finite real at {mpmath.nstr(x, 6)}",
                )
        jump = _jump_at_kinks(P1, var, grid, _kinks([P, P1]))
    return Condition(name=f"C¹ with {deriv_name} a.e.", holds=not jump, how=f"sampled at {len(grid)} points", detail=jump)


def _sign_condition(expr: sp.Expr, var: sp.Symbol, grid: list, name: str, *, positive: bool, proof: sp.Expr) -> Condition:
    """``expr > 0`` (positive) or ``expr ≤ 0`` on the grid's interval; ``proof`` is expr in a positive variable."""
    try:
        with time_limit(STEP_SECONDS):
            decided = proof.is_positive if positive else proof.is_nonpositive
            if decided is None:
                decided = (sp.factor(proof).is_positive if positive else sp.factor(proof).is_nonpositive) or None
    except TimeLimitReached:
        decided = None  # sampled instead
    if decided:
        return Condition(name=name, holds=True, how="proved")
    sample = _sampler([expr], var)
    # The first failing sample and the worst: the first of (0, r) is at 3e-10, where a Q′ that
    # is positive further in is still about 1e-10 (that one alone would read as rounding).
    first, worst, count = None, None, 0
    with mpmath.workdps(DIGITS):
        for x in grid:
            v = sample(x)[0]
            if not _real(v):
                first, worst, count = (v, x), None, 1
                break  # no value: that is the witness
            if v <= 0 if positive else v > mpmath.mpf(10) ** (-DIGITS // 2) * (1 + abs(v)):
                count += 1
                first = first or (v, x)
                if worst is None or (v < worst[0] if positive else v > worst[0]):
                    worst = (v, x)
        if first is not None:
            said = lambda w: f"{mpmath.nstr(w[0], 6)} at {mpmath.nstr(w[1], 6)}"  # noqa: E731
            of = (
                f" (the first of {count} points where it fails; the worst, {said(worst)})" if count > 1 and worst != first else ""
            )
            return Condition(name=name, holds=False, how=f"sampled at {len(grid)} points", detail=f"it is {said(first)}{of}")
    return Condition(name=name, holds=True, how=f"sampled at {len(grid)} points")


def _log_grid(lo: float, hi: float, count: int) -> list:
    with mpmath.workdps(DIGITS):
        return [mpmath.mpmathify(10) ** mpmath.mpf(e) for e in np.linspace(np.log10(lo), np.log10(hi), count)]


def _undecided(subject: str, expression: sp.Expr) -> PotentialReport:
    return PotentialReport(
        subject=subject,
        expression=expression,
        conditions=(
            Condition(
                name="decided",
                holds=False,
                how=f"time limit {CONDITIONS_SECONDS:g} s",
                detail=f"could not decide the conditions within {CONDITIONS_SECONDS:g} s (SymPy, then sampling); refused",
            ),
        ),
    )


def region_conditions(P: sp.Expr, k: float | sp.Expr = K, *, subject: str = "P(f)") -> PotentialReport:
    """:func:`_region_conditions` within :data:`CONDITIONS_SECONDS` (not decided then: a report that fails)."""
    try:
        with time_limit(CONDITIONS_SECONDS):
            return _region_conditions(P, k, subject=subject)
    except TimeLimitReached:
        return _undecided(subject, P)


def _region_conditions(P: sp.Expr, k: float | sp.Expr = K, *, subject: str = "P(f)") -> PotentialReport:
    """Check a region potential P(f) (module docstring): P(0) = 0, P′(0⁺) = 0, P′ > 0, C¹.

    Parameters
    ----------
    P
        An expression in :data:`F` and :data:`K` (the value for f > 0; P = 0 for f ≤ 0).
    k
        The objective's weight k_l (a number, or :data:`K` to prove for every k > 0, sampled
        with k = 1 where SymPy cannot decide).
    subject
        The potential's name in the report (``objective[1].potential``).

    Returns
    -------
    PotentialReport
        Each condition proved by SymPy where it can be, else sampled on f in a logarithmic
        grid from 1e-9 to 1e9 at :data:`DIGITS` digits.
    """
    k_exact = k if isinstance(k, sp.Expr) else sp.Rational(repr(float(k)))
    Pk = P.xreplace({K: k_exact})
    Pn = Pk.xreplace({K: sp.Integer(1)})  # numbers for sampling (k = 1 if symbolic)
    P1, P2 = sp.diff(Pk, F), sp.diff(Pk, F, 2)
    sample = _sampler([Pn, sp.diff(Pn, F), sp.diff(Pn, F, 2)], F)
    grid = _log_grid(1e-9, 1e9, SAMPLES)
    conditions = [
        _value_at(Pk, F, sp.Integer(0), "P(0) = 0", sample, 0),
        _value_at(P1, F, sp.Integer(0), "P′(0) = 0", sample, 1),
        _limit_zero(P1, F, sp.Integer(0), "P′(0⁺) = 0"),
        _value_finite(P2, F, sp.Integer(0), "P″(0) finite", sample, 2),
        _sign_condition(sp.diff(Pn, F), F, grid, "P′(f) > 0 for f > 0", positive=True, proof=P1),
    ]
    gap = _discontinuity([Pk, P1], F, sp.Interval.open(0, sp.oo), "f")
    if gap:
        conditions.append(Condition(name="C¹ with P″ a.e.", holds=False, how="proved", detail=gap))
    elif _smooth_on([Pk, P1, P2], F, sp.Interval.open(0, sp.oo)):
        conditions.append(Condition(name="C¹ with P″ a.e.", holds=True, how="proved"))
    else:
        conditions.append(_sampled_smoothness(Pn, F, grid, "P″"))
    return PotentialReport(subject=subject, expression=P, conditions=_merge_limits(conditions))


def _value_finite(expr: sp.Expr, var: sp.Symbol, at: sp.Expr, what: str, sample: Callable, index: int) -> Condition:
    value = expr.xreplace({var: at})
    finite = False if value.has(sp.nan, sp.zoo, sp.oo, -sp.oo) else within(STEP_SECONDS, lambda: value.is_finite)
    if finite is not None:
        said = "infinite (SymPy's zoo, complex infinity)" if value.has(sp.zoo) else sp.sstr(value)
        return Condition(name=what, holds=finite, how="proved", detail=f"it is {said} (Δξ̇ (15) evaluates it for f ≤ 0)")
    with mpmath.workdps(DIGITS):
        v = sample(mpmath.mpmathify(float(at)))[index]
    return Condition(name=what, holds=_real(v), how="sampled at 1 point", detail=f"it is {mpmath.nstr(v, 6)}")


def _merge_limits(conditions: list[Condition]) -> tuple[Condition, ...]:
    """Drop a limit condition SymPy could not decide (the value at the point was checked)."""
    return tuple(c for c in conditions if not c.how.startswith("not decided"))


def pair_conditions(Q: sp.Expr, r: float | sp.Expr = R, kij: float | sp.Expr = KIJ, *, subject: str = "Q(d)") -> PotentialReport:
    """:func:`_pair_conditions` within :data:`CONDITIONS_SECONDS` (not decided then: a report that fails)."""
    try:
        with time_limit(CONDITIONS_SECONDS):
            return _pair_conditions(Q, r, kij, subject=subject)
    except TimeLimitReached:
        return _undecided(subject, Q)


def _pair_conditions(Q: sp.Expr, r: float | sp.Expr = R, kij: float | sp.Expr = KIJ, *, subject: str = "Q(d)") -> PotentialReport:
    """Check a pair potential Q(d) (module docstring): Q(r) = 0, Q′(r) = 0, Q′ ≤ 0 on (0, r), C¹ on (0, r].

    Parameters
    ----------
    Q
        An expression in :data:`D`, :data:`R` and :data:`KIJ` (the value for 0 < d < r).
    r, kij
        The minimum distance (8) and the pair gain (11): numbers, or the symbols to prove for
        every r, k_ij > 0 (sampled with r = k_ij = 1 where SymPy cannot decide).
    subject
        The potential's name in the report.

    Returns
    -------
    PotentialReport
        Sampled on d = r u with u on logarithmic grids towards 0 and towards 1 (1e-9 to 1),
        and on (r, 10 r], where Q is evaluated (times a step that is 0 there) and must be finite.
    """

    def exact(v):
        return v if isinstance(v, sp.Expr) else sp.Rational(repr(float(v)))

    Qs = Q.xreplace({R: exact(r), KIJ: exact(kij)})
    rnum = 1.0 if not exact(r).is_number else float(exact(r))
    Qn = Qs.xreplace({R: sp.Integer(1), KIJ: sp.Integer(1)})  # numbers for sampling (r = k_ij = 1 if symbolic)
    Q1, Q1n = sp.diff(Qs, D), sp.diff(Qn, D)
    sample = _sampler([Qn, Q1n, sp.diff(Qn, D, 2)], D)
    u = sorted(set(_log_grid(1e-9, 1.0, SAMPLES // 2)) | {1 - x for x in _log_grid(1e-9, 1.0, SAMPLES // 2) if x < 1})
    grid = [x * rnum for x in u if 0 < x < 1]
    w = sp.Symbol("w", positive=True)  # d = r/(1 + w) runs over (0, r) as w runs over (0, ∞)
    conditions = [
        _value_at(Qs, D, exact(r), "Q(r) = 0", sample, 0),
        _value_at(Q1, D, exact(r), "Q′(r) = 0", sample, 1),
        _sign_condition(Q1n, D, grid, "Q′(d) ≤ 0 on (0, r)", positive=False, proof=Q1.xreplace({D: exact(r) / (1 + w)})),
    ]
    domain = sp.Interval.Lopen(0, exact(r) if exact(r).is_number else sp.oo)
    gap = _discontinuity([Qs, Q1], D, domain, "d")
    if gap:
        conditions.append(Condition(name="C¹ on (0, r]", holds=False, how="proved", detail=gap))
    elif _smooth_on([Qs, Q1], D, domain):
        conditions.append(Condition(name="C¹ on (0, r]", holds=True, how="proved"))
    else:
        smooth = _sampled_smoothness(Qn, D, [*grid, mpmath.mpf(rnum)], "Q″")
        dense = [mpmath.mpf(rnum) * (i + 1) / DENSE for i in range(DENSE)]
        conditions.append(smooth if not smooth.holds else _dense_scan(Qn, D, dense, smooth))
    beyond = _sampler([Qn, Q1n], D)
    outside = [mpmath.mpf(rnum) * (1 + 9 * x) for x in _log_grid(1e-6, 1.0, 50)]
    with mpmath.workdps(DIGITS):
        bad = [x for x in outside if not all(_real(v) for v in beyond(x))]
    conditions.append(
        Condition(
            name="Q, Q′ finite on (r, 10 r]",
            holds=not bad,
            how=f"sampled at {len(outside)} points",
            detail=f"not a finite real at d = {mpmath.nstr(bad[0], 6)} (evaluated there times a step that is 0)" if bad else "",
        )
    )
    return PotentialReport(subject=subject, expression=Q, conditions=tuple(conditions))


def unbounded_at_zero(Q: sp.Expr) -> bool:
    """Whether Q(d) → ∞ as d → 0⁺ (``sp.limit``), e.g. for ``"barrier"``."""
    try:
        with time_limit(STEP_SECONDS):
            return sp.limit(Q, D, 0, "+") is sp.oo
    except (NotImplementedError, ValueError, TypeError, TimeLimitReached):
        return False
