"""The robot's loop: the control rate against the run's fastest local rate, and u against the force limit.

``control_rate`` judges ``[controller] rate`` by λ of :func:`~swarmshape.codegen.rate.run_rate` over
the states of the run (the sampled run when the scenario is sampled); ``force_limit`` judges
``[robots] max_force`` by the forces the controller asks for along the run.  Neither is a premise
of the paper's argument: (29) is proved for the continuous, unsaturated loop, and these checks say
how far a robot's loop is from it.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from swarmshape.codegen.rate import RunRate, masses, run_rate
from swarmshape.sim.neighbours import both_orders, pairs_within

from swarmshape import codegen, sim

from ..verdict import Verdict
from .registry import Check, Context, check, stopped

#: Robots × saved samples of one batched evaluation of the forces (bounds the memory).
FORCE_BATCH = 20_000


def sampled_setup(setup: sim.Setup) -> sim.Setup:
    """``setup`` under sampled control (its rate, limit and slots), saved as ``setup`` is."""
    return replace(setup, settings=replace(setup.settings, control="sampled"))


def loop_runs(ctx: Context) -> tuple[sim.Result | None, sim.Result | None]:
    """(the continuous run, the sampled run or None): the sampled one when the scenario is sampled."""
    cont = ctx.trajectory
    if ctx.setup is None or ctx.setup.loop.rate is None or ctx.control != "sampled":
        return cont, None
    if ctx.sampled_run is None:
        ctx.sampled_run = sim.simulate(sampled_setup(ctx.setup))
    return cont, ctx.sampled_run


def robot_terms(ctx: Context, times, X, V, H) -> dict[str, np.ndarray]:
    """u (20) and s (16) of every robot at the saved states, (S, N, n) each, the pairs within r."""
    S, N, n = X.shape
    swarm = codegen.Swarm(ctx.alpha, np.tile(ctx.controller.model.true_values, (N, 1)))
    out = {"u": np.zeros((S, N, n)), "s": np.zeros((S, N, n))}
    per = max(1, FORCE_BATCH // max(N, 1))
    for a in range(0, S, per):
        b = min(S, a + per)
        pairs = [both_orders(pairs_within(X[k], ctx.gains.r)) for k in range(a, b)]
        pi = np.concatenate([p[0] + (k * N) for k, p in enumerate(pairs)]).astype(np.int64)
        pj = np.concatenate([p[1] + (k * N) for k, p in enumerate(pairs)]).astype(np.int64)
        stacked = codegen.Swarm(np.tile(swarm.alpha, b - a), np.tile(swarm.theta, (b - a, 1)))
        flat = (X[a:b].reshape(-1, n), V[a:b].reshape(-1, n), H[a:b].reshape(-1, H.shape[2]))
        terms = ctx.backend.all_terms(np.repeat(np.asarray(times[a:b], dtype=float), N), *flat, pi, pj, stacked)
        for key in out:
            out[key][a:b] = np.asarray(terms[key]).reshape(b - a, N, n)
    return out


def _rate_of(ctx: Context, run: sim.Result) -> RunRate:
    n = ctx.controller.dimension
    slots = ctx.setup.loop.slots(ctx.gains.r, ctx.gains.rN, n)
    theta = ctx.controller.model.true_values
    return run_rate(ctx.design, run.times, run.X, run.V, run.H, ctx.alpha, theta, slots=slots)


def _gains_named(ctx: Context, rr: RunRate) -> str:
    """:func:`_gains_short` with the term it belongs to and that term's rate where λ is reached."""
    g, short = ctx.gains, _gains_short(ctx, rr)
    if rr.term == "region":
        return f"the region term's {short} (k_p = {g.kp:g}; λ_region = {rr.region:.4g} 1/s there)"
    if rr.term == "pair":
        return f"the pair term's {short} ({rr.contacts} contacts; λ_pair = {rr.pair:.4g} 1/s there)"
    return f"the s-loop's {short} (K_s/M = {rr.s_loop:.4g} 1/s there)"


def _gains_short(ctx: Context, rr: RunRate) -> str:
    """The gains that set the term of λ: α and k_l, γ and k_ij, or K_s."""
    g = ctx.gains
    if rr.term == "region":
        return f"α = {max(g.alpha):g} and k_l"
    if rr.term == "pair":
        return f"γ = {g.gamma:g} and k_ij = {g.kij:g}"
    return f"K_s = {max(g.Ks):g}"


