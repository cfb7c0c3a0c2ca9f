"""The swarm's right-hand side ``dy = f(t, y)`` on the flat state ``y = [X, V, H]``.

:class:`FlatRHS` is what the integrators call: the closed loop (1), (20), (21) of every
robot over a neighbour list kept exact; :class:`SubsetRHS` evaluates a few robots whose
neighbours' states are given (the multirate refinement's Python path).  Both run on any
:mod:`codegen` backend; on the compiled one each evaluation is one call of the C driver
``ss_swarm_rhs``.  The steppers build on this module; the simulator's own C is compiled
in by :func:`sim.csource.make_backend`.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from swarmshape.codegen import CodegenError, CStatus

from swarmshape import codegen

from .state import StateLayout


class FlatRHS:
    """``dy = f(t, y)`` on the flat state ``y = [X, V, H]``, over persistent buffers.

    The pair list comes from ``neighbours(X) -> (pi, pj)``; it is rebuilt whenever a
    robot has moved ``max_displacement`` or more since the list was built (the caller
    chooses that bound so the list stays exact; see :mod:`sim.neighbours`).  The
    compiled hot path is one copy and one C call, which does the displacement check
    too.  Counts evaluations and list rebuilds.  After each call ``vdot`` holds the
    closed-form V̇ (29) summed over robots at that state (for :func:`sim.simulate`'s
    quadrature of V̇).  A call that meets a non-finite objective value of a robot, or a
    non-finite pair force, returns NaN and records the robot in ``nonfinite_robot`` or
    the pair's robots in ``nonfinite_pair`` (indices of ``y``).
    """

    def __init__(
        self, backend: codegen.Backend, swarm: codegen.Swarm, neighbours: Callable, max_displacement: float,
        symmetric: bool = False,
    ) -> None:  # fmt: skip
        self.backend = backend
        self.swarm = swarm
        self.layout = StateLayout(N=len(swarm.alpha), n=backend.design.n, p=backend.design.p)
        self.N, self.n, self.p, self.size = self.layout.N, self.layout.n, self.layout.p, self.layout.size
        self.neighbours = neighbours
        self.max_disp2 = float(max_displacement) ** 2
        self._compiled = isinstance(backend, codegen.CompiledBackend)
        # A symmetric neighbour relation (both (i, j) and (j, i) listed) with antisymmetric
        # pair terms: the compiled driver takes each pair once (see the driver's comment).
        self.half = bool(symmetric and backend.design.antisymmetric and self._compiled)
        self._alpha = np.ascontiguousarray(swarm.alpha, dtype=float)
        self._theta = np.ascontiguousarray(swarm.theta, dtype=float)
        self._y = np.zeros(self.size)
        self._dy = np.zeros(self.size)
        self._work = np.zeros(2 * self.N * self.n + 1)
        self._X0 = np.full((self.N, self.n), np.inf)
        self._where = np.full(2, -1, dtype=np.int64)
        self._pairs = np.zeros((2, 0), dtype=np.int64)
        self._addr = [a.ctypes.data for a in (self._y, self._alpha, self._theta, self._work, self._dy, self._X0, self._where)]
        self.evaluations = 0
        self.rebuilds = 0
        self.nonfinite_robot: int | None = None
        self.nonfinite_pair: tuple[int, int] | None = None
        self.vdot = math.nan
        #: The caller's index of each row of ``y`` (for messages); None: the rows are the caller's.
        self.labels: np.ndarray | None = None

    @property
    def pairs(self) -> tuple[np.ndarray, np.ndarray]:
        return self._pairs[0], self._pairs[1]

    @property
    def pair_table(self) -> np.ndarray:
        """The listed pairs as one C-contiguous int64 array (2, P): [pi, pj] (what the C reads)."""
        return self._pairs

    @property
    def list_positions(self) -> np.ndarray:
        """Positions (N, n) the pair list was built at (its exactness is relative to them)."""
        return self._X0

    def rebuild(self, X: np.ndarray) -> None:
        """Rebuild the pair list at positions X (N, n)."""
        pi, pj = self.neighbours(X)
        if self.half:
            keep = pi < pj
            pi, pj = pi[keep], pj[keep]
        pairs = np.ascontiguousarray(np.stack([pi, pj]), dtype=np.int64)
        if pairs.size and (pairs.min() < 0 or pairs.max() >= self.N):
            raise CodegenError(f"pairs: expected robot indices 0..{self.N - 1}, got {pairs.min()}..{pairs.max()}")
        self._pairs = pairs
        np.copyto(self._X0, X)
        self.rebuilds += 1

    def adopt(self, pairs: np.ndarray, built: int = 1) -> None:
        """Use ``pairs`` (2, P), a list :meth:`rebuild` would make, built elsewhere (the whole-step
        C's own rebuild, ``sim.dopri5``) at the positions :attr:`list_positions` already
        hold; ``built`` rebuilds are counted."""
        self._pairs = pairs
        self.rebuilds += int(built)

    def _stale(self, X: np.ndarray) -> bool:
        d2 = np.einsum("ij,ij->i", X - self._X0, X - self._X0)
        return not bool(np.all(d2 < self.max_disp2)) and not np.array_equal(X, self._X0)

    def __call__(self, t: float, y: np.ndarray) -> np.ndarray:
        np.copyto(self._y, y)
        self.evaluations += 1
        return self._compiled_call(t) if self._compiled else self._python_call(t)

    def _compiled_call(self, t: float) -> np.ndarray:
        y_addr, alpha_addr, theta_addr, work_addr, dy_addr, x0_addr, where_addr = self._addr

        def call(x0, bound):
            P = self._pairs.shape[1]
            pairs = self._pairs.ctypes.data
            return self.backend.swarm_rhs(
                t, self.N, y_addr, P, pairs, alpha_addr, theta_addr, work_addr, dy_addr, x0, bound, self.half, self.N,
                where_addr,
            )  # fmt: skip

        status = call(x0_addr, self.max_disp2)
        if status == CStatus.STALE:
            # Rebuilt at exactly these positions, the list is exact: no check needed.
            self.rebuild(self.layout.split(self._y)[0])
            status = call(None, 0.0)
        if status == CStatus.ROBOT_NONFINITE:
            self.nonfinite_robot = int(self._where[0])
            return np.full(self.size, np.nan)
        if status == CStatus.PAIR_NONFINITE:
            self.nonfinite_pair = (int(self._where[0]), int(self._where[1]))
            return np.full(self.size, np.nan)
        if status != CStatus.OK:
            raise CodegenError(failure_message(status, self._where, self.labels))
        self.vdot = float(self._work[-1])
        return self._dy.copy()

    def _python_call(self, t: float) -> np.ndarray:
        X, V, H = self.layout.split(self._y)
        if self._stale(X):  # rebuilt at exactly these positions, the list is exact
            self.rebuild(X)
        rho, rhod = self.backend.interactions(X, V, self._pairs[0], self._pairs[1])
        if not (np.all(np.isfinite(rho)) and np.all(np.isfinite(rhod))):
            k = _first_nonfinite_pair(self.backend, X, V, self._pairs[0], self._pairs[1])
            if k is not None:
                self.nonfinite_pair = (int(self._pairs[0, k]), int(self._pairs[1, k]))
                return np.full(self.size, np.nan)
        out = self.backend.robot_terms(t, X, V, H, rho, rhod, self.swarm)
        bad = ~np.all(np.isfinite(out["f"]), axis=1)
        if bad.any():
            self.nonfinite_robot = int(np.argmax(bad))
            return np.full(self.size, np.nan)
        self.vdot = float(np.sum(out["Vdot"]))
        return self.layout.join(V, out["acc"], out["thetahat_dot"])


def _first_nonfinite_pair(backend: codegen.Backend, X, V, pi, pj) -> int | None:
    """Index of the first listed pair whose force or force_dot is not finite, if any."""
    pt = backend.pair_terms(X, V, pi, pj)
    bad = ~(np.all(np.isfinite(pt["force"]), axis=1) & np.all(np.isfinite(pt["force_dot"]), axis=1))
    return int(np.argmax(bad)) if bad.any() else None


def robot_number(row: int, labels: np.ndarray | None = None) -> int:
    """The number a message gives the robot in ``row`` of the state: ``labels[row]`` is the
    caller's index of it (the simulator's Morton order undone, :attr:`FlatRHS.labels`), and
    robots are numbered from 1, as every message does."""
    return (int(labels[row]) if labels is not None else int(row)) + 1


def failure_message(status: int, where: np.ndarray, labels: np.ndarray | None = None) -> str:
    """The message of a compiled right-hand side that could not evaluate (robots :func:`robot_number`'s)."""
    i, j = (robot_number(k, labels) for k in where[:2])
    if status == CStatus.ROBOT_FAILED:
        return f"compiled right-hand side: the robot function failed for robot {i}"
    if status == CStatus.PAIR_FAILED:
        return f"compiled right-hand side: the pair function failed for robots {i} and {j}"
    name = CStatus(status).name if status in {int(s) for s in CStatus} else status
    return f"compiled right-hand side returned error {name}"


class SubsetRHS:
    """(ẍ, θ̂̇) of a few robots whose neighbours' states are given (multirate refinement).

    ``y`` is the flat state ``[X, V, H]`` of ``N'`` robots: the first ``nrun`` are
    evaluated, the rest only lend their state to the pairs.  The ordered pairs (i, j)
    have i < nrun and list every neighbour j of each evaluated robot i (nothing is
    mirrored onto j).  Returns the flat derivative of the ``nrun`` robots,
    ``[V, acc, θ̂̇]``, or NaN where a robot's objective values or a pair force are not
    finite.  :class:`sim.multirate.MultirateDopri5` runs the same evaluation inside the
    generated C (``ss_refine``); this class is its Python path and test.
    """

    def __init__(
        self, backend: codegen.Backend, alpha: np.ndarray, theta: np.ndarray, nrun: int, pi: np.ndarray, pj: np.ndarray
    ) -> None:
        self.backend = backend
        self.alpha = np.ascontiguousarray(alpha, dtype=float)
        self.theta = np.ascontiguousarray(theta, dtype=float)
        self.layout = StateLayout(N=len(self.alpha), n=backend.design.n, p=backend.design.p)
        self.N, self.nrun = self.layout.N, int(nrun)
        self.run_layout = StateLayout(N=self.nrun, n=self.layout.n, p=self.layout.p)
        if len(pi) and (int(np.max(pi)) >= self.nrun or int(np.max(pj)) >= self.N):
            raise CodegenError(f"pairs: expected i < {self.nrun} and j < {self.N}, got {np.max(pi)} and {np.max(pj)}")
        self.pairs = np.ascontiguousarray(np.stack([pi, pj]), dtype=np.int64)
        self._work = np.zeros(2 * self.N * self.layout.n + 1)
        self._dy = np.zeros(self.layout.size)
        self._where = np.full(2, -1, dtype=np.int64)

    def __call__(self, t: float, y: np.ndarray) -> np.ndarray:
        k = self.nrun
        y = np.ascontiguousarray(y, dtype=float)
        if isinstance(self.backend, codegen.CompiledBackend):
            status = self.backend.swarm_rhs(
                t, self.N, y.ctypes.data, self.pairs.shape[1], self.pairs.ctypes.data, self.alpha.ctypes.data,
                self.theta.ctypes.data, self._work.ctypes.data, self._dy.ctypes.data, None, 0.0, 0, k,
                self._where.ctypes.data,
            )  # fmt: skip
            if status in (CStatus.ROBOT_NONFINITE, CStatus.PAIR_NONFINITE):
                return np.full(self.run_layout.size, np.nan)
            if status != CStatus.OK:
                raise CodegenError(failure_message(status, self._where))
            dX, dV, dH = self.layout.split(self._dy)
            return self.run_layout.join(dX[:k], dV[:k], dH[:k])
        X, V, H = self.layout.split(y)
        rho, rhod = self.backend.interactions(X, V, self.pairs[0], self.pairs[1])
        swarm = codegen.Swarm(self.alpha[:k], self.theta[:k])
        out = self.backend.robot_terms(t, X[:k], V[:k], H[:k], rho[:k], rhod[:k], swarm)
        if not (np.all(np.isfinite(out["f"])) and np.all(np.isfinite(rho[:k])) and np.all(np.isfinite(rhod[:k]))):
            return np.full(self.run_layout.size, np.nan)
        return self.run_layout.join(V[:k], out["acc"], out["thetahat_dot"])


def closed_loop(
    backend: codegen.Backend, t: float, X: np.ndarray, V: np.ndarray, H: np.ndarray, pi: np.ndarray, pj: np.ndarray,
    swarm: codegen.Swarm,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """(ẍ, θ̂̇) of every robot under the closed loop (1), (20), (21), for the pair list (pi, pj).

    One evaluation of :class:`FlatRHS` with that list (never rebuilt), split into the
    accelerations (N, n) and the adaptation rates θ̂̇ (N, p); NaN where a robot's
    objective values or a pair force are not finite.
    """
    flat = FlatRHS(backend, swarm, lambda _: (pi, pj), np.inf)
    _, acc, thd = flat.layout.split(flat(t, flat.layout.join(X, V, H)))
    return acc, thd
