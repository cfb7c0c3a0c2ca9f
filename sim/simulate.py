"""Simulate a swarm under the region-based shape controller (Sections 4–5, model (1)).

The closed loop is stiff while robots are outside the region or θ̂ is far from θ
(docs/theory.md §9), so it is integrated with error control: Hairer's DOPRI5 (the whole
step in C, :mod:`sim.dopri5`, or through ``scipy.integrate.ode``), the Runge–Kutta–Chebyshev
method for stiff stretches with a real spectrum (:mod:`sim.rkc`), or the multirate
Dormand–Prince scheme of :mod:`sim.multirate` (``Settings.method``; the default "auto"
takes multirate from 1,000 robots and below that DOPRI5 handing stiff stretches to RKC),
calling the compiled whole-swarm right-hand side, whose
neighbour list is rebuilt whenever it could stop being exact (:mod:`sim.neighbours`).
States are saved on a fixed output grid.  A run that cannot go on stops and says why:
a non-finite right-hand side or a collapsed step is ``diverged``, an exhausted step
budget is ``failed``, a SIGINT or SIGTERM is ``interrupted``; the samples saved up to the stop are kept.
With ``simulation.control = "sampled"`` (:attr:`Setup.control`) :func:`simulate` hands the run to
:func:`sim.sampled.simulate_sampled`: the controller every 1/rate with u held between samples.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from swarmshape.codegen import CStatus

from swarmshape import codegen

from .certified import certify_or_say_why
from .collapse import collapse_reason
from .csource import make_backend
from .diagnose import distance_outside, run_warnings
from .dopri5 import CompiledDopri5, available_threads
from .multirate import CompiledMultirate, MultirateDopri5
from .neighbours import NeighbourList, spatial_order
from .result import Result, sample_metrics, sample_series
from .rhs import FlatRHS, failure_message, robot_number
from .rkc import AutoStepper, CompiledRKC
from .sampled import simulate_sampled
from .setup import AUTO_MULTIRATE, FieldError, Settings, Setup, initial_state, list_radius
from .sigint import HeldSigint
from .state import FLOOR_ATTEMPTS, StateLayout, Status


def simulate(setup: Setup, progress: Callable[[float], None] | None = None, vdot_integral: bool = False) -> Result:
    """Integrate the closed loop (1), (20), (21) of every robot from t = 0 to the duration.

    Parameters
    ----------
    setup
        Design, swarm and settings (``Scenario.setup()`` builds one from a scenario).
    progress
        Called with the simulated time after every saved sample.
    vdot_integral
        Also integrate q̇ = V̇ (29), the closed form summed over robots, as one more
        state under the same error control, so that V(t) − V(0) can be compared with
        q(t) at every saved time (``Result.vdot_integral``) however fast V changes.
        This always uses DOPRI5: q sums over all robots, so it cannot be refined
        robot by robot.

    Returns
    -------
    Result
        Saved samples and metrics; ``status`` says whether the run completed.
    """
    if setup.control == "sampled":
        if vdot_integral:
            raise FieldError(
                "vdot_integral: the V̇ quadrature integrates the continuous loop (29), got simulation.control = 'sampled'"
            )
        return simulate_sampled(setup, progress)
    wall0 = time.perf_counter()
    st = setup.settings
    if st.method == "rkc" and st.backend != "compiled":
        raise FieldError(
            f"simulation.method: 'rkc' runs on simulation.backend = 'compiled' only (its step is generated C), "
            f"got backend {st.backend!r}"
        )
    problem = _build_problem(setup, vdot_integral)
    method = choose_method(st, setup.count, vdot_integral)
    compiled = isinstance(problem.backend, codegen.CompiledBackend)
    if method == "rkc" and not compiled:  # "compiled" asked, but without a C compiler the CasADi VM runs
        raise FieldError(
            "simulation.method: 'rkc' needs the compiled backend (its step is generated C), and no C compiler was "
            "found: got the CasADi VM; choose 'auto' or 'dopri5'"
        )
    if method in ("dopri5", "dopri5+rkc") and not compiled:
        method = "dopri5-scipy"  # the whole step in C needs the compiled backend: scipy's dopri5 runs, and is recorded
    fault, steps, interrupt = _Fault(), _Steps(), HeldSigint(second_passes=False)
    with interrupt:
        result = _run(setup, problem, method, st, fault, steps, interrupt, progress, vdot_integral, wall0)
    # a SIGINT after the last step: the run is whole and kept, and says the SIGINT came
    result.interrupted_at_end = interrupt.hit and result.status != Status.INTERRUPTED
    result.interrupt_signal = interrupt.signum if interrupt.hit else None
    return result


def _run(setup, problem, method, st, fault, steps, interrupt, progress, vdot_integral, wall0) -> Result:
    """The integration by ``method`` and the run's metrics (:func:`simulate`'s body, under its SIGINT hold)."""
    if method in ("dopri5", "dopri5+rkc", "rkc"):
        stepper = {"dopri5": CompiledDopri5, "rkc": CompiledRKC, "dopri5+rkc": AutoStepper}[method]
        solver = stepper(
            problem.flat, rtol=st.rtol, atol=st.atol, min_step=st.min_step, max_steps=st.max_steps, duration=st.duration,
            threads=st.threads or available_threads(), quadrature=vdot_integral, q_unit=problem.q_unit,
            parallel_from=st.parallel_from,
        ).set_initial_value(problem.y0, 0.0)  # fmt: skip
        integration = _integrate_compiled(solver, _output_grid(st), steps, fault, interrupt, problem, st, progress)
        if method == "dopri5+rkc" and not solver.switches:
            method = "dopri5"  # never stiff: DOPRI5's run, bit for bit, and recorded so
    elif method == "multirate" and isinstance(problem.backend, codegen.CompiledBackend):
        solver = CompiledMultirate(
            problem.flat, r=setup.gains.r, rtol=st.rtol, atol=st.atol, min_step=st.min_step, max_steps=st.max_steps,
            threads=st.threads or available_threads(), parallel_from=st.parallel_from,
        ).set_initial_value(problem.y0, 0.0)  # fmt: skip
        integration = _integrate_compiled(solver, _output_grid(st), steps, fault, interrupt, problem, st, progress)
    else:
        solver = _make_solver(method, _make_rhs(problem, fault, vdot_integral), problem.flat, setup.gains.r, st)
        solver.set_solout(_make_solout(steps, fault, interrupt, st, floor=method == "dopri5-scipy"))
        solver.set_initial_value(problem.y0, 0.0)
        integration = _integrate(solver, problem.y0, _output_grid(st), steps, fault, st, progress, problem.flat)
    interrupt.second_passes = True  # the integration has ended: a second SIGINT goes through
    budget = steps.status == Status.FAILED and steps.reason.startswith(BUDGET_SPENT)
    if (steps.status == Status.DIVERGED or budget) and not fault.hit:
        steps.reason = _explain_collapse(steps.reason, problem, setup, solver)
        if budget:  # a budget spent in tiny steps is a collapse that the budget stopped first
            steps.reason += f"; or a larger simulation.max_steps (now {int(st.max_steps)})"
    return _collect(setup, problem, integration, steps, method, solver, wall0, vdot_integral)


def choose_method(settings: Settings, count: int, vdot_integral: bool = False) -> str:
    """The integrator of a run: ``settings.method``, with "auto" the multirate scheme from
    :data:`AUTO_MULTIRATE` robots and below them DOPRI5 handing stiff stretches to RKC
    ("dopri5+rkc", :class:`sim.rkc.AutoStepper`), and always DOPRI5 for the V̇ quadrature
    (see :func:`simulate`)."""
    if vdot_integral:
        return "dopri5"
    if settings.method != "auto":
        return settings.method
    return "multirate" if count >= AUTO_MULTIRATE else "dopri5+rkc"


def _output_grid(settings: Settings) -> list[float]:
    """The saved times: 0, every ``output_step``, and the duration itself."""
    count = math.floor(settings.duration / settings.output_step + 1e-9)
    grid = [k * settings.output_step for k in range(count + 1)]
    if grid[-1] < settings.duration - 1e-12:
        grid.append(settings.duration)
    return grid


@dataclass
class _Problem:
    """A run's compiled right-hand side and initial state, in the order it is integrated."""

    backend: codegen.Backend
    swarm: codegen.Swarm
    flat: FlatRHS
    layout: StateLayout
    perm: np.ndarray  # robot k of the integration is robot perm[k] of the caller
    y0: np.ndarray  # [X, V, H] and, with the V̇ quadrature, q = 0
    spacing: float  # the spacing the initial placement reached
    q_unit: float  # the unit of q: V(0) (or 1)


