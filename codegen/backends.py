"""Whole-swarm evaluation of a design on three interchangeable backends.

* ``compiled``: the robot and pair functions generated as C by CasADi, with a small C
  driver that sums the pair terms over the neighbour list and runs every robot, in one
  call from Python (ctypes); built once per design into the cache (:mod:`.cache`).
* ``casadi``: the same functions on CasADi's virtual machine, batched with ``map``.
* ``numpy``: SymPy ``lambdify`` of the same expressions, vectorised over robots; an
  independent path that cross-checks the other two.

All take the swarm as arrays ``X, V`` of shape (N, n), ``H`` (N, p) for θ̂, and ordered
pairs ``(pi, pj)``: robot ``pj[k]`` is a neighbour of robot ``pi[k]`` (list both (i, j)
and (j, i) for a symmetric neighbour relation).
"""

from __future__ import annotations

import ctypes
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import numpy as np
import sympy as sp

from .cache import Library, compile_shared, find_compiler, warn_no_compiler
from .driver import PAIR_BATCH, ROBOT_BATCH, SWARM_RHS, CSignature, generate_source
from .functions import PAIR_OUTPUTS, ROBOT_OUTPUTS, Design, robot_expressions
from .translate import CodegenError

# The compiled libraries' OpenMP threads wait for work asleep, not spinning: on a machine
# whose cores are shared (as here, measured: a 300-robot run 30 times slower with two
# spinning threads beside another busy process) a spinning wait takes the core another
# thread needs.  libgomp reads this when the first library loads; a value set by the user wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

BACKENDS = ("compiled", "casadi", "numpy")
# numpy's binary maximum/minimum for SymPy's Max/Min; Heaviside with the term's own h0 (as translate.py);
# Abs and sign print as numpy's abs and sign (sign(0) = 0, as CasADi's).
_LAMBDIFY_MODULES = ({"Max": np.maximum, "Min": np.minimum, "Heaviside": lambda x, h0=0.5: np.heaviside(x, h0)}, "numpy")


@dataclass
class Swarm:
    """Per-robot inputs that do not change during a run: α_i and the true θ_i."""

    alpha: np.ndarray  # (N,)
    theta: np.ndarray  # (N, p)


