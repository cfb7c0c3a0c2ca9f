"""Is a symbolic remainder zero?  Exact evaluation at random rational points, and a short quote.

``symbolic_vdot_identity`` expands V̇ − (29) (Section 3) and calls a case proved only when
SymPy reduces it to 0.  A remainder SymPy leaves is not yet a counterexample: it may be a
zero SymPy cannot see (sin²u + cos²u − 1, a Heaviside factor next to the Max it is the
derivative of).  :func:`judge_remainder` evaluates it at random exact rational points:
exactly, where the remainder is rational there, else at 50 significant digits.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import mpmath
import numpy as np
import sympy as sp
from sympy.polys.rings import ring as poly_ring

#: Digits of the evaluation where exact evaluation is impossible (exp, sin of a rational, ...).
DIGITS = 50
#: |value| above this fraction of the terms' summed magnitude at DIGITS digits is not rounding.
NONZERO_RELATIVE = 1e-30


@dataclass(frozen=True, kw_only=True)
class RemainderJudgement:
    """What the evaluation showed.

    ``nonzero`` when the remainder is shown non-zero at one point (exactly, or at
    :data:`DIGITS` digits above :data:`NONZERO_RELATIVE` of its terms' magnitude);
    otherwise it is consistent with 0 at every point, with the largest relative value seen.
    """

    nonzero: bool
    points: int  #: points evaluated (those where the remainder is finite)
    exact: bool  #: every evaluation was exact (rational), none at DIGITS digits
    value: float  #: the remainder at the deciding point (nonzero) or the largest |value| seen
    relative: float  #: that value against the summed magnitude of the remainder's terms there

    def describe(self) -> str:
        """The judgement in words, for a report's detail."""
        how = "exactly" if self.exact else f"at {DIGITS} digits"
        if self.nonzero:
            return f"it is {self.value:.3g} (evaluated {how}; {self.relative:.1e} of its terms' magnitude) at a random rational point"
        if self.value == 0:
            return f"it evaluates to exactly 0 at {self.points} random rational points"
        return f"it evaluates to ~{self.value:.0e} ({self.relative:.0e} of its terms' magnitude) {how} at {self.points} random rational points"


def random_rational_point(symbols, rng: np.random.Generator) -> dict[sp.Symbol, sp.Rational]:
    """Exact rationals p/q in [−3, 3], q ≤ 97, one per symbol (positive for a positive symbol)."""
    out = {}
    for s in symbols:
        q = int(rng.integers(1, 98))
        p = int(rng.integers(-3 * q, 3 * q + 1))
        if s.is_positive or s.is_nonnegative:
            p = abs(p) or 1
        out[s] = sp.Rational(p, q)
    return out


def judge_remainder(rem: sp.Expr, rng: np.random.Generator, points: int = 3) -> RemainderJudgement:
    """Evaluate ``rem`` at ``points`` random exact rational points of its free symbols.

    Parameters
    ----------
    rem
        An expression SymPy did not reduce to 0.
    rng
        The source of the points.
    points
        How many points.

    Returns
    -------
    RemainderJudgement
        ``nonzero`` as soon as one point shows a value that is not 0 (exactly) or is more
        than :data:`NONZERO_RELATIVE` of the summed |terms| at :data:`DIGITS` digits.
    """
    symbols = sorted(rem.free_symbols, key=str)
    terms = sp.Add.make_args(rem)
    worst, worst_rel, exact, seen = 0.0, 0.0, True, 0
    for _ in range(points):
        pt = random_rational_point(symbols, rng)
        value = rem.xreplace(pt)
        if value.has(sp.zoo, sp.nan, sp.oo, -sp.oo):
            continue  # a pole of the remainder: try another point
        seen += 1
        magnitude = sum((abs(t.xreplace(pt).evalf(DIGITS)) for t in terms), sp.Float(0, DIGITS))
        if value.is_Rational:
            if value != 0:
                return RemainderJudgement(
                    nonzero=True, points=seen, exact=True, value=float(value), relative=float(abs(value) / max(magnitude, 1e-300))
                )
            continue
        exact = False
        v = abs(value.evalf(DIGITS))
        rel = float(v / magnitude) if magnitude > 0 else (0.0 if v == 0 else float("inf"))
        if rel > NONZERO_RELATIVE:
            return RemainderJudgement(nonzero=True, points=seen, exact=False, value=float(value.evalf(DIGITS)), relative=rel)
        worst, worst_rel = max(worst, float(v)), max(worst_rel, rel)
    return RemainderJudgement(nonzero=False, points=seen, exact=exact, value=worst, relative=worst_rel)


#: Almost-everywhere values for the evaluation: the derivative of Max(0, u) is Heaviside(u) off u = 0,
#: and a DiracDelta left in a time derivative is 0 off its measure-zero support.
_MPMATH_AE = {"Heaviside": lambda u, h=None: mpmath.mpf(u > 0), "DiracDelta": lambda *a: mpmath.mpf(0)}


def screen_cases(
    diff: sp.Expr, activations: list[sp.Symbol], rng: np.random.Generator, points: int = 3, *, first_nonzero: bool = False
) -> list[tuple[tuple[int, ...], RemainderJudgement]]:
    """Every activation case of ``diff`` evaluated at :data:`DIGITS` digits at random rational points.

    A cheap first look before any expansion: a case that is shown non-zero here (above
    :data:`NONZERO_RELATIVE` of the summed |terms| of ``diff``) is a counterexample
    whatever SymPy's expansion would leave.  The same ``points`` random points of the
    other free symbols serve every case (each activation 0 or 1).

    With ``first_nonzero`` the screening stops at the first case shown non-zero: one is
    a counterexample, and the remaining cases (2^13 of a hexagon's two robots) would
    only take time.

    Returns
    -------
    list of (tuple of int, RemainderJudgement)
        Per case, in ``itertools.product((0, 1), ...)`` order (with ``first_nonzero``, up
        to and including the first one shown non-zero).
    """
    others = sorted(diff.free_symbols - set(activations), key=str)
    terms = list(sp.Add.make_args(diff))
    fn = sp.lambdify([*activations, *others], terms, modules=[_MPMATH_AE, "mpmath"], cse=True)
    pts = [random_rational_point(others, rng) for _ in range(points)]
    out = []
    with mpmath.workdps(DIGITS):
        args = [[mpmath.mpf(v.p) / v.q for v in pt.values()] for pt in pts]
        for case in itertools.product((0, 1), repeat=len(activations)):
            worst, worst_rel, shown, seen = 0.0, 0.0, None, 0
            for a in args:
                try:
                    vals = fn(*case, *a)
                except (ZeroDivisionError, ValueError):
                    continue  # a pole or a branch cut of the expression at this point
                value, magnitude = mpmath.fsum(vals), mpmath.fsum(abs(v) for v in vals)
                if isinstance(value, mpmath.mpc):
                    continue  # outside the real domain of an atom (a square root, a logarithm)
                seen += 1
                value, magnitude = mpmath.fsum(vals), mpmath.fsum(abs(v) for v in vals)
                rel = float(abs(value) / magnitude) if magnitude else 0.0
                if rel > NONZERO_RELATIVE and shown is None:
                    shown = (float(value), rel)
                worst, worst_rel = max(worst, float(abs(value))), max(worst_rel, rel)
            if shown is not None:
                out.append((case, RemainderJudgement(nonzero=True, points=seen, exact=False, value=shown[0], relative=shown[1])))
                if first_nonzero:
                    break
            else:
                out.append((case, RemainderJudgement(nonzero=False, points=seen, exact=False, value=worst, relative=worst_rel)))
    return out


def _atom_of(e: sp.Expr, cache: dict) -> tuple[sp.Expr, int, bool] | None:
    """The generic atom a node stands for, as (atom, power, flipped), or None for a polynomial node.

    The node is ``atom**power``, or ``1 − atom`` when flipped (H(−u) = 1 − H(u) off u = 0).
    Arguments and bases are expanded first, so that one function of one polynomial is one
    atom however it is written ((x0 − x1)² and (x1 − x0)² alike), and b^(p/q) of a
    non-constant b is (b^(±1/q))^|p|: b⁻¹ and b⁻² (or (1 + f²)^(−1/2) and (1 + f²)^(−3/2))
    are powers of one atom, as SymPy's own arithmetic would combine them.
    """
    if e.is_Symbol or e.is_Rational or e.is_Add or e.is_Mul:
        return None
    if e.is_Pow and e.exp.is_Integer and (e.exp > 0 or e.base.is_Rational):
        return None
    if e in cache:
        return cache[e]
    if e.is_Pow and e.exp.is_Rational:
        p, q = int(e.exp.p), int(e.exp.q)
        out = (sp.Pow(sp.expand(e.base), sp.Rational(1 if p > 0 else -1, q), evaluate=False), abs(p), False)
    elif isinstance(e, sp.Heaviside):
        u = sp.expand(e.args[0])
        out = (sp.Heaviside(-u), 1, True) if u.could_extract_minus_sign() else (sp.Heaviside(u), 1, False)
    elif isinstance(e, sp.Function):
        out = (e.func(*(sp.expand(a) for a in e.args)), 1, False)
    else:
        out = (e, 1, False)
    cache[e] = out
    return out


def _generic_atoms(expr: sp.Expr, cache: dict) -> list[sp.Expr]:
    """The atoms (:func:`_atom_of`) of the outermost subexpressions of ``expr`` that are not
    polynomial over Q in its symbols: function applications (sin, exp, Heaviside, ...), roots
    and inverses of a non-constant base, irrational constants (π, a Float)."""
    found: dict[sp.Expr, None] = {}
    seen: set[sp.Expr] = set()
    stack = [expr]
    while stack:
        e = stack.pop()
        if e in seen:
            continue
        seen.add(e)
        atom = _atom_of(e, cache)
        if atom is not None:
            found[atom[0]] = None
        elif e.is_Add or e.is_Mul:
            stack.extend(e.args)
        elif e.is_Pow:
            stack.append(e.base)
    return sorted(found, key=sp.default_sort_key)


def _to_ring(expr: sp.Expr, images: dict[sp.Expr, object], one, cache: dict, reduce):
    """``expr`` as an element of a polynomial ring; ``images`` maps symbols and atoms to generators.

    ``reduce`` is applied to every product and power once it is formed: a ring homomorphism to
    normal forms (:func:`_idempotent_reduced`), so the result's normal form is the same, and
    the products stay small (a rounded square's Max(|x1| − a, 0)² expanded before a² = a and
    H² = H are applied takes 3.5 minutes).
    """
    memo = dict(images)

    def conv(e):
        r = memo.get(e)
        if r is not None:
            return r
        atom = _atom_of(e, cache)
        if atom is not None:
            r = images[atom[0]] ** atom[1]
            r = one - r if atom[2] else r
        elif e.is_Rational:
            r = one * sp.QQ(e.p, e.q)
        elif e.is_Add:
            r = one * 0
            for a in e.args:
                r = r + conv(a)
        elif e.is_Mul:
            r = one
            for a in e.args:
                r = r * conv(a)
            r = reduce(r)
        elif e.exp > 0:  # a positive integer power (the atoms are in ``images``)
            r = reduce(conv(e.base) ** int(e.exp))
        else:  # a rational base
            r = one * sp.QQ(e.base.p, e.base.q) ** int(e.exp)
        memo[e] = r
        return r

    return conv(expr)


def _heaviside(u: sp.Expr) -> sp.Expr:
    """H(u), written with an argument that does not start with a minus: H(−u) = 1 − H(u) off u = 0."""
    return 1 - sp.Heaviside(-u) if u.could_extract_minus_sign() else sp.Heaviside(u)


def _max2(p: sp.Expr, q: sp.Expr) -> sp.Expr:
    return q + (p - q) * _heaviside(p - q)


def _max(*args: sp.Expr) -> sp.Expr:
    out = args[0]
    for q in args[1:]:
        out = _max2(out, q)
    return out


def _min(*args: sp.Expr) -> sp.Expr:
    out = args[0]
    for q in args[1:]:
        out = out + q - _max2(out, q)
    return out


def with_heavisides(expr: sp.Expr) -> sp.Expr:
    """``expr`` with Max, Min, Abs and sign written with Heaviside steps, and DiracDelta as 0.

    Max(p, q) = q + (p − q) H(p − q) holds everywhere (both sides are q at p = q), and Min,
    Abs follow from it; sign(u) = 2 H(u) − 1 and H(−u) = 1 − H(u) hold off u = 0, and
    DiracDelta is 0 off its support.  Each step is exact except on a set of measure zero,
    which is all the identity V̇ = (29) needs (docs/theory.md §2,
    :func:`~swarmshape.symbolic.kinks.almost_everywhere`).  What is left is polynomial in
    the state and in steps H(u), one per kink, with H(u)² = H(u) off u = 0.
    """
    expr = expr.xreplace(dict.fromkeys(expr.atoms(sp.DiracDelta), sp.Integer(0)))
    return (
        expr.replace(sp.Max, _max)
        .replace(sp.Min, _min)
        .replace(sp.Abs, lambda u: u * (2 * _heaviside(u) - 1))
        .replace(sp.sign, lambda u: 2 * _heaviside(u) - 1)
        .replace(sp.Heaviside, lambda u, *h0: _heaviside(u) if u.could_extract_minus_sign() else sp.Heaviside(u))
    )


def _idempotent_reduced(poly, indices: list[int]):
    """``poly`` reduced modulo g² − g for the generators at ``indices``: each exponent e ≥ 1 of them becomes 1."""
    if not indices or not any(expv[i] > 1 for expv in poly for i in indices):
        return poly
    keep = set(indices)
    out: dict[tuple[int, ...], object] = {}
    for expv, coeff in poly.items():
        key = tuple(min(e, 1) if i in keep else e for i, e in enumerate(expv))
        out[key] = out.get(key, 0) + coeff
    return poly.ring.from_dict({k: c for k, c in out.items() if c})


def _sines_reduced(poly, pairs: list[tuple[int, object]]):
    """``poly`` reduced modulo sin²u + cos²u − 1 for each (index of sin u, generator cos u).

    sin u^e becomes sin u^(e mod 2) (1 − cos²u)^(e div 2), monomial by monomial: the remainder
    of dividing by the relations (each in its own two variables, sin²u leading).
    """
    for index, cos in pairs:
        high = [(expv, c) for expv, c in poly.items() if expv[index] >= 2]
        if not high:
            continue
        out = poly.ring.from_dict({expv: c for expv, c in poly.items() if expv[index] < 2})
        powers: dict[int, object] = {}
        for expv, c in high:
            e = expv[index]
            if e // 2 not in powers:
                powers[e // 2] = (1 - cos**2) ** (e // 2)
            low = (*expv[:index], e % 2, *expv[index + 1 :])
            out += poly.ring.from_dict({low: c}) * powers[e // 2]
        poly = out
    return poly


def identity_normal_form(diff: sp.Expr, activations: list[sp.Symbol]) -> sp.Expr:
    """``diff`` reduced modulo a² = a (each activation is 0 or 1), H² = H and sin²u + cos²u = 1.

    Non-smooth atoms are first written with steps H(u) (:func:`with_heavisides`).  Every atom that is not polynomial (``sin(t/5)``, ``exp(b x1)``, ``Max(x1 − a, 0)``,
    ``Heaviside(·)``) becomes one fresh variable, and ``diff`` is expanded as a sparse
    polynomial over Q in the state, the activations and those variables (SymPy's
    ``PolyRing``, far faster than :func:`sympy.expand` on the expression tree), then
    divided by the relations a_k² − a_k, H(u)² − H(u) and, for each u whose sine and cosine both occur,
    sin²u + cos²u − 1 (sin²u is the one replaced, by 1 − cos²u).  Each relation has its own variables, so their leading monomials are
    coprime and they form a Gröbner basis: the remainder is a normal form, 0 exactly when
    ``diff`` is in the ideal they generate.

    Sound: a 0 remainder writes ``diff`` as a combination of relations that hold in every
    activation case at every state and time (off the kinks, a set of measure zero), so
    ``diff`` vanishes there.  Not complete: an identity that needs another relation
    between atoms (exp(u) exp(v) = exp(u + v), H(u) H(v) for related u, v) leaves a
    remainder, which the caller judges by evaluation.

    Returns
    -------
    sympy.Expr
        The remainder, with the atoms written back (``0`` when proved).
    """
    diff = with_heavisides(diff)
    # sines first: in lex order sin²u leads sin²u + cos²u − 1, so sin² is what gets replaced
    cache: dict = {}
    atoms = sorted(_generic_atoms(diff, cache), key=lambda a: not isinstance(a, sp.sin))
    symbols = sorted(diff.free_symbols, key=str)
    fresh = [sp.Dummy(f"atom{i}") for i in range(len(atoms))]
    ring, *gens = poly_ring([*symbols, *fresh], sp.QQ)
    images = {**dict(zip(symbols, gens[: len(symbols)])), **dict(zip(atoms, gens[len(symbols) :]))}
    steps = [a for a in atoms if isinstance(a, sp.Heaviside)]
    # Dividing by a² − a only lowers every positive power of a to a: done monomial by monomial
    # (the same remainder as poly.rem, in one pass instead of one division step per term).
    # The steps H(u) of a kinked objective are lowered on every product as it is formed (their
    # powers are what blows the expansion up); the activations after it (lowering them on the
    # fly takes the rotating egg from 48 s to 64 s, measured back to back).
    idempotent = [ring.gens.index(images[a]) for a in [*activations, *steps] if a in images]
    on_the_fly = [ring.gens.index(images[a]) for a in steps]
    poly = _to_ring(diff, images, ring.one, cache, lambda p: _idempotent_reduced(p, on_the_fly))  # no steps: returned as is
    poly = _idempotent_reduced(poly, idempotent)
    sines = {a.args: images[a] for a in atoms if isinstance(a, sp.sin)}
    pairs = [(ring.gens.index(sines[a.args]), images[a]) for a in atoms if isinstance(a, sp.cos) and a.args in sines]
    rem = _sines_reduced(poly, pairs)
    if not rem:
        return sp.Integer(0)
    return rem.as_expr(*symbols, *fresh).xreplace(dict(zip(fresh, atoms)))


_CLOSE = {"(": ")", "[": "]", "{": "}"}


def shorten_expression(text: str, limit: int = 300) -> str:
    """``text`` (a SymPy string) cut to about ``limit`` characters, parentheses balanced.

    Cut at the last top-level ``+`` or ``−`` before the limit when there is one in its
    second half (``a + b + …``); otherwise at the last operator or comma at any depth,
    with ``…`` and the closing brackets still open there (``sin(x*(y + …))``).
    """
    if len(text) <= limit:
        return text
    stack: list[str] = []
    top = inner = None
    inner_stack: list[str] = []
    for i, ch in enumerate(text[:limit]):
        if ch in _CLOSE:
            stack.append(_CLOSE[ch])
        elif ch in ")]}" and stack:
            stack.pop()
        elif text.startswith((" + ", " - "), i) or ch in ",/" or (ch == "*" and "*" not in (text[i - 1], text[i + 1])):
            if not stack and ch == " ":
                top = i
            inner, inner_stack = (i + 1 if ch == "," else i), list(stack)
    if top is not None and top >= limit // 2:
        return text[:top] + " + …"
    if inner is None:
        inner, inner_stack = limit, stack
    return text[:inner].rstrip() + " …" + "".join(reversed(inner_stack))
