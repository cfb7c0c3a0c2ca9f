"""dV/dt along the closed loop by automatic differentiation, at random states of the swarm.

:class:`VdotEvaluator` differentiates V (23) along the closed-loop vector field (CasADi), robot by
robot and pair by pair, beside the closed form (29): nothing of (24)–(29) is assumed.
:func:`random_state` draws the states the identities are judged at, and :func:`moving_left_over`
predicts what region motion (33) leaves of V̇ − (29).
"""

from __future__ import annotations

from collections.abc import Callable

import casadi as ca
import numpy as np
import sympy as sp
from swarmshape.symbolic import potentials

from swarmshape import codegen, sim

from .registry import Context, identity_horizon


class VdotEvaluator:
    """dV/dt along the closed loop by AD, robot by robot and pair by pair, and (29).

    Calling it at a state of the swarm (as :func:`random_state` draws) gives the
    derivative of V (23) by automatic differentiation along the closed loop (20)–(21)
    and the closed form (29); the ``vdot_identity`` check compares the two.

    Parameters
    ----------
    ctx
        The design, gains and sampling settings.

    Attributes
    ----------
    magnitude
        After a call, the sum of the absolute values of every term summed into dV/dt and
        into (29): the scale their rounding error is relative to.
    """

    magnitude: float = 0.0

    def __init__(self, ctx: Context) -> None:
        d = ctx.design
        self.ctx, self.design = ctx, d
        ins = d.robot.sx_in()
        outs = dict(zip(codegen.ROBOT_OUTPUTS, d.robot.call(ins)))
        t, x, v, th, rho = ins[:5]
        Vi = outs["V"]
        grads = [ca.gradient(Vi, z) for z in (t, x, v, th, rho)]
        self.robot = ca.Function("vdot_robot", ins, [outs["acc"], outs["thetahat_dot"], outs["Vdot"], Vi, *grads])
        pin = d.pair.sx_in()
        pout = d.pair.call(pin)
        Q = pout[2]
        self.pair = ca.Function(
            "vdot_pair",
            pin,
            [
                pout[0],
                pout[1],
                ca.gradient(Q, pin[0]),
                ca.gradient(Q, pin[1]),
                ca.jacobian(pout[0], pin[0]),
                ca.jacobian(pout[0], pin[1]),
            ],
        )
        self._rmap: dict[int, ca.Function] = {}
        self._pmap: dict[int, ca.Function] = {}
        self._projection = codegen.projection_function(d) if ctx.controller.bounds else None
        self._last: tuple = ()

    def projection(self) -> np.ndarray:
        """Each robot's Π (:attr:`~swarmshape.symbolic.LayeredTerms.projection`) at the state of the last call.

        V̇ = (29) + Π under the projected adaptation law (21); all 0 without bounds.
        """
        t, X, V, H, rho, rhod, alpha, theta = self._last
        if self._projection is None:
            return np.zeros(len(X))
        fm = self._projection.map(len(X), "serial")
        return np.asarray(fm(np.full((1, len(X)), t), X.T, V.T, H.T, rho.T, rhod.T, alpha[None, :], theta.T)).ravel()

    def __call__(self, t: float, X, V, H, alpha, theta, pi, pj) -> tuple[float, float, float]:
        """(dV/dt by AD, closed form (29), V) at one state of the swarm."""
        N, n = X.shape
        g = self.ctx.gains
        P = len(pi)
        if P:
            ii, jj = codegen.backends.pad_pairs(pi, pj)
            cap = len(ii)
            if cap not in self._pmap:
                self._pmap[cap] = self.pair.map(cap, "serial")
            fm = self._pmap[cap]
            F, Fd, dQi, dQj, Ji, Jj = (np.asarray(o) for o in fm(X[ii].T, X[jj].T, V[ii].T, V[jj].T))
            F, Fd, dQi, dQj = F.T[:P], Fd.T[:P], dQi.T[:P], dQj.T[:P]
            # Mapped n x n Jacobians come side by side, (n, n * cap): block k is pair k.
            Ji = Ji.reshape(n, cap, n).transpose(1, 0, 2)[:P]
            Jj = Jj.reshape(n, cap, n).transpose(1, 0, 2)[:P]
        else:
            F = Fd = dQi = dQj = np.zeros((0, n))
            Ji = Jj = np.zeros((0, n, n))
        rho = np.zeros((N, n))
        rhod = np.zeros((N, n))
        np.add.at(rho, pi, F)
        np.add.at(rhod, pi, Fd)
        self._last = (t, X, V, H, rho, rhod, alpha, theta)
        if N not in self._rmap:
            self._rmap[N] = self.robot.map(N, "serial")
        rm = self._rmap[N]
        acc, thd, vdot, Vi, dt, dx, dv, dth, drho = (
            np.asarray(o) for o in rm(np.full((1, N), t), X.T, V.T, H.T, rho.T, rhod.T, alpha[None, :], theta.T)
        )
        acc, thd, dx, dv, dth, drho = acc.T, thd.T, dx.T, dv.T, dth.T, drho.T
        # True time derivative of ρ_i along the motion, from the AD Jacobians of the force.
        rho_true = np.zeros((N, n))
        if P:
            np.add.at(rho_true, pi, np.einsum("kab,kb->ka", Ji, V[pi]) + np.einsum("kab,kb->ka", Jj, V[pj]))
        dV = float(np.sum(dt) + np.sum(dx * V) + np.sum(dv * acc) + np.sum(dth * thd) + np.sum(drho * rho_true))
        # Pair part of (23): ½ γ k_p Σ over ordered pairs of Q_ij.
        half = 0.5 * g.gamma * g.kp
        dV += half * float(np.sum(dQi * V[pi]) + np.sum(dQj * V[pj]))
        Vtot = float(np.sum(Vi))
        # the size of what was summed: the scale of the rounding in dV and (29)
        self.magnitude = float(
            np.sum(np.abs(dt)) + np.sum(np.abs(dx * V)) + np.sum(np.abs(dv * acc)) + np.sum(np.abs(dth * thd))
            + np.sum(np.abs(drho * rho_true)) + half * (np.sum(np.abs(dQi * V[pi])) + np.sum(np.abs(dQj * V[pj])))
            + np.sum(np.abs(vdot))
        )  # fmt: skip
        return dV, float(np.sum(vdot)), Vtot


