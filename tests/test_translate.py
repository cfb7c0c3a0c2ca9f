"""SymPy to CasADi: every construct, against SymPy's own numeric evaluation."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
import sympy as sp
from swarmshape.codegen import CodegenError, TimeHoisting, to_casadi

a, b, c = sp.symbols("a b c", real=True)


def _eval(expr, point):
    sx = ca.SX.sym("z", 3)
    fn = ca.Function("f", [sx], [to_casadi(expr, {a: sx[0], b: sx[1], c: sx[2]})])
    return np.asarray(fn(point)).ravel()


EXPRESSIONS = [
    a + b * c - 3,
    a / (b**2 + 1) - c / (a**2 + 2),
    a**2 + b**3 + c**4,
    a**7 - b**-3,
    sp.sqrt(a**2 + 1) + (b**2 + 1) ** sp.Rational(3, 2) + (c**2 + 2) ** -0.5,
    sp.sin(a) * sp.cos(b) + sp.tan(c / 4),
    sp.asin(a / 4) + sp.acos(b / 4) + sp.atan(c),
    sp.sinh(a) + sp.cosh(b) + sp.tanh(c),
    sp.exp(a) + sp.log(b**2 + 1),
    sp.atan2(a, b) + sp.atan2(-c, a),
    sp.Abs(a - b) + sp.sign(c),
    sp.Max(a, b, c) + sp.Min(a, 2 * b),
    sp.Heaviside(a, 0) + 2 * sp.Heaviside(b, 1) + 4 * sp.Heaviside(c),
    sp.Piecewise((a, a > b), (b, sp.And(b >= c, c < 1)), (c, sp.Or(sp.Eq(a, 0), sp.Not(c <= 2))), (0, True)),
    sp.Piecewise((1, sp.Ne(a, b)), (2, True)) + sp.pi + sp.E,
    a**b,
]


@pytest.mark.parametrize("expr", EXPRESSIONS, ids=[str(i) for i in range(len(EXPRESSIONS))])
def test_translation_matches_sympy(expr):
    rng = np.random.default_rng(0)
    points = [rng.uniform(-3, 3, size=3) for _ in range(30)]
    points[0][1] = abs(points[0][1]) + 0.1  # keep a**b real at least once
    points += [np.array([0.0, 0.0, 0.0]), np.array([1.0, 1.0, 1.0]), np.array([0.0, 2.0, -1.0])]
    for pt in points:
        want = complex(expr.subs({a: sp.Float(pt[0], 30), b: sp.Float(pt[1], 30), c: sp.Float(pt[2], 30)}).evalf(30))
        if want.imag != 0 or not np.isfinite(want.real):
            continue
        got = _eval(expr, pt)[0]
        assert got == pytest.approx(want.real, rel=1e-12, abs=1e-12), pt


def test_heaviside_and_max_at_zero():
    # H(0, h0) is h0 exactly; max(0, 0) is 0; no NaN.
    assert _eval(sp.Heaviside(a, 0), [0.0, 0, 0])[0] == 0.0
    assert _eval(sp.Heaviside(a, 1), [0.0, 0, 0])[0] == 1.0
    assert _eval(sp.Max(0, a) * b, [0.0, 5.0, 0])[0] == 0.0


def test_matrices():
    sx = ca.SX.sym("z", 3)
    m = to_casadi(sp.Matrix([[a, b], [c, a * b]]), {a: sx[0], b: sx[1], c: sx[2]})
    fn = ca.Function("m", [sx], [m])
    assert np.asarray(fn([1.0, 2.0, 3.0])).tolist() == [[1.0, 2.0], [3.0, 2.0]]


@pytest.mark.parametrize(
    ("expr", "match"),
    [
        (sp.gamma(a), "no CasADi translation for gamma"),
        (sp.floor(a), "no CasADi translation for floor"),
        (sp.besselj(0, a), "no CasADi translation for besselj"),
        (a + sp.Symbol("q"), "free symbol q is not among the declared inputs"),
        (sp.I * a, "no CasADi translation for ImaginaryUnit"),
        (sp.nan * a, "expected a finite real number"),
        (sp.Piecewise((a, a > 0)), "without a final True branch"),
    ],
)
def test_unknown_constructs_are_errors(expr, match):
    sx = ca.SX.sym("z", 3)
    with pytest.raises(CodegenError, match=match):
        to_casadi(expr, {a: sx[0], b: sx[1], c: sx[2]})


def test_time_hoisting_takes_the_largest_terms_of_t_alone():
    # e = a sin t + b cos²t + 3t + k sin(t) a + a b, k a gain (a number in the graph), a, b states.
    # By hand: the largest subexpressions of t (and k) alone are sin t, cos²t, 3t and k sin t (the
    # t-and-k factors of the product k·sin t·a gathered into one); a b has no t and stays.
    t, k = sp.symbols("t k", real=True)
    e = a * sp.sin(t) + b * sp.cos(t) ** 2 + 3 * t + k * sp.sin(t) * a + a * b
    st, sx = ca.SX.sym("t"), ca.SX.sym("z", 2)
    hoist = TimeHoisting({t: st, k: ca.SX(2.5), a: sx[0], b: sx[1]}, t, {k})
    out = hoist(e)
    assert set(hoist.terms) == {sp.sin(t), sp.cos(t) ** 2, 3 * t, k * sp.sin(t)}
    assert not ca.depends_on(out, st)  # t enters through tau alone
    tau = ca.vertcat(*hoist.tau)
    fn = ca.Function("f", [sx, tau], [out])
    rng = np.random.default_rng(1)
    for _ in range(10):
        tv, (av, bv) = rng.uniform(-5, 5), rng.uniform(-3, 3, 2)
        taus = [float(term.subs({t: tv, k: 2.5})) for term in hoist.terms]
        want = av * np.sin(tv) + bv * np.cos(tv) ** 2 + 3 * tv + 2.5 * np.sin(tv) * av + av * bv
        assert float(fn([av, bv], taus)) == pytest.approx(want, rel=1e-13, abs=1e-13)
    # nothing of t alone: nothing hoisted, the plain translation
    plain = TimeHoisting({t: st, k: ca.SX(2.5), a: sx[0], b: sx[1]}, t, {k})
    plain(a * b + k * a)
    assert plain.terms == [] and plain.tau == []
