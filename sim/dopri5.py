"""Hairer's DOPRI5 with the whole step in generated C, on all cores (``sim/c/ss_dopri5.c``).

:class:`CompiledDopri5` is the default integrator of a compiled run below
:data:`sim.setup.AUTO_MULTIRATE` robots.  Python is entered once per output sample
(and for the first neighbour list, when the C's arrays for a rebuilt one are too small,
or after about :data:`CALL_SECONDS` of work so that a SIGINT is seen): the stages, the
error norm, the step-size controller, the stiffness test, the continuous extension to
the sample times and the neighbour list's rebuilds all run in C, and the swarm's
right-hand side inside them is parallel over pairs and robots (OpenMP, from
:data:`PARALLEL_FROM` threads: on two its serial form is as fast) with every sum in a fixed order, so that a
run gives the same numbers, bit for bit, on any number of threads.  It takes the steps
of scipy's ``dopri5`` (dopri5.f: the same norm, controller, initial step and stiffness
test) except that steps are not cut at the output times.
"""

from __future__ import annotations

import os
from dataclasses import replace

import numpy as np
from swarmshape.codegen import CSignature, CStatus

from .neighbours import NeighbourList
from .rhs import FlatRHS

#: Doubles carried from one call of ``ss_dopri5`` to the next (``dp[SS_DP_<NAME>]``).
DP_FIELDS = (
    "t", "h", "facold", "h_last", "t_fail", "rtol", "atol", "tend", "min_step", "q_unit", "call_seconds", "rn2",
    "rho", "err_old", "h_old",  # RKC (sim.rkc): spectral radius, the last accepted step's error and size
)  # fmt: skip
#: Integers carried likewise (``ip[SS_IP_<NAME>]``).
IP_FIELDS = (
    "fsal", "pending", "reject", "steps", "accepted", "rejected", "evals", "stiff", "iasti", "nonsti",
    "max_steps", "call_steps", "stage", "half", "cap", "P", "rebuilds", "need", "par_threads",
    "rho_age", "rho_count", "m", "stages", "rkc_stiff",  # RKC (sim.rkc)
    "floor_run", "floor_steps",  # attempts below simulation.min_step: in a row, in all (ss_floor)
    "pause_stiff",  # 1: return CStatus.PAUSE after the step in which the stiffness test fired (auto)
)  # fmt: skip

#: The thread count from which the whole-step methods run their parallel loops
#: (``simulation.parallel_from``); below it, their serial code.  Measured on 2 cores: the
#: parallel right-hand side (pair forces into slots, gathered per robot) does ~1.6x the
#: serial one's work, and waking a second thread for the multirate scheme's cheap loops
#: costs more than it saves, so two threads run the serial code.
PARALLEL_FROM = 3

#: Processor time of one call into a whole-step C integrator (``clock()``, all threads):
#: the C returns ``CStatus.PAUSE`` at the first step that starts after it, so Python sees
#: a SIGINT within about this long at 100 robots and at 100,000 alike (a step count
#: would be a millisecond at one size and minutes at the other).
CALL_SECONDS = 0.5

#: ``ss_dopri5`` of ``sim/c/ss_dopri5.c``.
DOPRI5_STEP = CSignature(
    "ss_dopri5",
    "int",
    (
        ("long long", "N"),
        ("long long", "nq"),  # 1: the V-dot quadrature q is the last component of y
        ("const double*", "alpha"),
        ("const double*", "theta"),
        ("long long", "P"),
        ("long long*", "pairs"),  # [pi (P), pj (P)], room for 2 ip[cap]: rebuilt here when dp[rn2] > 0
        ("long long*", "inc_ptr"),  # N + 1: CSR of each robot's pairs
        ("long long*", "inc"),  # k (+force of pair k) or -k-1 (-force); room for 2 ip[cap]
        ("double*", "X0"),  # N x n positions the list was built at
        ("double", "max_disp2"),
        ("int", "threads"),
        ("double*", "y"),  # S: the state at dp[t] (in/out)
        ("double*", "y1"),  # S: the end of the pending step
        ("double*", "K"),  # 7 x S: the stages of the pending step; K[0] = f(t, y) when ip[fsal]
        ("double*", "work"),  # 2 S + (2 n + 1) cap + N + N n + 2 N n
        ("double", "T"),  # the output time to reach
        ("double*", "yT"),  # S: y(T)
        ("double*", "dp"),
        ("long long*", "ip"),
        ("long long*", "where"),
    ),
)


