"""Certified bounds from V(t) ≤ V(0) (sim/certified.py, verify's certified_bounds), against
hand-derived values, and failing on a run whose right-hand side is not the derived one."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import swarmshape.codegen as cg
import swarmshape.symbolic as S
import sympy as sp
from designs import gains
from swarmshape.sim import certified

from swarmshape import sim, verify

COUNT = 12


def _run(ctrl: S.Controller, duration: float = 1.0) -> sim.Result:
    setup = sim.Setup(
        name="cert", controller=ctrl, gains=gains(), count=COUNT, estimate=(0.5, 0.0), initial="inside",
        initial_velocity="zero", seed=0, alpha=np.full(COUNT, 70.0), settings=sim.Settings(duration=duration),
    )  # fmt: skip
    return sim.simulate(setup)


def _bounds(result: sim.Result) -> dict[str, certified.Bound]:
    return {b.quantity.split(" (")[0]: b for b in result.certified.bounds}


# V(0) by hand for 12 robots at rest inside the circle (no pair closer than r at the start):
# s_i = ẋ_i − ẋ_r = 0 − ẋ_o(0) = −(1, 2), so ½ sᵀ M s = ½ · 1 · 5 = 2.5 (M = 1);
# θ̂ − θ = (0.5 − 1, 0 − 0.5), so ½ Δθᵀ L⁻¹ Δθ = ½ (0.25 + 0.25) / 0.05 = 5; P_G = 0.
V0 = COUNT * (2.5 + 5.0)


def test_paper_design_bounds_are_the_hand_formulas():
    res = _run(S.derive(S.circle(1.5)))
    b = _bounds(res)
    assert res.certified.applies and res.certified.lyapunov_initial == pytest.approx(V0, rel=1e-12)
    fbar = math.sqrt(2 * V0 / (70.0 * 1.0 * 1.0))  # α k_p (k/2) f² ≤ V(0)
    assert b["f_1"].bound == pytest.approx(fbar, rel=1e-10)
    # the circle's f = |z|² − R²: f ≤ f̄ is the disk of radius √(R² + f̄).  The estimate adds the
    # diagonals of its two grids (spacing ~0.01 m here: 2 · 0.014) and errs by at most one more
    # of each: exact ≤ bound ≤ exact + 4 · 0.014
    exact = math.sqrt(1.5**2 + fbar) - 1.5
    h = b["distance outside the region"]
    assert exact <= h.bound <= exact + 0.06, (h.bound, exact)
    assert b["‖s_i‖"].bound == pytest.approx(math.sqrt(2 * V0 / 1.0), rel=1e-12)
    assert b["‖θ̂_i − θ_i‖"].bound == pytest.approx(math.sqrt(2 * V0 * 0.05), rel=1e-12)
    assert b["pair distance"].bound is None  # the paper's Q is bounded at d = 0
    assert not res.certified.broken
    assert res.metrics()["certified"]["bounds"][0]["bound"] == pytest.approx(fbar, rel=1e-10)


def test_bounded_region_potential_and_barrier_bounds_are_the_hand_formulas():
    region = S.Region((S.Objective(S.circle(1.5).objectives[0].expr, 2, 1.0, potential="bounded"),), "circle")
    res = _run(S.derive(region, pair_potential="barrier"))
    b = _bounds(res)
    # α k_p k (√(1 + f²) − 1) ≤ V(0)  ⇔  f ≤ √((1 + V(0)/(α k_p k))² − 1)
    assert b["f_1"].bound == pytest.approx(math.sqrt((1 + V0 / 70.0) ** 2 - 1), rel=1e-10)
    # γ k_p Q(d) ≤ V(0) with Q = (k_ij/2)(r² − d²)² r²/d²: the bound solves γ k_p Q(d) = V(0)
    d, r = b["pair distance"].bound, 0.3
    assert 150.0 * 0.5 * (r**2 - d**2) ** 2 * r**2 / d**2 == pytest.approx(V0, rel=1e-9)
    assert 0 < d < b["pair distance"].observed and not res.certified.broken


def test_a_wrong_right_hand_side_breaks_a_bound_and_fails_the_check():
    """An outward push the derivation does not know: V rises and the run leaves the certified set."""
    ctrl = S.derive(S.circle(1.5))
    wrong = replace(ctrl, plant=replace(ctrl.plant, force=ctrl.plant.force + 400 * (ctrl.x - ctrl.path.position)))
    res = _run(wrong, duration=2.0)
    broken = {b.quantity for b in res.certified.broken}
    assert {"‖s_i‖", "‖θ̂_i − θ_i‖", "V(t)"} <= broken, broken
    # said: in result.json's table and as a warning of the run
    table = res.metrics()["certified"]
    assert set(table["broken"]) == broken and all(b["broken"] == (b["quantity"] in broken) for b in table["bounds"])
    (said,) = [w.message for w in res.warnings if w.kind == "certificate_broken"]
    assert said.startswith("the run went past what V(t) ≤ V(0) certifies: ") and "‖s_i‖ reached " in said
    ctx = verify.Context(name="wrong", controller=wrong, gains=gains(), count=COUNT, alpha=np.full(COUNT, 70.0), run=res)
    (check,) = verify.run_checks(ctx, only=["certified_bounds"])
    assert check.status == "failed" and "BROKEN" in check.detail and "‖s_i‖ reached" in check.detail
    sound = _run(ctrl, duration=2.0)
    ctx = verify.Context(name="sound", controller=ctrl, gains=gains(), count=COUNT, alpha=np.full(COUNT, 70.0), run=sound)
    (check,) = verify.run_checks(ctx, only=["certified_bounds"])
    assert check.status == "passed" and "× loose" in check.detail, check.detail
    assert "certificate_broken" not in {w.kind for w in sound.warnings} and sound.metrics()["certified"]["broken"] == []


def test_a_tampered_trajectory_breaks_the_region_bounds():
    res = _run(S.derive(S.circle(1.5)), duration=0.5)
    X = res.X.copy()
    X[-1, 0] = res.controller.path.at(float(res.times[-1]))[0] + (5.0, 0.0)  # 3.5 m outside the circle
    cert = certified.certify(
        controller=res.controller, gains=res.gains, backend=sim.make_backend(cg.build(res.controller, res.gains)),
        swarm=cg.Swarm(np.full(COUNT, 70.0), np.tile((1.0, 0.5), (COUNT, 1))), times=res.times, X=X, V=res.V, H=res.H,
        lyapunov=res.lyapunov, min_distance=res.min_distance,
    )  # fmt: skip
    broken = {b.quantity for b in cert.broken}
    # (its s_i too: ẋ_r carries α Δξ, which grows with the distance outside)
    assert {"f_1 (circle)", "distance outside the region"} <= broken, broken


def test_nothing_is_certified_when_v_may_increase():
    res = _run(S.derive(S.ellipse(2.0, 1.0), motion=S.Motion(2, angle=S.TIME / 5)), duration=0.3)
    assert not res.certified.applies and "rotates without its motion fed forward" in res.certified.reason
    ctx = verify.Context(name="unfed", controller=res.controller, gains=gains(), count=COUNT, alpha=np.full(COUNT, 70.0), run=res)
    (check,) = verify.run_checks(ctx, only=["certified_bounds"])
    assert check.status == "not applicable" and "rotates" in check.detail
    fed = _run(S.derive(S.circle(1.5), motion=S.Motion(2, angle=S.TIME / 5, feedforward=True)), duration=0.3)
    assert fed.certified.applies and not fed.certified.broken


def test_nothing_is_certified_when_a_true_parameter_is_outside_its_bounds():
    """With M ∈ [2, 5] and the true M = 1 the projection's Π can be positive (vdot_identity fails on it):
    V(t) ≤ V(0) is not guaranteed, so no bound is certified (found by a new user)."""
    with pytest.warns(S.BoundsWarning, match="the true M = 1 is outside") as got:
        outside = S.derive(S.circle(1.5), bounds={"M": (2.0, 5.0)})
    assert got[0].filename == __file__  # said at the caller's line, not derive()'s
    res = _run(outside, duration=0.2)
    assert not res.certified.applies and "true M = 1 is outside its bounds [2, 5]" in res.certified.reason
    inside = _run(S.derive(S.circle(1.5), bounds={"M": (0.2, 5.0)}), duration=0.2)
    assert inside.certified.applies


def test_looseness_is_none_unless_both_are_positive():
    b = certified.Bound(quantity="f_1", kind="max", bound=2.0, observed=-0.5, how="")
    assert b.looseness is None and not b.broken
    assert certified.Bound(quantity="f_1", kind="max", bound=2.0, observed=0.5, how="").looseness == 4.0


def test_a_circle_turning_about_its_centre_is_certified_without_feedforward():
    # The certificate is not withheld for every rotation without feedforward: here verify's
    # identities pass. For f = ‖z‖² − R², z = Rᵀ(x − x_o): ∂f/∂t + ∇f·ẋ_o =
    # 2(x − x_o)ᵀ R Ṙᵀ (x − x_o) = 0 (R Ṙᵀ is skew), so the left-over term of (29) vanishes.
    ctrl = S.derive(S.circle(1.5), motion=S.Motion(2, angle=S.TIME / 5))
    assert ctrl.rotation_leaves_nothing and all(sp.simplify(r) == 0 for r in ctrl.rates_along_the_path())
    res = _run(ctrl, duration=0.3)
    assert res.certified.applies, res.certified.reason
    # an ellipse turning about its centre is not symmetric about the rotation
    assert not S.derive(S.ellipse(2.0, 1.0), motion=S.Motion(2, angle=S.TIME / 5)).rotation_leaves_nothing


def test_a_run_whose_v_rose_past_v0_breaks_the_bound_every_other_rests_on():
    # An explosive outside start can rise 1.9 % above V(0) by integration error, and its
    # certificate then lists a broken bound: V(t) ≤ V(0) is itself a bound: with V(0) = 90 by
    # hand (above), a V(t) of 1.02 V(0) at one sample breaks it, and only it.
    res = _run(S.derive(S.circle(1.5)), duration=0.5)
    assert _bounds(res)["V(t)"].observed <= V0 * (1 + 1e-9) and not res.certified.broken
    V = res.lyapunov.copy()
    V[len(V) // 2] = 1.02 * V0
    cert = certified.certify(
        controller=res.controller, gains=res.gains, backend=sim.make_backend(cg.build(res.controller, res.gains)),
        swarm=cg.Swarm(np.full(COUNT, 70.0), np.tile((1.0, 0.5), (COUNT, 1))), times=res.times, X=res.X, V=res.V, H=res.H,
        lyapunov=V, min_distance=res.min_distance,
    )  # fmt: skip
    assert cert.lyapunov_initial == pytest.approx(V0, rel=1e-12)
    assert [b.quantity for b in cert.broken] == ["V(t)"] and cert.broken[0].observed == pytest.approx(1.02 * V0)


def test_the_observed_distance_outside_is_the_warnings_measure_a_millimetre_out():
    """A robot 2 mm outside the circle reads 2 mm (the grid's lower estimate read 0.0 beside a
    warning of 2.11 mm): the circle's −∇f line is the way to its nearest point, so it is exact."""
    res = _run(S.derive(S.circle(1.5)), duration=0.5)
    X = res.X.copy()
    X[-1, 3] = res.controller.path.at(float(res.times[-1]))[0] + (0.0, -1.502)
    cert = certified.certify(
        controller=res.controller, gains=res.gains, backend=sim.make_backend(cg.build(res.controller, res.gains)),
        swarm=cg.Swarm(np.full(COUNT, 70.0), np.tile((1.0, 0.5), (COUNT, 1))), times=res.times, X=X, V=res.V, H=res.H,
        lyapunov=res.lyapunov, min_distance=res.min_distance,
    )  # fmt: skip
    b = {x.quantity.split(" (")[0]: x for x in cert.bounds}
    assert b["distance outside the region"].observed == pytest.approx(0.002, abs=1e-9)
    # f = |z|² − R² at |z| = 1.502: 1.502² − 1.5² = 0.006004 (unless a robot of the run went farther)
    assert b["f_1"].observed >= 0.006004 - 1e-12


