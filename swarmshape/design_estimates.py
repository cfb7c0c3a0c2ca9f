"""The estimates in the design (docs/guide/design-spec.md, "Bounds"): the box of the "with bounds"
option, the estimates' factor it caps, and the excitation along the path that sets L."""

from __future__ import annotations

import numpy as np
import sympy as sp

from swarmshape.sim import initial_state
from swarmshape.symbolic.model import reference_symbols

#: Without ``[robots] bounds`` the design offers a box on the parameters: the scenario's own value
#: (the plant it simulates) times 1 ∓ BOUNDS_SPREAD, widened to hold θ̂(0).
BOUNDS_SPREAD = 0.5


def offered_bounds(sc) -> tuple[tuple[str, float, float], ...]:
    """The box of the "with bounds" option: the scenario's ``[robots] bounds``, or else one on every
    parameter, the scenario's value × (1 ∓ :data:`BOUNDS_SPREAD`) widened to hold θ̂(0) (the design's
    assumption, said in design.md; a parameter whose box would be empty, θ = θ̂(0) = 0, is left out).

    The box on the parameters of M(x; θ) caps the estimates' factor F (:func:`with_bounds`); the others
    cap what wound-up estimates add to u (20) while it is saturated at the start.
    """
    if sc.bounds:
        return tuple(sc.bounds)
    setup = sc.setup()
    ctrl = setup.controller
    _, _, H, _ = initial_state(setup)
    box = []
    for k, (sym, true) in enumerate(zip(ctrl.theta, ctrl.model.true_values)):
        ends = ((1 - BOUNDS_SPREAD) * float(true), (1 + BOUNDS_SPREAD) * float(true), float(H[:, k].min()), float(H[:, k].max()))
        if max(ends) > min(ends):
            box.append((str(sym), min(ends), max(ends)))
    return tuple(box)


def estimates_factor(sc, box: tuple[tuple[str, float, float], ...]) -> float | None:
    """F = max |eig M(θ)⁻¹ M(θ̂)| over the corners of ``box`` (the projection keeps M̂ in it); None when a
    parameter of M(x; θ) is left unbounded (F has no bound then)."""
    setup = sc.setup()
    ctrl = setup.controller
    inertia = ctrl.plant.M.free_symbols
    names = {n: (lo, hi) for n, lo, hi in box}
    theta = np.asarray(ctrl.model.true_values, dtype=float)
    corners = [theta]
    for k, sym in enumerate(ctrl.theta):
        if sym not in inertia:
            continue
        if str(sym) not in names:
            return None
        corners = [np.where(np.arange(len(theta)) == k, v, row) for row in corners for v in names[str(sym)]]
    F = 0.0
    for row in corners:
        values = dict(zip(ctrl.theta, (sp.Float(v) for v in theta)))
        hat = dict(zip(ctrl.theta, (sp.Float(v) for v in row)))
        M, Mh = (np.array(ctrl.plant.M.xreplace(v), dtype=float) for v in (values, hat))
        F = max(F, float(np.max(np.abs(np.linalg.eigvals(np.linalg.solve(M, Mh))))))
    return F


def excitation(ctrl, L0: np.ndarray, duration: float, samples: int = 400) -> tuple[float, float]:
    """Along the path at the steady state (x = x_o, ẋ = ẋ_r = ẋ_o, ẍ_r = ẍ_o: s = 0, Δ = 0 in a region that
    translates): λ_min of the mean of L^½ YᵀY L^½ (19) over [0, T], the persistent excitation that sets the
    estimates' convergence rate, and the largest λ_max of it (the adaptation's stiffest moment)."""
    model = ctrl.model
    x, v = model.state_symbols
    w, acc = reference_symbols(len(x))
    Y = sp.lambdify([*x, *v, *w, *acc], model.regressor, modules="numpy")
    half = np.sqrt(L0)
    mats = []
    for t in np.linspace(0.0, duration, samples):
        xo, vo, ao = ctrl.path.at(float(t))
        Yt = np.asarray(Y(*xo, *vo, *vo, *ao), dtype=float) * half[None, :]
        mats.append(Yt.T @ Yt)
    mats = np.array(mats)
    return float(np.linalg.eigvalsh(mats.mean(axis=0)).min()), float(np.linalg.eigvalsh(mats).max())