def _flat_rhs(setup: Setup, backend: codegen.Backend, alpha: np.ndarray) -> FlatRHS:
    """The swarm right-hand side over an exact neighbour list, reused while every robot stays within its margin."""
    swarm = codegen.Swarm(alpha, np.tile(setup.controller.model.true_values, (setup.count, 1)))
    c_step = isinstance(backend, codegen.CompiledBackend) and setup.settings.method not in ("dopri5-scipy", "rosenbrock")
    nl = NeighbourList(setup.gains.r, list_radius(setup.gains, setup.settings, setup.count, c_step))
    return FlatRHS(backend, swarm, nl, nl.max_displacement, symmetric=True)


def swarm_rhs(setup: Setup) -> tuple[FlatRHS, np.ndarray]:
    """The compiled right-hand side of ``setup``'s closed loop (1), (20), (21) and its y(0) = [X, V, H].

    In the setup's own robot order (:func:`simulate` integrates in Morton order of the
    initial cells instead), with the setup's initial placement; for benchmarks and for
    integrators tested outside :func:`simulate`.
    """
    X0, V0, H0, _ = initial_state(setup)
    flat = _flat_rhs(setup, make_backend(codegen.build(setup.controller, setup.gains)), np.asarray(setup.alphas))
    return flat, flat.layout.join(X0, V0, H0)


