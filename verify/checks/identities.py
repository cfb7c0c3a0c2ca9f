"""The identity checks: V̇ = (29) numerically and symbolically, and the pair forces' symmetries (9)–(10)."""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import replace

import numpy as np
import sympy as sp

from ..every_n import Structure, structure
from ..projection import prove_projection_share, split_applies, unprojected
from ..remainder import identity_normal_form, judge_remainder, screen_cases, shorten_expression
from ..verdict import Verdict
from .registry import ROUNDING_TOL, VDOT_TOL, Check, Context, check, identity_horizon, seeded_rng, stopped
from .vdot import SCALING_TERM, VdotEvaluator, moving_left_over, on_the_bounds, random_state, spread_of_state


def _vdot_residuals(ctx: Context, K: int, salt: int):
    """V̇ by AD against (29) + Π at K random states (:func:`~.vdot.random_state`).

    With parameter bounds a third of the states have every bounded θ̂_k on a bound and a
    third beyond one (:func:`~.vdot.on_the_bounds`, from a generator of its own, so the states of
    a design without bounds do not depend on them).  Returns the residuals of V̇ = (29) + Π (+ L)
    relative to the summed terms' magnitude, V̇, (29), per state the summed Π and the
    number of robots with Π ≠ 0, and the scaling term L of a region fed forward that
    scales (:func:`~.vdot.moving_left_over`; 0 otherwise).
    """
    ev = VdotEvaluator(ctx)
    rng = seeded_rng(ctx, salt)
    placer = seeded_rng(ctx, salt + 1000)
    left_over = moving_left_over(ctx) if ctx.controller.motion.leaves_pair_term else None
    res, dvs, cls, pis, active, lefts = [], [], [], [], [], []
    for k in range(K):
        t, X, V, H, alpha, theta, pi, pj = random_state(ctx, rng, ctx.robots, spread_of_state(k))
        if ctx.controller.bounds and k % 3:
            H = on_the_bounds(ctx, H, placer, beyond=k % 3 == 2)
        dV, closed, _ = ev(t, X, V, H, alpha, theta, pi, pj)
        proj = ev.projection()
        Pi = float(np.sum(proj))
        L = left_over(t, X, alpha) if left_over is not None else 0.0
        res.append(abs(dV - closed - Pi - L) / max(ev.magnitude, 1.0))
        dvs.append(dV)
        cls.append(closed)
        pis.append(Pi)
        active.append(int(np.count_nonzero(proj)))
        lefts.append(L)
        if ctx.progress and k % 50 == 0:
            ctx.progress(f"vdot_identity {k}/{K}")
    return np.array(res), np.array(dvs), np.array(cls), np.array(pis), np.array(active), np.array(lefts)


def bounds_violations(ctx: Context) -> list[str]:
    """The true parameters outside their bounds, each as 'name = value outside [lo, hi]'."""
    c = ctx.controller
    true = dict(zip((str(s) for s in c.theta), c.model.true_values))
    return [
        f"{name} = {true[name]:g} outside [{lo:g}, {hi:g}]" for name, (lo, hi) in c.bounds.items() if not lo <= true[name] <= hi
    ]


