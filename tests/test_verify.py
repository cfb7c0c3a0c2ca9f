"""Verification checks pass on sound designs and fail, far above tolerance, on broken ones."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import replace

import numpy as np
import pytest
import swarmshape.symbolic as S
import sympy as sp
from designs import gains
from swarmshape.symbolic.checks import smoothness_issues
from swarmshape.verify.checks import random_state

from swarmshape import codegen, load_scenario, sim, verify
from swarmshape.cli import main

IDENTITIES = ["regressor_identity", "skew_symmetry", "vdot_identity", "pair_antisymmetry", "force_cancellation"]


def ctx_for(ctrl: S.Controller, states: int = 30, **kw) -> verify.Context:
    g = gains()
    return verify.Context(
        name="test", controller=ctrl, gains=g, count=20, alpha=np.full(20, 70.0), states=states, robots=12, **kw
    )


def _setup(ctrl: S.Controller, count: int, settings: sim.Settings) -> sim.Setup:
    return sim.Setup(
        name="t", controller=ctrl, gains=gains(), count=count, estimate=(0.5, 0.0), initial="inside",
        initial_velocity="zero", seed=0, alpha=np.full(count, 70.0), settings=settings,
    )  # fmt: skip


def statuses(ctx, names) -> dict[str, verify.Check]:
    return {c.name: c for c in verify.run_checks(ctx, only=names)}


@pytest.mark.parametrize(
    "ctrl",
    [
        S.derive(S.circle()),
        S.derive(S.crescent(), model=S.added_mass(2)),
        S.derive(S.shell(), path=S.Path.paper(3), model=S.anisotropic_gravity(3)),
    ],
    ids=["circle", "crescent-added-mass", "shell-3d"],
)
def test_identities_pass_on_sound_designs(ctrl):
    got = statuses(ctx_for(ctrl), IDENTITIES)
    for name in IDENTITIES:
        assert got[name].status == "passed", (name, got[name].detail)
    assert got["vdot_identity"].value < 1e-12


def _fails(ctrl, name: str, factor: float = 1e3):
    c = statuses(ctx_for(ctrl), [name])[name]
    assert c.status == "failed", c.detail
    if c.value is not None and c.tolerance:
        assert c.value > factor * c.tolerance, c.detail
    return c


def _flipped_adaptation(ctrl: S.Controller) -> S.Controller:
    """The design with the sign of the adaptation law (21) flipped, nothing else."""
    return replace(ctrl, layered=replace(ctrl.layered, theta_hat_dot=-ctrl.layered.theta_hat_dot))


def test_sign_flipped_adaptation_law_fails_vdot():
    ctrl = S.derive(S.circle())
    _fails(_flipped_adaptation(ctrl), "vdot_identity")


def test_regressor_missing_a_column_fails():
    model = S.mass_damper(2)
    Y = model.regressor.as_mutable()
    Y[:, 1] = sp.zeros(2, 1)
    model.__dict__["regressor"] = sp.ImmutableMatrix(Y)  # break the cached regressor (19)
    ctrl = S.derive(S.circle(), model=model)
    _fails(ctrl, "regressor_identity")
    _fails(ctrl, "vdot_identity")


def test_non_skew_C_fails():
    m, b = sp.symbols("m b", real=True)
    _, v = S.robot_symbols(2)
    C = m * sp.Matrix([[0, v[0]], [v[0], 0]])  # symmetric: Ṁ − 2C = −2C is not skew
    model = S.RobotModel("non-skew", 2, (m, b), (1.0, 0.5), m * sp.eye(2), C, b * sp.eye(2), sp.zeros(2, 1))
    ctrl = S.derive(S.circle(), model=model)
    _fails(ctrl, "skew_symmetry")
    _fails(ctrl, "vdot_identity")


def _model(name: str, M: sp.Matrix) -> S.RobotModel:
    m, b = sp.symbols("m b", real=True)
    return S.RobotModel(name, 2, (m, b), (1.0, 0.5), M.subs("m", m), sp.zeros(2), b * sp.eye(2), sp.zeros(2, 1))


def test_model_structure_fails_by_name_on_a_non_symmetric_M():
    """M = [[m, m], [0, m]] is constant, so C = 0 keeps Ṁ − 2C = 0 skew: skew_symmetry passes, model_structure fails."""
    m = sp.Symbol("m", real=True)
    ctrl = S.derive(S.circle(), model=_model("non-symmetric", sp.Matrix([[m, m], [0, m]])))
    assert statuses(ctx_for(ctrl), ["skew_symmetry"])["skew_symmetry"].status == "passed"
    c = _fails(ctrl, "model_structure")
    assert c.detail.startswith("fails: M symmetric;") and "M − Mᵀ = [[0, m], [-m, 0]]" in c.detail and c.value == 1.0


def test_model_structure_fails_by_name_on_an_indefinite_M():
    m, x1, x2 = sp.Symbol("m", real=True), *S.robot_symbols(2)[0]
    # [[m, 2m], [2m, m]] at m = 1: det = 1 − 4 = −3 < 0, eigenvalues −1 and 3; SymPy proves it.
    c = _fails(S.derive(S.circle(), model=_model("indefinite", sp.Matrix([[m, 2 * m], [2 * m, m]]))), "model_structure")
    assert c.detail.startswith("fails: M positive definite;") and "rows 1, 2 is -3, never positive" in c.detail
    # m (1 + 2 sin x1 cos x2) I: SymPy cannot sign it; at x1 = π/2, x2 = 0 it is −1 < 0, which sampling over the
    # region's box (the unit circle about the paper's path, twice its extent) finds and says so.
    c = _fails(
        S.derive(S.circle(), model=_model("sampled", m * (1 + 2 * sp.sin(x1) * sp.cos(x2)) * sp.eye(2))), "model_structure"
    )
    assert c.detail.startswith("fails: M positive definite;") and "not proved by SymPy; sampled at 200 positions" in c.detail
    # m (1 + sin x1 cos x2 / 2) I ≥ m/2 > 0: sampled, holds, and said to be sampled.
    ok = statuses(
        ctx_for(S.derive(S.circle(), model=_model("s", m * (1 + sp.sin(x1) * sp.cos(x2) / 2) * sp.eye(2)))), ["model_structure"]
    )
    assert ok["model_structure"].status == "passed" and "sampled" in ok["model_structure"].detail


@pytest.mark.parametrize("name", list(S.MODELS))
@pytest.mark.parametrize("n", [2, 3])
def test_model_structure_proves_the_shipped_models(name, n):
    ctrl = S.derive(S.circle(1.5) if n == 2 else S.ball(1.0), model=S.MODELS[name](n), path=S.Path.paper(n))
    c = statuses(ctx_for(ctrl), ["model_structure"])["model_structure"]
    assert c.status == "passed" and c.value == 0.0, c.detail
    assert "M symmetric: proved" in c.detail and c.detail.count("(Sylvester), proved") == 2 and f"g: {n}×1" in c.detail


def test_the_report_states_one_area():
    """capacity and region_nonempty_bounded state the same area (one estimate, symbolic.geometry's): π 1.5² = 7.069."""
    got = statuses(ctx_for(S.derive(S.circle(1.5))), ["region_nonempty_bounded", "capacity"])
    bounded = float(got["region_nonempty_bounded"].detail.split("area ~ ")[1].split()[0].rstrip(";,"))
    cap = float(got["capacity"].detail.split("area ")[1].split()[0])
    assert bounded == cap == pytest.approx(np.pi * 1.5**2, rel=0.02)


def test_asymmetric_pair_gain_fails():
    ctrl = S.derive(S.circle())
    p = ctrl.pair
    k = 1 + sp.tanh(p.xi[0] - p.xj[0]) / 2  # k_ij != k_ji
    broken = replace(p, force=k * p.force, force_dot=k * p.force_dot)
    ctrl = replace(ctrl, pair=broken)
    # Not proved antisymmetric, so the simulator's driver keeps evaluating both orders.
    assert not codegen.build(ctrl, gains()).antisymmetric
    _fails(ctrl, "pair_antisymmetry")
    _fails(ctrl, "vdot_identity")
    _fails(ctrl, "force_cancellation")


def test_moving_reference_offset_fails_vdot():
    ctrl = S.derive(S.crescent(), moving_offsets={1: sp.Matrix([2 * sp.sin(3 * S.TIME), 0])})
    _fails(ctrl, "vdot_identity")


def _trajectory_check(ctrl: S.Controller) -> verify.Check:
    g = gains()
    settings = sim.Settings(duration=2.0, output_step=0.01)
    setup = _setup(ctrl, 20, settings)
    ctx = verify.Context(name="t", controller=ctrl, gains=g, count=20, alpha=setup.alpha, setup=setup)
    return statuses(ctx, ["vdot_nonpositive_trajectory"])["vdot_nonpositive_trajectory"]


def test_trajectory_integral_of_vdot_matches_v_and_catches_a_flip():
    ctrl = S.derive(S.circle(1.5))
    good = _trajectory_check(ctrl)
    assert good.status == "passed" and good.value < 1e-4, good.detail
    # With the adaptation law's sign flipped, (29) is not dV/dt: the integral of the
    # closed form drifts from V by about the whole change of V (measured 1.98).
    bad = _trajectory_check(_flipped_adaptation(ctrl))
    assert bad.status == "failed" and bad.value > 100 * bad.tolerance, bad.detail
    # the summary's reason is the part that failed, not the detail's first clause
    assert good.reason == "" and "V(t) − V(t_s) and ∫ V̇ (29) dt differ by 1.98e+00" in bad.reason, bad.reason


def test_the_report_draws_the_gap_the_trajectory_check_judges():
    # V(t) − V(0) and ∫ V̇ from t = 0 on one symlog axis hide a failing 48 % gap after t_s.
    # The report's difference panel is the checked quantity:
    # its largest |value| is the check's value (the flipped law's ~2), with the tolerance drawn.
    from swarmshape.verify.report import trajectory_figure

    ctrl = _flipped_adaptation(S.derive(S.circle(1.5)))
    setup = _setup(ctrl, 20, sim.Settings(duration=2.0, output_step=0.01))
    ctx = verify.Context(name="t", controller=ctrl, gains=gains(), count=20, alpha=setup.alpha, setup=setup)
    (check,) = verify.run_checks(ctx, only=["vdot_nonpositive_trajectory"])
    fig = trajectory_figure(ctx.run, check)
    assert len(fig.axes) == 4 and fig.axes[1].get_title().startswith("from t_s = 0.25 s")
    gap, *tolerances = fig.axes[2].get_lines()
    assert np.max(np.abs(gap.get_ydata())) == pytest.approx(check.value, rel=1e-12) and check.value > 1
    assert sorted(float(line.get_ydata()[0]) for line in tolerances) == [-1e-3, 1e-3]


def _explained(c: verify.Check) -> float:
    return float(c.detail.split("explains the residual to ")[1].split()[0].rstrip(";"))


@pytest.mark.parametrize(
    "motion",
    [S.Motion(2, angle=S.TIME / 2), S.Motion(2, scale=1 + S.TIME / 5)],
    ids=["rotating", "scaling"],
)
def test_moving_region_gets_a_computed_verdict(motion, tmp_path):
    """Without feedforward (29) leaves the region term; the report names that one cause at the top."""
    ctrl = S.derive(S.ellipse(2.0, 1.0), motion=motion)
    ctx = ctx_for(ctrl)
    checks = verify.run_checks(ctx, only=["vdot_identity", "moving_region_identity"])
    vdot, c = checks
    assert vdot.status == "failed" and vdot.reason.startswith("largest relative residual"), vdot.reason
    assert c.status == "failed" and "does not hold" in c.detail and c.data["cause"] == "no feedforward"
    assert "[motion] feedforward = true" in c.detail
    # The named left-over term explains the whole residual.
    assert _explained(c) < 1e-9 and c.value > 1e-6
    note = verify.moving_region_note(checks)
    assert "`vdot_identity`, `moving_region_identity` fail for one cause" in note and "feedforward = true" in note
    verify.write_report(ctx, checks, tmp_path)
    assert json.loads((tmp_path / "report.json").read_text())["note"] == note
    md = (tmp_path / "report.md").read_text().splitlines()
    assert md[2] == f"**Note.** {note}" and sum(note in line for line in md) == 1  # once, at the top
    page = (tmp_path / "report.html").read_text()
    # the note's Markdown code spans are <code> in the HTML, not literal backticks
    assert "<p class='note'><b>Note.</b> <code>vdot_identity</code>, <code>moving_region_identity</code> fail" in page
    assert "`" not in page.split("<p class='note'>")[1].split("</p>")[0]


@pytest.mark.parametrize("states", [10, 200])
def test_a_steep_rotating_region_without_feedforward_fails_at_any_state_count(states):
    """A rotating Cassini oval (x1² + x2²)² − 2c²(x1² − x2²) − (a⁴ − c⁴) without feedforward
    fails moving_region_identity and vdot_identity, at 10 states too. It is not rotationally
    symmetric, so ∂f/∂t + ∇f·ẋ_o ≠ 0 and (29) leaves Σ α_i k_p k max(0, f)(∂f/∂t + ∇f·ẋ_o).
    With robots far out only, this quartic's α k_p |Δξ|² (~1e15..1e18) dilutes that term to
    1e-10 of (29) and both would read "(29) still holds": every other state puts the swarm at
    the region. With the rotation fed forward both pass."""
    x1, x2 = S.body_symbols(2)
    a, c = sp.Rational(11, 10), sp.Integer(1)
    peanut = S.Region((S.Objective((x1**2 + x2**2) ** 2 - 2 * c**2 * (x1**2 - x2**2) - (a**4 - c**4), 2, 0.5),), "peanut")
    for feedforward in (False, True):
        ctrl = S.derive(peanut, motion=S.Motion(2, angle=3 * S.TIME / 10, feedforward=feedforward))
        ctx = verify.Context(
            name="p", controller=ctrl, gains=gains(), count=16, alpha=np.full(16, 70.0), states=states, robots=16
        )
        vdot, moving = verify.run_checks(ctx, only=["vdot_identity", "moving_region_identity"])
        if feedforward:
            assert vdot.status == moving.status == "passed" and vdot.value < 1e-13, (vdot.detail, moving.detail)
        else:
            # measured: 1e-6 relative at the states at the region, against 1e-15 fed forward
            assert vdot.status == moving.status == "failed" and moving.value > 100 * moving.tolerance, moving.detail
            assert moving.data["cause"] == "no feedforward" and _explained(moving) < 1e-12


def test_an_order_one_left_over_beside_large_terms_fails_vdot_identity():
    """A scaling Cassini oval with feedforward leaves the pair term
    L = γ k_p (ṡ/s) Σ_pairs Q′(d) d in V̇ − (29): of order 1 (γ = 150, overlaps ~0.1 m,
    ṡ/s ~ 0.2) at states whose quartic terms reach 1e9. Against max(|V̇|, |(29)|) it reads
    2.75e-10 at 10 states, within the 1e-9 tolerance.  So V̇ = (29) + L is the identity
    checked (to rounding, 1e-16), and L itself must be ≤ 0: the oval's scale 1 + sin(t)/5
    shrinks on (π/2, 3π/2), so L > 0 there and the check fails; the sound rotating oval's
    1e-16 passes."""
    x1, x2 = S.body_symbols(2)
    a, c = sp.Rational(6, 5), sp.Integer(1)
    oval = S.Region((S.Objective((x1**2 + x2**2) ** 2 - 2 * c**2 * (x1**2 - x2**2) + c**4 - a**4, 2),), "oval")
    for motion, holds in [
        (S.Motion(2, scale=1 + sp.sin(S.TIME) / 5, feedforward=True), False),
        (S.Motion(2, angle=3 * S.TIME / 10, feedforward=True), True),
    ]:
        ctrl = S.derive(oval, motion=motion)
        ctx = verify.Context(name="o", controller=ctrl, gains=gains(), count=12, alpha=np.full(12, 70.0), states=10, robots=12)
        (vdot,) = verify.run_checks(ctx, only=["vdot_identity"])
        assert vdot.value < 1e-14, vdot.detail  # (29) + L (L = 0 without scaling) is V̇ to rounding
        if holds:
            assert vdot.status == "passed", vdot.detail
        else:
            assert vdot.status == "failed" and vdot.reason.startswith("L > 0 at "), vdot.detail
            assert float(np.max(vdot.data["scaling"])) > 0.1  # of order 1


def test_a_growing_region_fed_forward_leaves_a_pair_term_never_positive_and_a_shrinking_one_fails():
    """Feedforward removes the region term; scaling with overlapping pairs leaves
    L = γ k_p (ṡ/s) Σ_pairs Q′(d) d in V̇ − (29), which the check names and evaluates: ≤ 0 while
    the region grows (V̇ ≤ (29) ≤ 0, passed, as with projection), > 0 while it shrinks (failed)."""
    grow = S.derive(S.ellipse(2.0, 1.0), motion=S.Motion(2, angle=S.TIME / 2, scale=1 + S.TIME / 5, feedforward=True))
    checks = verify.run_checks(ctx_for(grow), only=["vdot_identity", "moving_region_identity"])
    for c in checks:
        assert c.status == "passed", (c.name, c.detail)
    c = checks[1]
    assert "V̇ = (29) + L with L = γ k_p (ṡ/s) Σ_pairs Q′(d_ij) d_ij" in c.detail and "grows over [0, 10] s" in c.detail
    # Measured: the term reaches 0.23 against a closed form (29) of order 1e6 (γ = 150, α = 70).
    assert c.value < 1e-12 and c.data["left_over"] > 0.1
    assert verify.moving_region_note(checks) is None
    shrink = S.derive(S.ellipse(2.0, 1.0), motion=S.Motion(2, angle=S.TIME / 2, scale=1 - S.TIME / 20, feedforward=True))
    checks = verify.run_checks(ctx_for(shrink), only=["vdot_identity", "moving_region_identity"])
    c = checks[1]
    assert c.status == "failed" and c.value > 100 * c.tolerance and c.data["cause"] == "scaling"
    assert "scaling leaves V̇ = (29) + γ k_p (ṡ/s) Σ_pairs Q′(d_ij) d_ij" in c.detail
    assert _explained(c) < 1e-12 and c.data["left_over"] > 0.1
    assert checks[0].status == "failed" and checks[0].reason.startswith("L > 0 at ")
    note = verify.moving_region_note(checks)
    assert "`vdot_identity`, `moving_region_identity` fail for one cause" in note and "scaling" in note


@pytest.mark.parametrize("pair", ["paper", "barrier"])
def test_the_scaling_term_is_proved_symbolically_with_the_designs_own_pair_potential(pair):
    """V̇ − (29) − L ≡ 0 for N = 2 in every activation case, L = γ k_p (ṡ/s) Σ_pairs Q′(d) d
    written through the design's pair force, for the paper's Q and the barrier (1/d² terms).
    Without L the identity fails (the numeric checks put L at order 1 beside it), so the proof
    pins its form and sign; it holds whether the region grows or shrinks (an identity), and
    vdot_identity judges L's sign."""
    ctrl = S.derive(S.circle(1.5), motion=S.Motion(2, scale=1 + S.TIME / 5, feedforward=True), pair_potential=pair)
    ctx = verify.Context(
        name="s", controller=ctrl, gains=gains(), count=12, alpha=np.full(12, 70.0), states=10, robots=12, symbolic_robots=(2,)
    )
    got = {c.name: c for c in verify.run_checks(ctx, only=["symbolic_vdot_identity", "vdot_identity"])}
    sym, vdot = got["symbolic_vdot_identity"], got["vdot_identity"]
    assert sym.status == "passed" and "N = 2: all 8 activation cases proved" in sym.detail, sym.detail
    assert "less L = γ k_p (ṡ/s) Σ_pairs Q′(d_ij) d_ij" in sym.detail
    L = vdot.data["scaling"]  # never positive while the region grows, and not negligible
    assert vdot.status == "passed" and np.all(L <= 0) and float(np.min(L)) < -0.05


def test_along_a_run_a_growing_region_fed_forward_passes_and_a_shrinking_one_fails():
    """A circle growing 2x in 4 s, whose V never rises, passes vdot_nonpositive_trajectory
    (a two-sided check would read 1.6e-3, tolerance 1e-3): V(t) − V(t_s) = ∫ (29) + L dt
    with L ≤ 0 is one-sided, as with projection.  Shrinking 2x, L > 0 where pairs overlap and the one-sided check fails."""
    out = {}
    for name, scale in [("grow", 1 + S.TIME / 4), ("shrink", 1 - S.TIME / 8)]:
        ctrl = S.derive(S.circle(1.5), motion=S.Motion(2, scale=scale, feedforward=True))
        setup = _setup(ctrl, 40, sim.Settings(duration=4.0, output_step=0.01))
        ctx = verify.Context(
            name=name, controller=ctrl, gains=gains(), count=40, alpha=setup.alpha, setup=setup, states=10, robots=12
        )
        out[name] = {c.name: c for c in verify.run_checks(ctx, only=["vdot_nonpositive_trajectory", "certified_bounds"])}
    grow, shrink = out["grow"], out["shrink"]
    assert grow["vdot_nonpositive_trajectory"].status == "passed", grow["vdot_nonpositive_trajectory"].detail
    assert "V̇ = (29) + L, and L ≤ 0 where the premise holds" in grow["vdot_nonpositive_trajectory"].detail
    assert grow["certified_bounds"].status == "passed"
    assert shrink["vdot_nonpositive_trajectory"].status == "failed" and shrink["certified_bounds"].status == "not applicable"


def test_rotation_with_feedforward_keeps_29_in_every_numeric_identity():
    """With the turning ellipse's material velocity fed forward the premise of (29) holds again:
    the AD identity, the trajectory identity and moving_region_identity pass, and no note is written."""
    ctrl = S.derive(S.ellipse(2.0, 1.0), motion=S.Motion(2, angle=S.TIME / 2, feedforward=True))
    setup = _setup(ctrl, 12, sim.Settings(duration=1.0, output_step=0.01))
    ctx = verify.Context(name="t", controller=ctrl, gains=gains(), count=12, alpha=setup.alpha, setup=setup, states=30, robots=12)
    checks = verify.run_checks(ctx, only=["vdot_identity", "vdot_nonpositive_trajectory", "moving_region_identity"])
    for c in checks:
        assert c.status == "passed", (c.name, c.detail)
    assert checks[0].value < 1e-12
    assert "rotation leaves nothing" in checks[2].detail and checks[2].value < 1e-12
    assert verify.moving_region_note(checks) is None
    # Sanity of the run itself: the robots started inside stay inside the turning ellipse.
    run = ctx.trajectory
    assert run.status == "ok" and float(np.max(run.max_violation)) < 1e-2 and run.fraction_inside[-1] == 1.0


def test_rotation_about_a_3d_axis_with_feedforward_keeps_29():
    """In 3D W = angle'(t) K + (ṡ/s) I with K the unit axis' cross-product matrix: (29) holds too."""
    motion = S.Motion(3, angle=S.TIME / 4, axis=(1.0, 1.0, 0.0), feedforward=True)
    path = S.Path((sp.cos(S.TIME), sp.sin(S.TIME), S.TIME / 3))
    ctrl = S.derive(S.ellipsoid(), path=path, motion=motion, model=S.added_mass(3))
    got = statuses(ctx_for(ctrl), ["vdot_identity", "moving_region_identity"])
    for c in got.values():
        assert c.status == "passed" and c.value < 1e-12, (c.name, c.detail)


@pytest.mark.slow
def test_symbolic_identity_proves_rotation_with_feedforward():
    ctrl = S.derive(S.ellipse(2.0, 1.0), motion=S.Motion(2, angle=S.TIME / 2, feedforward=True))
    c = statuses(ctx_for(ctrl, symbolic_robots=(2,)), ["symbolic_vdot_identity"])["symbolic_vdot_identity"]
    assert c.status == "passed" and "all 8 activation cases proved" in c.detail, c.detail


def test_moving_region_identity_not_applicable_without_motion():
    c = statuses(ctx_for(S.derive(S.circle())), ["moving_region_identity"])["moving_region_identity"]
    assert c.status == "not applicable"


def test_symbolic_vdot_identity_proves_the_circle_and_catches_a_flip():
    ctrl = S.derive(S.circle())
    c = statuses(ctx_for(ctrl), ["symbolic_vdot_identity"])["symbolic_vdot_identity"]
    assert c.status == "passed" and "all 8 activation cases proved" in c.detail
    assert "N = 3: all 64 activation cases proved" in c.detail
    # The flipped law leaves remainders in most cases; N = 2 suffices to show it (a
    # non-zero remainder is a large polynomial, so N = 3 would take minutes).
    bad = _flipped_adaptation(ctrl)
    c = statuses(ctx_for(bad, symbolic_robots=(2,)), ["symbolic_vdot_identity"])["symbolic_vdot_identity"]
    assert c.status == "failed" and "N = 2: case 1 of 8, [a0_0=0,a1_0=0,b0_1=0], is shown non-zero" in c.detail
    assert "the other 7 cases are not screened" in c.detail and "N = 3: not run" in c.detail


def test_cancellation_certificate_separates_or_balances():
    ctrl = S.derive(S.circle(1.0))
    # One robot outside, at (2, 0): Δξ points along +x1, w = (1, 0) separates.
    one = np.array([[2.0, 0.0], [0.0, 0.0]])
    c = statuses(ctx_for(ctrl, configuration=one), ["cancellation_certificate"])["cancellation_certificate"]
    assert c.status == "passed" and "holds" in c.detail
    # Two robots outside on opposite sides: their region forces balance (λ = ½, ½).
    two = np.array([[2.0, 0.0], [-2.0, 0.0], [0.0, 0.0]])
    c = statuses(ctx_for(ctrl, configuration=two), ["cancellation_certificate"])["cancellation_certificate"]
    # Robots 1 and 2 (numbered from 1, as everywhere a user reads them) are the two outside.
    assert c.status == "warning" and "robots [1, 2] can balance" in c.detail


def test_capacity_numbers():
    # Circle of radius 1.5, r = 0.3: π 1.5² / (√3/2 · 0.09) ≈ 90.7 robots by hexagonal packing.
    c = statuses(ctx_for(S.derive(S.circle(1.5))), ["capacity"])["capacity"]
    low = float(c.detail.split("holds about ")[1].split()[0])
    assert 86 <= low <= 95
    assert c.status == "passed"  # 20 robots
    ctx = ctx_for(S.derive(S.circle(1.5)))
    ctx.count = 150
    assert statuses(ctx, ["capacity"])["capacity"].detail.startswith("infeasible")
    # A circle shrinking as s(t) = 1 − 0.3 t over a 2 s run is smallest at t = 2 s, s = 0.4: its area
    # π (0.4 · 1.5)² = 1.131 holds 1.131 / (√3/2 · 0.09) = 14.5 (judged at s = 1, the
    # area would pass, where simulate says over capacity at the end).
    shrink = ctx_for(S.derive(S.circle(1.5), motion=S.Motion(2, scale=1 - 3 * S.TIME / 10, feedforward=True)), duration=2.0)
    c = statuses(shrink, ["capacity"])["capacity"]
    assert "at its smallest over the run (t = 2 s, scaled by 0.4)" in c.detail, c.detail
    assert float(c.detail.split("holds about ")[1].split()[0]) == 15 and c.status == "warning"  # 20 > 0.9 · 14.5


@pytest.mark.slow
def test_verify_cli_writes_reports(tmp_path):
    out = tmp_path / "v"
    code = main(["verify", "paper-circle", "--states", "50", "--out", str(out), "--set", "simulation.duration=1"])
    report = json.loads((out / "report.json").read_text())
    assert code == (0 if report["passed"] else 1)
    names = [c["name"] for c in report["checks"]]
    assert names == [n for n, _ in verify.REGISTRY]
    for name in [*IDENTITIES, "symbolic_vdot_identity", "vdot_nonpositive_trajectory"]:
        assert next(c for c in report["checks"] if c["name"] == name)["status"] == "passed", name
    assert (out / "report.md").read_text().startswith("# Verification of paper-circle")
    page = (out / "report.html").read_text()
    assert "data:image/png;base64," in page and "\\max" in page


def test_region_checks_fail_on_a_kink_and_on_an_unbounded_region():
    x1, x2 = S.body_symbols(2)
    # |x1| has a kink on x1 = 0 inside the region: not C¹ where the controller needs it.
    kinked = S.Region((S.Objective(sp.Abs(x1) + x2**2 - 1, 2),), "kinked")
    c = _fails(S.derive(kinked), "objective_conditions")
    assert "objective 1" in c.detail
    # A half-plane alone: its potential is not radially unbounded and the region has no bound.
    half = S.derive(S.half_plane((1.0, 0.0), 1.0))
    assert "expected a bounded region" in _fails(half, "objective_conditions").detail
    _fails(half, "region_nonempty_bounded")
    assert statuses(ctx_for(S.derive(S.circle())), ["region_nonempty_bounded"])["region_nonempty_bounded"].status == "passed"


def test_model_structure_samples_the_path_over_the_whole_run(tmp_path):
    # D11 = b - c max(0, x1 - 13)^2 is negative for x1 > 13 + sqrt(b/c) = 13.5, which the
    # path x = (t, 0) reaches at t = 13.5 s of a 20 s run, past t = 10 s: model_structure
    # samples t in [0, max(10 s, duration)].
    (tmp_path / "sled.toml").write_text(
        'name = "sled"\ndimension = 2\n[path]\nx = ["t", "0"]\n[[objective]]\nexpr = "x1**2 + x2**2 - 2.25"\n'
        '[robots]\ncount = 6\nmodel = "custom"\nestimate = [0.5, 0.5, 0.5]\n[model]\n'
        'parameters = { m = 1.0, b = 0.5, c = 2.0 }\nM = [["m", "0"], ["0", "m"]]\n'
        'D = [["b - c*Max(0, x1 - 13)**2", "0"], ["0", "b"]]\n'
    )
    got = {}
    for duration in (20, 8):
        setup = load_scenario(str(tmp_path / "sled.toml"), [f"simulation.duration={duration}"]).setup()
        (got[duration],) = verify.run_checks(verify.Context.from_setup(setup, states=10, robots=4), only=["model_structure"])
    assert got[20].status == "failed" and "along the path for t in [0, 20] s" in got[20].detail, got[20].detail
    # over [0, 10] s the box of twice the region's extent about the path reaches x1 = 13:
    # D11 = b there, and the sampled verdict holds (not proved, and said so)
    assert got[8].status == "passed" and "along the path for t in [0, 10] s" in got[8].detail, got[8].detail


def test_vdot_identity_is_judged_where_the_objectives_are_defined(recwarn):
    # A disk cut by log(x1 + 1/2) - 1 <= 0 (x1 <= e - 1/2; f2 is not defined for
    # x1 <= -1/2): random robots are not placed where log has no value, a state no run
    # reaches and a NaN residual.
    x1, _ = S.body_symbols(2)
    cut = S.circle() & S.Region((S.Objective(sp.log(x1 + sp.Rational(1, 2)) - 1, 2),), "cut")
    ctx = ctx_for(S.derive(cut), states=40)
    # the state sampler puts every robot where both f_l are finite (about a third of its
    # first draws at the default spread fall at x1 <= -1/2)
    rng = np.random.default_rng(3)
    for _ in range(5):
        t, X, *_ = random_state(ctx, rng, ctx.robots)
        assert np.all(X[:, 0] - S.Path.paper(2).at(t)[0][0] > -0.5)
    c = statuses(ctx, ["vdot_identity"])["vdot_identity"]
    assert c.status == "passed" and c.value < 1e-12, c.detail
    assert not [w for w in recwarn if issubclass(w.category, RuntimeWarning)]
    # a design defined everywhere draws the same states as a plain draw of the generator
    plain = ctx_for(S.derive(S.circle()))
    a = random_state(plain, np.random.default_rng(5), 12)
    x = np.random.default_rng(5)
    geo = plain.geometry
    t = float(x.uniform(0, 10))
    Z = geo.interior_point + x.normal(scale=0.8 * geo.bounding_radius, size=(12, 2))
    assert a[0] == t and np.array_equal(a[1][3:6], (S.Path.paper(2).at(t)[0] + Z)[3:6])


@pytest.mark.parametrize(
    ("cut", "trend", "status"),
    [
        # f = 1 - log(x1 + 2): at δ from the edge x1 = -2, f = 1 - log δ, which rises by
        # log(1e9) = 20.7 from δ = 1e-3 to 1e-12: the potential keeps robots off the edge
        (lambda x1: 1 - sp.log(x1 + 2), "rises without bound", "warning"),
        # f = log(x1 + 2) - 1 = log δ - 1 falls towards the edge: it is inside the region's side
        (lambda x1: sp.log(x1 + 2) - 1, "falls without bound", "failed"),
        # f = sqrt(δ) - 3 -> -3: finite at the edge, nothing keeps a robot from crossing it
        (lambda x1: sp.sqrt(x1 + 2) - 3, "stays finite towards it (-3 at 1e-12", "failed"),
    ],
)
def test_an_edge_of_an_objectives_domain_is_judged_by_what_f_does_there(cut, trend, status):
    # Not every domain edge reads "(masked: f < 0 there)" and a warning: not where f rises to
    # +inf there (it is outside), nor where robots in the region can reach it.
    x1, _ = S.body_symbols(2)
    region = S.circle(2.0) & S.Region((S.Objective(cut(x1), 2),), "cut")
    (issue,) = smoothness_issues(region.objectives[1])
    assert issue.edge and issue.masked and issue.barrier == (status == "warning")
    assert issue.point[0] == pytest.approx(-2.0)
    c = statuses(ctx_for(S.derive(region)), ["objective_conditions"])["objective_conditions"]
    assert c.status == status and trend in c.detail and "masked" not in c.detail, c.detail


@pytest.mark.slow
def test_steady_state_is_met_when_settled_and_says_what_is_not():
    # 5 robots in a disk that holds ~90: after 20 s every conclusion of the theorem holds.
    ctrl = S.derive(S.circle(1.5))
    g = gains()

    def run(duration: float) -> verify.Check:
        setup = _setup(ctrl, 5, sim.Settings(duration=duration))
        ctx = verify.Context(name="t", controller=ctrl, gains=g, count=5, alpha=setup.alpha, setup=setup)
        return statuses(ctx, ["steady_state"])["steady_state"]

    settled = run(20.0)
    assert settled.status == "passed" and "NOT met" not in settled.detail, settled.detail
    early = run(0.02)  # still accelerating towards ẋ_o (K_s = 30: a time constant of ~0.03 s)
    assert early.status == "warning" and "Δẋ_i → 0: NOT met" in early.detail, early.detail


def test_distance_outside_is_the_distance_to_the_circle_along_the_path():
    from swarmshape.sim.diagnose import distance_outside  # used by verify's steady_state and simulate's warnings

    ctrl = S.derive(S.circle(1.5))
    t = 0.7
    xo = ctrl.path.at(t)[0]
    # Robots at distance d from the moving centre: the distance to the circle is d − R = 0.01
    # for d = 1.51 (not the first-order f/|∇f| = (d² − R²)/(2d) = 0.0099669),
    # and 0 inside (d = 1.0).
    X = xo + np.array([[1.51, 0.0], [0.0, 1.0]])
    fmax, got = distance_outside(ctrl, t, X)
    np.testing.assert_allclose(fmax, np.linalg.norm(X - xo, axis=1) ** 2 - 1.5**2, rtol=1e-12)
    np.testing.assert_allclose(got, [0.01, 0.0], rtol=1e-9, atol=1e-12)


def test_context_from_setup_judges_at_most_5_s_saved_every_2_ms():
    # The policy: duration min(T, 5 s), output step min(Δ, 2 ms); everything else is the scenario's.
    long = load_scenario("paper-circle").setup()  # 20 s saved every 0.05 s
    ctx = verify.Context.from_setup(long, states=7, symbolic_robots=[2])
    assert long.settings.duration == 20.0 and ctx.setup.settings == replace(long.settings, duration=5.0, output_step=0.002)
    assert (ctx.name, ctx.count, ctx.states, ctx.symbolic_robots, ctx.run) == ("paper-circle", 100, 7, (2,), None)
    assert ctx.setup.controller is long.controller and np.array_equal(ctx.alpha, long.alpha)
    short = load_scenario("paper-circle", ["simulation.duration=1"]).setup()
    assert verify.Context.from_setup(short).setup.settings == replace(short.settings, output_step=0.002)
    fine = load_scenario("paper-circle", ["simulation.duration=1", "simulation.output_step=0.001"]).setup()
    assert verify.Context.from_setup(fine).setup.settings == fine.settings
    # design and backend are built once, and are not constructor fields
    assert ctx.design is ctx.design and "design" not in {f.name for f in dataclasses.fields(verify.Context)}
    with pytest.raises(TypeError):
        verify.Context("t", long.controller, long.gains, 100, long.alpha)


def test_cli_verify_judges_the_trajectory_of_from_setup(tmp_path, monkeypatch):
    seen = []

    def run_checks(ctx, only=None, progress=None, **kw):
        seen.append(ctx)
        return []

    monkeypatch.setattr(verify, "run_checks", run_checks)
    assert main(["verify", "paper-circle", "--set", "simulation.duration=8", "--out", str(tmp_path / "v")]) == 0
    (ctx,) = seen
    assert ctx.setup.settings.duration == 5.0 and ctx.setup.settings.output_step == 0.002 and ctx.run is None


def test_the_trajectory_checks_of_a_run_that_stopped_are_inconclusive_where_they_held():
    # A run that runs out of its step budget at t = 0.12 s is not judged "passed" by the
    # checks of the whole run (steady_state at its last sample, V̇ and the certified bounds
    # over its first 0.12 s).  The same run to its end passes them.
    names = ["vdot_nonpositive_trajectory", "certified_bounds", "steady_state", "cancellation_certificate"]
    sets = ["robots.count=12", "simulation.duration=1"]
    verdicts = {}
    for budget in ([], ["simulation.max_steps=60"]):
        ctx = verify.Context.from_setup(load_scenario("paper-circle", [*sets, *budget]).setup(), states=10, robots=6)
        checks = verify.run_checks(ctx, only=names)
        verdicts[bool(budget)] = {c.name: c.status for c in checks}
        if budget:
            assert ctx.run.status == "failed"
            assert ctx.run.reason.startswith(f"step budget exhausted: 60 step attempts ({ctx.run.steps} accepted) by t = ")
            assert all("the run stopped (failed: step budget exhausted" in c.detail for c in checks)
            # the headline says the run stopped, not a bare "passed (3 inconclusive)"
            stop = f"its trajectory run stopped (failed) at t = {float(ctx.run.times[-1]):.3g} s"
            assert verify.headline(checks) == f"passed (3 inconclusive); {stop}"
            # also when each check runs in a child process, as the CLI's --budget runs them
            fresh = verify.Context.from_setup(load_scenario("paper-circle", [*sets, *budget]).setup(), states=10, robots=6)
            assert verify.headline(verify.run_checks(fresh, only=names[:1], budget=60)) == f"passed (1 inconclusive); {stop}"
        else:
            assert verify.headline(checks) == "passed"
    assert verdicts[False] == dict.fromkeys(names, "passed")
    # the LP's answer is about the configuration it is given, which a stop does not change
    assert verdicts[True] == {**dict.fromkeys(names[:3], "inconclusive"), "cancellation_certificate": "passed"}


def test_a_run_that_stopped_before_its_samples_is_not_called_no_trajectory():
    # max_steps = 2 stops the run before its first 2 ms sample, and
    # vdot_nonpositive_trajectory says why, not "not applicable: no trajectory".
    setup = load_scenario("paper-circle", ["robots.count=6", "simulation.max_steps=2"]).setup()
    ctx = verify.Context.from_setup(setup, states=10, robots=6)
    (check,) = verify.run_checks(ctx, only=["vdot_nonpositive_trajectory"])
    assert check.status == "inconclusive" and check.detail.startswith("the run stopped (failed: step budget exhausted")
