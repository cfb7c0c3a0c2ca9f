"""Parameter projection of the adaptation law (21).

``[robots] bounds`` / ``derive(..., bounds=...)`` project θ̂̇ = τ = −L Yᵀ s onto a box; with
it V̇ = (29) + Π, Π ≤ 0 when the true θ lies in the box.  The law, Π and the checks are
tested here on every backend and in the C export; without bounds nothing changes.
"""

from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import swarmshape.codegen as cg
import swarmshape.symbolic as S
import sympy as sp
from designs import close, exported_control, exported_library, gains, random_states
from swarmshape.codegen.export import export_sources

from swarmshape import load_scenario, sim, verify
from swarmshape.cli import main

BOX = {"M": (0.2, 5.0), "beta": (0.0, 2.0)}
CIRCLE = S.derive(S.circle())
BOUNDED = S.derive(S.circle(), bounds=BOX)


def _ctx(ctrl: S.Controller, states: int = 30, **kw) -> verify.Context:
    return verify.Context(
        name="test", controller=ctrl, gains=gains(), count=20, alpha=np.full(20, 70.0), states=states, robots=12, **kw
    )


def _check(ctrl: S.Controller, name: str, **kw) -> verify.Check:
    return {c.name: c for c in verify.run_checks(_ctx(ctrl, **kw), only=[name])}[name]


def _edge_estimates(N: int, rng: np.random.Generator) -> np.ndarray:
    """θ̂ inside, exactly on and beyond the bounds of BOX, one third each (M̂ and β̂ independently)."""
    lo, hi = np.array([BOX["M"][0], BOX["beta"][0]]), np.array([BOX["M"][1], BOX["beta"][1]])
    H = rng.uniform(lo, hi, size=(N, 2))
    which = rng.integers(0, 3, size=(N, 2))
    upper = rng.random((N, 2)) < 0.5
    edge = np.where(upper, hi, lo)
    past = np.where(upper, 1, -1) * rng.uniform(0.01, 1.0, size=(N, 2))
    return np.where(which == 1, edge, np.where(which == 2, edge + past, H))


def test_without_bounds_the_terms_are_the_papers():
    """No bounds (None or {}) derives the very same expressions as the paper's, and Π = 0."""
    for same in (S.derive(S.circle(), bounds=None), S.derive(S.circle(), bounds={})):
        assert same.bounds == {}
        assert same.layered.theta_hat_dot == CIRCLE.layered.theta_hat_dot
        assert same.layered.definitions == CIRCLE.layered.definitions
    assert CIRCLE.layered.projection == 0
    assert cg.build(S.derive(S.circle(), bounds={}), gains()).key == cg.build(CIRCLE, gains()).key


def test_projected_law_is_the_paper_law_or_zero_per_component(rng):
    """θ̂̇_k = 0 when (θ̂_k ≥ hi and τ_k > 0) or (θ̂_k ≤ lo and τ_k < 0), else τ_k.

    τ = −L Yᵀ s is the paper's law (21), the unbounded design's θ̂̇ at the same state (its
    other terms do not depend on the bounds); the rule is applied by hand to it.
    """
    free, boxed = (cg.make_backend(cg.build(c, gains()), "numpy") for c in (CIRCLE, BOUNDED))
    lo = np.array([BOX["M"][0], BOX["beta"][0]])
    hi = np.array([BOX["M"][1], BOX["beta"][1]])
    seen = set()
    for _ in range(4):
        t, X, V, _, pi, pj, swarm = random_states(CIRCLE, 30, rng)
        H = _edge_estimates(30, rng)
        tau = free.all_terms(t, X, V, H, pi, pj, swarm)["thetahat_dot"]
        got = boxed.all_terms(t, X, V, H, pi, pj, swarm)["thetahat_dot"]
        stop = ((H >= hi) & (tau > 0)) | ((H <= lo) & (tau < 0))
        np.testing.assert_array_equal(got, np.where(stop, 0.0, tau))
        seen |= {(bool(s), bool(e)) for s, e in zip(stop.ravel(), ((H == lo) | (H == hi)).ravel())}
    assert seen == {(False, False), (True, False), (False, True), (True, True)}  # stopped and not, on a bound and not


def test_backends_agree_on_and_beyond_the_bounds(rng):
    """Every output of the three backends agrees to 1e-12 with θ̂ inside, on and beyond the bounds."""
    design = cg.build(BOUNDED, gains())
    backends = {b: cg.make_backend(design, b) for b in cg.BACKENDS}
    for _ in range(3):
        t, X, V, _, pi, pj, swarm = random_states(BOUNDED, 24, rng)
        H = _edge_estimates(24, rng)
        out = {b: be.all_terms(t, X, V, H, pi, pj, swarm) for b, be in backends.items()}
        assert (out["compiled"]["thetahat_dot"] == 0).any()
        for b in ("casadi", "numpy"):
            for key, ref in out["compiled"].items():
                assert close(out[b][key], ref), (b, key)


