"""How an objective grows far out: the verdict :class:`Growth` and the exact verdict for a polynomial.

A polynomial f's verdict (method 1 of :mod:`~swarmshape.symbolic.rays`) is read from its
leading form f_d: its degree, and for an even degree its definiteness on the unit sphere
(:func:`definiteness`); :func:`polynomial_growth` gives it, or None when it does not decide.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import sympy as sp
from sympy.polys.polyerrors import BasePolynomialError

from .limits import STEP_SECONDS, TimeLimitReached, time_limit

RHO = sp.Symbol("rho", positive=True)


@dataclass(frozen=True, kw_only=True)
class Growth:
    """How an objective, or the summed potential, behaves as ‖Δx‖ → ∞.

    Attributes
    ----------
    unbounded
        |f| → ∞ along every ray (for the potential, P_G → ∞).
    sign
        +1 when f itself → +∞, −1 when f → −∞, 0 when neither is known.
    proved
        The verdict is decided exactly (SymPy), not by sampling.
    how
        The method and its finding, in plain words.
    bounded_along
        Unit directions u along which f(ρu) stays bounded as ρ → ∞ (with ``undefined``: along
        which it has no real value far out).
    undefined
        f (for the potential, some f_l) has no real value far along some rays (log of a
        negative number): ``bounded_along`` are those rays.
    """

    unbounded: bool
    sign: int
    proved: bool
    how: str
    bounded_along: tuple[tuple[float, ...], ...] = ()
    undefined: bool = False

    def where_bounded(self) -> str:
        """The directions in :attr:`bounded_along`, in words ("the x3 axis")."""
        return directions_in_words(self.bounded_along)


def expression_text(e: sp.Expr) -> str:
    """An expression as a report shows it: a rational of more than 12 characters (a decimal
    constant made exact, 43749999999999997975071387929249/10^32 for 0.4375) as a 6-digit float."""
    long = {q: sp.Float(q, 6) for q in e.atoms(sp.Rational) if len(str(q)) > 12}
    return str(e.xreplace(long)) if long else str(e)


def directions_in_words(dirs: Sequence[Sequence[float]], limit: int = 4) -> str:
    """Name directions: a coordinate axis when u = ±e_i (both signs: "the x3 axis"), else the vector."""
    units = [np.asarray(u, dtype=float) / np.linalg.norm(u) for u in dirs]
    words: list[str] = []
    used = [False] * len(units)
    for i, u in enumerate(units):
        if used[i]:
            continue
        used[i] = True
        both = False
        for j in range(i + 1, len(units)):
            if not used[j] and np.allclose(units[j], -u, atol=1e-9):
                used[j], both = True, True
        axis = np.flatnonzero(np.abs(u) > 1e-9)
        if len(axis) == 1:
            name = f"x{axis[0] + 1}"
            words.append(f"the {name} axis" if both else f"the {'+' if u[axis[0]] > 0 else '-'}{name} direction")
        else:
            vec = [round(float(v), 3) + 0.0 for v in u]
            words.append(f"direction {'±' if both else ''}{vec}")
    if len(words) > limit:
        return f"{len(units)} sampled directions, e.g. {words[0]}"
    return ", ".join(words[:-1]) + (" and " if len(words) > 1 else "") + words[-1] if words else ""


def number_sign(c: sp.Expr) -> int | None:
    """Sign of a constant expression (None when SymPy cannot tell)."""
    if c.is_zero or (c.is_zero is None and sp.simplify(c) == 0):
        return 0
    if c.is_extended_positive:
        return 1
    if c.is_extended_negative:
        return -1
    v = complex(sp.N(c, 30))
    return None if abs(v.imag) > 1e-20 or v.real == 0 else int(math.copysign(1, v.real))


def sphere_directions(n: int, count: int) -> np.ndarray:
    """``count`` nearly uniform unit vectors (a circle in 2D, a Fibonacci sphere in 3D)."""
    if n == 2:
        a = np.linspace(0, 2 * np.pi, count, endpoint=False)
        return np.stack([np.cos(a), np.sin(a)], axis=1)
    i = np.arange(count) + 0.5
    phi = np.arccos(1 - 2 * i / count)
    th = np.pi * (1 + 5**0.5) * i
    return np.stack([np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi)], axis=1)


@lru_cache(maxsize=256)
def leading_form(expr: sp.Expr, z: tuple[sp.Symbol, ...]) -> tuple[sp.Poly, int] | None:
    """f's leading form and degree, None for a non-polynomial or one SymPy does not expand within the step limit."""
    try:
        with time_limit(STEP_SECONDS):
            poly = sp.Poly(expr, *z)
    except (BasePolynomialError, TimeLimitReached):
        return None
    d = poly.total_degree()
    terms = {m: c for m, c in poly.terms() if sum(m) == d}
    return sp.Poly.from_dict(terms, *z), d


