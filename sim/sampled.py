"""Sampled control: the controller of a robot evaluated every 1/rate, u held between samples.

``simulation.control = "sampled"`` (or "auto" with ``[controller] rate``) runs the contract the
exported ``NAME_step`` runs on a robot, for every robot at once.  At each sample t_k = k dt,
dt = 1/rate:

1. each robot's neighbours are the K nearest others (``Loop.slots``) within r_N (equal distances
   by index), by the distance from its own current position to their data, which are
   ``neighbour_delay`` old: the latest control sample at or before t_k − delay (the initial
   state before t = 0);
2. (u, θ̂̇) is the controller (20)–(21) (the projected law with ``[robots] bounds``) from the
   robot's own x, ẋ, θ̂ and those neighbours (the backend's batched pair and robot calls over
   the ordered pairs: K-nearest lists are not symmetric);
3. u is saturated by :meth:`sim.loop.Loop.saturate`, then θ̂ ← clamp(θ̂ + dt θ̂̇, lo, hi);
4. u is held until t_{k+1} while every robot's plant M(x; θ) ẍ = u − C ẋ − D ẋ − g (true θ)
   is integrated.

The robots are decoupled while u is held, so the plant is one mapped CasADi function of all
robots: classical RK4, compiled when a C compiler is there, with substeps h chosen so that
h · λ_plant ≤ :data:`PLANT_STEP` (λ_plant: the largest |eigenvalue| of ∂(ẋ, ẍ)/∂(x, ẋ) at u
held, measured at every saved time; one substep at least).  An error-controlled DOPRI5 restarted
at every sample would choose its first step anew each time, and the compiled one
(:mod:`sim.dopri5`) integrates the closed loop, not a plant under a held force.

With the ``compiled`` backend the samples and the plant between two saved times are one call
of C (:mod:`sim.sampled_c`: 30–50 µs a sample of paper-ring's 100 robots at 4,049 Hz against
0.5–0.9 ms here); the loop here is the reference, and the path of the other backends.

States are saved on the output grid (a sample interval is split at a grid time); the saved θ̂
is the one held up to that time.  The run stops, status ``diverged``, when u or the state is
not finite, or ‖u‖ (before saturation) or an estimate leaves the exported step's sanity range
(``U_SANE``, ``THETA_SANE`` of :mod:`swarmshape.codegen.export`: where ``NAME_step`` returns −2), naming the time, the rate and the rate the design's fastest local rate λ needs
(:func:`~swarmshape.codegen.rate.control_rate`, λ dt < 2).  Per sample it records what
:class:`~sim.result.SampledRecord` holds.  V(t) ≤ V(0) (29) is proved for the continuous loop
only: a sampled run's certificate says so and does not apply.
"""

from __future__ import annotations

import ctypes
import math
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np
from scipy.spatial import cKDTree
from swarmshape.codegen.export import THETA_SANE, U_SANE
from swarmshape.codegen.functions import plant_function
from swarmshape.codegen.rate import control_rate

from swarmshape import codegen

from .certified import Certificate
from .csource import make_backend
from .diagnose import RunWarning, WarningKind, run_warnings
from .result import Result, SampledRecord, sample_series
from .sampled_c import CRun, make_sampled_backend, rk4_function
from .setup import FieldError, Setup, initial_state
from .sigint import HeldSigint
from .state import Status

#: h · λ_plant of one RK4 substep at most (RK4's error per step is about (h λ)⁵ / 120).
PLANT_STEP = 0.05
#: Relative rise of V over the control samples (from its lowest value so far) that is warned of.
SAMPLED_RISE = 1e-3


