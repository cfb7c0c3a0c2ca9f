"""Verification of the robot's loop: the run's local rate (codegen.rate.run_rate) and its checks."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from swarmshape.codegen.rate import run_rate
from swarmshape.sim.diagnose import SwarmshapeWarning
from swarmshape.symbolic import geometry

from swarmshape import codegen, load_scenario

# The paper's circle (36): R = 1.5 m, k = 1, α = 70, γ = 150, k_ij = 1, r = 0.3 m, K_s = 30,
# mass-damper robots with M = 1 kg (θ = (M, β) = (1, 0.5)).
R, ALPHA, GAMMA, KS, r = 1.5, 70.0, 150.0, 30.0, 0.3
THETA = np.array([1.0, 0.5])


@pytest.fixture(scope="module")
def paper():
    setup = load_scenario("paper-circle").setup()
    design = codegen.build(setup.controller, setup.gains)
    centre = np.asarray(setup.controller.path.at(0.0)[0], dtype=float).ravel() + geometry(setup.controller.region).interior_point
    return design, centre


def _one_sample(design, X, H=None):
    X = np.asarray(X, dtype=float)[None]
    N = X.shape[1]
    H = np.tile(THETA, (1, N, 1)) if H is None else np.asarray(H, dtype=float)[None]
    return run_rate(design, np.array([0.0]), X, np.zeros_like(X), H, np.full(N, ALPHA), THETA)


def test_run_rate_just_outside_the_circle_is_the_boundary_rate(paper):
    # f = |x − c|² − R², P = (k/2) max(0, f)², Δξ = k f ∇f: ∂Δξ/∂x = k (∇f ∇fᵀ + f ∇²f) → k (2R)² e₁e₁ᵀ
    # as f → 0⁺ (∇f = 2R e₁), so α ∂Δξ/∂x has the eigenvalue α k (2R)² = 70 · 9 = 630 s⁻¹.  With θ̂ = θ
    # (M̂ = M = 1), M⁻¹(K_s + M̂ A) = 30 I + A: λ = 30 + 630 = 660 s⁻¹, the region term the larger.
    design, centre = paper
    rr = _one_sample(design, [np.add(centre, [R + 1e-7, 0.0])])
    assert rr.region == pytest.approx(ALPHA * (2 * R) ** 2, rel=1e-5)
    assert rr.rate == pytest.approx(KS + ALPHA * (2 * R) ** 2, rel=1e-5)
    assert (rr.term, rr.robot, rr.contacts, rr.factor, rr.s_loop) == ("region", 0, 0, pytest.approx(1.0), pytest.approx(KS))


def test_run_rate_grows_with_the_mass_estimate(paper):
    # M̂ = 2 M: M⁻¹(K_s + M̂ A) = 30 I + 2 A, λ = 30 + 2 · 630 = 1290 s⁻¹; the estimates' factor M̂/M = 2.
    design, centre = paper
    rr = _one_sample(design, [np.add(centre, [R + 1e-7, 0.0])], H=[[2.0, 0.5]])
    assert rr.factor == pytest.approx(2.0)
    assert rr.rate == pytest.approx(KS + 2 * ALPHA * (2 * R) ** 2, rel=1e-5)


@pytest.mark.parametrize(
    ("d", "term", "rate"),
    [
        # Q = (k/2) max(0, g)², g = r² − |Δx|², Δx = x_i − x_j: Δρ_ij = k g ∂g/∂x_i = −2k g Δx, so
        # ∂Δρ_ij/∂x_i = 4k Δx Δxᵀ − 2k g I: eigenvalue 6k d² − 2k r² along Δx, −2k (r² − d²) across.
        # d = 0.29: 150 · (6 · 0.0841 − 0.18) = 48.69 along (the larger), so λ = 30 + 48.69 = 78.69 s⁻¹.
        (0.29, "pair", KS + GAMMA * (6 * 0.29**2 - 2 * r**2)),
        # d = 0.2: 150 · 0.06 = 9 along, 150 · (−0.1) = −15 across; 30 I + A has 39 and 15: λ = 39 s⁻¹,
        # and K_s/M = 30 is larger than either pair eigenvalue's magnitude.
        (0.2, "s-loop", KS + GAMMA * (6 * 0.2**2 - 2 * r**2)),
    ],
)
def test_run_rate_of_a_pair_in_contact_is_the_hand_derived_one(paper, d, term, rate):
    design, centre = paper
    rr = _one_sample(design, [np.add(centre, [-d / 2, 0.0]), np.add(centre, [d / 2, 0.0])])  # deep inside: Δξ = 0
    assert rr.region == pytest.approx(0.0, abs=1e-9)
    assert rr.pair == pytest.approx(GAMMA * max(abs(6 * d**2 - 2 * r**2), 2 * (r**2 - d**2)), rel=1e-9)
    assert (rr.rate, rr.term, rr.contacts) == (pytest.approx(rate, rel=1e-9), term, 1)


def test_run_rate_counts_only_the_slots_nearest_neighbours(paper):
    # Robot 0 between neighbours at +0.29 and −0.25 along e₁ (robots 1 and 2, 0.54 apart: no contact).
    # Along e₁ the pair eigenvalues 150 (6d² − 2r²) add: 48.69 + 29.25 = 77.94 s⁻¹ for robot 0 with both.
    # With one slot robot 0 keeps only the nearest (0.25: 29.25), and robot 1's 48.69 is the largest.
    design, centre = paper
    X = np.array([[centre, np.add(centre, [0.29, 0.0]), np.add(centre, [-0.25, 0.0])]])
    H = np.tile(THETA, (1, 3, 1))
    one = run_rate(design, np.array([0.0]), X, np.zeros_like(X), H, np.full(3, ALPHA), THETA, slots=1)
    both = run_rate(design, np.array([0.0]), X, np.zeros_like(X), H, np.full(3, ALPHA), THETA)
    along = [GAMMA * (6 * d**2 - 2 * r**2) for d in (0.29, 0.25)]
    assert (both.pair_max, both.pair_contacts) == (pytest.approx(sum(along), rel=1e-9), 2)
    assert (one.pair_max, one.pair_contacts) == (pytest.approx(along[0], rel=1e-9), 1)


def _context(sets, run=None):
    from swarmshape.verify.checks import Context

    return Context.from_setup(load_scenario("paper-circle", sets).setup(), run=run)


# A small swarm's first 0.2 s under continuous control: the run control_rate judges at every rate below.
SMALL = ["robots.count=10", "simulation.duration=0.2", "simulation.control=continuous"]


@pytest.fixture(scope="module")
def small_lambda():
    from swarmshape.verify.checks import control_rate

    ctx = _context([*SMALL, "controller.rate=1000"])
    first = control_rate(ctx)
    return first.data["rate"].rate, ctx.trajectory


@pytest.mark.parametrize(("share", "verdict"), [(0.4, "failed"), (0.75, "warning"), (1.5, "passed")])
def test_control_rate_fails_below_half_lambda_warns_below_lambda_and_passes_above(small_lambda, share, verdict):
    # λ dt = λ / rate: 1/0.4 = 2.5 ≥ 2 (the held loop diverges), 1/0.75 = 1.33 (stable, oscillating), 1/1.5 < 1.
    from swarmshape.verify.checks import control_rate

    lam, run = small_lambda
    out = control_rate(_context([*SMALL, f"controller.rate={share * lam}"], run=run))
    assert (out.status, out.value) == (verdict, pytest.approx(1 / share, rel=1e-9))
    if verdict != "passed":
        assert f"λ = {lam:.4g} Hz to pass" in out.reason and f"λ/2 = {lam / 2:.4g} Hz" in out.reason


def test_control_rate_without_a_rate_is_not_applicable():
    from swarmshape.verify.checks import control_rate

    out = control_rate(_context(["robots.count=2", "simulation.duration=0.01"]))
    assert out.status == "not applicable" and "no [controller] rate" in out.detail


def test_control_rate_fails_when_the_sampled_run_diverges(small_lambda):
    # At a third of λ (λ dt = 3 > 2) the sampled loop diverges: failed, naming the rate λ the
    # continuous run's states need.
    from swarmshape.verify.checks import control_rate

    lam, run = small_lambda
    ctx = _context(["robots.count=10", "simulation.duration=0.2", f"controller.rate={lam / 3}"], run=run)
    out = control_rate(ctx)
    assert out.status == "failed" and "diverged" in out.reason and f"λ = {lam:.4g} Hz to pass" in out.reason


# One robot alone, at rest inside the paper's circle (Δξ = 0, no pair): s(0) = ẋ − ẋ_r = −ẋ_o(0) = −(1, 2)
# for x_o = (t, 2 sin t), ẍ_r(0) = ẍ_o(0) = 0, and θ̂(0) = (M̂, β̂) = (0.5, 0), so Y θ̂ = M̂ ẍ_r + β̂ ẋ_r = 0 and
# u(0) = −K_s s(0) = 30 (1, 2): ‖u(0)‖ = 30 √5 = 67.08 N.  V(0) = ½ sᵀ M s + ½ (θ − θ̂)ᵀ L⁻¹ (θ − θ̂)
# = ½ · 5 + ½ (0.5² + 0.5²) / 0.05 = 7.5, so the bound K_s √(2 V(0) / M) + ‖Y θ̂‖ = 30 √15 = 116.2 N.
ALONE = ["robots.count=1", "simulation.duration=0.1"]
START = 30 * np.sqrt(5)


def test_force_limit_without_max_force_reports_the_start_force_and_its_bound():
    from swarmshape.verify.checks import force_limit

    out = force_limit(_context(ALONE))
    assert out.status == "not applicable"
    assert (out.data["start_force"], out.data["start_bound"]) == (
        pytest.approx(START, rel=1e-9),
        pytest.approx(30 * np.sqrt(15), rel=1e-9),
    )


def test_force_limit_passes_above_the_largest_force_and_reports_saturation_below():
    from swarmshape.verify.checks import force_limit

    ctx = _context([*ALONE, "robots.max_force=50"])
    low = force_limit(ctx)
    largest = low.data["largest"]
    assert largest >= START * (1 - 1e-9)  # the start's force is one of the run's
    assert low.status == "warning" and "from the start to t = " in low.reason and low.data["robots"] == [0]
    assert 0 < low.data["share"] < 1 and 0 < low.data["saturated_until"] <= 0.1
    high = force_limit(_context([*ALONE, f"robots.max_force={1.01 * largest}"], run=ctx.trajectory))
    assert high.status == "passed" and high.data["share"] == 0.0


def test_v_departure_is_the_largest_relative_gap_over_the_common_times():
    # V_cont = (2, 4, 8), V_sampled = (2, 5, 7): gaps 0, 1/4, 1/8 of V_cont, the largest 0.25 at t = 0.1.
    from types import SimpleNamespace

    from swarmshape.verify.checks.loop import v_departure

    cont = SimpleNamespace(times=np.array([0.0, 0.1, 0.2]), lyapunov=np.array([2.0, 4.0, 8.0]))
    samp = SimpleNamespace(times=np.array([0.0, 0.1, 0.2]), lyapunov=np.array([2.0, 5.0, 7.0]))
    assert v_departure(cont, samp) == (pytest.approx(0.25), pytest.approx(0.1))


def test_the_report_says_what_29_does_not_claim_and_the_sampled_departure(small_lambda, tmp_path):
    import json

    from swarmshape.verify.checks import control_rate
    from swarmshape.verify.checks.loop import v_departure
    from swarmshape.verify.report import write_report

    lam, run = small_lambda
    ctx = _context(["robots.count=10", "simulation.duration=0.2", f"controller.rate={1.5 * lam}"], run=run)
    out = control_rate(ctx)
    assert out.status == "passed" and ctx.sampled_run is not None
    dv, _ = v_departure(ctx.trajectory, ctx.sampled_run)
    write_report(ctx, [out], tmp_path)
    loop = json.loads((tmp_path / "report.json").read_text())["loop"]
    assert "not claimed while u is saturated" in loop and "between the samples" in loop and f"by {dv:.3g} of it" in loop
    assert "**The robot's loop.**" in (tmp_path / "report.md").read_text()
    plain = _context(["robots.count=2", "simulation.duration=0.01"])
    write_report(plain, [control_rate(plain)], tmp_path / "plain")
    assert json.loads((tmp_path / "plain" / "report.json").read_text())["loop"] is None
    # the certified bounds are the continuous loop's, and say which run they judge
    from swarmshape.verify.checks import certified_bounds

    assert "(verify's continuous run" in certified_bounds(ctx).detail
    assert "continuous run" not in certified_bounds(plain).detail


def test_force_limit_per_axis_clips_the_axis_over_its_limit():
    # u(0) = 30 (1, 2) = (30, 60) N (above): within 70 N on the first axis, over 50 N on the second.
    from swarmshape.verify.checks import force_limit

    out = force_limit(_context([*ALONE, "robots.max_force=[70, 50]"]))
    assert out.status == "warning" and "(per axis) from the start to t = " in out.reason


def test_the_trajectory_checks_judge_the_continuous_run_of_a_sampled_scenario():
    # (29) is the continuous loop's: a sampled scenario's trajectory run is continuous; one without a
    # rate keeps its settings as they are (a campaign's run is then verify's).
    from swarmshape.verify import trajectory_setup

    sampled = load_scenario("paper-circle", ["controller.rate=500", "simulation.duration=1"]).setup()
    assert sampled.control == "sampled" and trajectory_setup(sampled).control == "continuous"
    plain = load_scenario("paper-circle", ["simulation.duration=1", "simulation.output_step=0.002"]).setup()
    assert trajectory_setup(plain).settings == plain.settings


def test_the_saturation_span_names_every_stretch():
    """Saturated at samples 0–2 and 5–6 of 10 (t = 0.1 k): from the start to the first free time,
    0.3 s, then again until the last saturated one, 0.6 s, two stretches; a run saturated only
    later says so; one saturated to its end says "the end"."""
    from swarmshape.verify.checks.loop import saturation_span

    t = 0.1 * np.arange(10)
    over = np.zeros(10, dtype=bool)
    over[[0, 1, 2, 5, 6]] = True
    said, first_free, hits, stretches = saturation_span(t, over)
    assert said == "from the start to t = 0.3 s, then again until t = 0.6 s (2 stretches)"
    assert (first_free, stretches) == (3, 2) and hits.tolist() == [0, 1, 2, 5, 6]
    later = np.zeros(10, dtype=bool)
    later[4:] = True
    assert saturation_span(t, later)[0] == "not at the start: from t = 0.4 s until the end (1 stretch)"
    assert saturation_span(t, np.ones(10, dtype=bool))[0] == "for the whole run"


@pytest.mark.slow
def test_the_paper_circle_fails_control_rate_at_250_hz_and_passes_at_1_khz():
    """paper-circle (100 robots): at 250 Hz the sampled run diverges and control_rate fails, naming
    λ over the continuous run's states — the region term α k |∇f|² = 630 1/s just outside the
    boundary times the estimates' factor M̂/M (M̂(0) = 0.5, adapting) plus K_s/M = 30 — between
    the factor-1/2 value 345 and the θ̂ = θ value 660 1/s; at 1 kHz λ dt < 1 and it passes."""
    from swarmshape.verify import Verdict

    def judged(rate):
        sc = load_scenario("paper-circle", [f"controller.rate={rate}", "simulation.duration=1"])
        with warnings.catch_warnings():  # the run's and the check's own warnings, asserted on below
            warnings.simplefilter("ignore", SwarmshapeWarning)
            (check,) = sc.verify(only=["control_rate"], states=10).checks
        return check

    slow = judged(250)
    assert slow.status == Verdict.FAILED and "diverged" in slow.detail
    lam = slow.data["rate"].rate
    assert 30 + 0.5 * 630 < lam < 30 + 630
    assert f"λ = {lam:.4g} Hz to pass" in slow.detail and f"λ/2 = {lam / 2:.4g} Hz" in slow.detail
    fast = judged(1000)
    assert fast.status == Verdict.PASSED and fast.value < 1


@pytest.mark.slow
def test_the_paper_circle_with_a_50_n_limit_saturates_at_the_start_and_force_limit_says_for_how_long():
    """paper-circle at 1 kHz with max_force = 50 N: a robot at rest with no neighbour within r at t = 0
    has s = −ẋ_r = −ẋ_o(0) = −(1, 2) and Y θ̂ = M̂ ẍ_o(0) + β̂ ẋ_o(0) = 0 (ẍ_o(0) = 0, β̂(0) = 0), so
    u(0) = K_s (1, 2), ‖u(0)‖ = 30 √5 = 67.1 N > 50 N: saturated from the start, and the check names
    until when."""
    from swarmshape.verify import Verdict

    sc = load_scenario("paper-circle", ["controller.rate=1000", "robots.max_force=50", "simulation.duration=1"])
    with warnings.catch_warnings():  # the run's warnings and the check's own, asserted on below
        warnings.simplefilter("ignore", SwarmshapeWarning)
        (check,) = sc.verify(only=["force_limit"], states=10).checks
    assert check.status == Verdict.WARNING
    assert "u saturated at max_force = 50 N (on ‖u‖) from the start to t = " in check.detail
    assert check.data["saturated_until"] > 0 and check.data["largest"] > 50
