"""The trajectory check: along a simulated run V never increases and V(t) − V(t_s) = ∫ V̇ dt."""

from __future__ import annotations

import numpy as np

from ..verdict import Verdict
from .registry import Check, Context, check, stopped


@check("vdot_nonpositive_trajectory")
def vdot_nonpositive_trajectory(ctx: Context) -> Check:
    """Along a simulated run V never increases, and V(t) − V(t_s) = ∫ V̇ dt with V̇ from (29).

    The integral q(t) of the closed form (29) is integrated with the state under the same
    error control (``simulate(..., vdot_integral=True)``), so the identity is checked at
    every saved time rather than by differencing V between samples.  The verdict is on
    t ≥ t_s, after the first transient (0.25 s or 5 % of the run): while robots metres
    outside are pulled in at 10^3–10^4 m/s, DOPRI5 takes ~10^5 stability-limited steps
    in a few milliseconds and its global error, not the identity, dominates the gap
    (measured on paper-circle-outside: 1.3e-2 of V(0) at rtol 1e-5, 5e-4 at 1e-6). The
    gap over the whole run is stated too; the identity at such states is what
    ``vdot_identity`` checks exactly.
    """
    traj = ctx.trajectory
    if traj is None or len(traj.times) < 3 or traj.vdot_integral is None:
        if why := stopped(traj):  # a run that stopped with fewer than 3 samples is not "no trajectory"
            return Check("vdot_nonpositive_trajectory", Verdict.INCONCLUSIVE, None, None, f"{why}: fewer than 3 samples")
        return Check("vdot_nonpositive_trajectory", Verdict.NOT_APPLICABLE, None, None, "no trajectory")
    V, t, closed, q = traj.lyapunov, traj.times, traj.vdot, traj.vdot_integral
    incr = float(max(0.0, np.max(np.diff(V) / np.maximum(np.abs(V[:-1]), 1e-300))))
    s = int(np.searchsorted(t, t[0] + max(0.25, 0.05 * (t[-1] - t[0]))))
    if len(t) - s < 3:
        s = 0
    drop, integral = V[s:] - V[s], q[s:] - q[s]
    scale = max(float(np.max(np.abs(drop))), float(np.max(np.abs(integral))), 1e-300)
    # With projection V̇ = (29) + Π, Π ≤ 0: V(t) − V(t_s) ≤ ∫ (29) dt, the difference being ∫ Π;
    # a scaling region fed forward adds L (SCALING_TERM), ≤ 0 while it grows: one-sided the same way
    scaling = ctx.controller.motion.leaves_pair_term
    projected = bool(ctx.controller.bounds) or scaling
    excess = np.maximum(drop - integral, 0.0) if projected else np.abs(drop - integral)
    k = int(np.argmax(excess))
    gap = float(excess[k] / scale)
    whole = float(np.max(np.abs(V - V[0] - q)) / max(abs(float(V[0])), 1e-300))
    # DOPRI5 at rtol 1e-6 leaves up to 1e-4 of the change (measured on the five paper
    # scenarios and ball3d; fine ring worst); a sign-flipped adaptation law gives ~2.
    tol_gap = 1e-3
    status = Verdict.PASSED if incr <= 1e-6 and gap <= tol_gap else Verdict.FAILED
    extra = "Π" if not scaling else "L" if not ctx.controller.bounds else "Π + L"
    against = (
        f"V(t) − V(t_s) ≤ ∫ V̇ (29) dt (V̇ = (29) + {extra}, and {extra} ≤ 0 where the premise holds: "
        "projection onto bounds holding θ, a region that grows; the smallest V(t) − V(t_s) − ∫ (29) dt is "
        f"{float(np.min(drop - integral)) / scale:.2e} of the change): largest excess"
        if projected
        else "V(t) − V(t_s) against ∫ V̇ (29) dt: max difference"
    )
    detail = (
        f"{len(t)} samples over {t[-1]:.3g} s (status {traj.status}): largest relative increase of V {incr:.2e} (tolerance 1e-6); "
        f"from t_s = {t[s]:.3g} s, {against} {gap:.2e} of the change {scale:.3g} "
        f"(tolerance {tol_gap:g}), worst at t = {t[s + k]:.3g} s; from t = 0: {whole:.2e} of V(0) = {V[0]:.3g}"
    )
    data = {
        "t": t, "V": V, "fd": np.gradient(V, t), "closed": closed, "integral": q, "t_s": s, "change": scale, "tolerance": tol_gap,
    }  # fmt: skip
    if (why := stopped(traj)) and status == Verdict.PASSED:
        status, detail = Verdict.INCONCLUSIVE, f"{why}: {detail}"
    broke = [f"V rose by {incr:.2e} of itself between samples (tolerance 1e-6)"] if incr > 1e-6 else []
    if gap > tol_gap:
        broke.append(f"V(t) − V(t_s) and ∫ V̇ (29) dt differ by {gap:.2e} of the change (tolerance {tol_gap:g})")
    return Check("vdot_nonpositive_trajectory", status, gap, tol_gap, detail, data, reason=" and ".join(broke))