def test_exported_controller_with_bounds_matches_the_compiled_backend(tmp_path, rng):
    """The C export's u (20) and projected θ̂̇ (21) equal the compiled backend's, on and beyond the bounds."""
    out = tmp_path / "ctrl"
    sets = ["--set", "robots.bounds.M=[0.2, 5.0]", "--set", "robots.bounds.beta=[0.0, 2.0]"]
    assert main(["codegen", "paper-circle", "--out", str(out), "--neighbours", "4", *sets]) == 0
    header = (out / "swarmshape_controller.h").read_text()
    assert "parameter bounds M in [0.2, 5], beta in [0, 2]" in header
    lib = exported_library(out)
    sc = load_scenario("paper-circle", [s for s in sets if s != "--set"])
    be = cg.make_backend(cg.build(sc.controller, sc.gains), "compiled")
    stopped = 0
    for _ in range(12):
        _, X, V, _, _, _, _ = random_states(sc.controller, 5, rng)
        X[1:] = X[0] + rng.normal(scale=0.2, size=(4, 2))
        H = _edge_estimates(5, rng)
        swarm = cg.Swarm(np.full(5, 70.0), np.tile(sc.controller.model.true_values, (5, 1)))
        ref = be.all_terms(0.0, X, V, H, np.zeros(4, dtype=np.int64), np.arange(1, 5), swarm)
        flag, u, thd = exported_control(lib, 0.0, X[0], V[0], H[0], 70.0, X[1:], V[1:])
        assert flag == 0
        np.testing.assert_allclose(u, ref["u"][0], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(thd, ref["thetahat_dot"][0], rtol=1e-12, atol=1e-12)
        stopped += int(np.sum(thd == 0))
    assert stopped  # some state had a component stopped by the projection


def test_header_states_the_bounds_only_when_there_are_some():
    plain = export_sources(cg.build(CIRCLE, gains()), 4, "c")["swarmshape_controller.h"]
    assert "bounds" not in plain and "Gains are built in: " in plain
    boxed = export_sources(cg.build(BOUNDED, gains()), 4, "c")["swarmshape_controller.h"]
    assert "projected onto the parameter bounds M in [0.2, 5], beta in [0, 2]" in boxed


def test_projection_term_by_hand():
    """Π = Σ_k (θ_k − θ̂_k) τ_k A_k / L_k, by hand at one robot on the upper bound of β.

    Mass–damper (34), one robot at rest at x = x_o(0) = (0, 0) at t = 0, outside nothing
    (the circle of radius 1.5 contains it: Δξ = 0), no neighbours: Δ = 0, ẋ_r = ẋ_o(0) =
    (1, 2 cos 0) = (1, 2), ẍ_r = ẍ_o(0) = (0, −2 sin 0) = (0, 0), s = ẋ − ẋ_r = (−1, −2).
    Y = [ẍ_r, ẋ_r] (columns for M and β), so τ = −L Yᵀ s = −0.05 (0, 1·(−1) + 2·(−2)) =
    (0, 0.25).  With β̂ = hi = 2 and τ_β > 0 the projection stops β̂: θ̂̇ = (0, 0) and
    Π = (β − β̂) τ_β / L = (0.5 − 2)(0.25)/0.05 = −7.5.
    """
    design = cg.build(BOUNDED, gains())
    fn = cg.projection_function(design)
    args = (0.0, [0, 0], [0, 0], [1.0, 2.0], [0, 0], [0, 0], 70.0, [1.0, 0.5])
    assert float(fn(*args)) == pytest.approx(-7.5, rel=1e-12)
    outs = dict(zip(cg.ROBOT_OUTPUTS, design.robot(*args)))
    np.testing.assert_allclose(np.asarray(outs["thetahat_dot"]).ravel(), [0.0, 0.0], atol=1e-15)


def test_vdot_identity_with_projection_passes_in_3d():
    """A 3D design with another model, bounds on a subset of its parameters (m, b2 of m, b1, b2, b3)."""
    ctrl = S.derive(S.shell(), path=S.Path.paper(3), model=S.anisotropic_gravity(3), bounds={"m": (0.5, 2.0), "b2": (0.1, 3.0)})
    c = _check(ctrl, "vdot_identity")
    assert c.status == "passed" and c.value < 1e-12, c.detail
    assert np.min(c.data["projection"]) < 0 <= -np.max(c.data["projection"])


def test_vdot_identity_with_projection_passes_and_reports_it():
    c = _check(BOUNDED, "vdot_identity")
    assert c.status == "passed", c.detail
    assert c.value < 1e-12
    assert "V̇ = (29) + Π" in c.detail and "(must be <= 0)" in c.detail
    assert np.max(c.data["projection"]) <= 0 and np.min(c.data["projection"]) < 0
    active = int(c.detail.split("active (Π ≠ 0) at ")[1].split(" of ")[0])
    assert active >= 20  # the 20 of 30 states put on or beyond the bounds, at least


def test_vdot_identity_fails_naming_a_true_parameter_outside_its_bounds():
    # True M = 1 (34) is outside [0.2, 0.5]: at M̂ = 0.5 with τ_M > 0, Π_M = (1 − 0.5) τ_M / L > 0.
    with pytest.warns(S.BoundsWarning, match="the true M = 1 is outside"):
        outside = S.derive(S.circle(), bounds={"M": (0.2, 0.5)})
    c = _check(outside, "vdot_identity")
    assert c.status == "failed"
    assert "true parameter M = 1 outside [0.2, 0.5]" in c.detail
    assert np.max(c.data["projection"]) > 0  # and Π > 0 is seen
    # the identity V̇ = (29) + Π holds whatever θ is, so the symbolic check proves it and says what it leaves out
    c = _check(outside, "symbolic_vdot_identity", symbolic_robots=(2,))
    assert c.status == "passed", c.detail
    assert "needs every true θ_k inside its bounds, and M = 1 outside [0.2, 0.5]: vdot_identity fails on it" in c.detail


def _without_projection(ctrl: S.Controller) -> S.Controller:
    """The projected law without its Π: what a derivation that forgot the projection would claim."""
    return replace(ctrl, layered=replace(ctrl.layered, projection=sp.Integer(0)))


def test_forgetting_pi_fails_both_identities():
    bad = _without_projection(BOUNDED)
    c = _check(bad, "vdot_identity")
    assert c.status == "failed" and c.value > 1e-6, c.detail
    c = _check(bad, "symbolic_vdot_identity", symbolic_robots=(2,))
    assert c.status == "failed", c.detail
    # robot i's share ∂V_i/∂θ̂_i (θ̂̇_i − τ_i) − Π_i is what Π was for: there it fails, on one robot
    assert "projection: robot i's" in c.detail and "is shown non-zero in case" in c.detail, c.detail


def test_symbolic_vdot_identity_proves_the_projected_circle_for_every_n():
    c = _check(BOUNDED, "symbolic_vdot_identity", symbolic_robots=(2, 3))
    assert c.status == "passed", c.detail
    assert "reduces to 0 in all" in c.detail and "N = 3: all 64 activation cases proved" in c.detail
    assert "proved for every N" in c.detail and c.data["every_n"] is True
    assert "not split" not in c.detail  # split: the detail says so, not the other case's words


def test_a_force_holding_a_step_of_the_projection_is_not_split_and_fails_directly():
    from swarmshape.verify.projection import split_applies

    # u_i holds H(lo_M − θ̂_M) ẋ_i: the force then depends on where the law switches, so the chain rule's
    # split does not apply; proved directly, the extra force leaves V̇ − (29) − Π non-zero (at random
    # points in [−3, 3], below lo = 0.2 for most)
    th = BOUNDED.theta_hat[0]
    step = sp.Heaviside(sp.Rational(repr(BOX["M"][0])) - th, sp.Integer(1))
    force = BOUNDED.plant.force + step * sp.Matrix(BOUNDED.v)
    bad = replace(BOUNDED, plant=replace(BOUNDED.plant, force=force))
    assert split_applies(bad) == "the robot's force holds a step of the projected law"
    assert split_applies(BOUNDED) == ""
    c = _check(bad, "symbolic_vdot_identity", symbolic_robots=(2,))
    assert c.status == "failed" and "not split, the robot's force holds a step" in c.detail, c.detail


@pytest.mark.parametrize(
    ("value", "fragment"),
    [
        ("robots.bounds.M=[5.0, 0.2]", "robots.bounds.M: expected lo < hi, got [5, 0.2]"),
        ("robots.bounds.M=[1.0, 1.0]", "robots.bounds.M: expected lo < hi, got [1, 1]"),
        ("robots.bounds.m=[0, 1]", "robots.bounds.m: expected a parameter of the model mass-damper (M, beta), got 'm'"),
        ("robots.bounds.beta=['a', 1]", "robots.bounds.beta: expected [lo, hi], two finite numbers"),
        ("robots.bounds.beta=[0, 1, 2]", "robots.bounds.beta: expected [lo, hi], two finite numbers"),
        ("robots.bounds.beta=nan", "robots.bounds.beta: expected [lo, hi], two finite numbers"),
        ("robots.bounds=3", "robots.bounds: expected a table of parameter names to [lo, hi], got 3"),
    ],
)
def test_bad_bounds_are_one_line_exit_2(value, fragment):
    proc = subprocess.run(
        [sys.executable, "-m", "swarmshape", "show", "paper-circle", "--set", value],
        capture_output=True, text=True, timeout=300, env={**os.environ},
    )  # fmt: skip
    assert proc.returncode == 2 and proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("swarmshape: error: ") and fragment in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr


def test_bounds_from_toml_and_from_set_are_the_same(tmp_path):
    toml = tmp_path / "boxed.toml"
    toml.write_text('dimension = 2\n[region]\nshape = "circle"\n[robots]\nbounds = { M = [0.2, 5.0], beta = [0.0, 2.0] }\n')
    a = load_scenario(str(toml))
    b = load_scenario("paper-circle", ["robots.bounds.beta=[0, 2]", "robots.bounds.M=[0.2, 5]"])
    c = load_scenario("paper-circle", ["robots.bounds={ beta = [0.0, 2.0], M = [0.2, 5.0] }"])
    assert a.bounds == b.bounds == c.bounds == (("M", 0.2, 5.0), ("beta", 0.0, 2.0))  # in the model's order
    assert a.controller.bounds == BOX
    assert load_scenario("paper-circle").bounds == ()


@pytest.mark.parametrize("backend", cg.BACKENDS)
def test_simulation_keeps_the_estimates_in_their_box(backend):
    """From paper-circle-outside's start β̂ drifts to ~545 in 0.3 s; projected it stays in [0, 2].

    Up to integration error: a step that crosses a bound overshoots it by θ̂̇ times the
    part of the step past it before the projection holds θ̂ (measured up to 1.3e-4 on β̂).
    """
    base = ["robots.count=4", "simulation.duration=0.3"]
    free = sim.simulate(load_scenario("paper-circle-outside", [*base, "simulation.backend=compiled"]).setup())
    assert free.status == "ok" and free.H[:, :, 1].max() > 100  # the drift the bounds stop
    box = "robots.bounds={ M = [0.2, 5.0], beta = [0.0, 2.0] }"
    run = sim.simulate(load_scenario("paper-circle-outside", [*base, f"simulation.backend={backend}", box]).setup())
    assert run.status == "ok"
    for k, (lo, hi) in enumerate(BOX.values()):
        assert run.H[:, :, k].min() >= lo - 1e-3 and run.H[:, :, k].max() <= hi + 1e-3, k
    assert run.H[:, :, 1].max() > 2 - 1e-3  # β̂ reached its bound and was held there


def test_bounds_that_leave_a_true_parameter_outside_are_said_when_read():
    # robots.bounds = {M = [2, 5]} with the true M = 1 simulates "ok", so the bounds are said
    # when read, not left to verify's vdot_identity.  Said once, by derive().
    import warnings

    from swarmshape import load_scenario

    sets = ["robots.count=4", "simulation.duration=0.1"]
    # The scenario's key, robots.bounds.M (derive() alone says bounds.M, its keyword).
    with pytest.warns(S.BoundsWarning, match=r"^robots\.bounds\.M: the true M = 1 is outside \[2.5, 5.5\]: ") as got:
        load_scenario("paper-circle", ["robots.bounds={M=[2.5, 5.5]}", *sets]).setup()
    assert len([w for w in got if issubclass(w.category, S.BoundsWarning)]) == 1  # once, from derive()
    with warnings.catch_warnings():
        warnings.simplefilter("error", S.BoundsWarning)
        load_scenario("paper-circle", ["robots.bounds={M=[0.5, 5.5]}", *sets]).setup()  # M = 1 inside: no warning


def test_moving_region_identity_counts_the_projections_share_on_a_rotating_region():
    # the egg rotates (its motion (33) leaves (29) exact) and is fed forward; with bounds the random states'
    # estimates lie beyond the box, where V̇ = (29) + Π, Π ≠ 0: without Π the check saw a residual of 0.4
    egg = str(Path(__file__).resolve().parents[1] / "examples" / "egg.toml")
    sets = ["robots.bounds.M=[0.5,1.5]", "robots.bounds.beta=[0,0.75]"]
    sc = load_scenario(egg, sets).with_overrides(robots=12)
    report = sc.verify(only=["moving_region_identity", "vdot_identity"], states=40)
    checks = {c.name: c for c in report.checks}
    assert checks["vdot_identity"].status == "passed", checks["vdot_identity"].detail
    assert checks["moving_region_identity"].status == "passed", checks["moving_region_identity"].detail
