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

Both come from CasADi's exact derivatives of the robot and pair functions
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
solution follows a slow manifold that moves with t, and leaving it out cost 11x more
steps (measured on superellipse-outside over [1.0, 1.1] s).  The V̇ quadrature state q of
:func:`sim.simulate` (``vdot_integral``) gets a zero Jacobian row, which a W-method allows.

Error control as :mod:`sim.multirate`: every robot is held to the tolerance on its own,
the error being the largest over robots of each robot's root mean square of
err/(atol + rtol max(|y0|, |y1|)) (and q's, if integrated); the step follows the usual
controller for an embedded order 2 (factor 0.2–6, exponent 1/3, no increase right
after a rejection).
"""

from __future__ import annotations

import ctypes
import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import numpy as np
import scipy.sparse as sps
from scipy.sparse.linalg import splu
from swarmshape.codegen import CSignature, CStatus

from swarmshape import codegen

from .multirate import OdeStepper
from .rhs import FlatRHS, robot_number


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


# ----------------------------------------------------------------------------- Jacobian


@dataclass
class JacobianBlocks:
    """The Jacobian of dy/dt at one state, per robot, in the *robot rows* layout.

    Robot i's components are ordered [x_i (n), ẋ_i (n), θ̂_i (p)] (w = 2n + p of them).

    Attributes
    ----------
    own
        (N, w, w): ∂(ẋ_i, ẍ_i, θ̂̇_i)/∂(x_i, ẋ_i, θ̂_i), Δρ_i's dependence on x_i, ẋ_i included.
    region
        (N, w, w): the same with Δρ_i, Δρ̇_i held fixed (the robot's own terms only).
    pi, pj
        (P,) ordered pairs (both orders) closer than r at this state.
    coupling
        (P, w, w): ∂(ẋ_i, ẍ_i, θ̂̇_i)/∂(x_j, ẋ_j, θ̂_j) for the pair (pi[k], pj[k]).
    dt
        (N, w): ∂(ẋ_i, ẍ_i, θ̂̇_i)/∂t at fixed state (the moving region x_o(t), (2)).
    """

    own: np.ndarray
    region: np.ndarray
    pi: np.ndarray
    pj: np.ndarray
    coupling: np.ndarray
    dt: np.ndarray

    def sparse(self) -> sps.csr_matrix:
        """The whole Jacobian (N w, N w) in robot rows order, robot i's rows i w .. i w + w − 1."""
        N, w, _ = self.own.shape
        blk_r = np.concatenate([np.arange(N), self.pi])
        blk_c = np.concatenate([np.arange(N), self.pj])
        vals = np.concatenate([self.own, self.coupling])
        rr = (blk_r[:, None, None] * w + np.arange(w)[None, :, None]) + np.zeros((1, 1, w), dtype=np.int64)
        cc = (blk_c[:, None, None] * w + np.arange(w)[None, None, :]) + np.zeros((1, w, 1), dtype=np.int64)
        return sps.csr_matrix((vals.ravel(), (rr.ravel(), cc.ravel())), shape=(N * w, N * w))

    def dense(self) -> np.ndarray:
        """:meth:`sparse` as a dense array (small N only)."""
        return self.sparse().toarray()


def rows_index(N: int, n: int, p: int) -> np.ndarray:
    """(N, w) indices into the flat state [X, V, H] of robot i's [x_i, ẋ_i, θ̂_i]."""
    i = np.arange(N)[:, None]
    return np.concatenate([i * n + np.arange(n), N * n + i * n + np.arange(n), 2 * N * n + i * p + np.arange(p)], axis=1)


#: ``ss_jacobian_blocks`` of ``sim/c/ss_jacobian.c``: Δρ, Δρ̇ and the robot and pair Jacobians of the swarm.
JACOBIAN_BLOCKS = CSignature(
    "ss_jacobian_blocks",
    "long long",
    (
        ("double", "t"),
        ("long long", "N"),
        ("const double*", "y"),  # [X, V, H], N (2n + p)
        ("long long", "P"),
        ("const long long*", "pairs"),  # [pi, pj], 2 P, both orders, all closer than r
        ("const double*", "alpha"),  # N
        ("const double*", "theta"),  # N p
        ("double*", "rho"),  # N n
        ("double*", "rhod"),  # N n, right after rho
        ("double*", "pair_jac"),  # P x 2n x 4n, column-major per pair
        ("double*", "robot_jac"),  # N x (n + p) x (1 + 4n + p), column-major per robot
    ),
)


class SwarmJacobian:
    """Exact Jacobian blocks of the swarm's right-hand side (:class:`JacobianBlocks`).

    Built from the design's CasADi derivatives of the robot function (13)–(21) and of
    the pair function (12), evaluated over every robot and every pair closer than r in
    one call of generated C (``sim/c/ss_jacobian.c``, compiled into the cache with the
    design's key) when the backend is compiled, else batched on CasADi's virtual
    machine (``Function.map``); never robot by robot in Python.

    Parameters
    ----------
    flat
        The right-hand side whose Jacobian this is: its backend's design, its swarm
        (α_i, θ_i) and its neighbour list (pairs beyond r contribute nothing, (8)).
    """

    def __init__(self, flat: FlatRHS) -> None:
        self.flat = flat
        design = flat.backend.design
        self.N, self.n, self.p = flat.N, flat.n, flat.p
        self.w = 2 * self.n + self.p
        self.r2 = float(design.gains.r) ** 2
        self._robot_fn, self._pair_fn = _jacobian_functions(design)
        self._c = _compiled(design, self._robot_fn, self._pair_fn) if isinstance(flat.backend, codegen.CompiledBackend) else None
        self._robot_map: ca.Function | None = None
        self._pair_maps: dict[int, ca.Function] = {}
        self._alpha = np.ascontiguousarray(flat.swarm.alpha, dtype=float)
        self._theta = np.ascontiguousarray(flat.swarm.theta, dtype=float)
        self.evaluations = 0

    def _close_pairs(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pi, pj = self.flat.pairs
        if self.flat.half:
            pi, pj = np.concatenate([pi, pj]), np.concatenate([pj, pi])
        d = X[pi] - X[pj]
        keep = np.einsum("ij,ij->i", d, d) < self.r2
        return pi[keep], pj[keep]

    def _terms_c(self, t, y, pi, pj):
        N, n, p = self.N, self.n, self.p
        P = len(pi)
        y = np.ascontiguousarray(y[: self.flat.size], dtype=float)
        pairs = np.ascontiguousarray(np.concatenate([pi, pj]), dtype=np.int64)
        rr = np.zeros((2, N, n))
        Jp = np.zeros((P, 4 * n, 2 * n))  # column-major (rows 2n, columns 4n) read as (columns, rows)
        Jr = np.zeros((N, 1 + 4 * n + p, n + p))
        st = self._c(
            t, N, y.ctypes.data, P, pairs.ctypes.data, self._alpha.ctypes.data, self._theta.ctypes.data,
            rr.ctypes.data, rr[1].ctypes.data, Jp.ctypes.data, Jr.ctypes.data,
        )  # fmt: skip
        if st:
            lab = self.flat.labels
            what = (
                f"robots {robot_number(pi[st - 1], lab)} and {robot_number(pj[st - 1], lab)}"
                if st <= P
                else f"robot {robot_number(st - P - 1, lab)}"
            )
            raise codegen.CodegenError(f"Jacobian blocks: the CasADi function failed for {what}")
        return rr[0], rr[1], Jp.transpose(0, 2, 1), Jr.transpose(0, 2, 1)

    def _terms_vm(self, t, y, pi, pj):
        N, n, p = self.N, self.n, self.p
        P = len(pi)
        X, V, H = self.flat.layout.split(y[: self.flat.size])
        rho, rhod = np.zeros((N, n)), np.zeros((N, n))
        Jp = np.zeros((P, 2 * n, 4 * n))
        if P:
            cap = 1 << (P - 1).bit_length()
            if cap not in self._pair_maps:
                self._pair_maps[cap] = self._pair_fn.map(cap, "serial")
            ii = np.concatenate([pi, np.zeros(cap - P, dtype=np.int64)])  # padding dropped below
            jj = np.concatenate([pj, np.zeros(cap - P, dtype=np.int64)])
            force, force_dot, jac = (np.asarray(a) for a in self._pair_maps[cap](X[ii].T, X[jj].T, V[ii].T, V[jj].T))
            Jp = jac.reshape(2 * n, cap, 4 * n).transpose(1, 0, 2)[:P]
            for d in range(n):
                rho[:, d] = np.bincount(pi, weights=force[d, :P], minlength=N)
                rhod[:, d] = np.bincount(pi, weights=force_dot[d, :P], minlength=N)
        if self._robot_map is None:
            self._robot_map = self._robot_fn.map(N, "serial")
        Jr = np.asarray(self._robot_map(np.full((1, N), t), X.T, V.T, H.T, rho.T, rhod.T, self._alpha[None, :], self._theta.T))
        return rho, rhod, Jp, Jr.reshape(n + p, N, 1 + 4 * n + p).transpose(1, 0, 2)

    def __call__(self, t: float, y: np.ndarray) -> JacobianBlocks:
        """The blocks at (t, y), y the flat state [X, V, H] (further entries are ignored)."""
        N, n, w = self.N, self.n, self.w
        self.evaluations += 1
        X = self.flat.layout.split(y[: self.flat.size])[0]
        d = X - self.flat.list_positions
        if np.all(np.isfinite(X)) and not np.all(np.einsum("ij,ij->i", d, d) < self.flat.max_disp2):
            self.flat.rebuild(X)  # the list is exact where it was built (sim.neighbours)
        pi, pj = self._close_pairs(X)
        P = len(pi)
        _, _, Jp, Jr = (self._terms_c if self._c is not None else self._terms_vm)(float(t), y, pi, pj)
        # Jp: rows [force (n), force_dot (n)], columns [xi, xj, vi, vj] (n each).
        # Jr: rows [acc (n), thetahat_dot (p)], columns [t, x, v, thetahat, rho, rhodot] (1, n, n, p, n, n).
        dt = np.zeros((N, w))
        dt[:, n:] = Jr[:, :, 0]
        Jr = Jr[:, :, 1:]
        S = np.zeros((N, 2 * n, 2 * n))  # Σ_j ∂(force, force_dot)_ij/∂(x_i, v_i)
        if P:
            np.add.at(S, pi, Jp[:, :, np.r_[0:n, 2 * n : 3 * n]])
        Jrho = Jr[:, :, w:]  # (N, n + p, 2n): ∂/∂(Δρ, Δρ̇)
        region = np.zeros((N, w, w))
        region[:, :n, n : 2 * n] = np.eye(n)  # ∂ẋ/∂ẋ
        region[:, n:, :] = Jr[:, :, :w]
        own = region.copy()
        own[:, n:, : 2 * n] += Jrho @ S
        coupling = np.zeros((P, w, w))
        if P:
            coupling[:, n:, : 2 * n] = Jrho[pi] @ Jp[:, :, np.r_[n : 2 * n, 3 * n : 4 * n]]
        return JacobianBlocks(own=own, region=region, pi=pi, pj=pj, coupling=coupling, dt=dt)


def _jacobian_functions(design: codegen.Design) -> tuple[ca.Function, ca.Function]:
    """``ss_robot_jac``: ∂(acc, θ̂̇)/∂(t, x, v, θ̂, Δρ, Δρ̇) of one robot (:attr:`Design.robot_jacobian`
    with the time column first), and ``ss_pair_jac``: (force, force_dot, ∂(force, force_dot)/∂(xi, xj,
    vi, vj)) of one pair, so that one pass gives Δρ too; both Jacobians dense."""
    ins = design.robot.sx_in()
    outs = design.robot.call(ins)
    jac = ca.densify(ca.jacobian(ca.vertcat(outs[0], outs[1]), ca.vertcat(*ins[:6])))
    robot = ca.Function("ss_robot_jac", ins, [jac], design.robot.name_in(), ["jac"])
    ins = design.pair.sx_in()
    outs = design.pair.call(ins)
    jac = ca.densify(ca.jacobian(ca.vertcat(outs[0], outs[1]), ca.vertcat(*ins)))
    pair = ca.Function("ss_pair_jac", ins, [outs[0], outs[1], jac], design.pair.name_in(), ["force", "force_dot", "jac"])
    return robot, pair


def _compiled(design: codegen.Design, robot: ca.Function, pair: ca.Function) -> Callable[..., int]:
    """``ss_jacobian_blocks`` over the two functions as generated C in the cache (one library per design)."""
    cg = ca.CodeGenerator("ss_jacobians", {"with_header": False, "casadi_int": "long long int"})
    cg.add(robot)
    cg.add(pair)
    n, p = design.n, design.p
    sizes = {
        "N": n,
        "P": p,
        "RJ": (n + p) * (1 + 4 * n + p),
        "PJ": 2 * n * 4 * n,
        "SZ_ARG": max(robot.sz_arg(), pair.sz_arg()),
        "SZ_RES": max(robot.sz_res(), pair.sz_res()),
        "SZ_IW": max(robot.sz_iw(), pair.sz_iw(), 1),
        "SZ_W": max(robot.sz_w(), pair.sz_w(), 1),
    }
    source = "".join(
        [
            f"/* swarmshape Jacobian blocks of design {design.key}: generated, do not edit */\n",
            cg.dump(),
            "".join(f"#define SSJ_{k} {v}\n" for k, v in sizes.items()),
            JACOBIAN_BLOCKS.declaration(),
            codegen.package_c(__package__, "ss_jacobian.c"),
        ]
    )
    lib = ctypes.CDLL(codegen.compile_shared(source, f"ss_jac_{design.key}").loadable)
    return JACOBIAN_BLOCKS.bind(lib)


# ----------------------------------------------------------------------------- the method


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
        Step floor, which must persist (:meth:`sim.multirate.OdeStepper._floor`): 100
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
        reused as well.  Measured, reuse did not pay here: over paper-circle-outside
        [5, 5.1] s, reuse 3 and 10 cut the Jacobians 2–2.6x but took 11 % more steps and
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
        self._y1, err = self.trial_step(H)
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

    def trial_step(self, H: float) -> tuple[np.ndarray, float | None]:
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