def test_a_constant_scale_bounds_the_distance_in_the_world():
    """Scale s = 2: z = (x − x_o)/s, so the world's region is the disk of radius s R and E's reach
    outside it is s (√(R² + f̄) − R); a robot at body f reads s (√(R² + f) − R) in the world."""
    s, R = 2.0, 1.5
    res = _run(S.derive(S.circle(R), motion=S.Motion(2, scale=s)))
    b = _bounds(res)
    assert res.certified.applies and not res.certified.broken
    fbar = math.sqrt(2 * res.certified.lyapunov_initial / 70.0)
    exact = s * (math.sqrt(R**2 + fbar) - R)
    h = b["distance outside the region"]
    assert exact <= h.bound <= exact + s * 0.06, (h.bound, exact)  # s times the unscaled test's grid allowance
    top = b["f_1"].observed
    assert top > 0  # robots start near the boundary and overshoot it: the case is not vacuous
    assert h.observed == pytest.approx(s * (math.sqrt(R**2 + top) - R), rel=1e-9)


def _scaling_run(scale: sp.Expr) -> sim.Result:
    ctrl = S.derive(S.circle(1.5), motion=S.Motion(2, scale=scale, feedforward=True))
    setup = sim.Setup(
        name="scaling", controller=ctrl, gains=gains(), count=30, estimate=(1.0, 0.5), initial="inside",
        initial_velocity="path", seed=0, alpha=np.full(30, 70.0), settings=sim.Settings(duration=10.0),
    )  # fmt: skip
    return sim.simulate(setup)