def _build_problem(setup: Setup, vdot_integral: bool) -> _Problem:
    """The backend, the neighbour list, the swarm right-hand side and y(0)."""
    ctrl, gains, N = setup.controller, setup.gains, setup.count
    design = codegen.build(ctrl, gains)
    backend = make_backend(design, setup.settings.backend)
    X0, V0, H0, spacing = initial_state(setup)
    # Robots are integrated in Morton order of their initial cells (memory locality of
    # neighbours); the results are put back in the caller's order in _collect.
    perm = spatial_order(X0, gains.rN)
    X0, V0, H0 = X0[perm], V0[perm], H0[perm]
    flat = _flat_rhs(setup, backend, setup.alphas[perm])
    flat.labels = perm
    swarm = flat.swarm
    layout = StateLayout(N=N, n=ctrl.dimension, p=len(ctrl.model.parameters))
    y0 = np.concatenate([layout.join(X0, V0, H0), [0.0] if vdot_integral else []])
    # q is integrated in units of V(0): V̇ can start at 10^12 and more (robots metres
    # outside), which in absolute units would make DOPRI5's first step collapse.
    q_unit = max(abs(sample_metrics(backend, swarm, gains, 0.0, X0, V0, H0)["V"]), 1.0) if vdot_integral else 1.0
    return _Problem(backend=backend, swarm=swarm, flat=flat, layout=layout, perm=perm, y0=y0, spacing=spacing, q_unit=q_unit)


@dataclass
class _Fault:
    """What went wrong inside the right-hand side.  An exception must not cross the Fortran
    integrator: it is recorded here and the run stops at the next step boundary (solout)."""

    t: float | None = None  # when the right-hand side first was not finite
    what: str = "non-finite right-hand side"
    error: str | None = None  # the exception the right-hand side raised

    @property
    def hit(self) -> bool:
        return self.t is not None or self.error is not None


def _rhs_failure_reason(flat: FlatRHS) -> str:
    """What a non-finite right-hand side says about its cause, robots as :func:`sim.rhs.robot_number` says them."""
    if flat.nonfinite_robot is not None:
        return f"objective values of robot {robot_number(flat.nonfinite_robot, flat.labels)} not finite"
    if flat.nonfinite_pair is not None:
        i, j = sorted(robot_number(k, flat.labels) for k in flat.nonfinite_pair)
        return f"pair force of robots {i} and {j} not finite"
    return "non-finite right-hand side"


