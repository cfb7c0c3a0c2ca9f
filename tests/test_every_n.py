"""V̇ − (29) at N = 3 is V̇ − (29) for every N: the structure check of verify/every_n.py.

The check passes on the shipped designs and fails, naming the term, on designs made to
couple more than three robots: a per-robot term of degree 3 in Δρ_i (a product of three pair
terms couples four robots), a term that is not polynomial in Δρ_i, a pair term in a third
robot's symbols.  The per-robot remainder it analyses, summed over five robots as
docs/theory.md §6 says, is V̇ − (29) as the compiled backend computes it.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import pytest
import swarmshape.symbolic as S
import sympy as sp
from designs import gains
from hypothesis import given, settings
from hypothesis import strategies as st
from swarmshape.verify.checks import VdotEvaluator, random_state
from swarmshape.verify.checks.identities import symbolic_difference
from swarmshape.verify.every_n import structure
from swarmshape.verify.remainder import judge_remainder

from swarmshape import load_scenario, verify

EXAMPLES = __import__("pathlib").Path(__file__).resolve().parents[1] / "examples"
EPS = sp.Rational(1, 7)


def ctx_for(ctrl: S.Controller, **kw) -> verify.Context:
    return verify.Context(
        name="test", controller=ctrl, gains=gains(), count=20, alpha=np.full(20, 70.0), states=30, robots=12, **kw
    )


def _symbolic(ctrl: S.Controller, robots: tuple[int, ...]) -> verify.Check:
    (c,) = verify.run_checks(ctx_for(ctrl, symbolic_robots=robots), only=["symbolic_vdot_identity"])
    return c


def _cubic(c: S.Controller) -> S.Controller:
    """The design with ε ρ_1 ‖Δρ_i‖² added to V_i and its time derivative (with Δρ̇_i) to (29)_i.

    V̇ − (29) is unchanged for every N (Δρ̇_i is the true dΔρ_i/dt), so N = 2 and 3 are still
    proved (measured: all 64 cases of N = 3); but V_i and (29)_i each couple four robots (Δρ_ij Δρ_ik Δρ_il), which a proof at
    N = 3 cannot see in general: the structure check must not claim every N.
    """
    L = c.layered
    (r1, r2), (d1, d2) = c.rho, c.rho_dot
    V = L.V + EPS * r1 * (r1**2 + r2**2)
    Vdot = L.Vdot + EPS * (d1 * (r1**2 + r2**2) + 2 * r1 * (r1 * d1 + r2 * d2))
    return replace(c, layered=replace(L, V=V, Vdot=Vdot))


@pytest.mark.parametrize(
    "name",
    ["paper-circle", "paper-ring", str(EXAMPLES / "egg.toml"), str(EXAMPLES / "ball3d.toml")],
    ids=lambda s: s.rsplit("/")[-1],
)
def test_structure_holds_on_the_shipped_designs(name):
    c = load_scenario(name).setup().controller
    start = time.process_time()
    shape = structure(c)
    spent = time.process_time() - start
    assert shape.holds and shape.degree == 2 and not shape.reason, shape.reason
    assert spent < 5.0, spent


@pytest.mark.parametrize(
    "kw",
    [{"bounds": {"M": (0.2, 5.0)}}, {"pair_potential": "barrier"}, {"model": S.added_mass(2)}],
    ids=["bounds", "barrier", "added-mass"],
)
def test_structure_holds_with_projection_barrier_and_a_state_dependent_mass(kw):
    shape = structure(S.derive(S.circle(), **kw))
    assert shape.holds and shape.degree == 2, shape.reason
    if "bounds" in kw:  # the projection's steps H(τ_k) depend on Δρ̇_i: robot i's 0/1 symbols
        assert len(shape.steps) == 2 and all(isinstance(h, sp.Heaviside) for h in shape.steps.values())


def test_symbolic_identity_says_proved_for_every_n_on_the_circle():
    c = _symbolic(S.derive(S.circle()), (2, 3))
    assert c.status == "passed" and "N = 3: all 64 activation cases proved" in c.detail, c.detail
    assert "; proved for every N: robot i's V̇ − (29) is of degree 2 in Δρ_i, Δρ̇_i" in c.detail, c.detail
    assert c.data["every_n"] is True


def test_symbolic_identity_at_n_2_alone_does_not_claim_every_n():
    c = _symbolic(S.derive(S.circle()), (2,))
    assert c.status == "passed" and "proved for N = 2 only: the design's terms are sums over at most three robots" in c.detail
    assert "proved for every N" not in c.detail and c.data["every_n"] is False


def test_a_per_robot_term_cubic_in_rho_is_proved_for_the_sizes_run_only():
    c = _symbolic(_cubic(S.derive(S.circle())), (2,))
    assert c.status == "passed" and "N = 2: all 8 activation cases proved" in c.detail, c.detail
    assert (
        "; proved for N = 2 only, not for every N: robot i's V̇ − (29) is of degree 3 in Δρ_i, Δρ̇_i and dΔρ_i/dt "
        "(its third derivative is not 0; V_i (23) is of degree 3 in them): a product of three pair terms" in c.detail
    ), c.detail
    assert "proved for every N" not in c.detail and c.data["every_n"] is False


def test_a_pair_term_in_a_third_robots_symbols_is_named():
    c = S.derive(S.circle())
    (xk, _), _ = S.model.robot_symbols(2, "k")
    p = c.pair
    bad = replace(c, pair=replace(p, force=p.force + EPS * xk * p.grad_g))
    shape = structure(bad)
    assert not shape.holds and shape.reason.startswith("the pair term Δρ_ij (12) has x_k1, neither robot i's nor robot j's")
    c2 = _symbolic(bad, (2,))
    assert "proved for every N" not in c2.detail and c2.data["every_n"] is False


def test_a_robot_term_in_another_robots_symbols_is_named():
    c = S.derive(S.circle())
    (xj, _), _ = S.model.robot_symbols(2, "j")
    bad = replace(c, layered=replace(c.layered, V=c.layered.V + EPS * xj * c.rho[0]))
    shape = structure(bad)
    assert not shape.holds and shape.reason.startswith("robot i's V_i (23) has x_j1, none of robot i's inputs")


def test_a_term_not_polynomial_in_rho_is_named():
    c = S.derive(S.circle())
    bad = replace(c, layered=replace(c.layered, Vdot=c.layered.Vdot + EPS * sp.sin(c.rho[0])))
    shape = structure(bad)
    assert not shape.holds and "is not a polynomial in Δρ_i, Δρ̇_i: it has sin(rho_i1)" in shape.reason, shape.reason


CIRCLE = S.derive(S.circle())


@settings(max_examples=8, deadline=None)
@given(st.lists(st.integers(0, 2), min_size=4, max_size=4), st.integers(1, 5))
def test_a_monomial_in_rho_added_to_29_keeps_the_structure_iff_of_degree_at_most_2(powers, k):
    """ε k Δρ_i1^a Δρ_i2^b Δρ̇_i1^c Δρ̇_i2^d added to (29)_i: W_i is of degree max(2, a + b + c + d)."""
    z = [*CIRCLE.rho, *CIRCLE.rho_dot]
    term = EPS * k * sp.Mul(*(s**e for s, e in zip(z, powers)))
    shape = structure(replace(CIRCLE, layered=replace(CIRCLE.layered, Vdot=CIRCLE.layered.Vdot + term)))
    d = sum(powers)
    assert shape.holds == (d <= 2), (powers, shape.reason)
    assert shape.degree == max(2, d)
    if d > 2:
        assert "(29)_i is of degree" in shape.reason and "couples four robots" in shape.reason


def _assembled(ctx: verify.Context, t, X, V, H, alpha, theta) -> float:
    """Σ_i W_i(robot i, Σ_j Δρ_ij, Σ_j Δρ̇_ij, Σ_j dΔρ_ij/dt) + γ k_p Σ_{i<j} dQ_ij/dt, over every pair."""
    c = ctx.controller
    values = c.values(ctx.gains)
    shape = structure(c)
    W = shape.remainder.xreplace(values)
    args = [c.t, *c.x, *c.v, *c.theta_hat, *c.rho, *c.rho_dot, *shape.sigma, c.alpha, *c.theta]
    w = sp.lambdify([*args, *shape.steps], W, "numpy")
    steps = [sp.lambdify(args, h.xreplace(values), "numpy") for h in shape.steps.values()]
    p = c.pair
    pin = [*p.xi, *p.xj, *p.vi, *p.vj]
    F = p.force.xreplace(values)
    true = F.jacobian(p.xi) * p.vi + F.jacobian(p.xj) * p.vj
    Q = (values[c.gamma] * values[c.kp] * p.potential).xreplace(values)
    Qdot = (sp.Matrix([Q]).jacobian(p.xi) * p.vi + sp.Matrix([Q]).jacobian(p.xj) * p.vj)[0]
    pair = sp.lambdify(pin, [F, p.force_dot.xreplace(values), true, Qdot], "numpy")
    N, n = X.shape
    z = np.zeros((N, 3, n))
    total = 0.0
    for i in range(N):
        for j in range(N):
            if i != j:
                f, fd, tr, qd = pair(*X[i], *X[j], *V[i], *V[j])
                z[i] += [np.ravel(f), np.ravel(fd), np.ravel(tr)]
                total += 0.5 * float(qd)
    for i in range(N):
        a = [t, *X[i], *V[i], *H[i], *z[i].ravel(), alpha[i], *theta[i]]
        total += float(w(*a, *(float(h(*a)) for h in steps)))
    return total


def test_the_remainder_summed_over_five_robots_is_the_backends_and_zero():
    """At N = 5 (four neighbours: products of three pair terms are there) the per-robot remainder
    the check analyses, summed as docs/theory.md §6 says, is V̇ − (29) of the compiled backend, ~0."""
    ctx = ctx_for(CIRCLE)
    ev = VdotEvaluator(ctx)
    rng = np.random.default_rng(5)
    for spread in (0.25, 0.8, 0.25):
        t, X, V, H, alpha, theta, pi, pj = random_state(ctx, rng, 5, spread)
        X[1:] = X[0] + rng.normal(scale=0.5 * ctx.gains.r, size=(4, 2))  # robot 0 closer than r to the four others
        pi, pj = np.nonzero(~np.eye(5, dtype=bool))
        dV, closed, _ = ev(t, X, V, H, alpha, theta, pi, pj)
        mine = _assembled(ctx, t, X, V, H, alpha, theta)
        assert abs(mine - (dV - closed)) <= 1e-11 * ev.magnitude, (mine, dV - closed, ev.magnitude)
        assert abs(mine) <= 1e-11 * ev.magnitude


def test_the_symbolic_remainder_of_four_robots_is_zero_at_random_rational_points():
    """verify's own N = 4 difference (not proved there: too many cases) is exactly 0 at random exact points."""
    diff, acts = symbolic_difference(ctx_for(CIRCLE), 4)
    rng = np.random.default_rng(4)
    case = dict(zip(acts, rng.integers(0, 2, size=len(acts)).tolist()))
    case.update({a: 1 for a in acts if str(a).startswith("b0_")})  # robot 0 with three neighbours
    judged = judge_remainder(diff.xreplace(case), rng, points=2)  # sin t of the path: at 50 digits
    assert not judged.nonzero and judged.points == 2 and judged.relative < 1e-40, judged.describe()