@check("vdot_identity")
def vdot_identity(ctx: Context) -> Check:
    """dV/dt along the closed loop (AD, including ∂V/∂t) equals the closed form (29) + Π.

    Π is what the projected adaptation law (21) adds (0 without bounds; derived by hand
    from V (23) in ``symbolic/controller.py``, :attr:`~swarmshape.symbolic.LayeredTerms.projection`); it
    must be ≤ 0, which holds when every true θ_k lies in its bounds: a true parameter
    outside them fails the check, named.
    """
    res, dv, closed, pis, active, lefts = _vdot_residuals(ctx, ctx.states, 10)
    worst = float(np.max(res))
    status = Verdict.PASSED if worst <= VDOT_TOL else Verdict.FAILED
    detail = (
        f"{ctx.states} random states of {ctx.robots} robots (t random; robots in and out of the region, every other "
        f"state a swarm at it; pairs closer than r, random velocities and estimates): largest relative residual {worst:.2e} (|dV/dt − (29)| over "
        f"the summed terms' magnitude)"
    )
    if ctx.controller.bounds:
        box = ", ".join(f"{k} in [{lo:g}, {hi:g}]" for k, (lo, hi) in ctx.controller.bounds.items())
        outside = bounds_violations(ctx)
        positive = float(np.max(pis))
        detail = (
            f"{detail} of V̇ = (29) + Π under the projection onto {box} (a third of the states with every bounded θ̂ "
            f"on a bound, a third beyond one); Π from {float(np.min(pis)):.3g} to {positive:.3g} (must be <= 0), "
            f"active (Π ≠ 0) at {int(np.count_nonzero(active))} of {ctx.states} states, {int(np.sum(active))} robot-states"
        )
        reason = ""
        if outside:
            status = Verdict.FAILED
            reason = "true parameter " + ", ".join(outside) + ": Π ≤ 0 needs every true θ_k inside its bounds"
        elif positive > 0:
            status = Verdict.FAILED
            reason = f"Π > 0 at {int(np.sum(pis > 0))} states"
        detail += f"; {reason}" if reason else ""
    else:
        reason = ""
    if ctx.controller.motion.leaves_pair_term:
        # as Π: V̇ = (29) + L, and V̇ ≤ (29) needs L ≤ 0, which holds while the region grows
        T = identity_horizon(ctx)
        detail = detail.replace("|dV/dt − (29)|", "|dV/dt − (29) − L|")
        detail += (
            f"; of V̇ = (29) + L, L = {SCALING_TERM} the scaling region's term (fed forward), from {float(np.min(lefts)):.3g} "
            f"to {float(np.max(lefts)):.3g} at t in [0, {T:g}] s (must be <= 0)"
        )
        if float(np.max(lefts)) > 0 and status == Verdict.PASSED:
            status = Verdict.FAILED
            reason = f"L > 0 at {int(np.sum(lefts > 0))} states: the region shrinks during [0, {T:g}] s, so V may increase"
            detail += f"; {reason}"
    if status == Verdict.FAILED and not reason:
        reason = f"largest relative residual {worst:.2e} of (29) (tolerance {VDOT_TOL:g} of the summed terms)"
    data = {"residuals": res, "numeric": dv, "closed": closed, "projection": pis, "scaling": lefts}
    return Check("vdot_identity", status, worst, VDOT_TOL, detail, data, reason=reason)


