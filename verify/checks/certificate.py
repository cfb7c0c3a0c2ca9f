"""The certificate checks: the bounds V(t) ≤ V(0) certifies, and the LP on cancelling region forces (31)–(32)."""

from __future__ import annotations

import numpy as np

from swarmshape import codegen

from ..verdict import Verdict
from .registry import Check, Context, check, run_duration, stopped


@check("certified_bounds")
def certified_bounds(ctx: Context) -> Check:
    """The bounds V(t) ≤ V(0) certifies (:mod:`swarmshape.sim.certified`), against the run.

    f_l, the distance outside the region, ‖s_i‖, ‖θ̂_i − θ_i‖ and, with a pair potential
    that grows without bound at 0, the smallest pair distance.  ``failed`` when the
    simulated run goes past one (beyond integration error): the run and its derivation
    disagree; ``not applicable`` when the design's V may increase (a scaling region, a
    rotation not fed forward).  The detail says how loose each bound was.
    """
    traj = ctx.trajectory
    cert = None if traj is None else traj.certified
    if cert is None or not cert.applies:
        why = "no trajectory" if cert is None else cert.reason
        return Check("certified_bounds", Verdict.NOT_APPLICABLE, None, None, f"nothing certified: {why}")
    parts = []
    for b in cert.bounds:
        sign = "≤" if b.kind == "max" else "≥"
        if b.bound is None:
            parts.append(f"{b.quantity}: not bounded ({b.how}), reached {b.observed:.3g}")
        else:
            loose = f", {b.looseness:.3g}× loose" if b.looseness else ""
            parts.append(f"{b.quantity} {sign} {b.bound:.3g} (reached {b.observed:.3g}{loose})")
    broken = cert.broken
    whole = run_duration(ctx)
    # a sampled scenario's bounds are judged on the continuous run: (29) and its certificate are the continuous loop's
    where = "verify's continuous run" if ctx.control == "sampled" else "verify's run"
    part = f" ({where}, of the scenario's {whole:g} s)" if whole > float(traj.times[-1]) + 1e-9 else ""
    part = part or (f" ({where}: the bounds are the continuous loop's)" if ctx.control == "sampled" else "")
    head = f"V(0) = {cert.lyapunov_initial:.4g} over {traj.times[-1]:.3g} s{part}: "
    if broken:
        names = ", ".join(f"{b.quantity} reached {b.observed:.6g} past {b.bound:.6g}" for b in broken)
        return Check("certified_bounds", Verdict.FAILED, float(len(broken)), 0.0, head + f"BROKEN: {names}; " + "; ".join(parts))
    if why := stopped(traj):
        return Check(
            "certified_bounds",
            Verdict.INCONCLUSIVE,
            0.0,
            0.0,
            f"{why}: " + head + "; ".join(parts),
            {"certified": cert.as_dict()},
        )
    return Check("certified_bounds", Verdict.PASSED, 0.0, 0.0, head + "; ".join(parts), {"certified": cert.as_dict()})


@check("cancellation_certificate")
def cancellation_certificate(ctx: Context) -> Check:
    """Can the region forces of the robots outside balance, Σ λ_i Δξ_i = 0 (31)–(32)? An LP decides."""
    import cvxpy as cp

    if ctx.configuration is not None:
        X, t, where = ctx.configuration, 0.0, "the given configuration at t = 0"
    else:
        traj = ctx.trajectory
        if traj is None or not len(traj.times):
            return Check("cancellation_certificate", Verdict.NOT_APPLICABLE, None, None, "no configuration")
        X, t, where = traj.X[-1], float(traj.times[-1]), f"the final state (t = {float(traj.times[-1]):g} s)"
        if why := stopped(traj):  # the LP decides about that configuration whatever came after it
            where = f"the last saved state (t = {t:g} s; {why})"
    N, n = X.shape
    be = ctx.backend
    zeros = np.zeros((N, n))
    out = be.robot_terms(
        t,
        X,
        zeros,
        np.zeros((N, ctx.design.p)),
        zeros,
        zeros,
        codegen.Swarm(np.ones(N), np.tile(ctx.controller.model.true_values, (N, 1))),
    )
    xi = out["xi"]
    outside = np.where(np.linalg.norm(xi, axis=1) > 0)[0]
    if len(outside) == 0:
        return Check(
            "cancellation_certificate",
            Verdict.PASSED,
            0.0,
            None,
            f"{where}: no robot outside the region, so every Δξ_i = 0 already",
        )
    G = xi[outside] / np.linalg.norm(xi[outside], axis=1, keepdims=True)
    w = cp.Variable(n)
    sep = cp.Problem(cp.Minimize(0), [G @ w >= 1])
    sep.solve()
    if sep.status in ("optimal", "optimal_inaccurate"):
        wv = w.value / np.linalg.norm(w.value)
        margin = float(np.min(G @ wv))
        return Check(
            "cancellation_certificate", Verdict.PASSED, margin, 0.0,
            f"{where}: {len(outside)} robot{'s' if len(outside) != 1 else ''} outside; direction w = {(np.round(wv, 4) + 0.0).tolist()} has wᵀΔξ_i >= {margin:.3g}|Δξ_i| > 0 "
            "for all of them, so Σ α_i Δξ_i ≠ 0 for any α > 0: the step from (32) to Δξ_i = 0 holds",
        )  # fmt: skip
    lam = cp.Variable(len(outside))
    bal = cp.Problem(cp.Minimize(0), [lam >= 0, cp.sum(lam) == 1, G.T @ lam == 0])
    bal.solve()
    lv = np.maximum(lam.value, 0)
    support = outside[lv > 1e-8]
    return Check(
        "cancellation_certificate", Verdict.WARNING, float(np.linalg.norm(G.T @ lv)), 1e-8,
        f"{where}: the region forces of robots {(support + 1).tolist()} can balance (weights {(np.round(lv[lv > 1e-8], 4) + 0.0).tolist()} on unit forces); "
        "the paper's step to 'every Δξ_i = 0' fails for such a configuration unless the α_i are reweighted (e.g. raise α for one of these robots)",
    )  # fmt: skip
