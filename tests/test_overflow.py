"""No verdict read from a number that overflowed (symbolic/numeric.py): soft unions written with
exponentials, whose float values underflow or overflow far out, against mpmath."""

from __future__ import annotations

import math

import mpmath
import numpy as np
import pytest
import swarmshape.symbolic as S
import sympy as sp
from designs import gains
from swarmshape.symbolic.checks import smoothness_issues
from swarmshape.symbolic.numeric import robust_lambdify

from swarmshape import sim

x1, x2 = S.body_symbols(2)
C = 4  # the sharpness c of the soft minimum −log(e^{−c f1} + e^{−c f2})/c
F1 = x1**2 + (x2 - 1) ** 2 - 1  # unit discs centred at (0, ±1)
F2 = x1**2 + (x2 + 1) ** 2 - 1
SOFT = -sp.log(sp.exp(-C * F1) + sp.exp(-C * F2)) / C
STABLE = F1 - sp.log(1 + sp.exp(-C * (F2 - F1))) / C  # the same function, written to avoid the underflow


def _soft(a: mpmath.mpf, b: mpmath.mpf) -> mpmath.mpf:
    """The soft union at (a, b), in mpmath (no float anywhere)."""
    f1, f2 = a**2 + (b - 1) ** 2 - 1, a**2 + (b + 1) ** 2 - 1
    return -mpmath.log(mpmath.exp(-C * f1) + mpmath.exp(-C * f2)) / C


def test_an_underflow_or_overflow_is_read_as_the_true_value():
    # at (70, 0) both exponentials underflow (4 f = 19,600): numpy's log(0) made f = +inf;
    # far along -x2 exp(-4 (f2 - f1)) = exp(-16 x2) overflows: numpy made the stable form -inf
    pts = np.array([[70.0, 0.0], [0.0, -60.0], [3.0, -1e5], [0.3, 0.2]])
    with mpmath.workdps(30):
        exact = [float(_soft(mpmath.mpf(a), mpmath.mpf(b))) for a, b in pts]
    for expr in (SOFT, STABLE):
        got, unknown = robust_lambdify(expr, (x1, x2)).evaluate(pts[:, 0], pts[:, 1])
        np.testing.assert_allclose(got, exact, rtol=1e-12)
        assert not unknown.any()
    # no real value (log of a negative number) stays NaN, known; a pole is unknown
    got, unknown = robust_lambdify(sp.log(x1) + 1 / x2, (x1, x2)).evaluate(np.array([-1.0, 1.0]), np.array([1.0, 0.0]))
    assert np.isnan(got).all() and unknown.tolist() == [False, True]


def test_the_stable_soft_union_is_a_bounded_region():
    """Its value along −x2 overflows to −inf, which is not read as "inside again at 1e+06"."""
    g = S.geometry(S.Region((S.Objective(STABLE, 2, label="union"),), "union"))
    # the farthest point of the two discs from the interior point: the top or the bottom one
    far = max(np.linalg.norm(g.interior_point - (0.0, 2.0)), np.linalg.norm(g.interior_point - (0.0, -2.0)))
    assert g.bounding_radius == pytest.approx(far, abs=0.02)
    assert g.potential_unbounded and all(g.objective_unbounded)


def test_a_soft_union_of_superellipses_has_no_kink():
    """C^∞, but Newton's steps on the log's argument ran out to where it underflows to 0 and
    measured a "kink set" there: an IndexError."""
    p1 = (x1 - 1) ** 6 + x2**6 - 1
    p2 = (x1 + 1) ** 6 + x2**6 - 1
    obj = S.Objective(-sp.log(sp.exp(-C * p1) + sp.exp(-C * p2)) / C, 2, label="union")
    assert smoothness_issues(obj) == []
    S.check_smoothness(S.Region((obj,), "union"))  # accepted


def _farthest_point_of_e(level: float) -> float:
    """max over E = {f ≤ level} of the distance to the region {f ≤ 0}, independently in mpmath:
    both boundaries found by bisection along rays from the origin (every ray leaves each set
    once), the distance measured to 720 points of the region's boundary."""

    def crossing(theta: float, value: float) -> tuple[mpmath.mpf, mpmath.mpf]:
        c, s = mpmath.cos(theta), mpmath.sin(theta)
        lo, hi = mpmath.mpf(0), mpmath.mpf(1)
        while _soft(hi * c, hi * s) <= value:
            hi *= 2
        for _ in range(50):
            mid = (lo + hi) / 2
            lo, hi = (mid, hi) if _soft(mid * c, mid * s) <= value else (lo, mid)
        return hi * c, hi * s

    with mpmath.workdps(30):
        region = np.array([[float(v) for v in crossing(t, 0)] for t in np.linspace(0, 2 * math.pi, 720, endpoint=False)])
        # E and the region are symmetric about both axes: a quarter of E's boundary suffices
        edge = np.array([[float(v) for v in crossing(t, level)] for t in np.linspace(0, math.pi / 2, 91)])
    return float(max(np.min(np.linalg.norm(region - p, axis=1)) for p in edge))


def test_a_soft_unions_certified_distance_outside_is_an_upper_bound():
    """16 robots from outside: f ≤ f̄ ≈ 5.4e3 is the union of two discs of radius ≈ 74 m, whose
    farthest point is ≈ 73 m out; far out the float f read +inf and the grid lost most of E
    (the certificate said 12.8 m)."""
    ctrl = S.derive(S.Region((S.Objective(SOFT, 2, label="union"),), "union"))
    count = 16
    setup = sim.Setup(
        name="union", controller=ctrl, gains=gains(), count=count, estimate=(0.5, 0.0), initial="outside",
        initial_velocity="zero", seed=0, alpha=np.full(count, 70.0), settings=sim.Settings(duration=0.05),
    )  # fmt: skip
    res = sim.simulate(setup)
    bounds = {b.quantity.split(" (")[0]: b for b in res.certified.bounds}
    level = bounds["f_1"].bound
    assert 1e3 < level < 1e5
    exact = _farthest_point_of_e(level)
    assert exact == pytest.approx(math.sqrt(1 + level) - 1, rel=2e-3)  # the top of the upper disc's level set
    got = bounds["distance outside the region"].bound
    assert exact <= got <= exact + 1.0, (got, exact)