def _make_rhs(problem: _Problem, fault: _Fault, vdot_integral: bool) -> Callable[[float, np.ndarray], np.ndarray]:
    """dy/dt of the flat state (and of q), which never raises: a failure goes to ``fault``."""
    flat, size, q_unit = problem.flat, problem.layout.size, problem.q_unit

    def f(t: float, y: np.ndarray) -> np.ndarray:
        try:
            dy = flat(t, y[:size])
            if vdot_integral:
                dy = np.append(dy, flat.vdot / q_unit)
        except Exception as exc:  # noqa: BLE001
            fault.error = fault.error or f"{type(exc).__name__}: {exc}"
            return np.zeros_like(y)
        if not np.all(np.isfinite(dy)):
            if fault.t is None:
                fault.t = t
                fault.what = _rhs_failure_reason(flat)
            return np.zeros_like(dy)  # the run stops at the next step boundary
        return dy

    return f


@dataclass
class _Steps:
    """The accepted steps and, once the run must stop, its status and reason."""

    count: int = 0
    last_t: float = 0.0
    target: float = 0.0  # the output time being integrated to
    below_floor: int = 0  # accepted steps below simulation.min_step in a row (scipy's dopri5)
    below_floor_total: int = 0  # and in all
    status: Status = Status.OK
    reason: str = ""

    def stop(self, status: Status, reason: str) -> int:
        """Record why the run stops; -1, the integrator's "stop" from solout."""
        self.status, self.reason = status, reason
        return -1


def _make_solout(
    steps: _Steps, fault: _Fault, interrupt: HeldSigint, st: Settings, floor: bool = False
) -> Callable[[float, np.ndarray], int]:
    """The integrator's per-step callback: counts steps and stops the run when it must.

    ``floor`` (scipy's dopri5, whose rejected attempts are not seen here): the run stops when
    :data:`sim.state.FLOOR_ATTEMPTS` accepted steps in a row were below ``min_step``, as the
    other methods do with their attempts (the multirate scheme and the Rosenbrock method
    check their own, :meth:`sim.onestep.OdeStepper._floor`).
    """

    def solout(t: float, y: np.ndarray) -> int:
        h = t - steps.last_t
        steps.last_t = t
        if h <= 0.0:  # dopri5 reports the starting point of every integrate() call
            return 0
        steps.count += 1
        if fault.error is not None:
            return steps.stop(Status.FAILED, f"right-hand side failed at t = {t:.6g} s: {fault.error}")
        if fault.t is not None:
            return steps.stop(Status.DIVERGED, f"{fault.what} at t = {fault.t:.6g} s")
        if interrupt.hit:
            return steps.stop(Status.INTERRUPTED, f"interrupted ({interrupt.name}) at t = {t:.6g} s")
        if steps.count > st.max_steps:
            return steps.stop(Status.FAILED, f"{BUDGET_SPENT}: {st.max_steps} steps by t = {t:.6g} s")
        if not floor:
            return 0
        # A step cut short to land on an output time is not a collapse of the step size.
        if h < st.min_step and abs(t - steps.target) > 1e-12 * max(1.0, abs(t)):
            steps.below_floor += 1
            steps.below_floor_total += 1
            if steps.below_floor >= FLOOR_ATTEMPTS:
                return steps.stop(Status.DIVERGED, _floor_reason(st.min_step, t, "accepted steps"))
        elif h >= st.min_step:
            steps.below_floor = 0
        return 0

    return solout


def _make_solver(method: str, f: Callable, flat: FlatRHS, r: float, st: Settings):
    """Hairer's DOPRI5 through scipy, the multirate scheme or the Rosenbrock-W method (same interface).

    The Rosenbrock method and scipy's integrators are imported here, not with the module:
    the compiled methods of a run need neither (importing scipy.integrate and scipy.sparse's
    solvers takes 0.2 s of the command's start).
    """
    if method == "rosenbrock":
        from .rosenbrock import Rosenbrock

        return Rosenbrock(f, flat, st.rtol, st.atol, st.min_step, max_steps=st.max_steps)
    if method == "multirate":
        return MultirateDopri5(f, flat, r, st.rtol, st.atol, st.min_step, max_steps=st.max_steps)
    from scipy.integrate import ode

    return ode(f).set_integrator("dopri5", rtol=st.rtol, atol=st.atol, nsteps=2**31 - 1)