def simulate_sampled(setup: Setup, progress=None, *, whole_step: bool = True) -> Result:
    """Run ``setup`` under sampled control (module docstring); the :class:`Result` of :func:`sim.simulate`.

    ``whole_step``: with the ``compiled`` backend the samples run in C
    (:mod:`sim.sampled_c`), one call per saved time; False: the loop here, call by call (the reference).

    Raises
    ------
    FieldError
        No rate, or one sample longer than the duration.
    """
    wall0 = time.perf_counter()
    st, lp = setup.settings, setup.loop
    if lp.rate is None:
        raise FieldError("controller.rate: expected a rate (Hz) for simulation.control = 'sampled', got none")
    if lp.period > st.duration * (1 + 1e-12):
        raise FieldError(
            f"controller.rate: expected at least 1/simulation.duration = {1 / st.duration:g} Hz (one sample within "
            f"the run's {st.duration:g} s), got {lp.rate:g} Hz"
        )
    design = codegen.build(setup.controller, setup.gains)
    in_c = whole_step and st.backend == "compiled"
    backend = make_sampled_backend(design) if in_c else make_backend(design, st.backend)
    X, V, H, spacing = initial_state(setup)
    loop = _SampledLoop(setup, design, backend, X, V, in_c=in_c)
    interrupt = HeldSigint(second_passes=False)
    with interrupt:
        run = loop.run(X, V, H, _output_grid(st.duration, st.output_step), interrupt, progress)
    interrupt.second_passes = True
    result = _collect(setup, backend, loop, run, spacing, wall0)
    result.interrupted_at_end = interrupt.hit and result.status != Status.INTERRUPTED
    result.interrupt_signal = interrupt.signum if interrupt.hit else None
    return result


def _output_grid(duration: float, step: float) -> list[float]:
    """The saved times: 0, every ``step``, and the duration itself (as :func:`sim.simulate` saves)."""
    count = math.floor(duration / step + 1e-9)
    grid = [k * step for k in range(count + 1)]
    if grid[-1] < duration - 1e-12:
        grid.append(duration)
    return grid


class Plant:
    """The swarm's plant under a held u: one RK4 substep of every robot, one mapped CasADi call.

    ``step(X, V, U, theta, h)`` advances positions and velocities (N × n each) by h;
    ``substeps(X, V, U, theta, dt)`` is how many substeps an interval dt needs (:data:`PLANT_STEP`).
    ``compiled``: the mapped function as C called through ctypes (:class:`_CFunction`), 100 µs a
    substep of 100 robots against 1,250 µs on CasADi's virtual machine (this machine, shared).
    """

    def __init__(self, design: codegen.Design, count: int, compiled: bool) -> None:
        plant = plant_function(design)
        x, v, u, th = plant.sx_in()
        name = f"ss_plant_rk4_{count}"
        mapped = rk4_function(design).map(name, "serial", count, [4], [])  # h: one value for every robot
        self.step_c = _compiled(mapped, name, design.key) if compiled else None
        self.step_fn = mapped
        z = ca.vertcat(x, v)
        jac = ca.jacobian(ca.vertcat(v, plant(x, v, u, th)), z)
        self.jac_fn = ca.Function("ss_plant_jac", [x, v, u, th], [jac]).map(count, "serial")
        self.n, self.count = design.n, count

    def step(self, X, V, U, theta, h: float) -> tuple[np.ndarray, np.ndarray]:
        if self.step_c is None:
            x1, v1 = self.step_fn(X.T, V.T, U.T, theta.T, h)
            return np.asarray(x1).T, np.asarray(v1).T
        # (N, n) rows in C order are CasADi's n × N columns: no copies, no transposes
        x1, v1 = np.empty(X.shape), np.empty(V.shape)  # C order, whatever the order of X
        self.step_c([np.ascontiguousarray(a, dtype=float) for a in (X, V, U, theta)] + [np.array([h])], [x1, v1])
        return x1, v1

    def rate(self, X, V, U, theta) -> float:
        """λ_plant: the largest |eigenvalue| of ∂(ẋ, ẍ)/∂(x, ẋ) over the robots, 1/s."""
        m = 2 * self.n
        J = np.asarray(self.jac_fn(X.T, V.T, U.T, theta.T)).reshape(m, self.count, m).transpose(1, 0, 2)
        eig = np.abs(np.linalg.eigvals(J))
        return float(np.max(eig)) if np.all(np.isfinite(eig)) else math.inf

    def substeps(self, X, V, U, theta, dt: float) -> int:
        lam = self.rate(X, V, U, theta)
        return 1 if not math.isfinite(lam) else max(1, math.ceil(dt * lam / PLANT_STEP - 1e-12))


