"""Why a run's step size collapsed: the fastest robot, its local rate and what to change.

:func:`collapse_reason` is called by the simulator for a run whose step collapsed (status
``failed``): it names the robot with the largest :func:`local_rates` λ at the last accepted
state, the force that sets it (the region term or the pair potential, :func:`force_culprit`),
and the remedies of the design (:func:`sim.diagnose.design_remedies`) or of the settings.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
from swarmshape.symbolic import Controller, Gains
from swarmshape.symbolic.checks import region_values

from swarmshape import codegen

from .diagnose import design_remedies, length_text
from .distance import distance_outside
from .neighbours import both_orders, pairs_within


def local_rates(backend: codegen.Backend, swarm: codegen.Swarm, t: float, X, V, H, rho, rhodot) -> np.ndarray:
    """Each robot's fastest local rate: the largest |eigenvalue| of its own Jacobian block.

    The block is ∂(ẋ_i, ẍ_i, dθ̂_i/dt)/∂(x_i, ẋ_i, θ̂_i) of (1), (20), (21) with the
    neighbours' forces Δρ_i, Δρ̇_i held at their values; an explicit method is stable for
    steps up to about 3.3 over it.  Non-finite blocks give NaN.

    Returns
    -------
    numpy.ndarray
        (N,) rates, s⁻¹.
    """
    robot = backend.design.robot
    syms = {name: ca.MX.sym(name, robot.sparsity_in(k)) for k, name in enumerate(robot.name_in())}
    out = dict(zip(robot.name_out(), robot(*syms.values())))
    jac = ca.jacobian(ca.vertcat(syms["v"], out["acc"], out["thetahat_dot"]), ca.vertcat(syms["x"], syms["v"], syms["thetahat"]))
    N, size = X.shape[0], jac.shape[0]
    fn = ca.Function("robot_jacobian", list(syms.values()), [jac]).map(N)
    J = np.asarray(fn(np.full((1, N), t), X.T, V.T, H.T, rho.T, rhodot.T, swarm.alpha[None, :], swarm.theta.T))
    J = J.reshape(size, N, size).transpose(1, 0, 2)
    rates = np.full(N, np.nan)
    ok = np.all(np.isfinite(J), axis=(1, 2))
    if ok.any():
        rates[ok] = np.max(np.abs(np.linalg.eigvals(J[ok])), axis=1)
    return rates


#: An error-controlled explicit step resolves about this fraction of the fastest time
#: scale 1/λ (DOPRI5 at rtol 1e-6: rtol^(1/5) ≈ 0.06).
RESOLVED_FRACTION = 0.1
#: The default step floor, s (``simulation.min_step``, sim.Settings).
DEFAULT_MIN_STEP = 1e-12


def force_culprit(controller: Controller, xi: np.ndarray, rho: np.ndarray) -> str:
    """A remedy naming the potential whose force blew up on a robot, or ''.

    The larger of the robot's region term Δξ_i (7) and pair term Δρ_i (12), when it comes from a
    potential the scenario chose (an expression, or the pair ``"barrier"``, whose force grows
    without bound as robots meet): the step collapsed on that force, not on the gains.
    """
    with np.errstate(all="ignore"):
        region, pair = float(np.linalg.norm(xi)), float(np.linalg.norm(rho))
    if math.isnan(pair) or math.isnan(region):
        return ""
    if pair > region and controller.pair.potential_name != "paper":
        return (
            f"remedies: the pair force on it (|Δρ| = {pair:.3g}, against |Δξ| = {region:.3g} from the region) comes from "
            f"the pair potential Q(d) = {controller.pair.distance_potential} ([pair] potential = "
            f"{controller.pair.potential_name!r}): a pair potential whose force stays bounded as robots meet ('paper')"
        )
    chosen = [l for l, o in enumerate(controller.region.objectives) if o.potential_name == "expression"]
    if region >= pair and chosen:
        which = ", ".join(f"objective[{l + 1}].potential = {controller.region.objectives[l].potential}" for l in chosen)
        return (
            f"remedies: the region term on it (|Δξ| = {region:.3g}) comes from the region potential {which}: "
            'one of bounded slope (potential = "bounded")'
        )
    return ""


#: Times ahead (s) at which a robot's straight-line position is tried against the objectives' domain.
EDGE_AHEAD = (1e-9, 1e-7, 1e-5, 1e-3)


def _leaving_the_domain(controller: Controller, t: float, X: np.ndarray, V: np.ndarray) -> tuple[int, float] | None:
    """(robot, τ) for the robot whose objectives have no real value soonest at x_i + τ ẋ_i, t + τ (τ in
    :data:`EDGE_AHEAD`), where they have one now; None when none does (sqrt(x1) + x2² − 1
    collapses the step at the edge x1 = 0, where the fastest robot is another one and its remedies wrong)."""
    values = region_values(controller.region)

    def defined(tau: float) -> np.ndarray:
        A = controller.motion.body_map_at(t + tau)
        with np.errstate(all="ignore"):
            f = values((X + tau * V - controller.path.at(t + tau)[0]) @ A.T)
        return np.all(np.isfinite(f), axis=1)

    now = defined(0.0)
    for tau in EDGE_AHEAD:
        gone = np.flatnonzero(now & ~defined(tau))
        if len(gone):
            return int(gone[0]), tau
    return None


def collapse_reason(
    reason: str,
    *,
    backend: codegen.Backend,
    swarm: codegen.Swarm,
    gains: Gains,
    min_step: float,
    t: float,
    X,
    V,
    H,
    perm: np.ndarray,
    started_inside: bool = False,
    floor_stopped: bool = True,
    step_bound: float | None = None,
    method: str = "",
) -> str:
    """``reason`` of a run whose step collapsed, with the robot that set the pace and the remedies.

    The robot named is the one with the largest :func:`local_rates` λ at the last accepted
    state (time t, robots in integration order, ``perm`` mapping them to the caller's
    numbering); the message gives its f_l, its distance outside, |ẋ_r| and θ̂ against θ.
    When that rate allows steps (:data:`RESOLVED_FRACTION`/λ) far longer than
    ``step_bound`` (a bound on the step that collapsed: the floor, or the rounding of t),
    it says so: the cause is then a jump of f the last accepted state does not show yet.

    When the floor held the steps (``floor_stopped``) and was raised above
    :data:`DEFAULT_MIN_STEP`, the remedy is a smaller ``simulation.min_step`` (the steps
    the run took were below it; the rate is a stability estimate and says nothing of a
    step held by accuracy or by its start).  Otherwise a floor would have to come below
    the default, buying 10¹² steps per simulated second and more, and the remedies are
    the ones a user has: a start nearer the region, a smaller α (the boundary rate
    α k_p k_l |∇f_l|² is proportional to it, docs/theory.md §9), a smaller adaptation
    gain L (estimates swept far from θ make the loop faster still); ``started_inside``
    (every robot inside the region at t = 0) leaves out the first.  Where the rate asks for
    steps below the default floor, a raised floor's remedy comes with the design's.  A run of
    ``method`` "rkc" is also pointed to ``auto`` (DOPRI5 where RKC's step collapses).
    """
    design = design_remedies(backend.design.controller, started_inside)
    raised = floor_stopped and min_step > DEFAULT_MIN_STEP
    remedies = design
    if raised:
        remedies = (
            f"the floor simulation.min_step = {min_step:g} s is above the default {DEFAULT_MIN_STEP:g} s: "
            "a smaller simulation.min_step"
        )
    if method == "rkc":
        remedies += '; or simulation.method = "auto" (DOPRI5 takes over where RKC\'s step collapses)'
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(V)) and np.all(np.isfinite(H))):
        return f"{reason}; {remedies}"
    ctrl = backend.design.controller
    if (edge := _leaving_the_domain(ctrl, t, X, V)) is not None:
        i, ahead = edge
        return (
            f"{reason}: robot {int(perm[i]) + 1} (at x = {(np.round(X[i], 4) + 0.0).tolist()}) is about to leave where the "
            f"objectives are defined (an f_l has no real value {ahead:g} s ahead along its velocity); "
            "an objective defined everywhere, or one that rises without bound towards the edge (verify's objective_conditions)"
        )
    pi, pj = both_orders(pairs_within(X, gains.r))
    with np.errstate(all="ignore"):
        terms = backend.all_terms(t, X, V, H, pi, pj, swarm)
        rates = local_rates(backend, swarm, t, X, V, H, terms["rho"], terms["rhodot"])
    if not np.any(np.isfinite(rates)):
        return f"{reason}; {remedies}"
    k = int(np.nanargmax(rates))
    needed = RESOLVED_FRACTION / rates[k]
    if raised and needed < DEFAULT_MIN_STEP:
        remedies += (
            f"; that rate asks for steps of about {needed:.2g} s, below the default floor as well: if a smaller "
            f"floor does not do, {design.removeprefix('remedies: ')}"
        )
    jump = ""
    if step_bound is not None and needed > 100 * step_bound:
        jump = (
            f"; that rate allows steps of about {needed:.2g} s, far longer than the step that collapsed (below "
            f"{step_bound:.2g} s): the cause is likely a jump of the right-hand side the last accepted state does not show "
            "yet (a robot reaching f_l = 0, a pair reaching r)"
        )
    culprit = force_culprit(ctrl, np.asarray(terms["xi"])[k], np.asarray(terms["rho"])[k])
    if culprit:
        remedies = f"{culprit}; or {remedies.removeprefix('remedies: ')}"
    fmax, dist = distance_outside(ctrl, t, X[k : k + 1])
    where = f"{length_text(float(dist[0]))} outside" if dist[0] > 0 else "inside"
    xr = float(np.linalg.norm(V[k] - terms["s"][k]))  # s = ẋ − ẋ_r (20)
    names = [str(p) for p in ctrl.model.parameters]
    est = ", ".join(f"{nm} {h:.4g}" for nm, h in zip(names, H[k]))
    true = ", ".join(f"{th:g}" for th in ctrl.model.true_values)
    return (
        f"{reason}; fastest robot {int(perm[k]) + 1}: local rate {rates[k]:.2g} 1/s (largest |eigenvalue| of its own "
        f"Jacobian), max f_l = {fmax[0]:.3g} ({where}), |ẋ_r| = {xr:.3g} m/s, θ̂ = ({est}) for θ = ({true}){jump}; "
        f"{remedies}"
    )
