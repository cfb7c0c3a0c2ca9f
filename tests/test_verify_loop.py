"""Verification of the robot's loop: the run's local rate (codegen.rate.run_rate) and its checks."""

from __future__ import annotations

import numpy as np
import pytest
from swarmshape.codegen.rate import run_rate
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