@check("force_cancellation")
def force_cancellation(ctx: Context) -> Check:
    """Σ_i Δρ_i = 0 (the interaction forces cancel in pairs), at random states and along the run."""
    rng = seeded_rng(ctx, 11)
    be = ctx.backend
    worst = 0.0
    for _ in range(max(10, ctx.states // 10)):
        _, X, V, _, _, _, pi, pj = random_state(ctx, rng, ctx.robots)
        rho, _ = be.interactions(X, V, pi, pj)
        worst = max(worst, float(np.linalg.norm(rho.sum(axis=0)) / max(np.abs(rho).sum(), 1e-300)))
    traj = ctx.trajectory
    along = float(np.max(traj.force_sum)) if traj is not None and len(traj.times) else float("nan")
    status = Verdict.PASSED if worst <= ROUNDING_TOL and (not math.isfinite(along) or along <= 1e-9) else Verdict.FAILED
    detail = f"max ‖Σ Δρ_i‖ / Σ‖Δρ_i‖ = {worst:.2e} at random states; max ‖Σ Δρ_i‖ along the trajectory {along:.2e}"
    if why := stopped(traj):  # the random states decide; the samples to the stop are what there is
        detail += f" ({why})"
    return Check(
        "force_cancellation", status, worst, ROUNDING_TOL, detail, {"force_sum": None if traj is None else traj.force_sum}
    )


@check("pair_antisymmetry")
def pair_antisymmetry(ctx: Context) -> Check:
    """(9)–(10) for the generated pair term: g_ij = g_ji and the forces are opposite."""
    rng = seeded_rng(ctx, 12)
    n = ctx.controller.dimension
    P = 512
    xi = rng.normal(scale=ctx.gains.r, size=(P, n))
    xj = xi + rng.normal(scale=0.6 * ctx.gains.r, size=(P, n))
    vi, vj = rng.normal(size=(P, n)), rng.normal(size=(P, n))
    fm = ctx.design.pair.map(P, "serial")
    a = [np.asarray(o) for o in fm(xi.T, xj.T, vi.T, vj.T)]
    b = [np.asarray(o) for o in fm(xj.T, xi.T, vj.T, vi.T)]
    scale = max(float(np.max(np.abs(a[0]))), 1e-300)
    worst = max(
        float(np.max(np.abs(a[0] + b[0]))) / scale, float(np.max(np.abs(a[2] - b[2]))) / max(float(np.max(np.abs(a[2]))), 1e-300)
    )
    status = Verdict.PASSED if worst <= ROUNDING_TOL else Verdict.FAILED
    return Check(
        "pair_antisymmetry",
        status,
        worst,
        ROUNDING_TOL,
        f"{P} random pairs, {int(np.sum(np.linalg.norm(xi - xj, axis=1) < ctx.gains.r))} closer than r: max |Δρ_ij + Δρ_ji| and |Q_ij − Q_ji| relative {worst:.2e}",
    )


def exact_gains(ctx: Context) -> dict[sp.Symbol, sp.Rational]:
    """The gains as exact rationals: a float would leave rounding remainders that are not zero symbolically."""
    return {k: sp.Rational(repr(float(v))) for k, v in ctx.controller.values(ctx.gains).items()}


def symbolic_difference(ctx: Context, N: int) -> tuple[sp.Expr, list[sp.Symbol]]:
    """V̇ − (29) − Π (Section 3) for N robots, unexpanded, and its activation symbols.

    V (23) of N symbolic robots (positions ``X{i}_k``, velocities ``V{i}_k``, estimates
    ``H{i}_k``) differentiated along the closed loop (20)–(21), less the closed form (29)
    and less Π, what a projected adaptation law (21) adds (0 without bounds; its steps in
    θ̂ and τ stay Heaviside atoms, which the prover treats with H² = H).
    Each max(0, f_l) of robot i is replaced by ``a{i}_{l}`` f_l and each pair's max(0, g_ij)
    by ``b{i}_{j}`` g_ij: with the activations 0 or 1, every case is one polynomial identity.
    """
    c = ctx.controller
    n = c.dimension
    values = exact_gains(ctx)
    p = c.pair
    robots = []
    for i in range(N):
        X = sp.Matrix(sp.symbols(f"X{i}_1:{n + 1}", real=True))
        Vv = sp.Matrix(sp.symbols(f"V{i}_1:{n + 1}", real=True))
        H = sp.Matrix(sp.symbols(f"H{i}_1:{len(c.theta_hat) + 1}", real=True))
        robots.append((X, Vv, H))
    act_f = [[sp.Symbol(f"a{i}_{l}") for l in range(len(c.k))] for i in range(N)]
    act_g = {(i, j): sp.Symbol(f"b{i}_{j}") for i, j in itertools.combinations(range(N), 2)}

    def activate(expr, acts: list[tuple[sp.Expr, sp.Symbol]]):
        rep = {}
        for node in sp.preorder_traversal(expr):
            if isinstance(node, (sp.Max, sp.Heaviside)):
                arg = node.args[1] if isinstance(node, sp.Max) else node.args[0]
                for val, sym in acts:
                    if sp.expand(arg - val) == 0:
                        rep[node] = sym * arg if isinstance(node, sp.Max) else sym
        return expr.xreplace(rep)

    exprs = []
    for i in range(N):
        Xi, Vi, Hi = robots[i]
        F = sp.zeros(n, 1)
        Fd = sp.zeros(n, 1)
        for j in range(N):
            if j == i:
                continue
            Xj, Vj, _ = robots[j]
            sub = {**dict(zip(p.xi, Xi)), **dict(zip(p.xj, Xj)), **dict(zip(p.vi, Vi)), **dict(zip(p.vj, Vj))}
            key = act_g[(min(i, j), max(i, j))]
            gval = p.g.xreplace(sub)
            F += activate(p.force.xreplace(sub), [(gval, key)])
            Fd += activate(p.force_dot.xreplace(sub), [(gval, key)])
        sub = {
            **dict(zip(c.x, Xi)),
            **dict(zip(c.v, Vi)),
            **dict(zip(c.theta_hat, Hi)),
            **dict(zip(c.rho, F)),
            **dict(zip(c.rho_dot, Fd)),
        }
        fvals = [fl.xreplace(sub) for fl in c.regional.f]
        acts = list(zip(fvals, act_f[i]))
        terms = {
            "V": c.layered.V,
            "Vdot": c.layered.Vdot + c.layered.projection,
            "plant_force": c.plant.force,
            "theta_hat_dot": c.layered.theta_hat_dot,
        }
        e = {k: activate(term.xreplace(sub).xreplace(values), acts) for k, term in terms.items()}
        e["M"] = c.plant.M.xreplace(sub).xreplace(values)
        exprs.append(e)
    V = sum((e["V"] for e in exprs), sp.Integer(0))
    for (i, j), key in act_g.items():
        sub = {**dict(zip(p.xi, robots[i][0])), **dict(zip(p.xj, robots[j][0]))}
        gval = p.g.xreplace(sub).xreplace(values)
        V += activate((values[c.gamma] * values[c.kp] * p.potential.xreplace(sub)).xreplace(values), [(gval, key)])
    state = [s for X, Vv, H in robots for s in (*X, *Vv, *H)]
    field_ = []
    for (_, Vv, _), e in zip(robots, exprs):
        field_ += [*Vv, *(e["M"].LUsolve(e["plant_force"])), *e["theta_hat_dot"]]
    alpha_vals = {c.alpha: sp.Rational(repr(float(np.mean(ctx.gains.alpha))))}
    theta_vals = dict(zip(c.theta, c.model.true_values))
    dV = sp.diff(V, c.t) + sum(sp.diff(V, s) * f for s, f in zip(state, field_))
    closed = sum((e["Vdot"] for e in exprs), sp.Integer(0))
    if c.motion.leaves_pair_term:
        # L = γ k_p (ṡ/s) Σ_pairs Q′(d) d (SCALING_TERM), written as γ k_p (ṡ/s) Σ_pairs F_ijᵀ (x_i − x_j)
        # with F_ij = ∂Q/∂x_i the design's own pair force (its atoms, 1/d² of a barrier, are then
        # those of V̇), each pair with its activation b_ij
        rate = c.motion.scale.diff(c.t) / c.motion.scale
        for (i, j), key in act_g.items():
            Xi, Xj = robots[i][0], robots[j][0]
            sub = {**dict(zip(p.xi, Xi)), **dict(zip(p.xj, Xj)), **dict(zip(p.vi, robots[i][1])), **dict(zip(p.vj, robots[j][1]))}
            F = activate(p.force.xreplace(sub), [(p.g.xreplace(sub), key)])
            closed += (values[c.gamma] * values[c.kp] * rate * (F.T * (Xi - Xj))[0]).xreplace(values)
    diff = (dV - closed).xreplace({**alpha_vals, **{k: sp.Rational(repr(v)) for k, v in theta_vals.items()}})
    acts_all = [a for row in act_f for a in row] + list(act_g.values())
    return diff, acts_all


def _case_label(acts: list[sp.Symbol], case: tuple[int, ...]) -> str:
    return ",".join(f"{a}={v}" for a, v in zip(acts, case))


def _symbolic_for(
    ctx: Context, N: int, rng: np.random.Generator, note: Callable[[str], None]
) -> tuple[str, int, int, dict[str, str]]:
    """One swarm size of ``symbolic_vdot_identity``: (line, cases shown non-zero, cases left undecided, files)."""
    diff, acts = symbolic_difference(ctx, N)
    screened = screen_cases(diff, acts, rng, SYMBOLIC_POINTS, first_nonzero=True)
    total = 2 ** len(acts)
    shown = [(case, j) for case, j in screened if j.nonzero]
    if not shown:
        note(
            f"N = {N}: none of the {total} cases is non-zero at {SYMBOLIC_POINTS} random rational points (50 digits); "
            "reducing V̇ − (29) to prove it"
        )
    if shown:
        case, j = shown[0]
        rem = diff.xreplace(dict(zip(acts, case)))
        name = f"symbolic_remainder_N{N}_" + _case_label(acts, case).replace(",", "_").replace("=", "-") + ".txt"
        text = f"# V̇ − (29), N = {N}, case [{_case_label(acts, case)}], unexpanded ({j.describe()})\n{sp.sstr(rem)}\n"
        rest = f"; the other {total - len(screened):,} cases are not screened" if len(screened) < total else ""
        line = (
            f"N = {N}: case {len(screened):,} of {total:,}, [{_case_label(acts, case)}], is shown non-zero: {j.describe()}"
            f"{rest}; the remainder (unexpanded, in {name}): {shorten_expression(sp.sstr(rem), 200)}"
        )
        return line, len(shown), 0, {name: text}
    normal = identity_normal_form(diff, acts)
    if normal == 0:
        return f"N = {N}: all {total} activation cases proved (V̇ − (29) reduces to 0)", 0, 0, {}
    # atoms holding an activation (sqrt(1 + a² f²)) only simplify once it is 0 or 1: reduce case by case
    rems = {case: identity_normal_form(normal.xreplace(dict(zip(acts, case))), acts) for case, _ in screened}
    left = [(case, rem) for case, rem in rems.items() if rem != 0]
    if not left:
        return f"N = {N}: all {total} activation cases proved (V̇ − (29) reduces to 0 in each)", 0, 0, {}
    judged = [(case, rem, judge_remainder(rem, rng, SYMBOLIC_POINTS)) for case, rem in left]
    bad = [x for x in judged if x[2].nonzero]
    case, rem, j = (bad or judged)[0]
    name = f"symbolic_remainder_N{N}_" + _case_label(acts, case).replace(",", "_").replace("=", "-") + ".txt"
    files = {name: f"# V̇ − (29), N = {N}, case [{_case_label(acts, case)}], reduced ({j.describe()})\n{sp.sstr(rem)}\n"}
    quote = f"e.g. [{_case_label(acts, case)}]: {j.describe()}; remainder (in {name}): {shorten_expression(sp.sstr(rem), 200)}"
    if bad:
        return f"N = {N}: {len(bad)} of {total} cases leave a remainder shown non-zero, {quote}", len(bad), 0, files
    return (
        f"N = {N}: {total - len(left)} of {total} cases proved; the reduction left a remainder in {len(left)} that evaluates to 0 (a zero it cannot see), {quote}",
        0,
        len(left),
        files,
    )


#: Random rational points at which every case is evaluated (and a remainder SymPy leaves is judged).
SYMBOLIC_POINTS = 3


@check("symbolic_vdot_identity")
def symbolic_vdot_identity(ctx: Context) -> Check:
    """For N = 2 and 3 robots, V̇ − (29) − Π is identically zero in every activation case, and so for every N.

    Π is the projection's share (:func:`symbolic_difference`; 0 for the paper's law (21)).
    "Proved for every N" is said only when N = 3 is proved and the design's terms have the
    structure that makes N = 3 enough (:func:`~swarmshape.verify.every_n.structure`: robot i's
    remainder of degree ≤ 2 in Δρ_i, Δρ̇_i, every term in its robot's or its pair's symbols);
    otherwise the detail says which sizes are proved and why the structure does not hold.

    Each case is first evaluated at random rational points at 50 digits: the first one shown
    non-zero fails the check at once, without any expansion, the remaining cases and swarm
    sizes not run (whatever the time budget left).  Otherwise V̇ − (29) is expanded as a
    polynomial and reduced modulo a² = a and sin² + cos² = 1
    (:func:`~swarmshape.verify.remainder.identity_normal_form`): ``passed`` when it reduces
    to 0, ``failed`` when a case's remainder is shown non-zero at a random rational point,
    ``inconclusive`` when every remainder left evaluates to 0 there (a zero the reduction
    cannot see).  The first remainder per N is in
    ``data["files"]``, written beside the report, and handed to the report as soon as a
    line names it (``ctx.keep_files``), so that a check stopped by its budget keeps it.
    """
    c = ctx.controller
    rng = seeded_rng(ctx, 13)
    lines, shown, undecided, total, files = [], 0, 0, 0, {}
    # with bounds: robot i's share of the projection on its own, then the unprojected law's identity
    why_not = split_applies(c) if c.bounds else "no bounds"
    split = not why_not
    proving = replace(ctx, controller=unprojected(c)) if split else ctx
    shape = structure(proving.controller)  # a second or two: before the cases, whose reductions may take the budget

    def note(text: str) -> None:  # what is established so far: kept by a time budget that stops the check
        if ctx.progress:
            ctx.progress(text)

    proved, verdict = [], "proved"
    if split:
        line, verdict = prove_projection_share(c, exact_gains(ctx), rng, SYMBOLIC_POINTS)
        lines.append(line + "; the rest is the unprojected law's V̇ − (29)")
        shown, undecided, total = shown + (verdict == "non-zero"), undecided + (verdict == "undecided"), total + 1
        note("; ".join(lines))
    for N in (2, 3):
        if shown:
            lines.append(f"N = {N}: not run (a smaller swarm already shows V̇ − (29) non-zero)")
            continue
        if N not in ctx.symbolic_robots:
            terms = len(c.k) * N + N * (N - 1) // 2
            lines.append(f"N = {N}: not run ({2**terms} activation cases; ask with --symbolic-robots 2 3)")
            continue
        line, bad, left, written = _symbolic_for(proving, N, rng, lambda text: note("; ".join([*lines, text])))
        lines.append(line)
        proved += [N] if not bad and not left else []
        shown, undecided, total, files = shown + bad, undecided + left, total + 1, {**files, **written}
        if written and ctx.keep_files:
            ctx.keep_files(written)
        note("; ".join(lines))
    if verdict != "proved":  # the unprojected law's proof says nothing of the projected one without its share
        proved = []
    status = (
        Verdict.NOT_APPLICABLE
        if not total
        else Verdict.FAILED
        if shown
        else Verdict.INCONCLUSIVE
        if undecided
        else Verdict.PASSED
    )
    detail = "; ".join(lines) + ("" if shown else every_n_line(shape, proved))
    if split:
        detail += (
            " (the projected law changes the field in θ̂_i alone and V holds θ̂_i in robot i's share alone, so "
            "V̇ − (29) − Π is the unprojected law's V̇ − (29) plus robot i's projection share: docs/theory.md, \"The projection\")"
        )
    elif c.bounds:
        detail += f" (here V̇ − (29) less Π, the projection's share, with its steps in θ̂ and τ: not split, {why_not})"
    if c.bounds and (outside := bounds_violations(ctx)):
        detail += (
            f" (an identity whatever θ is; V̇ ≤ (29) needs Π ≤ 0, which needs every true θ_k inside its bounds, and "
            f"{', '.join(outside)}: vdot_identity fails on it)"
        )
    if c.motion.leaves_pair_term:
        detail += f" (here V̇ − (29) less L = {SCALING_TERM}, the scaling region's pair term, each pair with its activation)"
    every = shape.holds and 3 in proved
    return Check("symbolic_vdot_identity", status, float(shown), 0.0, detail, {"files": files, "every_n": every})


def every_n_line(shape: Structure, proved: list[int]) -> str:
    """What the swarm sizes proved say of every N (docs/theory.md §6, Every N), as the detail's last clause.

    Parameters
    ----------
    shape
        The design's structure (:func:`~swarmshape.verify.every_n.structure`).
    proved
        The swarm sizes whose every activation case reduced to 0.
    """
    if not proved:
        return ""
    sizes = ", ".join(map(str, proved))
    if shape.holds and 3 in proved:
        return f"; proved for every N: {shape.describe()}"
    if shape.holds:
        return f"; proved for N = {sizes} only: the design's terms are sums over at most three robots, so N = 3 proved would be every N"
    return f"; proved for N = {sizes} only, not for every N: {shape.reason}"