#: Scatter of a random state's robots about the region's interior point, in bounding radii:
#: in and out of the region (``FAR``), or at it, inside and just outside (``NEAR``).
FAR, NEAR = 0.8, 0.25


def spread_of_state(k: int) -> float:
    """The scatter of the identities' k-th random state: every other one a swarm at the region.

    Far out the terms of a steep f (a quartic's α k_p |Δξ|² reaches 1e18) dilute a left-over
    term to 1e-10 of (29), so ``vdot_identity`` and ``moving_region_identity``
    judge states at the region too.
    """
    return NEAR if k % 2 else FAR


def random_state(ctx: Context, rng: np.random.Generator, N: int, spread: float = FAR) -> tuple:
    """A random state of N robots at which the identities of the paper are sampled.

    Robots in and out of the region (scattered ``spread`` bounding radii about its interior
    point: :data:`FAR`, or :data:`NEAR` for a swarm at the region, where a run spends its
    time), a quarter of them closer than r to another (so
    the pair terms (8)–(12) are active), random velocities about the path's and random
    estimates θ̂ about the true parameters; only where every f_l is defined
    (:meth:`~.registry.Context.defined_at`).

    Returns
    -------
    tuple
        ``(t, X, V, H, alpha, theta, pi, pj)``: time, positions, velocities, estimates
        (N, n), (N, n), (N, p), gains α_i (N,), true parameters (N, p), and the ordered
        neighbour pairs within r_N.
    """
    c = ctx.controller
    n, p = c.dimension, len(c.theta_hat)
    t = float(rng.uniform(0, identity_horizon(ctx)))
    geo = ctx.geometry
    A = c.motion.body_map_at(t)
    xo, vo, _ = c.path.at(t)
    Z = geo.interior_point + rng.normal(scale=spread * geo.bounding_radius, size=(N, n))
    X = xo + np.linalg.solve(A, Z.T).T
    k = max(1, N // 4)
    X[:k] = X[k : 2 * k] + rng.normal(scale=0.5 * ctx.gains.r, size=(k, n))  # pairs closer than r
    # A robot where an f_l is not defined (log(x1 + 0.5) at x1 < -0.5) is not a state of the
    # closed loop (a run there diverges): drawn again, so (29) is judged where it has a value.
    # A design defined everywhere draws nothing more, so its states are the same.
    for _ in range(100):
        bad = ~ctx.defined_at((X - xo) @ A.T)
        if not bad.any():
            break
        Z = geo.interior_point + rng.normal(scale=spread * geo.bounding_radius, size=(int(bad.sum()), n))
        X[bad] = xo + np.linalg.solve(A, Z.T).T
    V = vo + rng.normal(size=(N, n))
    H = np.asarray(c.model.true_values) * rng.uniform(0, 2, size=(N, p)) + rng.normal(scale=0.1, size=(N, p))
    alpha = rng.uniform(0.5, 1.5, size=N) * float(np.mean(ctx.gains.alpha))
    theta = np.tile(c.model.true_values, (N, 1))
    nl = sim.NeighbourList(ctx.gains.r, ctx.gains.rN)
    pi, pj = nl(X)
    return t, X, V, H, alpha, theta, pi, pj


def on_the_bounds(ctx: Context, H: np.ndarray, rng: np.random.Generator, beyond: bool) -> np.ndarray:
    """``H`` with each bounded θ̂_k of every robot put exactly on lo_k or hi_k, or (``beyond``) past it.

    The states where the projected adaptation law (21) switches: on a bound the step
    H(θ̂_k − hi_k; 1) is 1, so the projection acts whenever τ_k points outwards.
    """
    H = H.copy()
    names = [str(s) for s in ctx.controller.theta]
    for name, (lo, hi) in ctx.controller.bounds.items():
        k = names.index(name)
        upper = rng.random(len(H)) < 0.5
        past = rng.uniform(0, 0.5, size=len(H)) * (hi - lo) if beyond else 0.0
        H[:, k] = np.where(upper, hi + past, lo - past)
    return H


#: The left-over terms of (29) under region motion (docs/theory.md §7), as the report names them.
REGION_TERM = "Σ_i α_i k_p Σ_l k_l max(0, f_l)(∂f_l/∂t + ∇f_l·ẋ_o)"
SCALING_TERM = "γ k_p (ṡ/s) Σ_pairs Q′(d_ij) d_ij"


def moving_left_over(ctx: Context) -> Callable[[float, np.ndarray, np.ndarray], float]:
    """The predicted V̇ − (29) at (t, X, α) for the design's motion (docs/theory.md §7).

    Without feedforward, Σ_i α_i k_p Σ_l k_l max(0, f_l)(∂f_l/∂t + ∇f_l·ẋ_o), from the
    derived f_l.  With the material velocity fed forward the region part cancels exactly
    and only the pair part γ k_p Σ_i Δρ_iᵀ w(x_i) is left, which regrouped by pairs is
    γ k_p (ṡ/s) Σ_pairs Q′(d_ij) d_ij (each pair within r once; the paper's Q gives
    −2 γ k_p k_ij (ṡ/s) Σ_pairs max(0, g_ij) d_ij²; the rotation part vanishes because Ṙ Rᵀ
    is skew); it is evaluated here from the positions, with the design's Q.
    """
    c = ctx.controller
    values = c.values(ctx.gains)
    if c.motion.feedforward:
        rate = sp.lambdify(c.t, c.motion.scale.diff(c.t) / c.motion.scale, modules="numpy")
        g = ctx.gains
        Q = c.pair.distance_potential.xreplace({potentials.R: sp.Float(g.r), potentials.KIJ: sp.Float(g.kij)})
        slope = sp.lambdify(potentials.D, sp.diff(Q, potentials.D) * potentials.D, modules="numpy")

        def pairs_term(t: float, X: np.ndarray, alpha: np.ndarray) -> float:
            pairs = sim.pairs_within(X, g.r)
            d = np.linalg.norm(X[pairs[:, 0]] - X[pairs[:, 1]], axis=1)
            d = d[d < g.r]
            each = np.broadcast_to(np.asarray(slope(d), dtype=float), d.shape) if len(d) else np.zeros(0)
            return float(g.gamma * g.kp * float(rate(t)) * np.sum(each))

        return pairs_term
    rates = c.rates_along_the_path()
    left = sum(
        (c.alpha * c.kp * c.k[l] * sp.Max(0, c.regional.f[l]) * rates[l] for l in range(len(c.k))),
        sp.Integer(0),
    )
    fn = sp.lambdify([c.t, *c.x, c.alpha, *c.gain_symbols], left, modules=[{"Max": np.maximum}, "numpy"])
    gains = [values[s] for s in c.gain_symbols]

    def region_term(t: float, X: np.ndarray, alpha: np.ndarray) -> float:
        return float(np.sum(np.broadcast_to(fn(t, *X.T, alpha, *gains), (len(X),))))

    return region_term