class _CFunction:
    """A CasADi function generated as C, compiled into the cache (:func:`codegen.cache.compile_shared`) and
    called through ctypes with its work arrays kept: ``call(inputs, outputs)`` on contiguous float arrays.

    ``casadi.external`` costs about 0.2 ms a call in conversions; this, a few µs.
    """

    def __init__(self, fn: ca.Function, lib: str, name: str) -> None:
        self.fn = ctypes.CDLL(lib)[name]
        self.fn.argtypes = [ctypes.c_void_p] * 4 + [ctypes.c_int]
        self.fn.restype = ctypes.c_int
        self.arg = (ctypes.c_void_p * max(1, fn.sz_arg()))()
        self.res = (ctypes.c_void_p * max(1, fn.sz_res()))()
        self.iw = np.zeros(max(1, fn.sz_iw()), dtype=np.int64)
        self.w = np.zeros(max(1, fn.sz_w()))
        self.name = name

    def __call__(self, inputs: list[np.ndarray], outputs: list[np.ndarray]) -> None:
        for k, a in enumerate(inputs):
            self.arg[k] = a.ctypes.data
        for k, a in enumerate(outputs):
            self.res[k] = a.ctypes.data
        if self.fn(self.arg, self.res, self.iw.ctypes.data, self.w.ctypes.data, 0):
            raise codegen.CodegenError(f"{self.name}: the compiled plant step failed")


def _compiled(fn: ca.Function, name: str, key: str) -> _CFunction | None:
    """``fn`` generated as C and compiled into the cache, or None without a compiler."""
    from swarmshape.codegen.cache import compile_shared, find_compiler

    if find_compiler() is None:
        return None
    gen = ca.CodeGenerator(f"{name}.c", {"with_header": False})
    gen.add(fn)
    return _CFunction(fn, compile_shared(gen.dump(), f"{name}_{key}").loadable, name)


@dataclass
class _Run:
    """What the sample loop saved and how it ended."""

    times: list[float]
    states: list[tuple[np.ndarray, np.ndarray, np.ndarray]]
    status: Status = Status.OK
    reason: str = "completed"
    t_end: float = 0.0
    wall_s: float = 0.0
    samples: int = 0
    substeps: int = 0