@dataclass
class _Integration:
    """The saved samples of a run and how long integrating them took."""

    times: list[float]
    states: list[np.ndarray]
    t_end: float = 0.0
    wall_s: float = 0.0
    stiff_restarts: int = 0
    below_floor: int = 0  # step attempts below min_step (whole-step DOPRI5, RKC; scipy's dopri5: accepted steps)
    evaluations: list[int] = field(default_factory=list)  # RHS evaluations so far, at each saved sample


def _integrate(
    solver, y0: np.ndarray, grid: list[float], steps: _Steps, fault: _Fault, st: Settings, progress, flat: FlatRHS
) -> _Integration:
    """Integrate from one output time to the next, saving each, until the end or a stop."""
    out = _Integration(times=[0.0], states=[y0.copy()], evaluations=[flat.evaluations])
    for T in grid[1:]:
        steps.target = T
        t0 = time.perf_counter()
        y, code = _integrate_to(solver, T, steps, fault, out)
        out.wall_s += time.perf_counter() - t0
        if steps.status != Status.OK:
            out.t_end = float(solver.t)
            break
        if code < 0 or not solver.successful():
            steps.stop(*_integrator_stopped(code, solver, fault, st))
            out.t_end = float(solver.t)
            break
        if not np.all(np.isfinite(y)):
            steps.stop(Status.DIVERGED, f"non-finite state at t = {T:.6g} s")
            out.t_end = T
            break
        out.times.append(T)
        out.states.append(y.copy())
        out.evaluations.append(flat.evaluations)
        out.t_end = T
        if progress is not None:
            progress(T)
    out.below_floor = getattr(solver, "floor_steps", steps.below_floor_total)  # scipy's: accepted steps, solout's
    return out


def _integrate_compiled(
    solver: CompiledDopri5, grid: list[float], steps: _Steps, fault: _Fault, interrupt: HeldSigint, problem: _Problem,
    st: Settings, progress,
) -> _Integration:  # fmt: skip
    """:func:`_integrate` for :class:`sim.dopri5.CompiledDopri5` and :class:`sim.multirate.CompiledMultirate`: one C call per output time."""
    out = _Integration(times=[0.0], states=[solver.y.copy()], evaluations=[problem.flat.evaluations])
    for T in grid[1:]:
        t0 = time.perf_counter()
        code = solver.advance(T)
        while code == CStatus.PAUSE and not interrupt.hit:
            code = solver.advance(T)
        out.wall_s += time.perf_counter() - t0
        steps.count = solver.accepted
        out.stiff_restarts = solver.stiff
        out.below_floor = solver.floor_steps
        if code != CStatus.OK:
            steps.stop(*_compiled_stopped(code, solver, fault, problem, st, interrupt.name))
            out.t_end = solver.t
            break
        if not np.all(np.isfinite(solver.y_out)):
            steps.stop(Status.DIVERGED, f"non-finite state at t = {T:.6g} s")
            out.t_end = T
            break
        out.times.append(T)
        out.states.append(solver.y_out.copy())
        out.evaluations.append(problem.flat.evaluations)
        out.t_end = T
        if progress is not None:
            progress(T)
        if interrupt.hit:  # a SIGINT during a call that reached its sample: stop here, the sample kept
            steps.stop(Status.INTERRUPTED, f"interrupted ({interrupt.name}) at t = {T:.6g} s")
            break
    return out