def test_a_growing_region_fed_forward_is_certified_and_a_shrinking_one_is_not():
    """Fed forward, V̇ = (29) + γ k_p (ṡ/s) Σ_pairs Q′(d) d (docs/theory.md §7), with Q′ ≤ 0:
    below (29) while the region grows, above it where pairs overlap while it shrinks.  30
    robots r apart in the paper's circle, estimates exact, at the path's velocity: V(0) is
    ½ Σ ‖(ṡ/s)(x_i − x_o)‖² (s_i = ẋ_i − w(x_i) + Δ_i, w the material velocity) alone."""
    t = S.TIME
    shrink = _scaling_run(1 / (1 + t / 5))  # to a third: 30 robots in room for about 12 at r
    assert not shrink.certified.applies and "while it shrinks" in shrink.certified.reason
    # the premise is what stands between the bounds and this run: V climbs far past V(0)
    assert shrink.lyapunov.max() > 5 * shrink.lyapunov[0]

    s_end, R = 3.0, 1.5
    grow = _scaling_run(1 + t / 5)  # to 3 times
    cert = grow.certified
    assert cert.applies and "the region grows over [0, 10] s, ṡ ≥ 0 proved" in cert.reason, cert.reason
    assert not cert.broken and np.all(np.diff(grow.lyapunov) <= 1e-9 * grow.lyapunov[0])
    b = _bounds(grow)
    # E in the body frame is |z|² ≤ R² + f̄; in the world s(t) times as far out, largest at T
    fbar = math.sqrt(2 * cert.lyapunov_initial / 70.0)
    assert b["f_1"].bound == pytest.approx(fbar, rel=1e-10)
    exact = s_end * (math.sqrt(R**2 + fbar) - R)
    assert exact <= b["distance outside the region"].bound <= exact + s_end * 0.06


def test_growth_is_proved_where_sympy_can_and_sampled_elsewhere():
    t = S.TIME
    assert S.Motion(2, scale=1 + t / 5, feedforward=True).grows_over(10.0)
    wave = S.Motion(2, scale=1 + sp.sin(t) / 2, feedforward=True)  # ṡ = cos(t)/2: < 0 past π/2
    assert wave.grows_over(1.5) and not wave.grows_over(1.6)
    assert not S.Motion(2, scale=1 / (1 + t), feedforward=True).grows_over(1.0)