class _SampledLoop:
    """The controller of every robot at each sample, and the plant between samples (module docstring)."""

    def __init__(self, setup: Setup, design: codegen.Design, backend: codegen.Backend, X0, V0, in_c: bool = False) -> None:
        ctrl, gains, lp = setup.controller, setup.gains, setup.loop
        self.setup, self.design, self.backend = setup, design, backend
        self.N, self.n = X0.shape
        self.dt, self.rN = float(lp.period), float(gains.rN)
        self.K = int(lp.slots(gains.r, gains.rN, self.n))
        self.swarm = codegen.Swarm(np.asarray(setup.alphas), np.tile(ctrl.model.true_values, (self.N, 1)))
        names = [str(p) for p in ctrl.model.parameters]
        self.lo = np.array([ctrl.bounds.get(k, (-math.inf, math.inf))[0] for k in names])
        self.hi = np.array([ctrl.bounds.get(k, (-math.inf, math.inf))[1] for k in names])
        self.half = 0.5 * gains.gamma * gains.kp
        # the neighbours' data: the sample `lag` samples back, the initial state before t = 0
        self.lag = math.ceil(lp.neighbour_delay / self.dt - 1e-9) if lp.neighbour_delay > 0 else 0
        self.history = [(X0.copy(), V0.copy())] * (self.lag + 1)
        in_c = in_c and isinstance(backend, codegen.CompiledBackend)
        self.plant = Plant(design, self.N, isinstance(backend, codegen.CompiledBackend) and not in_c)
        total = max(1, math.ceil(setup.settings.duration / self.dt - 1e-9))
        self.record = SampledRecord.empty(
            rate=float(lp.rate), slots=self.K, delay=float(lp.neighbour_delay), max_force=lp.max_force,
            parameters=tuple(names), samples=total, robots=self.N,
        )  # fmt: skip
        self.names = tuple(str(k) for k in names)
        self.c_run = CRun(self, backend, U_SANE, THETA_SANE) if in_c else None

    def neighbours(self, X: np.ndarray, Xd: np.ndarray) -> tuple[np.ndarray, np.ndarray, int, int]:
        """Ordered pairs (i, j): the K nearest others within r_N of each x_i among the data Xd;
        the robots with more candidates than slots, and the most candidates one robot had.

        Current data: every pair within r_N from one KD-tree pass (symmetric), sorted by distance only
        where some robot has more than K (paper-ring, 100 robots: 0.25 ms against 1.0 ms for each
        robot's K + 2 nearest, back to back on this shared machine).  Delayed data: each robot's K + 2 nearest data points within r_N (itself
        among them, possibly: its delayed data are not where it is) and a count where they overflow.
        """
        if self.lag:
            return self._nearest_data(X, Xd)
        pairs = cKDTree(X).query_pairs(self.rN, output_type="ndarray")
        pi = np.concatenate([pairs[:, 0], pairs[:, 1]]).astype(np.int64)
        pj = np.concatenate([pairs[:, 1], pairs[:, 0]]).astype(np.int64)
        count = np.bincount(pi, minlength=self.N)
        most = int(count.max()) if count.size else 0
        if most <= self.K:
            return pi, pj, 0, most
        order = np.lexsort((pj, np.linalg.norm(X[pi] - X[pj], axis=1), pi))  # by robot, nearest first, ties by index
        pi, pj = pi[order], pj[order]
        rank = np.arange(pi.size) - np.repeat(np.cumsum(count) - count, count)
        keep = rank < self.K
        return pi[keep], pj[keep], int(np.count_nonzero(count > self.K)), most

    def _nearest_data(self, X: np.ndarray, Xd: np.ndarray) -> tuple[np.ndarray, np.ndarray, int, int]:
        N, K = self.N, self.K
        tree = cKDTree(Xd)
        d, idx = tree.query(X, k=min(K + 2, N + 1), distance_upper_bound=self.rN)
        idx, d = idx.reshape(N, -1), d.reshape(N, -1)
        order = np.lexsort((idx, d), axis=1)  # nearest first, ties by index
        idx, d = np.take_along_axis(idx, order, axis=1), np.take_along_axis(d, order, axis=1)
        valid = (idx < N) & (idx != np.arange(N)[:, None]) & (d < self.rN)
        count = valid.sum(axis=1)
        keep = valid & (np.cumsum(valid, axis=1) <= K)
        rows = np.broadcast_to(np.arange(N)[:, None], idx.shape)
        over = np.flatnonzero(count > K)
        most = int(count.max()) if N else 0
        if over.size:  # how many there were, beyond the K + 2 asked for
            inside = tree.query_ball_point(X[over], self.rN * (1 - 1e-15), return_length=True)
            own = np.linalg.norm(X[over] - Xd[over], axis=1) < self.rN
            most = int(np.max(np.asarray(inside) - own))
        return rows[keep].astype(np.int64), idx[keep].astype(np.int64), int(over.size), most

    def control(self, t: float, X, V, H) -> dict[str, np.ndarray | float | int]:
        """The controller of every robot at t (module docstring, steps 1–3)."""
        Xd, Vd = self.history[0]
        pi, pj, over, most = self.neighbours(X, Xd)
        if self.lag:  # neighbours' data from the stacked rows N.. (robot i's own state is current)
            pt = self.backend.pair_terms(np.vstack([X, Xd]), np.vstack([V, Vd]), pi, pj + self.N)
        else:
            pt = self.backend.pair_terms(X, V, pi, pj)
        both = _scatter(pi, np.hstack([pt["force"], pt["force_dot"]]), self.N)
        rho, rhod = both[:, : self.n], both[:, self.n :]
        out = self.backend.robot_terms(t, X, V, H, rho, rhod, self.swarm)
        u_req = out["u"]
        u, saturated = self.setup.loop.saturate(u_req)
        norms = (np.sqrt(np.einsum("ij,ij->i", u_req, u_req)), np.sqrt(np.einsum("ij,ij->i", u, u)))
        H_new = np.clip(H + self.dt * out["thetahat_dot"], self.lo, self.hi)
        lyap = float(np.sum(out["V"]) + self.half * np.sum(pt["Q"]))
        return {
            "u_req": u_req, "u": u, "norms": norms, "saturated": saturated, "H": H_new, "over": over, "most": most,
            "V": lyap,
        }  # fmt: skip

    def run(self, X, V, H, grid: list[float], interrupt: HeldSigint, progress) -> _Run:
        """Samples from t = 0 to the duration, saving on ``grid``, until the end or a stop."""
        out = _Run(times=[0.0], states=[(X.copy(), V.copy(), H.copy())])
        t0 = time.perf_counter()
        if self.c_run is not None:
            samples = self.c_run.run(X, V, H, grid, interrupt, progress, out)
            out.t_end = out.t_end if out.status == Status.DIVERGED else out.times[-1]
            out.wall_s, out.samples = time.perf_counter() - t0, samples
            self.record.trim(samples)
            return out
        T_end, dt, rec = grid[-1], self.dt, self.record
        g, k, t = 1, 0, 0.0
        substeps, recheck = 1, True
        while t < T_end - 1e-12 * max(1.0, T_end):
            c = self.control(t, X, V, H)
            stop = self.check(t, X, V, c)
            rec.note(k, t, c)
            if stop:
                out.status, out.reason, out.t_end, k = Status.DIVERGED, stop, t, k + 1  # this sample is noted
                break
            if recheck:  # the plant's rate, measured at the start and after each saved time
                substeps, recheck = self.plant.substeps(X, V, c["u"], self.swarm.theta, dt), False
            t_next = min((k + 1) * dt, T_end)
            while g < len(grid) and grid[g] <= t_next + 1e-12 * max(1.0, t_next):
                X, V = self.advance(X, V, c["u"], grid[g] - t, substeps, out)
                t, recheck = grid[g], True
                out.times.append(t)
                out.states.append((X.copy(), V.copy(), c["H"].copy()))  # the θ̂ held up to t
                g += 1
                if progress is not None:
                    progress(t)
            X, V = self.advance(X, V, c["u"], t_next - t, substeps, out)
            H, t, k = c["H"], t_next, k + 1
            self.history = [*self.history[1:], (X, V)]
            if not (np.all(np.isfinite(X)) and np.all(np.isfinite(V))):  # the last interval has no next sample
                out.status, out.reason, out.t_end = Status.DIVERGED, self.diverged(t, "the state is not finite"), t
                break
            if interrupt.hit:
                out.status, out.reason = Status.INTERRUPTED, f"interrupted ({interrupt.name}) at t = {t:.6g} s"
                break
        out.t_end = out.t_end if out.status == Status.DIVERGED else out.times[-1]
        out.wall_s, out.samples = time.perf_counter() - t0, k
        rec.trim(out.samples)
        return out

    def advance(self, X, V, U, span: float, substeps: int, out: _Run) -> tuple[np.ndarray, np.ndarray]:
        """X, V after ``span`` s of the plant under the held U (nothing for a span of rounding)."""
        if span <= 1e-12 * self.dt:
            return X, V
        m = max(1, math.ceil(substeps * span / self.dt - 1e-9))
        for _ in range(m):
            X, V = self.plant.step(X, V, U, self.swarm.theta, span / m)
        out.substeps += m
        return X, V

    def check(self, t: float, X, V, c: dict) -> str:
        """Why the run must stop at this sample ('' when it goes on): what makes the exported ``NAME_step``
        return −2 — u or θ̂ not finite, ‖u‖ before saturation beyond ``U_SANE`` or an updated |θ̂_k| beyond
        ``THETA_SANE`` (:mod:`swarmshape.codegen.export`'s defaults) — or a state that is not finite."""
        norm = c["norms"][0]
        if not (np.all(np.isfinite(X)) and np.all(np.isfinite(V))):
            return self.diverged(t, "the state is not finite")
        if not np.all(np.isfinite(norm)):
            return self.diverged(t, f"u of robot {int(np.flatnonzero(~np.isfinite(norm))[0]) + 1} is not finite")
        worst = int(np.argmax(norm))
        if norm[worst] > U_SANE:
            return self.diverged(t, f"|u| = {norm[worst]:.3g} N on robot {worst + 1}, beyond the sanity range {U_SANE:g} N")
        H = c["H"]
        bad = ~np.isfinite(H) | (np.abs(H) > THETA_SANE)
        if np.any(bad):
            i, k = np.argwhere(bad)[0]
            return self.diverged(
                t, f"the estimate {self.names[k]} of robot {i + 1} = {H[i, k]:.3g}, beyond the sanity range {THETA_SANE:g}"
            )
        return ""

    def diverged(self, t: float, what: str) -> str:
        """The stop's reason: what happened, at which rate, and the rate the design's λ needs."""
        rate = float(self.setup.loop.rate)
        said = f"diverged at t = {t:.3g} s: {what} at {rate:g} Hz"
        try:
            lam = control_rate(self.design, self.K).fastest
        except (RuntimeError, ValueError, ArithmeticError, np.linalg.LinAlgError):
            return said
        need = lam / 2
        where = "the boundary estimate of the loop's fastest local rate (the export header's)"
        if rate < need:
            return (
                f"{said}; {where} λ ≈ {lam:.3g} 1/s needs ≥ {need:.3g} Hz (λ dt < 2); verify's control_rate "
                "measures λ over the run"
            )
        return (
            f"{said}, above the {need:.3g} Hz that {where} λ ≈ {lam:.3g} 1/s needs (λ dt < 2): estimates far from θ "
            "and starts outside make the loop faster (docs/theory.md §9); verify's control_rate measures λ over the run"
        )