def definiteness(form: sp.Poly) -> tuple[str, bool, str]:
    """Sign of a homogeneous form on the unit sphere: ("positive" | "negative" | "indefinite" | "semidefinite", exact, method).

    "semidefinite" means neither definite nor shown to change sign (a zero on the sphere).
    """
    z, d = form.gens, form.total_degree()
    if d == 2:
        A = sp.hessian(form.as_expr(), z) / 2
        if all(e.is_Rational for e in A):
            kind = (
                "positive" if A.is_positive_definite else "negative" if A.is_negative_definite
                else "indefinite" if A.is_indefinite else "semidefinite"
            )  # fmt: skip
            return kind, True, "eigenvalues of its matrix (exact)"
        ev = np.linalg.eigvalsh(np.array(A.evalf(30).tolist(), dtype=float))
        tol = 1e-12 * max(1.0, float(np.max(np.abs(ev))))
        kind = (
            "positive"
            if ev.min() > tol
            else "negative"
            if ev.max() < -tol
            else "indefinite"
            if ev.min() < -tol < tol < ev.max()
            else "semidefinite"
        )
        return kind, True, "eigenvalues of its matrix (30 digits)"
    for sgn, kind in ((1, "positive"), (-1, "negative")):
        terms = form.terms()
        if all(all(e % 2 == 0 for e in m) and sgn * c > 0 for m, c in terms) and all(
            any(m[i] == d for m, _ in terms) for i in range(len(z))
        ):
            return kind, True, "a sum of even powers with every x_i^d present (exact)"
    if len(z) == 2:
        exact = _definite_2d(form)
        if exact is not None:
            return exact, True, "real roots of f_d(t, 1) counted by Sturm sequences (exact)"
    pts = sphere_directions(len(z), 2000)
    vals = np.asarray(sp.lambdify(z, form.as_expr(), "numpy")(*pts.T), dtype=float)
    scale = float(np.max(np.abs(vals)))
    if vals.min() > 1e-9 * scale:
        return "positive", False, "sampled at 2,000 points of the unit sphere"
    if vals.max() < -1e-9 * scale:
        return "negative", False, "sampled at 2,000 points of the unit sphere"
    lo, hi = ([sp.nsimplify(c, rational=True) for c in pts[int(i)].round(6)] for i in (np.argmin(vals), np.argmax(vals)))
    witness = [number_sign(form.as_expr().subs(dict(zip(z, p)))) for p in (lo, hi)]
    if witness == [-1, 1]:
        return "indefinite", True, "two exact witnesses of opposite sign"
    return "semidefinite", False, "sampled at 2,000 points of the unit sphere"


def _definite_2d(form: sp.Poly) -> str | None:
    """Definiteness of a binary form from the real roots of f_d(t, 1), or None."""
    t = sp.Dummy("t")
    x1, x2 = form.gens
    try:
        p = sp.Poly(form.as_expr().subs({x1: t, x2: 1}), t)
        lead = number_sign(form.as_expr().subs({x1: 1, x2: 0}))
        if lead and p.count_roots() == 0:
            return "positive" if lead > 0 else "negative"
        roots = [r for r, mult in sp.roots(p, filter="R").items() if mult % 2 == 1]
    except (BasePolynomialError, NotImplementedError):
        return None
    return "indefinite" if roots or (lead == 0 and p.degree() % 2 == 1) else None


