"""Radial unboundedness (Section 2, (4)): decided by SymPy where it can, sampled overflow-safely otherwise."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import swarmshape.symbolic as S
import sympy as sp
from designs import egg, gains
from swarmshape.symbolic.growth import RHO, definiteness, expression_text, sphere_directions
from swarmshape.symbolic.rays import objective_growth, radial_growth, ray_limit

from swarmshape import verify

X1, X2 = S.body_symbols(2)
Y1, Y2, Y3 = S.body_symbols(3)


def stadium_max() -> S.Region:
    """Stadium of half-length 1 and radius 1, exact and C¹: Max(x1 − 1, 0)² + Max(−x1 − 1, 0)² + x2² − 1 ≤ 0."""
    return S.Region((S.Objective(sp.Max(X1 - 1, 0) ** 2 + sp.Max(-X1 - 1, 0) ** 2 + X2**2 - 1, 2),), "stadium")


def stadium_abs() -> S.Region:
    """The same stadium written with Abs: Max(|x1| − 1, 0)² + x2² − 1 ≤ 0."""
    return S.Region((S.Objective(sp.Max(sp.Abs(X1) - 1, 0) ** 2 + X2**2 - 1, 2),), "stadium-abs")


def cylinder() -> S.Region:
    """Slab x3² − 1 ≤ 0 (objective 1) ∩ tube x1² + x2² − 1 ≤ 0 (objective 2): a cylinder of radius 1, height 2."""
    return S.Region((S.Objective(Y3**2 - 1, 3, label="slab"), S.Objective(Y1**2 + Y2**2 - 1, 3, label="tube")), "cylinder")


def exp_stadium() -> S.Region:
    """Max(x1 − 1, 0)² + x2² e^{2x1/5} − 1 ≤ 0, capped by the half-plane −x1 − 2 ≤ 0.

    Objective 1 tends to −1 along −x1 (Max(−ρ − 1, 0) = 0 and x2 = 0), the half-plane is
    affine: neither is radially unbounded, but their potential is.  Along u ≈ (−0.0087, 1),
    P_G first rises (x2² e^{2x1/5} ≈ ρ²), dips (e^{−0.0035ρ} kills it) and then grows with
    the half-plane (0.0087ρ)²: the old test (value at 10⁶ reach above twice the values at
    10 and 100 reach) read that dip as "not radially unbounded".
    """
    return S.Region(
        (S.Objective(sp.Max(X1 - 1, 0) ** 2 + X2**2 * sp.exp(sp.Rational(2, 5) * X1) - 1, 2), S.Objective(-X1 - 2, 2))
    )


@pytest.mark.parametrize("region", [S.circle(1.5), S.ellipse(2.0, 1.0, angle=0.4), S.ring(), S.crescent()], ids=str)
def test_builtin_quadratics_are_proved_unbounded_objective_by_objective(region):
    # Every objective is ±‖Δx‖² (or an ellipse's positive definite form) plus lower terms: its
    # leading form is definite, so |f_l| → ∞ uniformly; the outer one → +∞ carries P_G.
    geo = S.geometry(region)
    assert geo.objective_unbounded == (True,) * len(region)
    assert all(g.proved and "definite" in g.how for g in geo.objective_growth)
    assert geo.potential_growth.proved and geo.potential_unbounded
    assert "proved by SymPy" in geo.summary()


@pytest.mark.parametrize("region", [S.ring(), S.crescent()], ids=str)
def test_inner_circle_tends_to_minus_infinity_and_still_counts(region):
    # r² − ‖Δx‖² → −∞: |f| → ∞ as the paper requires, though max(0, f) = 0 far out.
    signs = [g.sign for g in S.geometry(region).objective_growth]
    assert sorted(signs) == [-1, 1]


def test_egg_is_unbounded_without_overflow_warnings():
    # x1²/1.8² + x2² e^{0.4 x1} − 1: along x1 > 0 the exponential overflows a float (e^{0.4·1.8e6});
    # that must read as growth.  Along −x1 the x1² term wins, along ±x2 it is x2².
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        geo = S.geometry(egg())
    assert geo.objective_unbounded == (True,) and geo.potential_unbounded
    assert "8 of the 8 axis and diagonal directions" in geo.objective_growth[0].how
    assert "sampled along" in geo.potential_growth.how


@pytest.mark.parametrize("region", [stadium_max(), stadium_abs()], ids=["max", "abs"])
def test_stadium_with_max_is_unbounded(region):
    # Along ±x1 the Max branch x1 ∓ 1 wins for ρ > 1: (ρ − 1)² → ∞; along ±x2 it is ρ² − 1.
    geo = S.geometry(region)
    assert geo.objective_unbounded == (True,) and geo.potential_unbounded
    assert "SymPy finds |f_l| -> inf along 8 of the 8" in geo.objective_growth[0].how


def test_dipping_potential_is_read_as_unbounded():
    geo = S.geometry(exp_stadium())
    first, second = geo.objective_growth
    assert not first.unbounded and first.proved and "-1 along the -x1 direction" in first.how
    assert not second.unbounded and second.where_bounded() == "the x2 axis"  # −x1 − 2 is constant along x2
    assert geo.potential_unbounded


def test_cylinder_tube_bounded_along_its_axis_but_the_potential_is_not():
    geo = S.geometry(cylinder())
    slab, tube = geo.objective_growth
    # Tube: x1² + x2² − 1 = −1 along ±x3 (a zero eigenvalue of diag(1, 1, 0)).
    assert not tube.unbounded and tube.proved and tube.where_bounded() == "the x3 axis"
    # Slab: x3² − 1 = −1 along ±x1 and ±x2.
    assert not slab.unbounded and slab.where_bounded() == "the x1 axis and the x2 axis"
    # Their sum x1² + x2² + x3² − 2 is positive definite and max_l f_l ≥ the mean: P_G → ∞.
    assert geo.potential_unbounded and geo.potential_growth.proved
    text = geo.summary()
    assert "objective 2 stays bounded along the x3 axis" in text
    assert "objective 1 stays bounded along the x1 axis and the x2 axis" in text
    assert "summed potential radially unbounded: yes (proved by SymPy" in text


def test_half_plane_alone_is_not_radially_unbounded():
    # x1 − 1 is constant along x2: not radially unbounded, nor is its potential (0 for x1 < 1).
    (g,), pot = radial_growth(S.half_plane((1.0, 0.0), 1.0))
    assert not g.unbounded and g.proved and g.where_bounded() == "the x2 axis"
    assert not pot.unbounded
    with pytest.raises(S.RegionError, match="bounded region"):
        S.geometry(S.half_plane())


def test_an_infinite_3d_tube_is_refused_and_its_potential_is_proved_bounded():
    # x1² + x2² − 1 in 3D is not bounded, though sampling alone reads it as bounded within 263
    # and its potential as radially unbounded: rays at angle θ from the x3 axis exit at 1/sin θ and see
    # P_G grow like ρ⁴ sin⁴θ, so no sampled ray shows the axis, along which f = −1 for ever.
    x1, x2, x3 = S.body_symbols(3)
    tube = S.Region((S.Objective(x1**2 + x2**2 - 1, 3),), "tube")
    _, pot = radial_growth(tube)
    assert not pot.unbounded and pot.proved and pot.where_bounded() == "the x3 axis", pot.how
    assert "every objective stays bounded along the x3 axis" in pot.how
    with pytest.raises(
        S.RegionError, match=r"bounded region, got one that extends beyond 1e\+06 along direction \[0.0, 0.0, -?1.0\]"
    ):
        S.geometry(tube)
    # tilted: (x1 − x3)² + x2² − 1 is constant along (1, 0, 1)/√2, off every sampled axis
    tilted = S.Region((S.Objective((x1 - x3) ** 2 + x2**2 - 1, 3),), "tilted")
    with pytest.raises(S.RegionError, match=r"extends beyond 1e\+06 along direction \[-?0.7071, 0.0, -?0.7071\]"):
        S.geometry(tilted)
    # closed by a slab it is bounded (test_cylinder_...): the slab is not bounded along x3
    assert S.geometry(tube & S.Region((S.Objective(x3**2 - 1, 3),), "slab")).potential_unbounded


def test_an_objective_with_no_real_value_far_out_is_said_so_not_bounded():
    # x1² + x2² − log(x1 + 1) − 1 has no real value for x1 < −1, and the rays there are not
    # ones along which f and P_G "stay bounded"; SymPy's limit of log(1 − ρ) along −x1 is oo
    # (of a complex value), not |f| -> inf.
    region = S.Region((S.Objective(X1**2 + X2**2 - sp.log(X1 + 1) - 1, 2),), "logwell")
    (g,), pot = radial_growth(region, centre=(0.366, 0.0))
    assert g.undefined and not g.unbounded and pot.undefined and not pot.unbounded
    # the rays with x1 → −∞ (none other): the 720 angles are 2πk/720, and those with
    # cos < 0 are k = 181..539, 359 of them (k = 180 and 540 are ±x2, where x1 rounds to 0)
    assert all(u[0] < 0 for u in g.bounded_along) and len(g.bounded_along) == 359
    assert "f_l has no real value far along 359 of them" in g.how
    # of the 8 axis and diagonal directions the 3 with u1 < 0 have no real value: not counted
    assert "SymPy finds |f_l| -> inf along 5 of the 8 axis and diagonal directions" in g.how
    assert "P_G has no value far along" in pot.how and "stays bounded" not in pot.how
    geo = S.geometry(region)
    assert geo.bounded_objectives()[0].startswith("objective 1 has no real value far along")


def test_polygon_edges_each_bounded_along_their_edge_their_sum_not():
    geo = S.geometry(S.square(2.0))
    # Edges of the axis-aligned square: ±x2 − 1 constant along x1, ±x1 − 1 constant along x2.
    assert [g.where_bounded() for g in geo.objective_growth] == ["the x1 axis", "the x2 axis"] * 2
    assert geo.potential_unbounded and not geo.potential_growth.proved
    assert "not every |f_l| -> inf: objective 1 stays bounded along the x1 axis" in geo.summary()


def test_bounded_objective_is_sampled_bounded_everywhere():
    # tanh(‖x‖²) − 1/2 → 1/2 on every ray: SymPy's fast paths do not treat tanh, sampling does.
    (g,), pot = radial_growth(S.Region((S.Objective(sp.tanh(X1**2 + X2**2) - sp.Rational(1, 2), 2),)))
    assert not g.unbounded and not g.proved and len(g.bounded_along) == 720
    assert not pot.unbounded


def test_odd_degree_and_indefinite_polynomials_are_proved_not_unbounded():
    dirs = sphere_directions(2, 72)
    # x1³ + x2²: f_3 = x1³ is odd, so f takes both signs on every large circle.
    g = objective_growth(S.Objective(X1**3 + X2**2 - 1, 2), dirs, 1.0)
    assert not g.unbounded and g.proved and "odd degree 3" in g.how
    # x1² − x2² takes both signs (eigenvalues ±1).
    g = objective_growth(S.Objective(X1**2 - X2**2 - 1, 2), dirs, 1.0)
    assert not g.unbounded and g.proved and "both signs" in g.how


def test_definiteness_of_forms():
    def form(e, z):
        return sp.Poly(e, *z)

    # t⁴ − t² + 1 has no real root (discriminant of s² − s + 1 is −3): positive definite, exactly.
    assert definiteness(form(X1**4 - X1**2 * X2**2 + X2**4, (X1, X2)))[:2] == ("positive", True)
    # t⁴ − 3t² + 1 has real roots (t² = (3 ± √5)/2), of multiplicity 1: indefinite.
    assert definiteness(form(X1**4 - 3 * X1**2 * X2**2 + X2**4, (X1, X2)))[:2] == ("indefinite", True)
    # x1⁴ is zero along x2: semidefinite (x1⁴ + x2² is left to the limits and sampling).
    assert definiteness(form(X1**4, (X1, X2)))[0] == "semidefinite"
    # ‖x‖⁴ in 3D expands to even powers with positive coefficients and every x_i⁴: exact.
    assert definiteness(form(sp.expand((Y1**2 + Y2**2 + Y3**2) ** 2), (Y1, Y2, Y3)))[:2] == ("positive", True)
    # With a, b, c = x1², x2², x3²: a² + b² + c² − ab − bc = ½(a − b)² + ½(b − c)² + ½(a² + c²) > 0 off 0,
    # but the form has negative coefficients, so it is only sampled on the sphere.
    kind, exact, how = definiteness(form(Y1**4 + Y2**4 + Y3**4 - Y1**2 * Y2**2 - Y2**2 * Y3**2, (Y1, Y2, Y3)))
    assert (kind, exact) == ("positive", False) and "sampled" in how


def test_semidefinite_quartic_falls_back_to_limits_and_sampling():
    # x1⁴ + x2² − 1: leading form x1⁴ vanishes along x2, but x2² grows there.
    g = objective_growth(S.Objective(X1**4 + X2**2 - 1, 2), sphere_directions(2, 360), 1.0)
    assert g.unbounded and not g.proved and "8 of the 8" in g.how


@pytest.mark.parametrize(
    ("expr", "limit"),
    [
        (sp.Max(RHO - 1, 0) ** 2, sp.oo),  # the branch ρ − 1 wins for ρ > 1
        (sp.Max(-RHO - 1, 0) ** 2 - 1, -1),  # the branch 0 wins
        (RHO**2 * sp.exp(-RHO / 100) - 1, -1),  # e^{−ρ/100} beats ρ²
        (RHO**2 * sp.exp(RHO / 100) - sp.exp(RHO / 50), -sp.oo),  # e^{ρ/50} beats ρ² e^{ρ/100}
        (sp.Abs(1 - RHO) * sp.exp(RHO) - RHO * sp.exp(RHO), -sp.oo),  # |1 − ρ| = ρ − 1, so the sum is −e^ρ
        (sp.log(1 + RHO**2), sp.oo),  # not a sum of c ρ^k e^q: sympy.limit
        (sp.Heaviside(RHO - 3) * RHO, sp.oo),
    ],
)
def test_ray_limit(expr, limit):
    assert ray_limit(expr) == limit


def test_ray_limit_leaves_other_functions_to_sampling():
    assert ray_limit(sp.tanh(RHO**2)) is None


def _context(region: S.Region) -> verify.Context:
    return verify.Context(name="t", controller=S.derive(region), gains=gains(), count=20, alpha=np.full(20, 70.0), states=10)


def test_objective_conditions_fails_when_the_potential_is_bounded_and_passes_on_the_cylinder():
    bounded = S.Region((S.Objective(sp.tanh(X1**2 + X2**2) - sp.Rational(1, 2), 2),))
    (c,) = verify.run_checks(_context(bounded), only=["objective_conditions"])
    assert c.status == "failed" and "P_G is not radially unbounded (sampled" in c.detail
    (c,) = verify.run_checks(_context(cylinder()), only=["objective_conditions"])
    assert c.status == "passed", c.detail
    assert "objective 2 stays bounded along the x3 axis" in c.detail and "P_G is radially unbounded (proved" in c.detail


def test_a_decimal_constant_made_exact_is_reported_as_a_decimal():
    # c = 0.8660254037844386 (√3/2 as a float) made exact gives the leading term
    # "43749999999999997975071387929249*x1**2/100000000000000000000000000000000"; the report
    # shows it to 6 digits, 0.4375, as the user's decimals give it. Short rationals stay exact.
    q = sp.Rational(43749999999999997975071387929249, 10**32)
    assert expression_text(q * X1**2 + X2**2) == "0.4375*x1**2 + x2**2"
    assert expression_text(sp.Rational(1, 3) * X1**2 - 2 * X2) == str(sp.Rational(1, 3) * X1**2 - 2 * X2)
    c = 0.8660254037844386
    (growth,), _ = radial_growth(S.Region((S.Objective(sp.Rational(c * c / 3) * X1**2 + X2**2 - 1, 2),)))  # 0.2499..97
    assert growth.unbounded and "the leading term 0.25*x1**2 + x2**2 is positive definite" in growth.how, growth.how