def _scatter(index: np.ndarray, values: np.ndarray, N: int) -> np.ndarray:
    """Σ over pairs of ``values`` grouped by ``index``: (P, m) -> (N, m), in one ``bincount`` (each sum in pair order)."""
    m = values.shape[1]
    flat = (index[:, None] * m + np.arange(m)).ravel()
    return np.bincount(flat, weights=values.ravel(), minlength=N * m).reshape(N, m)


def _collect(setup: Setup, backend: codegen.Backend, loop: _SampledLoop, run: _Run, spacing: float, wall0: float) -> Result:
    """The saved samples, their metrics (as :func:`sim.simulate` computes them) and the sampled record."""
    times = np.array(run.times)
    X, V, H = (np.stack([s[q] for s in run.states]) for q in range(3))
    series = sample_series(backend, loop.swarm, setup.gains, times, X, V, H)
    series.pop("max_s")
    V0 = float(series["lyapunov"][0])
    certified = Certificate(
        lyapunov_initial=V0, applies=False,
        reason="sampled control: V(t) ≤ V(0) (29) is proved for the continuous loop, not with u held between samples",
    )  # fmt: skip
    found = run_warnings(
        controller=setup.controller, gains=setup.gains, times=times, X=X, H=H, min_distance=series["min_distance"],
        completed=run.status == Status.OK, spacing=spacing,
    )  # fmt: skip
    rec = loop.record
    sampled = [saturation_warning(rec, setup.count), slots_warning(rec), sampled_rise_warning(rec)]
    return Result(
        name=setup.name, status=run.status, reason=run.reason, t_end=run.t_end, times=times, X=X, V=V, H=H, **series,
        placement_spacing=spacing, rhs_evaluations=run.samples, steps=run.substeps, rebuilds=run.samples,
        list_radius=loop.rN, integration_wall_s=run.wall_s, total_wall_s=time.perf_counter() - wall0,
        controller=setup.controller, gains=setup.gains, method="rk4",
        warnings=found + tuple(w for w in sampled if w is not None), certified=certified, sampled=rec,
    )  # fmt: skip