def v_departure(cont: sim.Result, samp: sim.Result) -> tuple[float, float]:
    """The largest |V_sampled − V_cont| / V_cont over the saved times both runs reached, and where (s)."""
    k = min(len(cont.times), len(samp.times))
    if k == 0:
        return float("nan"), float("nan")
    rel = np.abs(samp.lyapunov[:k] - cont.lyapunov[:k]) / np.maximum(np.abs(cont.lyapunov[:k]), 1e-300)
    w = int(np.argmax(np.where(np.isfinite(rel), rel, np.inf)))
    return float(rel[w]), float(cont.times[w])


@check("control_rate")
def control_rate(ctx: Context) -> Check:
    """λ of :func:`~swarmshape.codegen.rate.run_rate` over the run's states against ``[controller] rate``.

    λ/rate < 1 passes (the held loop's linearisation neither diverges nor oscillates), < 2 is a
    warning (it is stable but its fast mode flips sign every sample: the nonlinear loop may not
    hold), beyond fails.  States: the sampled run's when the scenario is sampled (a sampled run
    that diverges fails, λ then taken over the continuous run's states), else the continuous run's.
    """
    name = "control_rate"
    if ctx.setup is None or ctx.setup.loop.rate is None:
        return Check(
            name, Verdict.NOT_APPLICABLE, None, None, "no [controller] rate: the loop is continuous (nothing sampled to judge)"
        )
    rate = float(ctx.setup.loop.rate)
    cont, samp = loop_runs(ctx)
    data: dict = {}
    diverged = samp is not None and samp.status == sim.Status.DIVERGED
    judged = cont if samp is None or diverged else samp
    if judged is None or len(judged.times) == 0:
        return Check(name, Verdict.NOT_APPLICABLE, None, None, "no trajectory")
    rr = _rate_of(ctx, judged)
    ratio = rr.rate / rate
    data.update(rate=rr, t=rr.times, fastest=rr.fastest, hertz=rate)
    which = "the continuous run's" if judged is cont else f"the sampled run's ({rate:g} Hz)"
    where = (
        f"λ = {rr.rate:.4g} 1/s over {which} {len(judged.times)} saved states to t = {judged.times[-1]:.3g} s, "
        f"at t = {rr.time:.3g} s on robot {rr.robot + 1}, set by {_gains_named(ctx, rr)}; the estimates' factor "
        f"max |eig(M⁻¹M̂)| = {rr.factor:.3g} there ({rr.factor_max:.3g} at most), the s-loop's K_s/M = {rr.s_loop:.3g} 1/s; "
        f"over the run λ_region ≤ {rr.region_max:.4g} and λ_pair ≤ {rr.pair_max:.4g} 1/s ({rr.pair_contacts} contacts)"
    )
    drift = ""
    if rr.factor > 1.5:
        bounded = bool(ctx.setup.controller.bounds)
        drift = f", times {rr.factor:.3g} from the estimates (M̂ far from M: " + (
            "tighter [robots] bounds on M keep it nearer)" if bounded else "[robots] bounds on M stop the estimates winding up)"
        )
    needed = (
        f"the rate needed is λ = {rr.hertz:.4g} Hz to pass (λ dt < 1) and λ/2 = {rr.stable_hertz:.4g} Hz for the "
        f"linearised stability (λ dt < 2), λ set by {_gains_short(ctx, rr)}{drift}"
    )
    if samp is not None and not diverged:
        dv, at = v_departure(cont, samp) if cont is not None else (float("nan"), float("nan"))
        data.update(v_departure=dv, v_departure_time=at)
        where += f"; the sampled run's V departs from the continuous one's by {dv:.3g} of it at most (t = {at:.3g} s)"
    if diverged:
        status = Verdict.FAILED
        reason = f"the sampled run at {rate:g} Hz diverged ({samp.reason}); {needed}"
        detail = f"{reason} ({where}; λ dt = {ratio:.3g} at {rate:g} Hz)"
        data["diverged"] = samp.reason
    else:
        status = Verdict.PASSED if ratio < 1 else Verdict.WARNING if ratio < 2 else Verdict.FAILED
        verdict = {
            Verdict.PASSED: "below 1: the held loop neither diverges nor oscillates in its linearisation",
            Verdict.WARNING: "between 1 and 2: the linearised held loop is stable but oscillates (its fast mode flips sign each sample)",
            Verdict.FAILED: "2 or more: the linearised held loop diverges",
        }[status]
        reason = f"λ dt = {ratio:.3g} at {rate:g} Hz, {verdict}; {needed}"
        if status == Verdict.FAILED and samp is not None:
            reason += f"; the sampled run itself completed (its V within {data['v_departure']:.3g} of the continuous one's)"
        detail = f"{reason} ({where})"
        if (why := stopped(judged)) and status == Verdict.PASSED:
            status, detail = Verdict.INCONCLUSIVE, f"{why}: {detail}"
    return Check(name, status, ratio, 1.0, detail, data, reason=reason if status != Verdict.PASSED else "")


