"""Multirate Dormand–Prince 5(4): one step for the swarm, smaller steps only where needed.

Why.  With one global step the whole swarm takes the step its worst robot needs, and
the worst local event (a pair crossing r, where Δρ̇ jumps with H(g), or an estimate
kicked by it) gets worse with more robots: ten *independent* swarms of 1,000 robots
integrated as one system take 134 steps over [0.5, 0.6] s where one takes 70
(``benchmarks/diag_step_error.py --copies 10``), and nothing couples them.

The scheme follows Savcenco, Hundsdorfer and Verwer, *A multirate time stepping strategy
for stiff ordinary differential equations*, BIT 47 (2007) 137–155, with robots as the
components:

1. One Dormand–Prince 5(4) step of size H for every robot, and the embedded error
   estimate of each robot (root mean square over its 2n + p components, scaled by
   atol + rtol |y| as in DOPRI5).
2. Robots whose estimate exceeds 1 are flagged, and so are the robots within 1.1 r of a
   flagged one (they interact with it).  If more than ``max_fraction`` of the swarm (and
   more than 32 robots) are flagged, the step is rejected.
3. The flagged robots are redone in two halves of the step, recursively (a robot still
   above 1 in a half is redone in quarters, ...), with their neighbours' states at
   every stage from the enclosing step's fourth-order continuous extension.  The
   compiled backend runs this recursion in the generated C (``ss_refine``); the other
   backends run the same recursion here.
4. The next H is sized so that about a quarter of ``max_fraction`` of the robots would
   exceed 1: the usual controller (factor 0.2–10, no increase right after a rejection)
   applied to the error of the robot at that quantile.

:class:`MultirateDopri5` runs steps 1, 2 and 4 in numpy and is the reference;
:class:`CompiledMultirate` runs the whole step in the generated C (``sim/c/ss_multirate.c``:
the global stages through the parallel right-hand side of ``sim/c/ss_dopri5.c``, the
refinement through ``ss_refine``'s recursion), entering Python once per output sample.

Every robot ends each step within the tolerance on its own, which is stricter than
DOPRI5's norm (a root mean square over all 5N components lets one robot's error grow
like √N).  Measured in ``benchmarks/diag_multirate.py`` and ``benchmarks/bench_sim.py``.
"""

from __future__ import annotations

import ctypes
import math
from collections.abc import Callable

import numpy as np
from swarmshape.codegen import CSignature, CStatus

from swarmshape import codegen

from . import dopri5 as _dopri5
from .onestep import OdeStepper
from .rhs import FlatRHS, SubsetRHS
from .tableau import DOPRI5

_C, _A, _B, _E, _P = DOPRI5.c, DOPRI5.A, DOPRI5.b, DOPRI5.e, DOPRI5.P
_SAFETY, _FACMIN, _FACMAX = 0.9, 0.2, 10.0
_POWERS = np.arange(1, 5)


#: Largest fraction of the swarm refined in one global step before the step is rejected;
#: the step is sized for all but a quarter of it.  Measured on the scaled circle from rest
#: (one thread, benchmarks/bench_sim.py's scaled_circle, one run each): 0.05 / 0.2 / 0.3
#: take 1.80 / 1.36 / 1.34 s for 1,000 robots over 1 s (765 / 357 / 298 global steps),
#: 0.05 / 0.2 take 10.1 / 7.6 s for 10,000 over 0.25 s and 73.8 / 64.4 s for 100,000 over
#: 0.1 s: fewer global steps, more refinement, every robot still held to the tolerance.
MAX_FRACTION = 0.2