def saturation_warning(rec: SampledRecord, robots: int) -> RunWarning | None:
    """The share of robot-time u was saturated, how many robots, and from when until when."""
    hit = np.flatnonzero(rec.saturated > 0)
    if not hit.size:
        return None
    dt, most = rec.period, int(np.argmax(rec.robot_saturated))
    return RunWarning(
        kind=WarningKind.SATURATED,
        message=(
            f"u was saturated to max_force = {_force_text(rec.max_force)} N in {100 * rec.saturated_share:.3g} % of "
            f"robot-time: {int(np.count_nonzero(rec.robot_saturated))} of {robots} robots, from t = {rec.times[hit[0]]:g} s "
            f"until t = {rec.times[hit[-1]] + dt:.4g} s (robot {most + 1} the longest, "
            f"{rec.robot_saturated[most] * dt:.4g} s; at most {int(rec.saturated.max())} robots at once); "
            "(29) is not claimed while u is saturated"
        ),
    )


def _force_text(max_force) -> str:
    return ", ".join(f"{f:g}" for f in np.atleast_1d(np.asarray(max_force, dtype=float)))


def slots_warning(rec: SampledRecord) -> RunWarning | None:
    """Samples at which some robot had more neighbours within r_N than slots K (the K nearest were used)."""
    hit = np.flatnonzero(rec.overflowed > 0)
    if not hit.size:
        return None
    k = int(np.argmax(rec.candidates))
    return RunWarning(
        kind=WarningKind.SLOTS_OVERFLOW,
        message=(
            f"robots had more neighbours within r_N than the K = {rec.slots} slots at {hit.size} of {rec.times.size} "
            f"samples (t = {rec.times[hit[0]]:g} to {rec.times[hit[-1]]:g} s, up to {int(rec.overflowed.max())} robots "
            f"at once), the most {int(rec.candidates[k])} (t = {rec.times[k]:g} s): the K nearest were used "
            "(controller.neighbours)"
        ),
    )


def sampled_rise_warning(rec: SampledRecord) -> RunWarning | None:
    """V rising over the control samples: its largest rise above its lowest value so far."""
    V = rec.lyapunov
    if V.size < 2 or not np.all(np.isfinite(V)):
        return None
    low = np.minimum.accumulate(V)
    with np.errstate(divide="ignore", invalid="ignore"):
        rise = np.where(np.abs(low) > 0, (V - low) / np.abs(low), 0.0)
    k = int(np.argmax(rise))
    if not rise[k] > SAMPLED_RISE:
        return None
    j = int(np.flatnonzero(V[: k + 1] == low[k])[-1])
    return RunWarning(
        kind=WarningKind.SAMPLED_RISE,
        message=(
            f"V rose by {100 * rise[k]:.3g} % from t = {rec.times[j]:g} to {rec.times[k]:g} s (from {V[j]:.4g} to "
            f"{V[k]:.4g}) at the control samples, {rec.rate:g} Hz: V̇ ≤ 0 (29) holds for the continuous loop, not with "
            "u held between samples or saturated (a higher controller.rate, or slower gains)"
        ),
    )