def _limit_ratio(u: np.ndarray, limit: float | tuple[float, ...]) -> np.ndarray:
    """‖u‖ / max_force (one number), or max_k |u_k| / max_force_k (per axis), over the last axis."""
    lim = np.asarray(limit if isinstance(limit, tuple) else (limit,), dtype=float)
    if lim.size > 1:
        return np.max(np.abs(u) / lim, axis=-1)
    return np.linalg.norm(u, axis=-1) / lim[0]


def start_force_bound(ctx: Context, run: sim.Result, terms: dict[str, np.ndarray]) -> tuple[float, float, float]:
    """The start's largest ‖u_i(0)‖, the bound V(0) gives on it, and the bound's feedback part.

    V (23) ≥ ½ s_iᵀ M s_i for every robot, so ‖s_i(0)‖ ≤ √(2 V(0) / λ_min(M(x_i(0)))), and (20)
    u_i = −K_s s_i + Y_i θ̂_i gives ‖u_i(0)‖ ≤ max K_s · √(2 V(0)/λ_min M) + ‖Y_i θ̂_i(0)‖.  V(0) bounds
    only the feedback part: Y_i θ̂_i holds ẍ_r, which V does not bound, and is taken at the start.
    """
    u0, s0 = terms["u"][0], terms["s"][0]
    Ks = np.broadcast_to(np.asarray(ctx.gains.Ks, dtype=float), (u0.shape[1],))
    feedforward = np.linalg.norm(u0 + Ks * s0, axis=1)  # Y_i θ̂_i = u_i + K_s s_i
    M, _ = masses(ctx.design, run.X[0], run.H[0], ctx.controller.model.true_values)
    m_min = float(np.min(np.linalg.eigvalsh(0.5 * (M + np.swapaxes(M, 1, 2)))))
    feedback = float(np.max(Ks)) * float(np.sqrt(2.0 * max(float(run.lyapunov[0]), 0.0) / m_min))
    return float(np.max(np.linalg.norm(u0, axis=1))), feedback + float(np.max(feedforward)), feedback


