"""The exact Jacobian of the swarm's right-hand side, per robot and per pair.

:class:`SwarmJacobian` gives :class:`JacobianBlocks` at a state: each robot's own block
∂(ẋ_i, ẍ_i, θ̂̇_i)/∂(x_i, ẋ_i, θ̂_i) (with the dependence of Δρ_i, Δρ̇_i (12) on its own
x_i, ẋ_i), the pair blocks of every pair closer than r, and ∂f/∂t (the region moves with
x_o(t), (2)).  They come from CasADi's exact derivatives of the robot and pair functions
(:attr:`codegen.Design.robot_jacobian`, ``pair_jacobian``, with the robot's time column),
evaluated over all robots and pairs in one call of generated C (``sim/c/ss_jacobian.c``).
:class:`sim.rosenbrock.Rosenbrock` solves with them.
"""

from __future__ import annotations

import ctypes
from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca
import numpy as np
import scipy.sparse as sps
from swarmshape.codegen import CSignature

from swarmshape import codegen

from .rhs import FlatRHS, robot_number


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
