"""The moving-region check: under rotation and scaling (33), does (29) still hold, and what is left."""

from __future__ import annotations

import numpy as np
from swarmshape.symbolic.motion import GROWTH_SAMPLES

from .registry import VDOT_TOL, Check, Context, check, identity_horizon, seeded_rng
from .vdot import REGION_TERM, SCALING_TERM, VdotEvaluator, moving_left_over, random_state, spread_of_state


def grows_fed_forward(ctx: Context) -> bool:
    """A region fed forward that scales and grows over :func:`identity_horizon`: V̇ = (29) + L
    with L, the pairs' scaling term (:data:`~.vdot.SCALING_TERM`), ≤ 0 (docs/theory.md §7)."""
    m = ctx.controller.motion
    return m.leaves_pair_term and m.grows_over(identity_horizon(ctx))


def _moving_verdict(ctx: Context, r: float, u: float, size: float, states: int) -> tuple[str, str]:
    """(cause, detail) of a failed ``moving_region_identity``: which term is left, how large."""
    measured = (
        f"At {states} random states (this check takes max(20, states/10)) it reaches {size:.3g} "
        f"(relative residual of (29) up to {r:.2e}); "
        f"the named term explains the residual to {u:.2e}"
    )
    if ctx.controller.motion.feedforward:
        return "scaling", (
            f"computed: (29) does not hold. With the region's material velocity fed forward the region part cancels and "
            f"rotation leaves nothing, but scaling leaves V̇ = (29) + {SCALING_TERM} (each pair within r once): negative while "
            f"the region grows, positive while it shrinks, zero once no pair is closer than r. {measured}"
        )
    return "no feedforward", (
        f"computed: (29) does not hold. V̇ = (29) + {REGION_TERM}, a term of either sign that vanishes only when "
        f"∂f_l/∂t = −∇f_l·ẋ_o (a pure translation, or a rotation about an axis of the region's symmetry). {measured}; with [motion] feedforward = true the region's material "
        f"velocity is fed forward in ẋ_r, which cancels this term (a rotation then keeps (29), a scaling leaves "
        f"{SCALING_TERM} while pairs overlap)"
    )


@check("moving_region_identity")
def moving_region_identity(ctx: Context) -> Check:
    """Rotation/scaling (33): does (29) still hold?  If not, the left-over term and its size (docs/theory.md §7)."""
    c = ctx.controller
    if c.motion.is_static:
        return Check("moving_region_identity", "not applicable", None, None, "the region neither rotates nor scales")
    left_over = moving_left_over(ctx)
    ev = VdotEvaluator(ctx)
    rng = seeded_rng(ctx, 20)
    resid, unexplained, sizes = [], [], []
    for k in range(max(20, ctx.states // 10)):
        t, X, V, H, alpha, theta, pi, pj = random_state(ctx, rng, ctx.robots, spread_of_state(k))
        dV, closed, _ = ev(t, X, V, H, alpha, theta, pi, pj)
        Pi = float(np.sum(ev.projection()))  # the projected law's share (0 without bounds), as in vdot_identity
        L = left_over(t, X, alpha)
        scale = max(ev.magnitude, 1.0)  # as vdot_identity's
        resid.append(abs(dV - closed - Pi) / scale)
        unexplained.append(abs(dV - closed - Pi - L) / scale)
        sizes.append(abs(L))
    r, u = float(np.max(resid)), float(np.max(unexplained))
    if r <= VDOT_TOL:
        how = "(29) still holds"
        if c.motion.feedforward:
            how = "with the region's material velocity fed forward in ẋ_r, (29) holds: rotation leaves nothing (Ṙ Rᵀ is skew)"
            if not c.motion.scales:
                how += f" and the region does not scale, so the scaling term {SCALING_TERM} is 0"
        return Check(
            "moving_region_identity", "passed", r, VDOT_TOL,
            f"computed: {how} (largest relative residual {r:.2e} at {len(resid)} random states, max(20, states/10))",
        )  # fmt: skip
    if u <= VDOT_TOL and grows_fed_forward(ctx):
        T = identity_horizon(ctx)
        how = "proved" if c.motion.scale.diff(c.t).is_nonnegative else f"sampled at {GROWTH_SAMPLES:,} times"
        return Check(
            "moving_region_identity", "passed", u, VDOT_TOL,
            f"computed: V̇ = (29) + L with L = {SCALING_TERM}, the scaling region's pair term (fed forward; the region "
            f"part cancels and rotation leaves nothing), which explains the residual of (29) to {u:.2e} at {len(resid)} "
            f"random states (max(20, states/10)); L ≤ 0 because Q′ ≤ 0 and the region grows over [0, {T:g}] s "
            f"(ṡ ≥ 0 {how}), so V̇ ≤ (29) ≤ 0 as with projection; |L| reaches {max(sizes):.3g}",
            {"cause": "scaling", "explained": True, "left_over": max(sizes)},
        )  # fmt: skip
    cause, verdict = _moving_verdict(ctx, r, u, max(sizes), len(resid))
    traj = ctx.trajectory
    if traj is not None and len(traj.times):
        steps = range(0, len(traj.times), max(1, len(traj.times) // 50))
        along = max(abs(left_over(float(traj.times[k]), traj.X[k], ctx.alpha)) for k in steps)
        verdict += f"; along the trajectory its size reaches {along:.3g}"
    data = {"cause": cause, "explained": u <= VDOT_TOL, "left_over": max(sizes)}
    return Check("moving_region_identity", "failed", r, VDOT_TOL, verdict, data)
