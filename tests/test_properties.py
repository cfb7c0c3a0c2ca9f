"""Property tests (hypothesis, derandomised): force cancellation, the V̇ identity and
relabelling invariance hold on random swarm states of sound designs, and random valid
designs give finite functions that agree across the three backends."""

from __future__ import annotations

import numpy as np
import pytest
import swarmshape.codegen as cg
import swarmshape.symbolic as S
import sympy as sp
from designs import close, gains, random_states
from hypothesis import given, settings
from hypothesis import strategies as st
from swarmshape.sim.rhs import closed_loop
from swarmshape.verify.checks import VdotEvaluator, random_state

from swarmshape import verify

CTRL = S.derive(S.crescent(), model=S.added_mass(2))
DESIGN = cg.build(CTRL, gains())
BACKEND = cg.make_backend(DESIGN, "compiled")
CTX = verify.Context(name="prop", controller=CTRL, gains=gains(), count=20, alpha=np.full(20, 70.0), robots=16)
EVAL = VdotEvaluator(CTX)


def _state(seed: int, N: int):
    return random_state(CTX, np.random.default_rng(seed), N)


@settings(max_examples=40)
@given(seed=st.integers(0, 2**32 - 1), N=st.integers(2, 40))
def test_interaction_forces_cancel(seed, N):
    """Property: Σ_i Δρ_i = 0 and Σ_i dΔρ_i/dt = 0 for any state (pairs cancel, (10))."""
    _, X, V, _, _, _, pi, pj = _state(seed, N)
    rho, rhod = BACKEND.interactions(X, V, pi, pj)
    scale = max(float(np.abs(rho).sum()), 1e-300)
    assert np.linalg.norm(rho.sum(axis=0)) <= 1e-12 * scale
    assert np.linalg.norm(rhod.sum(axis=0)) <= 1e-12 * max(float(np.abs(rhod).sum()), 1e-300)


@settings(max_examples=40)
@given(seed=st.integers(0, 2**32 - 1), N=st.integers(2, 30))
def test_vdot_identity_on_random_states(seed, N):
    """Property: dV/dt along the closed loop (AD) equals the closed form (29) and is ≤ 0."""
    t, X, V, H, alpha, theta, pi, pj = _state(seed, N)
    dV, closed, _ = EVAL(t, X, V, H, alpha, theta, pi, pj)
    assert closed <= 0
    assert abs(dV - closed) <= 1e-9 * max(abs(closed), 1.0)


@settings(max_examples=30)
@given(seed=st.integers(0, 2**32 - 1), N=st.integers(2, 30), perm_seed=st.integers(0, 1000))
def test_right_hand_side_is_invariant_to_relabelling(seed, N, perm_seed):
    """Property: permuting the robots permutes (ẍ, θ̂̇) the same way: robots are anonymous."""
    t, X, V, H, alpha, theta, pi, pj = _state(seed, N)
    swarm = cg.Swarm(alpha, theta)
    A, Hd = closed_loop(BACKEND, t, X, V, H, pi, pj, swarm)
    perm = np.random.default_rng(perm_seed).permutation(N)
    inv = np.argsort(perm)
    A2, Hd2 = closed_loop(BACKEND, t, X[perm], V[perm], H[perm], inv[pi], inv[pj], cg.Swarm(alpha[perm], theta[perm]))
    np.testing.assert_allclose(A2, A[perm], rtol=1e-12, atol=1e-12 * max(1.0, float(np.abs(A).max())))
    np.testing.assert_allclose(Hd2, Hd[perm], rtol=1e-12, atol=1e-12 * max(1.0, float(np.abs(Hd).max())))


def _scaled(shape: S.Shape, factor: float) -> S.Region:
    """A built-in shape with every length scaled (weights, angles and exponents kept)."""
    params = {}
    for key, value in shape.parameters.items():
        if key in ("k", "angle", "p", "normal") or isinstance(value, str):  # a polygon's sharpness "auto" follows its size
            params[key] = value
        elif isinstance(value, list):
            params[key] = np.round(factor * np.asarray(value, dtype=float), 6).tolist()
        else:
            params[key] = round(factor * value, 6)
    region = shape.build(**params)
    return region & S.circle(3.0 * factor) if shape.name == "half-plane" else region  # alone it is unbounded


@pytest.mark.slow
@settings(max_examples=8)
@given(
    shape=st.sampled_from(sorted(S.SHAPES)),
    factor=st.floats(0.5, 2.0),
    model=st.sampled_from(sorted(S.MODELS)),
    spin=st.sampled_from([0, 1]),
    kp=st.floats(0.1, 5.0),
    alpha=st.floats(5.0, 100.0),
    r=st.floats(0.1, 0.5),
    seed=st.integers(0, 2**32 - 1),
)
def test_random_valid_designs_agree_across_backends(shape, factor, model, spin, kp, alpha, r, seed):
    """Property: any built-in shape, size, model, rotation and gains gives finite robot and
    pair terms on which compiled C, the CasADi VM and numpy agree to 1e-12."""
    sh = S.SHAPES[shape]
    n = sh.dimension
    motion = S.Motion(n, angle=S.TIME * sp.Rational(1, 3)) if spin else S.Motion(n)
    path = S.Path.paper(n)
    ctrl = S.derive(_scaled(sh, factor), path=path, motion=motion, model=S.MODELS[model](n))
    g = S.Gains(Ks=(30.0,), kp=kp, kij=1.0, gamma=150.0, alpha=(alpha,), L=(0.05,), r=r, rN=2 * r)
    design = cg.build(ctrl, g)
    backends = {b: cg.make_backend(design, b) for b in cg.BACKENDS}
    t, X, V, H, pi, pj, swarm = random_states(ctrl, 12, np.random.default_rng(seed))
    terms = {b: be.all_terms(t, X, V, H, pi, pj, swarm) for b, be in backends.items()}
    for b in ("casadi", "compiled"):
        for key, ref in terms["numpy"].items():
            assert np.all(np.isfinite(terms[b][key])), (b, key)
            assert close(terms[b][key], ref), (shape, model, b, key, float(np.max(np.abs(terms[b][key] - ref))))