def _compiled_stopped(
    code: int, solver: CompiledDopri5, fault: _Fault, problem: _Problem, st: Settings, interrupt: str = "SIGINT"
) -> tuple[Status, str]:
    """Status and reason of a compiled DOPRI5 run that stopped with ``code`` (a CStatus)."""
    t, flat = solver.t, problem.flat
    if code == CStatus.PAUSE:
        return Status.INTERRUPTED, f"interrupted ({interrupt}) at t = {t:.6g} s"
    if code == CStatus.BUDGET:
        # multirate: global or refinement steps; DOPRI5 and RKC count attempts, as dopri5.f's nstep
        spent = getattr(solver, "budget_kind", None) or f"step attempts ({solver.accepted} accepted)"
        return Status.FAILED, f"{BUDGET_SPENT}: {st.max_steps} {spent} by t = {t:.6g} s"
    if code == CStatus.STEP_TOO_SMALL:
        return Status.DIVERGED, _collapse_said(solver.floor_run, st.min_step, t)
    i, j = solver.where
    if code in (CStatus.ROBOT_NONFINITE, CStatus.PAIR_NONFINITE):
        if code == CStatus.ROBOT_NONFINITE:
            flat.nonfinite_robot = i
        else:
            flat.nonfinite_pair = (i, j)
        fault.t, fault.what = solver.t_fail, _rhs_failure_reason(flat)
        return Status.DIVERGED, f"{fault.what} at t = {fault.t:.6g} s"
    if code in (CStatus.ROBOT_FAILED, CStatus.PAIR_FAILED):
        fault.error = failure_message(code, solver.where_array, problem.flat.labels)
        return Status.FAILED, f"right-hand side failed at t = {solver.t_fail:.6g} s: {fault.error}"
    if getattr(solver, "nonfinite_state", False):
        fault.t, fault.what = solver.t_fail, "non-finite positions in a step"
        return Status.DIVERGED, f"non-finite positions in a step at t = {solver.t_fail:.6g} s"
    fault.t, fault.what = solver.t_fail, "non-finite error estimate"
    return Status.DIVERGED, f"non-finite error estimate at t = {solver.t_fail:.6g} s"


#: The reason's start when the step stopped at dopri5.f's t + h/10 = t, whatever the floor.
_ROUNDING = "step size reached the rounding of t (t + h/10 = t)"


def _floor_reason(min_step: float, t: float, what: str) -> str:
    return f"step size stayed below the floor {min_step:g} s for {FLOOR_ATTEMPTS} {what} in a row, to t = {t:.6g} s"


def _collapse_said(floor_run: int, min_step: float, t: float) -> str:
    """Why a step collapsed: held below the floor (``floor_run`` attempts in a row), or at the rounding of t."""
    return _floor_reason(min_step, t, "attempts") if floor_run >= FLOOR_ATTEMPTS else f"{_ROUNDING} at t = {t:.6g} s"


def _integrate_to(solver, T: float, steps: _Steps, fault: _Fault, out: _Integration) -> tuple[np.ndarray, int]:
    """y(T) and the integrator's return code, going on past DOPRI5's stiffness notes."""
    while True:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # dopri5's own notes; the return code says it
            y = solver.integrate(T)
        code = solver.get_return_code()
        # DOPRI5's stiffness test (-4) only says that stability, not accuracy, limits
        # the step: the error control still holds, so the run goes on from there.
        if code != -4 or steps.status != Status.OK or fault.hit:
            return y, code
        out.stiff_restarts += 1
        solver.set_initial_value(solver.y, solver.t)


# Return codes of DOPRI5 (scipy's dopri5) and of MultirateDopri5, which uses the same and adds -5 and -7.
_INTEGRATOR_CODES = {
    -1: "input is not consistent", -2: "larger nsteps needed", -3: "step size became too small",
    -5: "non-finite right-hand side in a refinement",
}  # fmt: skip


def _integrator_stopped(code: int, solver, fault: _Fault, st: Settings) -> tuple[Status, str]:
    """Status and reason of a run whose integrator returned a failure ``code`` at ``solver.t``."""
    t = float(solver.t)
    if fault.error is not None:
        return Status.FAILED, f"right-hand side failed: {fault.error}"
    if fault.t is not None:
        return Status.DIVERGED, f"{fault.what} at t = {fault.t:.6g} s"
    if code == -7:
        return Status.FAILED, f"{BUDGET_SPENT}: {st.max_steps} refinement steps by t = {t:.6g} s"
    if code == -CStatus.STEP_TOO_SMALL and hasattr(solver, "floor_run"):  # sim.onestep.OdeStepper's floor
        return Status.DIVERGED, _collapse_said(solver.floor_run, st.min_step, t)
    return Status.DIVERGED, f"integrator stopped at t = {t:.6g} s: {_INTEGRATOR_CODES.get(code, f'code {code}')}"