#: ``ss_rkc`` of ``sim/c/ss_rkc.c`` (:mod:`sim.rkc`): the same arguments, state arrays and
#: work layout as :data:`DOPRI5_STEP`, so that a run can be handed from one to the other.
RKC_STEP = replace(DOPRI5_STEP, name="ss_rkc")


_DP = {name: k for k, name in enumerate(DP_FIELDS)}
_IP = {name: k for k, name in enumerate(IP_FIELDS)}

# libgomp's thread pool does not survive fork(): a child forked after the parent ran a
# parallel region would wait for threads it does not have.  Such a child runs on one thread.
_parallel_ran = False
_forked_after_parallel = False


def _after_fork_in_child() -> None:
    global _forked_after_parallel
    _forked_after_parallel = _forked_after_parallel or _parallel_ran


os.register_at_fork(after_in_child=_after_fork_in_child)


def usable_threads(requested: int) -> int:
    """The threads a run may use now: ``requested``, or 1 in a child forked after a parallel region."""
    global _parallel_ran
    threads = 1 if _forked_after_parallel else max(1, int(requested))
    _parallel_ran = _parallel_ran or threads > 1
    return threads


def available_threads() -> int:
    """The cores this process may run on (the default of ``simulation.threads``)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def robot_csr(N: int, robots: np.ndarray, codes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(indptr, values): ``codes`` grouped by ``robots`` (0..N-1), each group in the given order."""
    order = np.argsort(robots, kind="stable")
    indptr = np.concatenate([[0], np.cumsum(np.bincount(robots, minlength=N))]).astype(np.int64)
    return indptr, np.ascontiguousarray(codes[order], dtype=np.int64)


def incidence(flat: FlatRHS) -> tuple[np.ndarray, np.ndarray]:
    """Each robot's pairs of ``flat``'s list, in a fixed order (CSR): the codes k (pair k's
    force with +) or −k−1 (with −, the second robot of a half list's pair).  The C
    right-hand side sums a robot's pair forces in this order, on any number of threads."""
    pi, pj = flat.pairs
    k = np.arange(len(pi), dtype=np.int64)
    if flat.half:  # pair k gives +force to pi[k] and -force to pj[k]; each robot's in increasing k
        robots = np.concatenate([pi, pj])
        order = np.lexsort((np.concatenate([k, k]), robots))
        return robot_csr(flat.N, robots[order], np.concatenate([k, -k - 1])[order])
    return robot_csr(flat.N, pi, k)


def adjacency(flat: FlatRHS) -> tuple[np.ndarray, np.ndarray]:
    """``flat``'s neighbour list in CSR form with each pair in both orders: robot i's
    neighbours are ``nbr[indptr[i]:indptr[i + 1]]`` (the multirate scheme's flagging and
    refinement)."""
    pi, pj = flat.pairs
    if flat.half:
        pi, pj = np.concatenate([pi, pj]), np.concatenate([pj, pi])
    return robot_csr(flat.N, pi, pj)