@lru_cache(maxsize=256)  # asked twice per objective by geometry (the exact lines, then the verdict)
def polynomial_growth(expr: sp.Expr, z: tuple[sp.Symbol, ...]) -> Growth | None:
    """The verdict of method 1 (:mod:`~swarmshape.symbolic.rays`) for a polynomial f, or None when it does not decide
    (also when SymPy does not decide within :data:`~swarmshape.symbolic.limits.STEP_SECONDS` for the
    expansion and as many for the rest: the other methods, then sampling, decide)."""
    try:
        with time_limit(2 * STEP_SECONDS):
            return _polynomial_growth(expr, z)
    except TimeLimitReached:
        return None


def _polynomial_growth(expr: sp.Expr, z: tuple[sp.Symbol, ...]) -> Growth | None:
    lead = leading_form(expr, z)
    if lead is None:
        return None
    fd, d = lead
    if d == 0:
        return Growth(unbounded=False, sign=0, proved=True, how="proved by SymPy: f_l is constant")
    if d % 2 == 1:
        if d == 1:
            how = f"proved by SymPy: f_l is affine (leading term {expression_text(fd.as_expr())}), constant along its level lines"
            return Growth(unbounded=False, sign=0, proved=True, how=how, bounded_along=_affine_level_directions(fd))
        how = f"proved by SymPy: the leading term {expression_text(fd.as_expr())} has odd degree {d}, so f_l changes sign far out"
        return Growth(unbounded=False, sign=0, proved=True, how=how)
    kind, exact, method = definiteness(fd)
    if kind in ("positive", "negative"):
        how = f"{'proved by SymPy' if exact else 'sampled'}: the leading term {expression_text(fd.as_expr())} is {kind} definite ({method})"
        return Growth(unbounded=True, sign=1 if kind == "positive" else -1, proved=exact, how=how)
    if kind == "indefinite":
        how = f"proved by SymPy: the leading term {expression_text(fd.as_expr())} takes both signs ({method}), so f_l vanishes far out"
        return Growth(unbounded=False, sign=0, proved=exact, how=how)
    if d == 2:
        return _singular_quadratic(expr, fd, z)
    return None


def _affine_level_directions(fd: sp.Poly) -> tuple[tuple[float, ...], ...]:
    """Unit directions (both signs) along which a linear form is constant."""
    a = sp.Matrix([[fd.coeff_monomial(s) for s in fd.gens]])
    out = []
    for v in a.nullspace():
        u = np.array(v.evalf(30).tolist(), dtype=float).ravel()
        u /= np.linalg.norm(u)
        out += [tuple(u), tuple(-u)]
    return tuple(out)


def _singular_quadratic(expr: sp.Expr, fd: sp.Poly, z: tuple[sp.Symbol, ...]) -> Growth:
    """A quadratic with a singular semidefinite leading form: affine along the kernel, so never radially unbounded."""
    A = sp.hessian(fd.as_expr(), z) / 2
    if all(e.is_Rational for e in A):
        kernel = [np.array(v.tolist(), dtype=float).ravel() for v in A.nullspace()]
    else:
        w, V = np.linalg.eigh(np.array(A.evalf(30).tolist(), dtype=float))
        kernel = [V[:, i] for i in np.flatnonzero(np.abs(w) <= 1e-12 * max(1.0, float(np.max(np.abs(w)))))]
    bounded = []
    for u in kernel:
        u = u / np.linalg.norm(u)
        for s in (1, -1):
            g = sp.expand(expr.subs(dict(zip(z, (s * sp.nsimplify(c) * RHO for c in u))), simultaneous=True))
            slope = sp.Poly(g, RHO).coeff_monomial(RHO)
            if abs(float(slope)) <= 1e-12:
                bounded.append(tuple(s * u))
    how = (
        f"proved by SymPy: the leading term {expression_text(fd.as_expr())} vanishes along {directions_in_words([w * u for u in kernel for w in (1, -1)])} "
        f"(a zero eigenvalue of its matrix), where f_l is at most affine"
    )
    return Growth(unbounded=False, sign=0, proved=True, how=how, bounded_along=tuple(bounded))
