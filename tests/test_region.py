"""Regions: built-in shapes, intersection, and the definition-time checks (Section 2)."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
import swarmshape.symbolic as S
import sympy as sp

X1, X2 = S.body_symbols(2)


def test_circle_objective_is_36():
    reg = S.circle(1.5, k=2.0)
    (obj,) = reg.objectives
    assert sp.expand(obj.expr - (X1**2 + X2**2 - sp.Rational(9, 4))) == 0
    assert obj.k == 2.0 and obj.offset == (0.0, 0.0)


def test_ring_objectives_are_3():
    f1, f2 = S.ring(0.8, 1.7).objectives
    assert sp.expand(f1.expr - (sp.Rational(16, 25) - X1**2 - X2**2)) == 0
    assert sp.expand(f2.expr - (X1**2 + X2**2 - sp.Rational(289, 100))) == 0


def test_crescent_offsets_second_centre():
    _outer, inner = S.crescent().objectives
    assert inner.offset == (-0.8, -0.8)
    assert sp.expand(inner.expr - (sp.Rational(121, 100) - X1**2 - X2**2)) == 0


def test_intersection_concatenates():
    reg = S.circle() & S.half_plane((1.0, 0.0), 0.5)
    assert len(reg) == 2 and reg.dimension == 2
    with pytest.raises(S.RegionError, match="one dimension"):
        _ = S.circle() & S.ball()


def test_polygon_orientation_and_convexity():
    ccw = S.polygon([(0, 0), (1, 0), (0, 1)])
    cw = S.polygon([(0, 0), (0, 1), (1, 0)])
    # The point (0.2, 0.2) is inside both: every edge objective is negative there.
    for reg in (ccw, cw):
        assert all(float(o.expr.subs({X1: 0.2, X2: 0.2})) < 0 for o in reg.objectives)
        assert any(float(o.expr.subs({X1: 2, X2: 2})) > 0 for o in reg.objectives)
    # a reflex vertex at (1, 0.2): one smooth objective, negative inside (0.7, 0.5), positive in the notch (1.5, 1)
    (dart,) = S.polygon([(0, 0), (2, 0), (1, 0.2), (1, 2)]).objectives
    assert float(dart.expr.subs({X1: 0.7, X2: 0.5})) < 0 < float(dart.expr.subs({X1: 1.5, X2: 1}))
    with pytest.raises(S.RegionError, match="at least 3 vertices"):
        S.polygon([(0, 0), (1, 0)])
    with pytest.raises(S.RegionError, match=r"polygon.vertices\[1\]: expected 2 numbers"):
        S.polygon([(0, 0), (1, 0, 0), (0, 1)])


@pytest.mark.parametrize(
    ("build", "kwargs", "match"),
    [
        (S.circle, {"radius": -1}, "circle.radius: expected a finite number > 0"),
        (S.circle, {"radius": float("nan")}, "circle.radius"),
        (S.ring, {"inner": 2.0, "outer": 1.0}, "ring.inner: expected a number < ring.outer"),
        (S.superellipse, {"p": 1.0}, r"superellipse.p: expected a number > 1"),
        (S.half_plane, {"normal": (0.0, 0.0)}, "non-zero vector"),
        (S.circle, {"k": 0}, "objective.k"),
        (S.circle, {"center": (0.0, 0.0, 1.0)}, "circle.center: expected 2 numbers"),
    ],
)
def test_bad_shape_parameters(build, kwargs, match):
    with pytest.raises(S.RegionError, match=match):
        build(**kwargs)


def test_a_gain_may_be_any_real_number_sympy_and_numpy_alike():
    # k = sp.Rational(1, 10) is a finite number > 0, as 1/10 is.  SymPy's and numpy's real numbers are numbers; a symbol, an imaginary or an infinite one is not.
    f = 1 - X1**2 - X2**2
    assert S.Objective(f, 2, k=sp.Rational(1, 10)).k == 0.1 and S.Objective(f, 2, k=sp.sqrt(2)).k == 2**0.5
    assert S.Objective(f, 2, k=np.float32(0.5)).k == 0.5 and S.circle(radius=sp.Rational(3, 2)) == S.circle(1.5)
    for bad, shown in [(sp.Rational(-1, 10), "-1/10"), (X1, "the Symbol x1"), (sp.I, "the ImaginaryUnit I"), (sp.oo, "oo")]:
        with pytest.raises(S.RegionError, match=rf"objective\.k: expected a finite number > 0, got {re.escape(shown)}$"):
            S.Objective(f, 2, k=bad)


def test_objective_refuses_foreign_symbols():
    with pytest.raises(S.RegionError, match="time dependence goes in the path"):
        S.Objective(X1**2 + S.TIME, 2)
    with pytest.raises(S.RegionError, match="constant"):
        S.Objective(sp.Integer(3), 2)
    with pytest.raises(S.RegionError, match="offset: expected 2 numbers"):
        S.Objective(X1**2 + X2**2 - 1, 2, offset=(1.0,))


@pytest.mark.parametrize(
    ("region", "area"),
    [
        (S.circle(1.5), math.pi * 1.5**2),
        (S.ring(0.8, 1.7), math.pi * (1.7**2 - 0.8**2)),
        (S.square(2.5), 2.5**2),
        (S.ellipse(2.0, 1.0, angle=0.4), math.pi * 2.0),
        (S.triangle(1.5), 3 * math.sqrt(3) / 4 * 1.5**2),  # equilateral: side = R√3
        (S.ball(1.0), 4 / 3 * math.pi),
    ],
)
def test_geometry_area_matches_closed_form(region, area):
    geo = S.geometry(region)
    # Monte Carlo with 200,000 samples in the bounding box: relative error ~ 1/sqrt(n p) < 1 %.
    assert geo.area == pytest.approx(area, rel=0.03)
    assert geo.interior_margin > 0
    assert geo.potential_unbounded


def test_crescent_area():
    # Disk of radius 1.75 minus the part of the disk of radius 1.1 centred at (-0.8, -0.8)
    # that lies inside it.  Lens area by the two-circle intersection formula.
    R, r, d = 1.75, 1.1, math.hypot(0.8, 0.8)
    lens = (
        r**2 * math.acos((d**2 + r**2 - R**2) / (2 * d * r))
        + R**2 * math.acos((d**2 + R**2 - r**2) / (2 * d * R))
        - 0.5 * math.sqrt((-d + r + R) * (d + r - R) * (d - r + R) * (d + r + R))
    )
    assert S.geometry(S.crescent()).area == pytest.approx(math.pi * R**2 - lens, rel=0.03)


def test_polygon_edges_not_each_radially_unbounded_but_their_sum_is():
    geo = S.geometry(S.square(2.0))
    assert geo.objective_unbounded == (False, False, False, False)
    assert geo.potential_unbounded
    assert "not every |f_l| -> inf" in geo.summary()


def test_bounded_f_violates_radial_unboundedness():
    # tanh(‖x‖²) - 1/2 <= 0 is a disk, but |f| stays below 1: the paper's premise fails.
    geo = S.geometry(S.Region((S.Objective(sp.tanh(X1**2 + X2**2) - sp.Rational(1, 2), 2),)))
    assert geo.objective_unbounded == (False,)
    assert not geo.potential_unbounded


def test_empty_region_is_refused():
    with pytest.raises(S.RegionError, match="non-empty interior"):
        S.geometry(S.Region((S.Objective(X1**2 + 1, 2),)))
    with pytest.raises(S.RegionError, match="non-empty interior"):
        S.geometry(S.circle(1.0) & S.Region((S.Objective(4 - X1**2 - X2**2, 2),)))


def test_unbounded_regions_are_refused():
    with pytest.raises(S.RegionError, match="bounded region"):
        S.geometry(S.half_plane())
    # A half-strip along a direction that is not on the sampling grid.
    th = 0.123
    c, s = math.cos(th), math.sin(th)
    u, w = c * X1 + s * X2, -s * X1 + c * X2
    strip = S.Region((S.Objective(w - 1, 2), S.Objective(-w - 1, 2), S.Objective(-u, 2)))
    with pytest.raises(S.RegionError, match="bounded region"):
        S.geometry(strip)


def test_smoothness_kink_outside_is_refused():
    reg = S.Region((S.Objective(sp.Abs(X1) + X2**2 - 1, 2),))
    with pytest.raises(S.RegionError, match=r"objective\[1\].expr: expected continuous first partials"):
        S.check_smoothness(reg)


def test_smoothness_masked_kink_warns():
    # ‖x‖ - 1: the gradient x/‖x‖ is discontinuous only at the origin, where f < 0.
    reg = S.Region((S.Objective(sp.sqrt(X1**2 + X2**2) - 1, 2),))
    with pytest.warns(S.RegionWarning, match="masks it"):
        S.check_smoothness(reg)


@pytest.mark.parametrize("region", [S.superellipse(p=3.0), S.superellipse(p=4.0), S.circle(), S.crescent(), S.square()])
def test_smooth_shapes_pass(region, recwarn):
    S.check_smoothness(region)
    assert not [w for w in recwarn if issubclass(w.category, S.RegionWarning)]


def test_smoothness_min_max_kink():
    reg = S.Region((S.Objective(sp.Max(X1**2 + X2**2 - 1, X1), 2),))
    with pytest.raises(S.RegionError, match="continuous first partials"):
        S.check_smoothness(reg)


def test_every_builtin_shape_is_nonempty_bounded_and_smooth():
    for shape in S.SHAPES.values():
        reg = shape.build(**shape.parameters)
        assert reg.dimension == shape.dimension
        S.check_smoothness(reg)
        if shape.name != "half-plane":
            geo = S.geometry(reg)
            assert np.isfinite(geo.bounding_radius) and geo.potential_unbounded


def test_a_listed_shape_is_called_like_its_function():
    # The README calls the entries of symbolic.SHAPES functions: SHAPES["ellipse"](...) is a
    # call, not "'Shape' object is not callable".
    assert S.SHAPES["ellipse"](a=3.0, b=1.0) == S.ellipse(a=3.0, b=1.0)
    assert S.SHAPES["circle"](2.0) == S.circle(2.0)


def test_far_extent_of_thin_and_dipping_regions():
    # The fine ring (width 1 cm, radius 4.78) seen from a point in its wall: rays leave the
    # wall at once and re-enter 9.5 m away; the bound must be the far crossing.
    assert 9.4 < S.geometry(S.ring(4.77, 4.78)).bounding_radius < 9.7
    # The egg x1²/1.8² + x2² e^{0.4 x1} ≤ 1: P dips far out along x2 but never re-enters.
    egg = S.Region((S.Objective(X1**2 / sp.Rational(81, 25) + X2**2 * sp.exp(sp.Rational(2, 5) * X1) - 1, 2),))
    assert 1.7 < S.geometry(egg).bounding_radius < 2.0


def test_a_kink_on_the_boundary_itself_is_said_to_be_there():
    # Max(f, f/2), f = ‖x‖² − 1, kinks where f = 0 exactly (f − f/2 = f/2 = 0).
    # P(max(0, f)) is C¹ there (P′(0) = 0), but symbolic_vdot_identity, taking its step H(f/2)
    # and max(0, f) as independent, calls it failed (8 of 8 cases): it is refused, and the
    # message says the kink is the boundary itself.
    f = X1**2 + X2**2 - 1
    with pytest.raises(S.RegionError, match=r"jumps across the kink of Max\(.*\(f = 0, on the boundary f = 0 itself"):
        S.check_smoothness(S.Region((S.Objective(sp.Max(f, f / 2), 2),)))


@pytest.mark.parametrize("seed", range(6))
def test_a_kink_set_that_leaves_the_region_is_refused_whatever_the_sample(seed):
    # A disc cut by a chord, Max(x1 + x2 − 1, ‖x‖² − 1), has its kink set on
    # the circle x1² + x2² = x1 + x2 (where the two pieces are equal), which runs outside the
    # region: at (1, 1) both pieces are 1 > 0, so Δξ = f∇f jumps there. It is refused even
    # where the first sampled kink point falls inside (seeds 0, 2, 3, 6 of 8), not "masked".
    from swarmshape.symbolic.checks import smoothness_issues

    obj = S.Objective(sp.Max(X1 + X2 - 1, X1**2 + X2**2 - 1), 2)
    (issue,) = smoothness_issues(obj, seed=seed)
    assert not issue.masked
    p = issue.point  # on the kink set, outside the region
    assert abs(p[0] ** 2 + p[1] ** 2 - p[0] - p[1]) < 1e-9 and p[0] + p[1] - 1 > 0
    with pytest.raises(S.RegionError, match="continuous first partials"):
        S.check_smoothness(S.Region((obj,)))


def test_an_unbounded_gradient_is_said_to_be_unbounded():
    # Abs(x1)**0.7 + x2² − 1 is not "jumps by 0.985 (relative)", a finite jump.
    # Its gradient (0.7 |x1|^-0.3 sign(x1), 2 x2) grows without bound towards x1 = 0: at a distance
    # of at most δ from it |∇f| >= 0.7 δ^-0.3 (11.09 at δ = 1e-4), and from 1e-4 to 1e-6 it
    # grows by 100^0.3 = 3.98 where the x1 part dominates (less the x2 part's share).
    from swarmshape.symbolic.checks import smoothness_issues

    issues = smoothness_issues(S.Objective(sp.Abs(X1) ** sp.Rational(7, 10) + X2**2 - 1, 2))
    assert issues and all("is unbounded where" in i.description for i in issues), issues  # of Abs and of the power
    for issue in issues:
        m = re.search(r"is unbounded where .* = 0 \(\|∇f\| = (\S+) at 1e-4 from it, (\S+) at 1e-6\)", issue.description)
        assert m is not None, issue.description
        near, nearer = (float(v) for v in m.groups())
        assert near >= 11.0 and 3.5 < nearer / near < 4.0, issue.description


@pytest.mark.parametrize(("c", "p"), [(10, sp.Rational(3, 2)), (1, sp.Rational(3, 2)), (1, sp.Rational(6, 5))])
def test_a_power_of_abs_above_one_is_c1_and_its_unbounded_hessian_is_found(c, p):
    # 10 |x1|^1.5 + x2² − 1 is not refused ("jumps by 0.00456"), nor |x1|^1.5 + x2² − 1
    # given two spurious kink warnings. ∂f/∂x1 = c p |x1|^(p−1) sign(x1) is continuous
    # (0 at x1 = 0) for p > 1, so f is C¹; but ∂²f/∂x1² = c p (p − 1) |x1|^(p−2) is unbounded
    # on x1 = 0, also where |x2| ≥ 1 and f ≥ 0 (Section 2 wants ∇²f bounded where f is): at
    # δ = 1e-4 and 1e-6 from it c p (p − 1) δ^(p−2), 75 and 750 for c = 1, p = 3/2 (a ratio of 100^(2 − p)).
    from swarmshape.symbolic.checks import curvature_issues, smoothness_issues

    obj = S.Objective(c * sp.Abs(X1) ** p + X2**2 - 1, 2)
    assert smoothness_issues(obj) == []
    S.check_smoothness(S.Region((obj,)))  # no refusal, no warning (filterwarnings = error)
    (issue,) = curvature_issues(obj)
    m = re.search(r"\(\|∇²f\| = (\S+) at 1e-4 from it, (\S+) at 1e-6\)", issue.description)
    near, nearer = (float(v) for v in m.groups())
    k = float(c * p * (p - 1))
    # sampled at most δ from the set along its normal, so at least that; growing by 100^(2 − p)
    assert near >= 0.95 * k * 1e-4 ** float(p - 2) and nearer / near == pytest.approx(100 ** float(2 - p), rel=0.05)
    assert float(issue.point[1]) ** 2 >= 1 - 1e-9  # where f >= 0
    # |x1|^3: ∂²f/∂x1² = 6|x1| is bounded: nothing to say
    assert curvature_issues(S.Objective(sp.Abs(X1) ** 3 + X2**2 - 1, 2)) == []