class CStepper:
    """What the whole-step C integrators share: state arrays carried between calls, the
    call loop that rebuilds the neighbour list when the C finds it stale, and calls
    sliced to about :data:`CALL_SECONDS` each.

    A subclass names its state arrays' fields (``DP``, ``IP``: name → index, with at
    least t, t_fail, call_seconds, rejected, evals and call_steps), passes the C call in
    :meth:`_call`, and says how much work the C needs (:meth:`_work_size`) and where it
    leaves a stale state's positions (:meth:`_stale_positions`).

    ``call_steps`` (at most this many steps per call; None: no limit) and
    ``call_seconds`` (about this much processor time per call; 0: no limit) decide when
    a call returns ``CStatus.PAUSE``; a pause does not change the run.
    """

    DP: dict[str, int]
    IP: dict[str, int]
    #: Whether the C reads the list in both orders (``indptr``, ``nbr``: :func:`adjacency`).
    ADJACENCY = False

    def __init__(
        self, flat: FlatRHS, threads: int, call_steps: int | None, call_seconds: float, parallel_from: int = PARALLEL_FROM
    ) -> None:
        self.flat = flat
        self.threads = max(1, int(threads))
        # what the C was given at the last advance (1 in a child forked after a parallel region)
        self.threads_used: int | None = None
        self._alpha = np.ascontiguousarray(flat.swarm.alpha, dtype=float)
        self._theta = np.ascontiguousarray(flat.swarm.theta, dtype=float)
        self._dp = np.zeros(len(self.DP))
        self._ip = np.zeros(len(self.IP), dtype=np.int64)
        self._where = np.full(2, -1, dtype=np.int64)
        self._inc_ptr = np.zeros(flat.N + 1, dtype=np.int64)
        self._indptr = np.zeros(flat.N + 1, dtype=np.int64)
        self._cap = 0
        self._pairbuf = self._inc = self._nbr = np.zeros(0, dtype=np.int64)
        if isinstance(flat.neighbours, NeighbourList):
            self._dp[self.DP["rn2"]] = flat.neighbours.rN**2
        self._work = np.zeros(0)
        self._ip[self.IP["call_steps"]] = 2**62 if call_steps is None else max(1, int(call_steps))
        self._ip[self.IP["half"]] = int(flat.half)
        if isinstance(parallel_from, bool) or not isinstance(parallel_from, (int, np.integer)) or parallel_from < 1:
            raise ValueError(f"simulation.parallel_from: expected an integer >= 1, got {parallel_from!r}")
        self._ip[self.IP["par_threads"]] = parallel_from
        self._dp[self.DP["call_seconds"]] = max(0.0, float(call_seconds))
        self.nonfinite_state = False  # a call stopped at a state whose positions are not finite

    # --- the ode-like view that sim.simulate's bookkeeping reads ---
    @property
    def t(self) -> float:
        return float(self._dp[self.DP["t"]])

    @property
    def t_fail(self) -> float:
        return float(self._dp[self.DP["t_fail"]])

    @property
    def accepted(self) -> int:
        raise NotImplementedError

    @property
    def rejected(self) -> int:
        return int(self._ip[self.IP["rejected"]])

    @property
    def where(self) -> tuple[int, int]:
        """The robot (i, −1) or pair (i, j) a failure concerns, in the integration's numbering."""
        return int(self._where[0]), int(self._where[1])

    @property
    def where_array(self) -> np.ndarray:
        return self._where

    def rebuild_at(self, X: np.ndarray) -> None:
        """The neighbour list at X built here, its incidence (:func:`incidence`) and, for a
        subclass whose C reads it, :func:`adjacency`, copied into the arrays the C rebuilds
        them in (with room for half as many pairs again), and room in the work array.

        With a plain radius list (:class:`sim.neighbours.NeighbourList`) the C rebuilds the
        list itself when it finds it stale (``ss_list_build``: the same pairs in the same
        order, so the same run bit for bit), and returns ``CStatus.STALE`` only when its
        arrays are too small; other lists are rebuilt here each time.
        """
        flat, ip = self.flat, self._ip
        flat.rebuild(np.ascontiguousarray(X))
        table = flat.pair_table
        P = table.shape[1]
        if P > self._cap:
            self._cap = max(P + P // 2, int(ip[self.IP["need"]])) + 16
            self._pairbuf = np.zeros(2 * self._cap, dtype=np.int64)
            self._inc = np.zeros(2 * self._cap, dtype=np.int64)
            self._nbr = np.zeros(2 * self._cap, dtype=np.int64)
            ip[self.IP["cap"]] = self._cap
        self._pairbuf[: 2 * P] = table.ravel()
        flat.adopt(self._pairbuf[: 2 * P].reshape(2, P), built=0)
        for (ptr, values), (ptr_buf, buf) in zip(
            (incidence(flat), adjacency(flat) if self.ADJACENCY else (self._indptr, self._nbr[:0])),
            ((self._inc_ptr, self._inc), (self._indptr, self._nbr)),
        ):
            ptr_buf[:] = ptr
            buf[: values.size] = values
        ip[self.IP["P"]] = P
        size = self._work_size()
        if self._work.size < size:
            self._work = np.zeros(max(size, int(1.25 * self._work.size)))

    def _adopt_rebuilt(self, before: int) -> None:
        """After a call: the list the C rebuilt in place (if it did) becomes the list's."""
        built = int(self._ip[self.IP["rebuilds"]]) - before
        if built:
            P = int(self._ip[self.IP["P"]])
            self.flat.adopt(self._pairbuf[: 2 * P].reshape(2, P), built=built)

    def _work_size(self) -> int:
        """Doubles of the C's work array, with room for ``_cap`` pairs."""
        raise NotImplementedError

    def _stale_positions(self) -> int:
        """Where, in the work array, the C left the N × n positions of a stale state."""
        raise NotImplementedError

    def _call(self, T: float, threads: int) -> int:
        raise NotImplementedError

    def advance(self, T: float) -> int:
        """Integrate until y(T) is known (then :attr:`y_out`); a :class:`codegen.CStatus`.

        ``CStatus.PAUSE``: ``call_steps`` steps or about ``call_seconds`` were spent
        without reaching T (call again with the same T).  Other codes than OK and PAUSE
        end the run.
        """
        flat = self.flat
        threads = self.threads_used = usable_threads(self.threads)
        before = int(self._ip[self.IP["evals"]])
        while True:
            status = self._call(float(T), threads)
            if status != CStatus.STALE:
                break
            N, n = flat.N, flat.n
            start = self._stale_positions()
            X = self._work[start : start + N * n].reshape(N, n).copy()
            if not np.all(np.isfinite(X)):  # no list can be built there: the state left the finite world
                self.nonfinite_state = True
                status = CStatus.REFINE_NONFINITE
                break
            self.rebuild_at(X)
        flat.evaluations += int(self._ip[self.IP["evals"]]) - before
        return int(status)


class CompiledDopri5(CStepper):
    """DOPRI5 over a compiled :class:`sim.rhs.FlatRHS`, the whole step in C.

    Parameters
    ----------
    flat
        The right-hand side: its compiled backend (from :func:`sim.csource.make_backend`,
        whose library holds ``ss_dopri5``), swarm and neighbour list.  Its list is
        rebuilt here whenever the C finds it stale, and its counters
        (``evaluations``, ``rebuilds``) count this integrator's work.
    rtol, atol, min_step, max_steps, duration
        As :class:`sim.setup.Settings`; ``max_steps`` counts attempted steps.
    threads
        OpenMP threads of the right-hand side (results do not depend on it).
    parallel_from
        The thread count from which the right-hand side runs its parallel form
        (:data:`PARALLEL_FROM`); fewer threads run the serial one, the same numbers.
    q_unit
        With the V̇ quadrature (``quadrature=True``), q̇ = V̇ (29) / ``q_unit`` is the last
        component of the state.
    call_steps, call_seconds
        When a call of :meth:`advance` returns ``CStatus.PAUSE`` (:class:`CStepper`).

    After :meth:`advance`, :attr:`y_out` is y(T); :attr:`t`, :attr:`y` are the start of
    the step in progress (the last accepted state), :attr:`where` and :attr:`t_fail` say
    where a failure happened.
    """

    DP = _DP
    IP = _IP
    #: The C step this class calls (:class:`sim.rkc.CompiledRKC`: ``RKC_STEP``).
    STEP = DOPRI5_STEP

    def __init__(
        self, flat: FlatRHS, *, rtol: float, atol: float, min_step: float, max_steps: int, duration: float,
        threads: int, quadrature: bool = False, q_unit: float = 1.0, call_steps: int | None = None,
        call_seconds: float = CALL_SECONDS, parallel_from: int = PARALLEL_FROM,
    ) -> None:  # fmt: skip
        super().__init__(flat, threads, call_steps, call_seconds, parallel_from)
        self._fn = flat.backend.c_function(self.STEP)
        self.nq = 1 if quadrature else 0
        self.S = flat.size + self.nq
        self.y = np.zeros(self.S)
        self._y1 = np.zeros(self.S)
        self._K = np.zeros(7 * self.S)
        self.y_out = np.zeros(self.S)
        for name, value in (("rtol", rtol), ("atol", atol), ("min_step", min_step), ("tend", duration), ("q_unit", q_unit)):
            self._dp[_DP[name]] = value
        self._ip[_IP["max_steps"]] = max_steps

    @property
    def accepted(self) -> int:
        return int(self._ip[_IP["accepted"]])

    @property
    def stiff(self) -> int:
        """Times dopri5.f's stiffness test fired (dopri5.f would have stopped with −4)."""
        return int(self._ip[_IP["stiff"]])

    @property
    def floor_steps(self) -> int:
        """Step attempts below ``min_step`` in the run so far."""
        return int(self._ip[_IP["floor_steps"]])

    @property
    def floor_run(self) -> int:
        """Step attempts below ``min_step`` in a row at the last one (:data:`sim.state.FLOOR_ATTEMPTS` stop the run)."""
        return int(self._ip[_IP["floor_run"]])

    def set_initial_value(self, y: np.ndarray, t: float, first_step: float = 0.0) -> CompiledDopri5:
        """Start at (t, y), no pending step; the first step ``first_step``, or 0: from dopri5.f's HINIT."""
        np.copyto(self.y, np.asarray(y, dtype=float))
        self._dp[_DP["t"]], self._dp[_DP["h"]], self._dp[_DP["facold"]] = t, float(first_step), 1e-4
        for name in ("fsal", "pending", "reject", "iasti", "nonsti", "stage", "floor_run"):
            self._ip[_IP[name]] = 0
        self.rebuild_at(self.flat.layout.split(self.y[: self.flat.size])[0])
        return self

    def _work_size(self) -> int:  # F has room for cap pairs
        return (
            2 * self.S + (2 * self.flat.n + 1) * self._cap + self.flat.N + 3 * self.flat.N * self.flat.n
        )  # ys, ysti, F, vdr, Xs, acc

    def _stale_positions(self) -> int:
        return 2 * self.S + (2 * self.flat.n + 1) * self._cap + self.flat.N  # after the stage arguments, F and V-dot's shares

    def _call(self, T: float, threads: int) -> int:
        flat, ip = self.flat, self._ip
        before = int(ip[_IP["rebuilds"]])
        status = self._fn(
            flat.N, self.nq, self._alpha.ctypes.data, self._theta.ctypes.data, int(ip[_IP["P"]]), self._pairbuf.ctypes.data,
            self._inc_ptr.ctypes.data, self._inc.ctypes.data, flat.list_positions.ctypes.data, flat.max_disp2,
            threads, self.y.ctypes.data, self._y1.ctypes.data, self._K.ctypes.data, self._work.ctypes.data,
            T, self.y_out.ctypes.data, self._dp.ctypes.data, ip.ctypes.data, self._where.ctypes.data,
        )  # fmt: skip
        self._adopt_rebuilt(before)
        return status
