"""A linearly implicit Rosenbrock-W method with the exact Jacobian of the swarm.

Why.  An explicit method's step is bounded by the fastest decaying mode of the closed
loop (1), (20), (21), not by accuracy, once the fast transients are over: a robot's own
region term has the eigenvalue α k_p k |∇f|² (630 1/s on the paper's circle boundary),
and estimates θ̂ swept to thousands by a start outside make the loop 10⁴–10⁵ 1/s stiff
(``benchmarks/diag_stiffness.py`` measures where the fastest modes are).  A Rosenbrock
method solves one linear system with W = I/(hγ) − J per stage instead of iterating, and
a *W-method* keeps its order for any matrix J.  Two choices of J:

* ``jacobian="full"`` (the default): the whole sparse Jacobian, the robots' own blocks
  and the pair blocks ∂(ẍ_i, θ̂̇_i)/∂(x_j, ẋ_j) of every pair closer than r,
  factorised with :func:`scipy.sparse.linalg.splu` after the positions are eliminated
  (:meth:`Rosenbrock._reduced_solver`).
* ``jacobian="block"``: per robot, the exact diagonal block
  ∂(ẋ_i, ẍ_i, θ̂̇_i)/∂(x_i, ẋ_i, θ̂_i) (its own terms and the dependence of Δρ_i, Δρ̇_i
  (12) on its own x_i, ẋ_i): N independent (2n + p)² systems, one batched inverse.
  Measured, this is not enough: once the estimates of an outside start are swept to
  thousands, the coupling left out has a spectral radius of 0.6–2·10⁴ 1/s, and the block
  method takes 9–11x more steps than DOPRI5 where the full one takes 3.4–8x fewer
  (``benchmarks/diag_stiffness.py``, windows of superellipse-outside and paper-circle-outside).

Both come from :mod:`sim.jacobian`: CasADi's exact derivatives of the robot and pair functions
(:attr:`codegen.Design.robot_jacobian`, ``pair_jacobian``, with the robot's time column),
evaluated over all robots and pairs in one call of generated C (``sim/c/ss_jacobian.c``).

The method is ROS34PW2 of Rang and Angermann, *New Rosenbrock W-methods of order 3 for
partial differential algebraic equations of index 1*, BIT 45 (2005) 761–787: four
stages, order 3 for any W, an embedded solution of order 2 for the error estimate,
L-stable and stiffly accurate.  It is used in the transformed form of Hairer and
Wanner, *Solving ODEs II*, Section IV.7 (7.25), so that J enters only through W:

    (I/(hγ) − J) u_i = f(t0 + α_i h, y0 + Σ_{j<i} a_ij u_j) + Σ_{j<i} (c_ij / h) u_j + γ_i h ∂f/∂t,
    y1 = y0 + Σ m_i u_i,    error estimate Σ e_i u_i,

with a = A Γ⁻¹, c = diag(1/γ) − Γ⁻¹, m = bᵀ Γ⁻¹, e = (b − b̂)ᵀ Γ⁻¹, γ_i = Σ_j γ_ij
(A = (α_ij), Γ = (γ_ij)).  The time derivative ∂f/∂t (the region moves with x_o(t), (2))
is exact too: a W-method would keep its order without it, but in the stiff regime the
solution follows a slow manifold that moves with t, and leaving it out costs 11x more
steps (measured on superellipse-outside over [1.0, 1.1] s).  The V̇ quadrature state q of
:func:`sim.simulate` (``vdot_integral``) gets a zero Jacobian row, which a W-method allows.

Error control as :mod:`sim.multirate`: every robot is held to the tolerance on its own,
the error being the largest over robots of each robot's root mean square of
err/(atol + rtol max(|y0|, |y1|)) (and q's, if integrated); the step follows the usual
controller for an embedded order 2 (factor 0.2–6, exponent 1/3, no increase right
after a rejection).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.sparse as sps
from scipy.sparse.linalg import splu
from swarmshape.codegen import CStatus

from .jacobian import JacobianBlocks, SwarmJacobian, rows_index
from .onestep import OdeStepper
from .rhs import FlatRHS


@dataclass(frozen=True)
class RosenbrockTableau:
    """A Rosenbrock(-W) method: α_ij (strictly lower), γ_ij (lower, diagonal γ), b, b̂."""

    name: str
    alpha: np.ndarray  # (s, s)
    gamma_matrix: np.ndarray  # (s, s), diagonal gamma
    b: np.ndarray  # (s,) order p
    b_hat: np.ndarray  # (s,) embedded, order p - 1
    order: int

    @property
    def stages(self) -> int:
        return len(self.b)

    @property
    def gamma(self) -> float:
        return float(self.gamma_matrix[0, 0])

    @cached_property
    def nodes(self) -> np.ndarray:
        """α_i = Σ_j α_ij: stage i is evaluated at t0 + α_i h."""
        return self.alpha.sum(axis=1)

    @cached_property
    def _gamma_inv(self) -> np.ndarray:
        return np.linalg.inv(self.gamma_matrix)

    @cached_property
    def a(self) -> np.ndarray:
        """a = A Γ⁻¹ of the transformed form (7.25), strictly lower."""
        return np.tril(self.alpha @ self._gamma_inv, -1)

    @cached_property
    def c(self) -> np.ndarray:
        """c = diag(1/γ_ii) − Γ⁻¹ of (7.25), strictly lower."""
        return np.tril(np.diag(1.0 / np.diag(self.gamma_matrix)) - self._gamma_inv, -1)

    @cached_property
    def m(self) -> np.ndarray:
        """m = bᵀ Γ⁻¹: y1 = y0 + Σ m_i u_i."""
        return self.b @ self._gamma_inv

    @cached_property
    def gamma_sums(self) -> np.ndarray:
        """γ_i = Σ_{j≤i} γ_ij: stage i's share of the time-derivative term h γ_i ∂f/∂t."""
        return self.gamma_matrix.sum(axis=1)

    @cached_property
    def e(self) -> np.ndarray:
        """(b − b̂)ᵀ Γ⁻¹: the local error estimate is Σ e_i u_i."""
        return (self.b - self.b_hat) @ self._gamma_inv