#: How a run that spent ``simulation.max_steps`` says so.
BUDGET_SPENT = "step budget exhausted"


def _explain_collapse(reason: str, problem: _Problem, setup: Setup, solver) -> str:
    """``reason`` with :func:`sim.collapse.collapse_reason`'s account of the last accepted state, if it can be had."""
    X, V, H = problem.layout.split(np.asarray(solver.y, dtype=float)[: problem.layout.size])
    try:
        X0 = problem.layout.split(problem.y0[: problem.layout.size])[0]
        started_inside = bool(np.all(distance_outside(setup.controller, 0.0, X0)[0] <= 0))
        floor_stopped = "below the floor" in reason  # not at the rounding of t, nor at a non-finite state
        rounding, t, st = reason.startswith(_ROUNDING), float(solver.t), setup.settings
        return collapse_reason(
            reason,
            backend=problem.backend,
            swarm=problem.swarm,
            gains=setup.gains,
            min_step=st.min_step,
            t=t,
            X=X,
            V=V,
            H=H,
            perm=problem.perm,
            started_inside=started_inside,
            floor_stopped=floor_stopped,
            step_bound=st.min_step if floor_stopped else 10 * np.finfo(float).eps * abs(t) if rounding else None,
            method=st.method,
        )
    except (RuntimeError, ValueError, np.linalg.LinAlgError):  # the diagnosis must not hide the run's own reason
        return reason


def _collect(
    setup: Setup, problem: _Problem, run: _Integration, steps: _Steps, method: str, solver, wall0: float, vdot_integral: bool
) -> Result:
    """The saved samples in the caller's robot order, their metrics, and the run's counters."""
    layout = problem.layout
    times = np.array(run.times)
    Y = np.stack(run.states)
    inv = np.argsort(problem.perm)
    X, V, H = (A[:, inv] for A in layout.split(Y[:, : layout.size]))
    swarm = codegen.Swarm(problem.swarm.alpha[inv], problem.swarm.theta[inv])
    series = sample_series(problem.backend, swarm, setup.gains, times, X, V, H)
    max_s = series.pop("max_s")
    certified = certify_or_say_why(
        controller=setup.controller,
        gains=setup.gains,
        backend=problem.backend,
        swarm=swarm,
        times=times,
        X=X,
        V=V,
        H=H,
        lyapunov=series["lyapunov"],
        min_distance=series["min_distance"],
        max_s=max_s,
    )
    return Result(
        name=setup.name,
        status=steps.status,
        reason=steps.reason or "completed",
        t_end=run.t_end,
        times=times,
        X=X,
        V=V,
        H=H,
        **series,
        placement_spacing=problem.spacing,
        rhs_evaluations=problem.flat.evaluations,
        steps=steps.count,
        rebuilds=problem.flat.rebuilds,
        list_radius=problem.flat.neighbours.rN,
        threads=getattr(solver, "threads_used", None),
        sample_evaluations=np.asarray(run.evaluations, dtype=np.int64),
        integration_wall_s=run.wall_s,
        total_wall_s=time.perf_counter() - wall0,
        controller=setup.controller,
        gains=setup.gains,
        stiff_restarts=run.stiff_restarts,
        steps_below_floor=run.below_floor,
        vdot_integral=problem.q_unit * Y[:, layout.size] if vdot_integral else None,
        method=method,
        method_switches=getattr(solver, "switches", 0),
        method_switch_times=tuple(getattr(solver, "switch_times", ())),
        refined_robot_evaluations=getattr(solver, "refined_robot_evaluations", 0),
        warnings=run_warnings(
            controller=setup.controller,
            gains=setup.gains,
            times=times,
            X=X,
            H=H,
            min_distance=series["min_distance"],
            completed=steps.status == Status.OK,
            lyapunov=series["lyapunov"],
            spacing=problem.spacing,
            evaluations=run.evaluations,
            certificate=certified,
        ),
        certified=certified,
    )