#: ``ss_refine`` of ``sim/c/ss_refine.c``: the multirate refinement of a set of robots
#: over one global step (:meth:`sim.multirate.MultirateDopri5`).
REFINE = CSignature(
    "ss_refine",
    "int",
    (
        ("long long", "N"),
        ("const double*", "Y0"),  # N x W rows [x, v, thetahat] at t0
        ("const double*", "Kg"),  # 7 x N x W stages of the global step
        ("double", "t0"),
        ("double", "h"),
        ("long long", "nf"),
        ("const long long*", "F"),  # nf sorted robots to refine
        ("const long long*", "indptr"),  # N + 1, CSR neighbour list (both orders)
        ("const long long*", "nbr"),
        ("const double*", "X0"),  # N x n positions the list was built at
        ("double", "max_disp2"),
        ("double", "r_contact"),
        ("const double*", "alpha"),
        ("const double*", "theta"),
        ("double", "rtol"),
        ("double", "atol"),
        ("double", "min_step"),
        ("double*", "zF"),  # nf x W rows at t0 + h
        ("long long*", "counters"),  # robot evaluations, level steps, step budget left, floor attempts in a row, in all
    ),
)


class _Stale(Exception):
    """A refinement state left the region where the neighbour list is exact."""


def dormand_prince_step(f: Callable, t: float, y: np.ndarray, f0: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """One Dormand–Prince 5(4) step of size h from (t, y) with f0 = f(t, y): y(t + h) and the seven stages."""
    K = np.empty((7, y.size))
    K[0] = f0
    for s in range(1, 6):
        K[s] = f(t + _C[s] * h, y + h * (_A[s, :s] @ K[:s]))
    y1 = y + h * (_B @ K[:6])
    K[6] = f(t + h, y1)
    return y1, K


def _factor(err: float) -> float:
    return _FACMAX if err == 0 else min(_FACMAX, max(_FACMIN, _SAFETY * err**-0.2))


class MultirateDopri5(OdeStepper):
    """The scheme above, with the part of :class:`scipy.integrate.ode`'s interface that
    :func:`sim.simulate` uses (``set_solout``, ``set_initial_value``, ``integrate``,
    ``get_return_code``, ``successful``, ``t``, ``y``), so that it could replace it.

    Parameters
    ----------
    f
        The full right-hand side ``f(t, y)`` (flat state ``[X, V, H]``).
    flat
        The :class:`sim.rhs.FlatRHS` behind ``f``: its neighbour list, swarm and backend
        serve the refinements.
    r
        The minimum distance (8): robots within 1.1 r of a flagged one are refined too.
    rtol, atol
        Error tolerances, as DOPRI5's.
    min_step
        Step floor of the global steps and the refinements' halves, which must persist
        (:meth:`OdeStepper._floor`).
    max_fraction
        Largest fraction of the swarm refined in one step before the step is rejected.
    refine_in_c
        Run the refinements in the generated C when the backend is compiled (False: the
        same recursion in Python, the reference the C is tested against); the backend
        must then come from :func:`sim.csource.make_backend`, whose library holds ``ss_refine``.
    max_steps
        Budget of refinement steps (level steps of any robot set) for the whole run; when
        it is spent, ``integrate`` stops with return code −7 (−``CStatus.BUDGET``).

    A refinement that fails stops ``integrate`` with minus its :class:`codegen.CStatus`:
    −3 a step held below ``min_step`` (or at the rounding of t), −5 a non-finite state, −7 the budget spent.
    """

    def __init__(
        self, f: Callable, flat: FlatRHS, r: float, rtol: float, atol: float, min_step: float,
        max_fraction: float = MAX_FRACTION, refine_in_c: bool = True, max_steps: int = 2**62,
    ) -> None:  # fmt: skip
        self.f, self.flat, self.r = f, flat, float(r)
        self.rtol, self.atol, self.min_step, self.max_fraction = rtol, atol, min_step, max_fraction
        self.N, self.n, self.p = flat.N, flat.n, flat.p
        self.w = 2 * self.n + self.p
        self._reset(flat.size)
        self.refined_steps = self.refined_robot_evaluations = 0
        self._y1: np.ndarray | None = None
        self._f1: np.ndarray | None = None
        compiled = refine_in_c and isinstance(flat.backend, codegen.CompiledBackend)
        self._c = flat.backend.c_function(REFINE) if compiled else None
        self._adj: tuple[np.ndarray, np.ndarray] | None = None
        self._adj_for = -1
        self.max_steps = max_steps

    # -- the steps of OdeStepper's loop ----------------------------------------------
    def _attempt(self, H: float, after_reject: bool) -> tuple[bool, float]:
        self._y1, self._f1, h_next, ok = self._global_step(H, after_reject)
        return ok, h_next

    def _accept(self, H: float, h_next: float) -> float:
        self.y, self.f0 = self._y1, self._f1
        return h_next

    # -- the scheme --------------------------------------------------------------------
    def _scale(self, y0: np.ndarray, y1: np.ndarray) -> np.ndarray:
        return self.atol + self.rtol * np.maximum(np.abs(y0), np.abs(y1))

    def _robot_sq(self, e: np.ndarray) -> np.ndarray:
        """Per-robot sum of squares of a flat [X, V, H] vector of any number of robots."""
        n, p = self.n, self.p
        N = e.size // self.w
        Nn = N * n
        return (
            (e[:Nn] ** 2).reshape(N, n).sum(1) + (e[Nn : 2 * Nn] ** 2).reshape(N, n).sum(1)
            + (e[2 * Nn :] ** 2).reshape(N, p).sum(1)
        )  # fmt: skip

    def _local(self, idx: np.ndarray, count: int) -> np.ndarray:
        """Components of robots ``idx`` (0..count-1) in a flat [X, V, H] layout of ``count``."""
        n, p = self.n, self.p
        xs = (idx[:, None] * n + np.arange(n)).ravel()
        return np.concatenate([xs, count * n + xs, 2 * count * n + (idx[:, None] * p + np.arange(p)).ravel()])

    def _rows(self, v: np.ndarray) -> np.ndarray:
        """Flat [X, V, H] of k robots as rows (k, 2n + p)."""
        n, k = self.n, v.size // self.w
        return np.concatenate([v[: k * n].reshape(k, n), v[k * n : 2 * k * n].reshape(k, n), v[2 * k * n :].reshape(k, -1)], 1)

    def _flat(self, rows: np.ndarray) -> np.ndarray:
        n = self.n
        return np.concatenate([rows[:, :n].ravel(), rows[:, n : 2 * n].ravel(), rows[:, 2 * n :].ravel()])

    def _adjacency(self) -> tuple[np.ndarray, np.ndarray]:
        """The neighbour list in CSR form, both orders (rebuilt with the list)."""
        if self._adj is None or self._adj_for != self.flat.rebuilds:
            self._adj = _dopri5.adjacency(self.flat)
            self._adj_for = self.flat.rebuilds
        return self._adj

    def _neighbours_of(self, robots: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(owner, neighbour) for every listed pair of these robots."""
        indptr, nbr = self._adjacency()
        start, count = indptr[robots], indptr[robots + 1] - indptr[robots]
        owner = np.repeat(np.arange(len(robots)), count)
        offsets = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
        return owner, nbr[np.repeat(start, count) + offsets]

    def _flag(self, robots: np.ndarray, sq: np.ndarray, X: np.ndarray) -> np.ndarray:
        """Local indices of the robots to refine: error above 1, and their contacts among ``robots``."""
        bad = sq / self.w > 1.0
        if not bad.any():
            return np.zeros(0, dtype=np.int64)
        owner, nbr = self._neighbours_of(robots[bad])
        pos = np.searchsorted(robots, nbr)
        pos = np.minimum(pos, len(robots) - 1)
        inside = robots[pos] == nbr
        src = np.flatnonzero(bad)[owner[inside]]
        d = X[src] - X[pos[inside]]
        out = bad.copy()
        out[pos[inside][np.einsum("ij,ij->i", d, d) < (1.1 * self.r) ** 2]] = True
        return np.flatnonzero(out)

    def _global_step(self, H: float, after_reject: bool) -> tuple[np.ndarray, np.ndarray, float, bool]:
        y0, t0, N = self.y, self.t, self.N
        y1, K = dormand_prince_step(self.f, t0, y0, self.f0, H)
        sq = self._robot_sq(H * (_E @ K) / self._scale(y0, y1))
        if not np.all(np.isfinite(sq)):
            return y1, K[6], H * _FACMIN, False  # the caller's f has recorded why
        sub = self._flag(np.arange(N), sq, y0[: N * self.n].reshape(N, self.n))
        # The step is sized for all but a quarter of max_fraction of the robots: the
        # error of the robot at that quantile scaled as for a smooth solution, H^5.
        err_q = math.sqrt(float(np.quantile(sq, 1.0 - self.max_fraction / 4)) / self.w)
        if len(sub) > max(self.max_fraction * N, 32):
            return y1, K[6], H * min(0.5, max(_FACMIN, _SAFETY * err_q**-0.2)), False
        h_next = H * min(_factor(err_q), 1.0 if after_reject else _FACMAX)
        if len(sub) == 0:
            return y1, K[6], h_next, True

        def dense(t: float, robots: np.ndarray) -> np.ndarray:
            c = self._local(robots, N)
            return self._rows(y0[c] + H * ((_P @ ((t - t0) / H) ** _POWERS) @ K[:, c]))

        mine = self._local(sub, N)
        try:
            if self._c is not None:
                z = self._refine_in_c(sub, t0, H, y0, K)
            else:
                z = self._halves(sub, t0, H, y0[mine], self.f0[mine], dense)
        except _Stale:
            # Rebuilt at the step's start, the list is exact there; try the step again.
            self.flat.rebuild(y0[: N * self.n].reshape(N, self.n))
            return y1, K[6], H * 0.5, False
        if z is None:
            return y1, K[6], H, True  # self._code says why
        y1 = y1.copy()
        y1[mine] = z
        return y1, self.f(t0 + H, y1), h_next, True

    def _refine_in_c(self, sub, t0, H, y0, K) -> np.ndarray | None:
        """The recursion of :meth:`_halves` in the generated C (``ss_refine``), on rows:
        the flat state of robots ``sub`` at t0 + H, or None with ``_code`` set."""
        N, w = self.N, self.w
        rows0 = np.ascontiguousarray(self._rows(y0))
        Krows = np.ascontiguousarray(np.stack([self._rows(k) for k in K]))
        indptr, nbr = (np.ascontiguousarray(a, dtype=np.int64) for a in self._adjacency())
        F = np.ascontiguousarray(sub, dtype=np.int64)
        zF = np.zeros((len(F), w))
        counters = np.array([0, 0, self.max_steps - self.refined_steps, self.floor_run, self.floor_steps], dtype=np.int64)
        X0 = np.ascontiguousarray(self.flat.list_positions)
        alpha = np.ascontiguousarray(self.flat.swarm.alpha, dtype=float)
        theta = np.ascontiguousarray(self.flat.swarm.theta, dtype=float)
        st = self._c(
            N, rows0.ctypes.data, Krows.ctypes.data, ctypes.c_double(t0), ctypes.c_double(H), len(F), F.ctypes.data,
            indptr.ctypes.data, nbr.ctypes.data, X0.ctypes.data, ctypes.c_double(self.flat.max_disp2),
            ctypes.c_double(1.1 * self.r), alpha.ctypes.data, theta.ctypes.data, ctypes.c_double(self.rtol),
            ctypes.c_double(self.atol), ctypes.c_double(self.min_step), zF.ctypes.data, counters.ctypes.data,
        )  # fmt: skip
        self.refined_robot_evaluations += int(counters[0])
        self.refined_steps += int(counters[1])
        self.floor_run, self.floor_steps = int(counters[3]), int(counters[4])
        if st == CStatus.STALE:
            raise _Stale
        if st in (CStatus.STEP_TOO_SMALL, CStatus.REFINE_NONFINITE, CStatus.BUDGET):
            self._code, self.t = -st, t0
            return None
        if st == CStatus.NO_MEMORY:
            raise MemoryError("multirate refinement: out of memory")
        if st != CStatus.OK:
            raise codegen.CodegenError(f"multirate refinement: expected a status of ss_refine, got {st}")
        return self._flat(zF)

    def _halves(self, robots, t0, h, z0, f0, outer):
        """Robots ``robots`` over [t0, t0 + h] in two halves, refining further where needed."""
        if self._floor(t0, h / 2):
            self._code, self.t = -CStatus.STEP_TOO_SMALL, t0
            return None
        za, fa = self._level(robots, t0, h / 2, z0, f0, outer)
        if za is None:
            return None
        zb, _ = self._level(robots, t0 + h / 2, h / 2, za, fa, outer)
        return zb

    def _level(self, robots, t0, h, z0, f0, outer):
        """One Dormand–Prince step of these robots, neighbours from ``outer(t, robots)``;
        the robots whose estimate exceeds 1 are redone in halves.  Returns (z1, f1)."""
        flat, n, k = self.flat, self.n, len(robots)
        owner, nbr = self._neighbours_of(robots)
        halo = np.setdiff1d(nbr, robots)
        both = np.concatenate([robots, halo])
        order = np.argsort(both)
        local = order[np.searchsorted(both[order], nbr)]
        sub = SubsetRHS(flat.backend, flat.swarm.alpha[both], flat.swarm.theta[both], k, owner, local)
        X0 = flat.list_positions[both]
        bound = flat.max_disp2

        def g(t: float, z: np.ndarray) -> np.ndarray:
            rows = np.concatenate([self._rows(z), outer(t, halo)]) if len(halo) else self._rows(z)
            d = rows[:, :n] - X0
            if not np.all(np.einsum("ij,ij->i", d, d) < bound):
                raise _Stale
            self.refined_robot_evaluations += k
            return sub(t, self._flat(rows))

        z1, K = dormand_prince_step(g, t0, z0, f0, h)
        sq = self._robot_sq(h * (_E @ K) / self._scale(z0, z1))
        if not np.all(np.isfinite(sq)):
            self._code, self.t = -CStatus.REFINE_NONFINITE, t0
            return None, None
        self.refined_steps += 1
        if self.refined_steps > self.max_steps:
            self._code, self.t = -CStatus.BUDGET, t0
            return None, None
        inner = self._flag(robots, sq, z0[: k * n].reshape(k, n))
        if len(inner) == 0:
            return z1, K[6]

        def dense(t: float, query: np.ndarray) -> np.ndarray:
            pos = np.minimum(np.searchsorted(robots, query), k - 1)
            mine = robots[pos] == query
            out = np.empty((len(query), self.w))
            if mine.any():
                c = self._local(pos[mine], k)
                out[mine] = self._rows(z0[c] + h * ((_P @ ((t - t0) / h) ** _POWERS) @ K[:, c]))
            if not mine.all():
                out[~mine] = outer(t, query[~mine])
            return out

        c = self._local(inner, k)
        zi = self._halves(robots[inner], t0, h, z0[c], f0[c], dense)
        if zi is None:
            return None, None
        z1 = z1.copy()
        z1[c] = zi
        return z1, g(t0 + h, z1)


#: Doubles carried from one call of ``ss_multirate`` to the next (``dp[SS_MR_DP_<NAME>]``).
MR_DP_FIELDS = (
    "t", "h", "h_step", "h_next", "t_fail", "rtol", "atol", "min_step", "r_contact", "max_fraction", "call_seconds",
    "rn2",
)  # fmt: skip
#: Integers carried likewise (``ip[SS_MR_IP_<NAME>]``).
MR_IP_FIELDS = (
    "fsal", "stage", "after_reject", "steps", "rejected", "evals", "refined_steps", "refined_evals", "max_steps",
    "call_steps", "budget_kind", "refine_par_min", "half", "cap", "P", "rebuilds", "need", "par_threads",
    "floor_run", "floor_steps",  # ss_floor_attempt's counts: attempts below simulation.min_step in a row, in all
)  # fmt: skip
_MDP = {name: k for k, name in enumerate(MR_DP_FIELDS)}
_MIP = {name: k for k, name in enumerate(MR_IP_FIELDS)}

#: Robots in a refinement level from which its evaluations run on all threads (below,
#: a parallel region costs more than the level's work).
REFINE_PAR_MIN = 256

#: ``ss_multirate`` of ``sim/c/ss_multirate.c``.
MULTIRATE_STEP = CSignature(
    "ss_multirate",
    "int",
    (
        ("long long", "N"),
        ("const double*", "alpha"),
        ("const double*", "theta"),
        ("long long", "P"),
        ("long long*", "pairs"),  # [pi (P), pj (P)], each pair once; room for 2 ip[cap]: rebuilt here when dp[rn2] > 0
        ("long long*", "inc_ptr"),  # N + 1: CSR of each robot's pairs (the right-hand side's sums)
        ("long long*", "inc"),  # k (+force of pair k) or -k-1 (-force); room for 2 ip[cap]
        ("long long*", "indptr"),  # N + 1: CSR neighbour list, both orders (flagging, refinement)
        ("long long*", "nbr"),  # room for 2 ip[cap]
        ("double*", "X0"),  # N x n positions the list was built at
        ("double", "max_disp2"),
        ("int", "threads"),
        ("double*", "y"),  # S: the state at dp[t] (in/out)
        ("double*", "y1"),  # S: the end of the step in progress
        ("double*", "K"),  # 7 x S: its stages; K[0] = f(t, y) when ip[fsal]
        ("double*", "work"),  # S + (2 n + 1) cap + N + N n + 2 N + 2 N n
        ("long long*", "iwork"),  # 2 N
        ("double", "T"),  # the output time to reach (steps are cut to land on it)
        ("double*", "dp"),
        ("long long*", "ip"),
        ("long long*", "where"),
    ),
)


class CompiledMultirate(_dopri5.CStepper):
    """The scheme of :class:`MultirateDopri5` over a compiled :class:`sim.rhs.FlatRHS`,
    the whole step in C (``ss_multirate``).

    It takes the steps :class:`MultirateDopri5` takes (same flagging, rejection rule,
    quantile step-size rule, refinement, initial step, steps cut to land on each output
    time), with the right-hand side and the per-robot loops parallel (OpenMP) and every
    sum in a fixed order: the results do not depend on ``threads``.

    Parameters
    ----------
    flat
        The right-hand side: its compiled backend (from :func:`sim.csource.make_backend`,
        whose library holds ``ss_multirate``), swarm and neighbour list, rebuilt here
        whenever the C finds it stale; its counters (``evaluations``, ``rebuilds``)
        count this integrator's work.
    r
        The minimum distance (8): robots within 1.1 r of a flagged one are refined too.
    rtol, atol, min_step
        As :class:`sim.setup.Settings`.
    max_steps
        Budget of accepted global steps, and separately of refinement (level) steps, as
        :class:`MultirateDopri5` with :func:`sim.simulate`'s step count.
    threads
        OpenMP threads (results do not depend on it).
    parallel_from
        The thread count from which the loops run in parallel (:data:`sim.dopri5.PARALLEL_FROM`);
        fewer threads run them on one, the same numbers.
    max_fraction
        As :class:`MultirateDopri5`.
    refine_par_min
        Robots in a refinement level from which its evaluations run on all threads.
    call_steps, call_seconds
        When a call of :meth:`advance` returns ``CStatus.PAUSE`` (:class:`sim.dopri5.CStepper`).

    After :meth:`advance`, :attr:`y_out` is y(T); :attr:`t`, :attr:`y` the last
    accepted state; :attr:`where`, :attr:`t_fail` say where a failure happened and
    :attr:`budget_kind` which budget a ``CStatus.BUDGET`` spent.
    """

    stiff = 0  # no stiffness test (the interface of sim.dopri5.CompiledDopri5)
    DP = _MDP
    IP = _MIP
    ADJACENCY = True

    def __init__(
        self, flat: FlatRHS, *, r: float, rtol: float, atol: float, min_step: float, max_steps: int, threads: int,
        max_fraction: float = MAX_FRACTION, refine_par_min: int = REFINE_PAR_MIN, call_steps: int | None = None,
        call_seconds: float = _dopri5.CALL_SECONDS, parallel_from: int = _dopri5.PARALLEL_FROM,
    ) -> None:  # fmt: skip
        super().__init__(flat, threads, call_steps, call_seconds, parallel_from)
        self._fn = flat.backend.c_function(MULTIRATE_STEP)
        self.N, self.n, self.S = flat.N, flat.n, flat.size
        self.y = np.zeros(self.S)
        self._y1 = np.zeros(self.S)
        self._K = np.zeros(7 * self.S)
        values = {"rtol": rtol, "atol": atol, "min_step": min_step, "r_contact": 1.1 * float(r), "max_fraction": max_fraction}
        for name, value in values.items():
            self._dp[_MDP[name]] = value
        self._ip[_MIP["max_steps"]] = max_steps
        self._ip[_MIP["refine_par_min"]] = refine_par_min
        self._iwork = np.zeros(2 * self.N, dtype=np.int64)
        self._target: float | None = None

    # --- the view that sim.simulate's bookkeeping reads (as sim.dopri5.CompiledDopri5's) ---
    @property
    def y_out(self) -> np.ndarray:
        """y(T) after :meth:`advance` returned OK (steps land on T: the state itself)."""
        return self.y

    @property
    def accepted(self) -> int:
        return int(self._ip[_MIP["steps"]])

    @property
    def steps(self) -> int:
        return self.accepted

    @property
    def refined_steps(self) -> int:
        return int(self._ip[_MIP["refined_steps"]])

    @property
    def refined_robot_evaluations(self) -> int:
        return int(self._ip[_MIP["refined_evals"]])

    @property
    def floor_run(self) -> int:
        """Step attempts (global and refinement) below ``min_step`` in a row at the last one."""
        return int(self._ip[_MIP["floor_run"]])

    @property
    def floor_steps(self) -> int:
        """Step attempts below ``min_step`` in the run so far."""
        return int(self._ip[_MIP["floor_steps"]])

    @property
    def budget_kind(self) -> str:
        """What a spent budget counted: "steps" (accepted global) or "refinement steps"."""
        return "refinement steps" if self._ip[_MIP["budget_kind"]] else "steps"

    def set_initial_value(self, y: np.ndarray, t: float) -> CompiledMultirate:
        """Start at (t, y): f there and a new initial step at the first :meth:`advance`."""
        np.copyto(self.y, np.asarray(y, dtype=float))
        self._dp[_MDP["t"]], self._dp[_MDP["h"]] = t, 0.0
        for name in ("fsal", "stage", "after_reject", "floor_run"):
            self._ip[_MIP[name]] = 0
        self._target = None
        self.rebuild_at(self.flat.layout.split(self.y)[0])
        return self

    def _work_size(self) -> int:  # F has room for cap pairs
        return self.S + (2 * self.n + 1) * self._cap + 3 * self.N + 3 * self.N * self.n  # ys, F, vdr, Xs, sq, sel, acc

    def _stale_positions(self) -> int:
        return self.S + (2 * self.n + 1) * self._cap + self.N  # after the stage, F and V-dot's shares

    def advance(self, T: float) -> int:
        """Integrate to exactly T (then :attr:`y_out`); a :class:`codegen.CStatus`.

        ``CStatus.PAUSE``: ``call_steps`` steps or about ``call_seconds`` were spent
        without reaching T (call again with the same T).  Other codes than OK and PAUSE
        end the run.
        """
        if T != self._target:  # as MultirateDopri5.integrate: each output time starts without a rejection behind it
            self._ip[_MIP["after_reject"]] = 0
            self._target = T
        status = super().advance(T)
        if status == CStatus.NO_MEMORY:
            raise MemoryError("multirate step: out of memory")
        return status

    def _call(self, T: float, threads: int) -> int:
        flat, before = self.flat, int(self._ip[_MIP["rebuilds"]])
        status = self._fn(
            flat.N, self._alpha.ctypes.data, self._theta.ctypes.data, int(self._ip[_MIP["P"]]), self._pairbuf.ctypes.data,
            self._inc_ptr.ctypes.data, self._inc.ctypes.data, self._indptr.ctypes.data, self._nbr.ctypes.data,
            flat.list_positions.ctypes.data, flat.max_disp2, threads, self.y.ctypes.data, self._y1.ctypes.data,
            self._K.ctypes.data, self._work.ctypes.data, self._iwork.ctypes.data, T, self._dp.ctypes.data,
            self._ip.ctypes.data, self._where.ctypes.data,
        )  # fmt: skip
        self._adopt_rebuilt(before)
        return status