_G = 4.3586652150845900e-01
#: ROS34PW2, Rang & Angermann, BIT 45 (2005) 761–787, the coefficients to the 17 digits published.
ROS34PW2 = RosenbrockTableau(
    name="ROS34PW2",
    alpha=np.array(
        [
            [0.0, 0.0, 0.0, 0.0],
            [8.7173304301691801e-01, 0.0, 0.0, 0.0],
            [8.4457060015369423e-01, -1.1299064236484185e-01, 0.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
        ]
    ),
    gamma_matrix=np.array(
        [
            [_G, 0.0, 0.0, 0.0],
            [-8.7173304301691801e-01, _G, 0.0, 0.0],
            [-9.0338057013044082e-01, 5.4180672388095326e-02, _G, 0.0],
            [2.4212380706095346e-01, -1.2232505839045147e00, 5.4526025533510214e-01, _G],
        ]
    ),
    b=np.array([2.4212380706095346e-01, -1.2232505839045147e00, 1.5452602553351020e00, _G]),
    b_hat=np.array([3.7810903145819369e-01, -9.6042292212423178e-02, 5.0e-01, 2.1793326075422950e-01]),
    order=3,
)

_SAFETY, _FACMIN, _FACMAX = 0.9, 0.2, 6.0
_HUGE = 1e100


def rosenbrock_step(
    f: Callable[[float, np.ndarray], np.ndarray], t0: float, y0: np.ndarray, f0: np.ndarray, ft: np.ndarray, h: float,
    solve: Callable[[np.ndarray], np.ndarray], tab: RosenbrockTableau = ROS34PW2,
) -> tuple[np.ndarray, np.ndarray] | None:  # fmt: skip
    """One step of the transformed Rosenbrock form (7.25) (module docstring).

    Parameters
    ----------
    f
        The right-hand side; ``f0 = f(t0, y0)``.
    ft
        ∂f/∂t at (t0, y0), or zeros (a W-method keeps its order either way).
    solve
        v ↦ (I/(hγ) − J)⁻¹ v for the J of this step.

    Returns
    -------
    (numpy.ndarray, numpy.ndarray) or None
        y1 and the local error estimate y1 − ŷ1; None when a stage state is not finite
        or beyond 1e100 (the step is far too large; f is not called there).
    """
    U = np.empty((tab.stages, y0.size))
    for i in range(tab.stages):
        if i == 0:
            rhs = f0 + (tab.gamma_sums[0] * h) * ft
        else:
            yi = y0 + tab.a[i, :i] @ U[:i]
            if not np.all(np.abs(yi) < _HUGE):  # the neighbour search would overflow there
                return None
            rhs = f(t0 + tab.nodes[i] * h, yi) + (tab.c[i, :i] / h) @ U[:i] + (tab.gamma_sums[i] * h) * ft
        U[i] = solve(rhs)
    return y0 + tab.m @ U, tab.e @ U


class Rosenbrock(OdeStepper):
    """ROS34PW2 with per-robot error control, with the part of :class:`scipy.integrate.ode`'s
    interface that :func:`sim.simulate` uses (as :class:`sim.multirate.MultirateDopri5`).

    Parameters
    ----------
    f
        The right-hand side ``f(t, y)`` on the flat state ``[X, V, H]`` (and the V̇
        quadrature q as one last component, if y has one more entry than ``flat.size``).
    flat
        The :class:`sim.rhs.FlatRHS` behind ``f``: its design, swarm and neighbour list
        give the Jacobian blocks.
    rtol, atol
        Error tolerances, held by every robot (and q) on its own.
    min_step
        Step floor, which must persist (:meth:`sim.onestep.OdeStepper._floor`): 100
        attempts in a row below it, or t + h/10 = t, stop ``integrate`` with return code −3.
    max_steps
        Budget of accepted steps; past it ``integrate`` stops with return code −7.
    jacobian
        ``"full"``: the whole sparse Jacobian with the pair blocks, factorised by sparse
        LU; ``"block"``: the exact per-robot diagonal blocks only.
    reuse
        Accepted steps one Jacobian (and ∂f/∂t) may serve (1: a fresh one every step).
        A reused one is refreshed after a rejection, and the step is held while the
        controller would change it by less than 1.2x, so that the factorisation of W is
        reused as well.  Measured, reuse does not pay: over paper-circle-outside
        [5, 5.1] s, reuse 3 and 10 cut the Jacobians 2–2.6x but take 11 % more steps and
        70 % more rejections (2.5–2.7 s against 2.9 s, within this machine's noise).

    Counters: ``steps``, ``rejected``, ``jacobians`` (Jacobian evaluations),
    ``factorisations`` (of W), and the caller's ``flat.evaluations`` for the right-hand side.
    """

    def __init__(
        self, f: Callable, flat: FlatRHS, rtol: float, atol: float, min_step: float, max_steps: int = 2**62,
        jacobian: str = "full", reuse: int = 1, tableau: RosenbrockTableau = ROS34PW2,
    ) -> None:  # fmt: skip
        if jacobian not in ("block", "full"):
            raise ValueError(f"jacobian: expected 'block' or 'full', got {jacobian!r}")
        self.f, self.flat, self.tab = f, flat, tableau
        self.rtol, self.atol, self.min_step, self.max_steps = rtol, atol, min_step, max_steps
        self.mode = jacobian
        self.reuse = int(reuse)
        self._age = 0
        self._factor: tuple[JacobianBlocks, float, Callable] | None = None
        self.N, self.n, self.p = flat.N, flat.n, flat.p
        self.w = 2 * self.n + self.p
        self.jac = SwarmJacobian(flat)
        self.rows = rows_index(self.N, self.n, self.p)
        self._reset(flat.size)
        self.order = tableau.order
        self.J: JacobianBlocks | None = None
        self._y1: np.ndarray | None = None
        self.jacobians = self.factorisations = 0
        self.refined_robot_evaluations = 0  # the multirate counter sim.simulate reads; none here

    # -- the steps of OdeStepper's loop ----------------------------------------------
    def set_initial_value(self, y: np.ndarray, t: float) -> Rosenbrock:
        self.J = None
        return super().set_initial_value(y, t)

    def _attempt(self, H: float, after_reject: bool) -> tuple[bool, float]:
        if self.J is None:
            self.J, self._age = self.evaluate_jacobian(), 0
        self._y1, err = self.attempt_step(H)
        if err is None:  # W singular for this h
            return False, H * 0.5
        if not math.isfinite(err):
            return False, H * _FACMIN
        fac = _FACMAX if err == 0 else min(_FACMAX, max(_FACMIN, _SAFETY * err ** (-1.0 / self.tab.order)))
        ok = err <= 1.0
        return ok, H * (min(fac, 1.0) if (after_reject or not ok) else fac)

    def _rejected(self) -> None:
        if self._age > 0:  # a Jacobian of an earlier state may be why: a fresh one at y
            self.J = None

    def _accept(self, H: float, h_next: float) -> float:
        self.y = self._y1
        self.f0 = self.f(self.t, self.y)  # the next step's first stage; also makes the list exact at y
        self._age += 1
        if self._age >= self.reuse:
            self.J = None
        elif 1.0 <= h_next / H <= 1.2:
            h_next = H  # the same W again: its factorisation is reused
        if self.steps > self.max_steps:
            self._code = -CStatus.BUDGET
        return h_next

    # -- the scheme --------------------------------------------------------------------
    def evaluate_jacobian(self) -> JacobianBlocks:
        self.jacobians += 1
        with np.errstate(all="ignore"):
            J = self.jac(self.t, self.y)
        # A block that is not finite (an objective evaluated where it is not defined) is
        # replaced by zero: that robot is then integrated explicitly, which a W-method
        # allows; the right-hand side reports the fault itself.
        for A in (J.own, J.coupling):
            bad = ~np.all(np.isfinite(A), axis=(1, 2))
            A[bad] = 0.0
        J.dt[~np.all(np.isfinite(J.dt), axis=1)] = 0.0
        self.ft = np.zeros(self.y.size)
        self.ft[self.rows] = J.dt
        return J

    def linear_solver(self, H: float) -> Callable[[np.ndarray], np.ndarray] | None:
        """u ↦ W⁻¹ u with W = I/(Hγ) − J, on flat vectors; None if W is singular."""
        if self._factor is not None and self._factor[0] is self.J and self._factor[1] == H:
            return self._factor[2]
        J, idx, w = self.J, self.rows, self.w
        g = 1.0 / (H * self.tab.gamma)
        size = self.flat.size
        self.factorisations += 1
        if self.mode == "block":
            W = g * np.eye(w) - J.own
            try:
                Winv = np.linalg.inv(W)
            except np.linalg.LinAlgError:
                return None

            def solve_rows(rows: np.ndarray) -> np.ndarray:
                return np.einsum("nij,nj->ni", Winv, rows)

        else:
            solve_rows = self._reduced_solver(g)
            if solve_rows is None:
                return None

        def solve(v: np.ndarray) -> np.ndarray:
            out = np.empty_like(v)
            out[idx] = solve_rows(v[idx])
            if v.size > size:  # the quadrature q: a zero Jacobian row
                out[size:] = v[size:] / g
            return out

        self._factor = (J, H, solve)
        return solve

    def _reduced_solver(self, g: float) -> Callable[[np.ndarray], np.ndarray] | None:
        """Rows (N, w) ↦ W⁻¹ rows for the whole sparse W = g I − J, by one sparse LU of the
        system left after eliminating the positions.

        J's position rows are ẋ_i = v_i exactly ([0, I, 0], no pair terms), so W u = r gives
        u_x = (r_x + u_v)/g, and substituting it leaves n + p unknowns z = (u_v, u_θ) per
        robot: (g I − Ã_i) z_i − Σ_j C̃_ij u_v,j = r_z,i + (A_x,i r_x,i + Σ_j C_x,ij r_x,j)/g,
        with Ã_i = [A_v + A_x/g, A_θ] from robot i's block rows (A_x, A_v, A_θ) and
        C̃_ij = C_v,ij + C_x,ij/g from its pair block (C_x, C_v).  The LU is of size
        N (n + p) with (n + p) n entries per pair instead of N (2n + p) with w² (Schur
        complement; 1.5x fewer unknowns, 4.5x fewer entries per pair at n = p = 2).
        """
        J, N, n, p = self.J, self.N, self.n, self.p
        k = n + p
        A = J.own[:, n:, :]  # (N, k, w): rows (acc, θ̂̇)
        Ax, Av, Ath = A[:, :, :n], A[:, :, n : 2 * n], A[:, :, 2 * n :]
        own = -np.concatenate([Av + Ax / g, Ath], axis=2)
        own[:, np.arange(k), np.arange(k)] += g
        C = J.coupling[:, n:, : 2 * n]  # (P, k, 2n)
        Cx = C[:, :, :n]
        Cred = -(C[:, :, n:] + Cx / g)  # (P, k, n): columns u_v of robot j
        pi, pj = J.pi, J.pj
        kk = np.arange(k)
        rows = np.concatenate(
            [(np.arange(N)[:, None, None] * k + kk[None, :, None] + 0 * kk[None, None, :]).ravel(),
             (pi[:, None, None] * k + kk[None, :, None] + 0 * np.arange(n)[None, None, :]).ravel()]
        )  # fmt: skip
        cols = np.concatenate(
            [(np.arange(N)[:, None, None] * k + 0 * kk[None, :, None] + kk[None, None, :]).ravel(),
             (pj[:, None, None] * k + 0 * kk[None, :, None] + np.arange(n)[None, None, :]).ravel()]
        )  # fmt: skip
        Wz = sps.csc_matrix((np.concatenate([own.ravel(), Cred.ravel()]), (rows, cols)), shape=(N * k, N * k))
        try:
            lu = splu(Wz, permc_spec="MMD_AT_PLUS_A")
        except RuntimeError:  # "Factor is exactly singular"
            return None

        def solve_rows(r: np.ndarray) -> np.ndarray:
            rx = r[:, :n]
            rhs = r[:, n:] + np.einsum("nij,nj->ni", Ax, rx) / g
            if len(pi):
                cr = np.einsum("pij,pj->pi", Cx, rx[pj]) / g
                for c in range(k):
                    rhs[:, c] += np.bincount(pi, weights=cr[:, c], minlength=N)
            z = lu.solve(rhs.ravel()).reshape(N, k)
            return np.concatenate([(rx + z[:, :n]) / g, z], axis=1)

        return solve_rows

    def attempt_step(self, H: float) -> tuple[np.ndarray, float | None]:
        """One step of size H from (t, y): the new state and the error norm (None: W singular)."""
        solve = self.linear_solver(H)
        if solve is None:
            return self.y, None
        with np.errstate(all="ignore"):
            out = rosenbrock_step(self.f, self.t, self.y, self.f0, self.ft, H, solve, self.tab)
            if out is None:
                return self.y, math.inf
            y1, err = out
            sc = self.atol + self.rtol * np.maximum(np.abs(self.y), np.abs(y1))
            return y1, self._norm(err / sc)

    def _norm(self, e: np.ndarray) -> float:
        """The largest over robots (and q) of the root mean square of e over the robot's components."""
        size = self.flat.size
        per_robot = np.sqrt(np.mean(e[self.rows] ** 2, axis=1))
        worst = float(np.max(per_robot)) if per_robot.size else 0.0
        if e.size > size:
            worst = max(worst, float(np.max(np.abs(e[size:]))))
        return worst if np.all(np.isfinite(per_robot)) and math.isfinite(worst) else math.inf