@check("force_limit")
def force_limit(ctx: Context) -> Check:
    """The forces u (20) along the run against ``[robots] max_force``, and the start's force with its V(0) bound.

    With a limit: passed when no requested force exceeds it; a warning with the share of the
    run's time some robot is saturated, the robots and how long from the start, when one does
    (the decrease (29) is not claimed while u is saturated).  The run judged is the sampled
    one when the scenario is sampled (its record of what each sample asked for and clipped),
    else the continuous run's forces at the saved times.
    """
    name = "force_limit"
    cont, samp = loop_runs(ctx)
    if cont is None or len(cont.times) == 0:
        return Check(name, Verdict.NOT_APPLICABLE, None, None, "no trajectory")
    terms = robot_terms(ctx, cont.times[:1], cont.X[:1], cont.V[:1], cont.H[:1])
    start, bound, feedback = start_force_bound(ctx, cont, terms)
    start_text = (
        f"the start's largest force ‖u_i(0)‖ = {start:.4g} N, against the bound V(0) gives: "
        f"max K_s √(2 V(0)/λ_min M) = {feedback:.4g} N on the feedback part plus max ‖Y_i θ̂_i(0)‖ at the start "
        f"(V(0) does not bound the feedforward Y_i θ̂_i, which holds ẍ_r), {bound:.4g} N in all"
    )
    limit = ctx.setup.loop.max_force if ctx.setup is not None else None
    data = {"start_force": start, "start_bound": bound}
    diverged = samp is not None and samp.status == sim.Status.DIVERGED
    if samp is not None and samp.sampled is not None and not diverged:
        rec = samp.sampled
        req = rec.u_requested
        t = rec.times
        over = rec.saturated > 0
        robots = np.flatnonzero(rec.robot_saturated)
        largest = float(np.max(req)) if req.size else 0.0
        at = float(t[int(np.argmax(req))]) if req.size else 0.0
        share = float(np.mean(over)) if over.size else 0.0
        source = f"the sampled run's {t.size} control samples at {rec.rate:g} Hz to t = {samp.times[-1]:.3g} s"
    else:
        u = robot_terms(ctx, cont.times, cont.X, cont.V, cont.H)["u"]
        t = cont.times
        norms = np.linalg.norm(u, axis=-1)
        largest = float(np.max(norms))
        at = float(t[int(np.argmax(np.max(norms, axis=1)))])
        ratio_all = _limit_ratio(u, limit) if limit is not None else np.zeros_like(norms)
        over = np.any(ratio_all > 1, axis=1)
        robots = np.flatnonzero(np.any(ratio_all > 1, axis=0))
        share = float(np.mean(over))
        source = f"the continuous run's {t.size} saved states to t = {t[-1]:.3g} s (u as requested: the continuous run does not clip it)"
        if diverged:
            source += f"; the sampled run diverged ({samp.reason})"
    data.update(largest=largest, share=share, robots=robots.tolist())
    if limit is None:
        detail = (
            f"no [robots] max_force; the largest force requested is {largest:.4g} N (t = {at:.3g} s) over {source}; {start_text}"
        )
        return Check(name, Verdict.NOT_APPLICABLE, largest, None, detail, data)
    shown = f"{limit:g}" if not isinstance(limit, tuple) else ", ".join(f"{v:g}" for v in limit)
    kind = "per axis" if isinstance(limit, tuple) and len(limit) > 1 else "on ‖u‖"
    if not np.any(over):
        detail = f"no force above max_force = {shown} N ({kind}): the largest requested is {largest:.4g} N (t = {at:.3g} s) over {source}; {start_text}"
        return Check(name, Verdict.PASSED, largest, None, detail, data)
    from_start, first_free, hits, stretches = saturation_span(t, over)
    listed = ", ".join(str(r + 1) for r in robots[:10]) + (f" and {len(robots) - 10} more" if len(robots) > 10 else "")
    reason = (
        f"u saturated at max_force = {shown} N ({kind}) {from_start}, {share:.1%} of the run's time with some robot "
        f"saturated, {len(robots)} robots ({listed}); the largest requested force is {largest:.4g} N (t = {at:.3g} s)"
    )
    data.update(
        saturated_until=float(t[first_free]) if over[0] and first_free < len(over) else None,
        saturated_last=float(t[hits[-1]]),
        stretches=stretches,
    )
    detail = f"{reason}, over {source}; (29) is not claimed while u is saturated; {start_text}"
    return Check(name, Verdict.WARNING, largest, None, detail, data, reason=reason)


def saturation_span(t: np.ndarray, over: np.ndarray) -> tuple[str, int, np.ndarray, int]:
    """When u was saturated (``over``: some robot saturated at each time of ``t``), in words: from the
    start or not, until when, and how many separate stretches; with the first free index, the saturated
    indices and the stretch count."""
    first_free = int(np.argmin(over)) if not np.all(over) else len(over)
    hits = np.flatnonzero(over)
    stretches = 1 + int(np.count_nonzero(np.diff(hits) > 1))
    last = f"t = {t[hits[-1]]:.3g} s" if hits[-1] < len(over) - 1 else "the end"
    if over[0]:
        said = f"from the start to t = {t[first_free]:.3g} s" if first_free < len(over) else "for the whole run"
        if stretches > 1:
            said += f", then again until {last} ({stretches} stretches)"
    else:
        said = f"not at the start: from t = {t[hits[0]]:.3g} s until {last} ({stretches} stretch{'es' if stretches > 1 else ''})"
    return said, first_free, hits, stretches