def pad_pairs(pi: np.ndarray, pj: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pad a pair list to a power of two with self-pairs (0, 0) for a mapped CasADi call.

    A self-pair has Δx = Δv = 0, so its force and force_dot are 0; its Q is not, so
    callers keep only the first len(pi) results.
    """
    P = len(pi)
    cap = 1 << (P - 1).bit_length()
    pad = np.zeros(cap - P, dtype=np.int64)
    return np.concatenate([pi.astype(np.int64), pad]), np.concatenate([pj.astype(np.int64), pad])


def _times(t: float | np.ndarray, N: int) -> np.ndarray:
    """Each robot's time: one t for the swarm, or N of them (the metrics evaluate many samples at once)."""
    out = np.empty(N)
    out[:] = t
    return out


def _scatter(index: np.ndarray, values: np.ndarray, N: int) -> np.ndarray:
    """Σ over pairs of ``values`` grouped by ``index``: (P, n) -> (N, n)."""
    out = np.zeros((N, values.shape[1]))
    for d in range(values.shape[1]):
        out[:, d] = np.bincount(index, weights=values[:, d], minlength=N)
    return out


class Backend:
    """Common interface; see the module docstring for the array layout."""

    name = "base"

    def __init__(self, design: Design) -> None:
        self.design = design

    def pair_terms(self, X: np.ndarray, V: np.ndarray, pi: np.ndarray, pj: np.ndarray) -> dict[str, np.ndarray]:
        raise NotImplementedError

    def robot_terms(self, t: float | np.ndarray, X, V, H, rho, rhod, swarm: Swarm) -> dict[str, np.ndarray]:
        """Every robot output at time t (one number, or one per robot)."""
        raise NotImplementedError

    def interactions(self, X, V, pi, pj) -> tuple[np.ndarray, np.ndarray]:
        """Δρ_i (12) and Δρ̇_i for every robot from the ordered pair list."""
        pt = self.pair_terms(X, V, pi, pj)
        N = X.shape[0]
        return _scatter(pi, pt["force"], N), _scatter(pi, pt["force_dot"], N)

    def all_terms(self, t: float | np.ndarray, X, V, H, pi, pj, swarm: Swarm) -> dict[str, np.ndarray]:
        """Every robot output plus Δρ, Δρ̇ and the pair potentials, for metrics (t: one number, or one per robot)."""
        pt = self.pair_terms(X, V, pi, pj)
        N = X.shape[0]
        rho, rhod = _scatter(pi, pt["force"], N), _scatter(pi, pt["force_dot"], N)
        out = self.robot_terms(t, X, V, H, rho, rhod, swarm)
        out.update(rho=rho, rhodot=rhod, pair_Q=pt["Q"])
        return out


class CasadiBackend(Backend):
    """CasADi virtual machine, batched with ``Function.map`` (or a compiled external)."""

    name = "casadi"

    def __init__(self, design: Design, robot: ca.Function | None = None, pair: ca.Function | None = None) -> None:
        super().__init__(design)
        self.robot = robot if robot is not None else design.robot
        self.pair = pair if pair is not None else design.pair
        self._robot_maps: dict[int, ca.Function] = {}
        self._pair_maps: dict[int, ca.Function] = {}

    def _mapped(self, cache: dict[int, ca.Function], fn: ca.Function, count: int) -> ca.Function:
        if count not in cache:
            cache[count] = fn.map(count, "serial")
        return cache[count]

    def pair_terms(self, X, V, pi, pj):
        P = len(pi)
        if P == 0:
            n = X.shape[1]
            return {"force": np.zeros((0, n)), "force_dot": np.zeros((0, n)), "Q": np.zeros(0)}
        ii, jj = pad_pairs(pi, pj)
        fn = self._mapped(self._pair_maps, self.pair, len(ii))
        res = fn(X[ii].T, X[jj].T, V[ii].T, V[jj].T)
        return {k: np.asarray(r).T[:P] if k != "Q" else np.asarray(r).ravel()[:P] for k, r in zip(PAIR_OUTPUTS, res)}

    def robot_terms(self, t, X, V, H, rho, rhod, swarm):
        N = X.shape[0]
        fn = self._mapped(self._robot_maps, self.robot, N)
        res = fn(_times(t, N)[None, :], X.T, V.T, H.T, rho.T, rhod.T, swarm.alpha[None, :], swarm.theta.T)
        out = {}
        for k, r in zip(ROBOT_OUTPUTS, res):
            a = np.asarray(r)
            out[k] = a.ravel() if a.shape[0] == 1 and k in ("V", "Vdot") else a.T
        return out


class NumpyBackend(Backend):
    """SymPy ``lambdify`` of the derived expressions, vectorised over robots."""

    name = "numpy"

    @cached_property
    def _robot_fns(self) -> dict[str, list[Callable]]:
        c = self.design.controller
        values = c.values(self.design.gains)
        args = [c.t, *c.x, *c.v, *c.theta_hat, *c.rho, *c.rho_dot, c.alpha, *c.theta]
        return {k: _entrywise(args, e, values) for k, e in robot_expressions(c).items()}

    @cached_property
    def _pair_fns(self) -> dict[str, list[Callable]]:
        c = self.design.controller
        pt = c.pair
        values = c.values(self.design.gains)
        args = [*pt.xi, *pt.xj, *pt.vi, *pt.vj]
        return {k: _entrywise(args, e, values) for k, e in zip(PAIR_OUTPUTS, (pt.force, pt.force_dot, pt.potential))}

    def pair_terms(self, X, V, pi, pj):
        args = [*X[pi].T, *X[pj].T, *V[pi].T, *V[pj].T]
        out = {k: _evaluate(fns, args, len(pi)) for k, fns in self._pair_fns.items()}
        out["Q"] = out["Q"][:, 0]
        return out

    def robot_terms(self, t, X, V, H, rho, rhod, swarm):
        N = X.shape[0]
        args = [_times(t, N), *X.T, *V.T, *H.T, *rho.T, *rhod.T, swarm.alpha, *swarm.theta.T]
        out = {k: _evaluate(fns, args, N) for k, fns in self._robot_fns.items()}
        out["V"], out["Vdot"] = out["V"][:, 0], out["Vdot"][:, 0]
        return out


def _entrywise(args: list[sp.Symbol], expr: sp.Expr | sp.Matrix, values: dict) -> list[Callable]:
    """One lambdified function per matrix entry (row-major), gains substituted."""
    entries = list(expr) if isinstance(expr, sp.MatrixBase) else [expr]
    return [sp.lambdify(args, e.xreplace(values), modules=_LAMBDIFY_MODULES) for e in entries]


def _evaluate(fns: list[Callable], args: list, count: int) -> np.ndarray:
    """Evaluate entry functions on per-robot (or per-pair) arrays: (count, entries)."""
    out = np.empty((count, len(fns)))
    with np.errstate(all="ignore"):
        for k, fn in enumerate(fns):
            out[:, k] = np.broadcast_to(np.asarray(fn(*args), dtype=float), (count,))
    return out


class CompiledBackend(CasadiBackend):
    """Generated C, compiled and loaded; the swarm RHS is one ctypes call.

    The robot and pair functions are also loaded as CasADi externals, so every
    method of :class:`CasadiBackend` runs compiled code too.

    Parameters
    ----------
    design
        The design to compile.
    extra_sources
        C appended to the library after the driver (see :func:`generate_source`); part of
        the source, so of the cache key.  The simulator passes its multirate refinement.

    Attributes
    ----------
    swarm_rhs
        ``ss_swarm_rhs`` (:data:`~codegen.driver.SWARM_RHS`), bound with ctypes.
    """

    name = "compiled"

    def __init__(self, design: Design, extra_sources: Sequence[str] = ()) -> None:
        self.library: Library = compile_shared(generate_source(design, extra_sources), f"ss_{design.key}", openmp=True)
        path = self.library.loadable  # the checked file, not whatever the cache's path names now
        super().__init__(design, ca.external("ss_robot", path), ca.external("ss_pair", path))
        self._lib = ctypes.CDLL(path)
        self.swarm_rhs = SWARM_RHS.bind(self._lib)
        self._robot_batch = ROBOT_BATCH.bind(self._lib)
        self._pair_batch = PAIR_BATCH.bind(self._lib)
        self._where = np.zeros(2, dtype=np.int64)

    def robot_terms(self, t, X, V, H, rho, rhod, swarm):
        """:meth:`CasadiBackend.robot_terms` in one C loop (``ss_robot_batch``), same values."""
        N, n, p = X.shape[0], self.design.n, self.design.p
        given = {"t": _times(t, N), "x": X, "v": V, "thetahat": H, "rho": rho, "rhodot": rhod}
        given.update(alpha=swarm.alpha, theta=swarm.theta)
        shapes = {"t": (N,), "x": (N, n), "v": (N, n), "thetahat": (N, p), "rho": (N, n), "rhodot": (N, n)}
        shapes.update(alpha=(N,), theta=(N, p))
        ins = [np.ascontiguousarray(given[k], dtype=float) for k in shapes]
        for (k, shape), a in zip(shapes.items(), ins):
            if a.shape != shape:  # the C reads shape's worth of numbers
                raise ValueError(f"{k}: expected shape {shape}, got {a.shape}")
        outs = _batch_outputs(self.design.robot, N)
        ptrs = _addresses(outs)
        code = self._robot_batch(N, *(a.ctypes.data for a in ins), ctypes.addressof(ptrs), self._where.ctypes.data)
        if code:
            raise CodegenError(f"ss_robot: the compiled robot function failed for robot {int(self._where[0])}")
        out = dense_outputs(self.design.robot, outs, N)
        out["V"], out["Vdot"] = out["V"][:, 0], out["Vdot"][:, 0]
        return out

    def pair_terms(self, X, V, pi, pj):
        """:meth:`CasadiBackend.pair_terms` in one C loop (``ss_pair_batch``), same values."""
        P = len(pi)
        X, V = np.ascontiguousarray(X, dtype=float), np.ascontiguousarray(V, dtype=float)
        ii, jj = (np.ascontiguousarray(a, dtype=np.int64) for a in (pi, pj))
        n = self.design.n
        if X.ndim != 2 or X.shape[1] != n or V.shape != X.shape:
            raise ValueError(f"X, V: expected two arrays of shape (N, {n}), got {X.shape} and {V.shape}")
        if ii.shape != (P,) or jj.shape != (P,):
            raise ValueError(f"pairs: expected two index arrays of one length, got shapes {ii.shape} and {jj.shape}")
        if P and (min(ii.min(), jj.min()) < 0 or max(ii.max(), jj.max()) >= len(X)):
            raise ValueError(
                f"pairs: expected robot indices in [0, {len(X)}), got {min(ii.min(), jj.min())} to {max(ii.max(), jj.max())}"
            )
        outs = _batch_outputs(self.design.pair, P)
        ptrs = _addresses(outs)
        code = self._pair_batch(
            P, ii.ctypes.data, jj.ctypes.data, X.ctypes.data, V.ctypes.data, ctypes.addressof(ptrs), self._where.ctypes.data
        )
        if code:
            raise CodegenError(f"ss_pair: the compiled pair function failed for the pair {tuple(int(w) for w in self._where)}")
        out = dense_outputs(self.design.pair, outs, P)
        out["Q"] = out["Q"][:, 0]
        return out

    def c_function(self, signature: CSignature) -> Callable[..., int]:
        """The library's function ``signature.name`` (from ``extra_sources``), bound with ctypes.

        Raises
        ------
        CodegenError
            When the library does not hold it (it was built without that source).
        """
        return signature.bind(self._lib)


#: Each function's outputs (name, rows, nonzero rows or None when dense), by id: asking CasADi for
#: them costs more than the batched C call itself (0.3 ms of 0.5 ms for 100 robots of paper-ring).
_LAYOUTS: dict[int, tuple[ca.Function, list[tuple[str, int, np.ndarray | None]]]] = {}


def _layout(fn: ca.Function) -> list[tuple[str, int, np.ndarray | None]]:
    got = _LAYOUTS.get(id(fn))
    if got is None or got[0] is not fn:
        outs = []
        for q in range(fn.n_out()):
            sp = fn.sparsity_out(q)
            if sp.size2() != 1:
                raise CodegenError(
                    f"{fn.name()}: output {fn.name_out(q)}: expected a column vector, got {sp.size1()} x {sp.size2()}"
                )
            outs.append((fn.name_out(q), sp.size1(), None if sp.nnz() == sp.size1() else np.asarray(sp.row())))
        got = _LAYOUTS[id(fn)] = (fn, outs)
    return got[1]


def _batch_outputs(fn: ca.Function, count: int) -> list[np.ndarray]:
    """One (count, nonzeros) array per output of ``fn``: where a batched C call writes it."""
    return [np.zeros((count, rows if nz is None else nz.size)) for _, rows, nz in _layout(fn)]


def _addresses(arrays: list[np.ndarray]) -> ctypes.Array:
    return (ctypes.c_void_p * len(arrays))(*(a.ctypes.data for a in arrays))


def dense_outputs(fn: ca.Function, outs: list[np.ndarray], count: int) -> dict[str, np.ndarray]:
    """``fn``'s outputs by name, each (count, rows) dense: the column vectors' nonzeros put in their rows."""
    dense = {}
    for (name, rows, nz), a in zip(_layout(fn), outs):
        if nz is None:
            dense[name] = a
        else:
            d = np.zeros((count, rows))
            d[:, nz] = a
            dense[name] = d
    return dense


def make_backend(design: Design, name: str = "compiled", extra_c: Sequence[str] = ()) -> Backend:
    """A backend by name; ``compiled`` falls back to ``casadi`` (said once) without a compiler.

    ``extra_c`` is compiled into the library of a ``compiled`` backend
    (:class:`CompiledBackend`'s ``extra_sources``); the other backends ignore it.
    """
    if name not in BACKENDS:
        raise CodegenError(f"backend: expected one of {', '.join(BACKENDS)}, got {name!r}")
    if name == "compiled":
        if find_compiler() is None:
            warn_no_compiler()
            return CasadiBackend(design)
        return CompiledBackend(design, extra_c)
    if name == "casadi":
        return CasadiBackend(design)
    return NumpyBackend(design)
