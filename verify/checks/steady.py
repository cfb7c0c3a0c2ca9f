"""The steady-state check: the theorem's conclusions at the end of the run."""

from __future__ import annotations

import numpy as np
from swarmshape.sim.neighbours import both_orders

from swarmshape import codegen, sim

from ..verdict import Verdict
from .region import capacity
from .registry import Check, Context, check, stopped

INSIDE_TOL = 1e-3  # m: the theorem gives f_l -> 0 from outside, so "inside" is a limit


@check("steady_state")
def steady_state(ctx: Context) -> Check:
    """The theorem's conclusions at the end of the run, each with the robots that violate it."""
    traj = ctx.trajectory
    if traj is None or not len(traj.times):
        return Check("steady_state", Verdict.NOT_APPLICABLE, None, None, "no trajectory")
    k = len(traj.times) - 1
    t = float(traj.times[k])
    X, V, H = traj.X[k], traj.V[k], traj.H[k]
    N, _n = X.shape
    pairs = sim.pairs_within(X, ctx.gains.r)
    pi, pj = both_orders(pairs)
    sw = codegen.Swarm(np.asarray(ctx.alpha, dtype=float), np.tile(ctx.controller.model.true_values, (N, 1)))
    out = ctx.backend.all_terms(t, X, V, H, pi, pj, sw)
    motion = ctx.controller.motion
    xo, xo_dot, _ = ctx.controller.path.at(t)
    # With feedforward the theorem's limit is ẋ_i → w(x_i, t), the region's material velocity (docs/theory.md §7).
    ref = xo_dot + (X - xo) @ motion.velocity_gradient_at(t).T if motion.feedforward else xo_dot
    delta = np.linalg.norm(out["Delta"], axis=1)
    verr = np.linalg.norm(V - ref, axis=1)
    fmax = np.max(out["f"], axis=1)
    outside = sim.diagnose.distance_outside(ctx.controller, t, X)[1]
    dists = np.linalg.norm(X[pairs[:, 0]] - X[pairs[:, 1]], axis=1) if len(pairs) else np.zeros(0)
    # The theorem gives g_ij -> 0 from above as a limit, as it gives f_l -> 0: a pair closing on r
    # from below is counted only when it is more than INSIDE_TOL short of it.
    closer = pairs[dists <= ctx.gains.r - INSIDE_TOL]  # as pairs_within(X, r - INSIDE_TOL)
    zero_force_close = int(np.sum(dists < 1e-3 * ctx.gains.r))
    drift = np.max(np.abs(H - np.asarray(ctx.setup.estimate if ctx.setup else H[0])), axis=0)
    # (conclusion, what is measured, measured, tolerance, the robots (arrays) or pairs (lists) violating it, 0-based)
    parts = [
        ("Δ_i → 0", "max", float(np.max(delta)), 0.05, np.where(delta > 0.05)[0]),
        ("ẋ_i − w(x_i) → 0" if motion.feedforward else "Δẋ_i → 0", "max", float(np.max(verr)), 0.1, np.where(verr > 0.1)[0]),
        (
            f"inside, to {INSIDE_TOL * 1e3:g} mm (distance to the region, sim.distance; max f_l {np.max(fmax):.3g})",
            "max",
            float(np.max(outside)),
            INSIDE_TOL,
            np.where(outside > INSIDE_TOL)[0],
        ),
        ("pairs at distance >= r, to 1 mm", "pairs closer", float(len(closer)), 0.0, (closer[:10] + 1).tolist()),
    ]
    lines, met = [], True
    for name, what, val, tol, who in parts:
        ok = val <= tol
        met &= ok
        # Robots numbered from 1, as everywhere a user reads them.
        shown = f"robots {(who[:10] + 1).tolist()}" if isinstance(who, np.ndarray) else f"pairs {who}"
        measured = f"max {val:.3g}" if what == "max" else f"{val:.0f} {what}"  # a count is not a maximum
        lines.append(f"{name}: {'met' if ok else 'NOT met'} ({measured}, tolerance {tol:g}{'' if ok else f'; e.g. {shown}'})")
    lines.append(
        f"pairs at distance < 1e-3 r, where Δρ_ij ≈ 0 although g_ij > 0 (the proof's step from Δρ_i = 0 to 'distance r' misses them): {zero_force_close}"
    )
    lines.append(f"θ̂ bounded: drift from θ̂(0) up to {(np.round(drift, 4) + 0.0).tolist()}")
    cap = capacity(ctx)
    lines.append(f"capacity: {cap.detail}")
    status = Verdict.PASSED if met else Verdict.WARNING
    detail = f"at t = {t:g} s: " + "; ".join(lines)
    if why := stopped(traj):  # the last sample of a stopped run is not where the theorem's limits are
        status, detail = Verdict.INCONCLUSIVE, f"{why}: {detail}"
    return Check("steady_state", status, float(np.max(delta)), 0.05, detail)
