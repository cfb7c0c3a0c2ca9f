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
budget is ``failed``, a SIGINT or SIGTERM is ``interrupted``; what was saved until then is kept.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from swarmshape.codegen import CStatus
from swarmshape.symbolic import Controller, Gains, SwarmshapeError
from swarmshape.symbolic.files import finite_or_none

from swarmshape import codegen

from .certified import Certificate, certify_or_say_why
from .csource import make_backend
from .diagnose import DEFAULT_MIN_STEP, RunWarning, collapse_reason, distance_outside, run_warnings
from .dopri5 import PARALLEL_FROM, CompiledDopri5, available_threads
from .initial import Placement, inside, outside
from .multirate import CompiledMultirate, MultirateDopri5
from .neighbours import NeighbourList, both_orders, min_pair_distance, pairs_within, spatial_order
from .rhs import FlatRHS, failure_message, robot_number
from .rkc import AutoStepper, CompiledRKC
from .sigint import HeldSigint
from .state import FLOOR_ATTEMPTS, StateLayout, Status

# From about this many robots the multirate scheme is faster than DOPRI5 (benchmarks/
# bench_sim.py: 1.3x at 1,000, 2.7x at 10,000, 3.6x at 100,000); below, DOPRI5's norm over
# the whole swarm is cheaper than holding every robot to the tolerance.
AUTO_MULTIRATE = 1000


class FieldError(SwarmshapeError, ValueError):
    """A field of a :class:`Setup` or :class:`Result` whose shape, length or value does not fit the rest."""


@dataclass(frozen=True, kw_only=True)
class Settings:
    """Integration and output settings (the scenario's ``[simulation]`` table)."""

    duration: float = 20.0
    output_step: float = 0.05
    rtol: float = 1e-6
    atol: float = 1e-9
    max_steps: int = 5_000_000
    min_step: float = DEFAULT_MIN_STEP
    backend: str = "compiled"
    # "dopri5" (in C on the compiled backend: sim.dopri5), "rkc" (sim.rkc), "multirate" (sim.multirate),
    # "rosenbrock" (sim.rosenbrock), "dopri5-scipy" (scipy's dopri5 over the same right-hand side: the
    # reference the C step is checked against), or "auto": multirate from AUTO_MULTIRATE robots, else
    # dopri5 handing stiff stretches over to rkc (sim.rkc.AutoStepper).
    method: str = "auto"
    threads: int | None = None  # threads of the compiled DOPRI5's right-hand side; None: every core (sim.dopri5)
    # The thread count from which the compiled methods run their parallel loops (sim.dopri5.PARALLEL_FROM).
    parallel_from: int = PARALLEL_FROM
    # Radius of the neighbour list (m), > r: only its cost depends on it, not the forces (sim.neighbours);
    # None: see list_radius.
    list_radius: float | None = None


#: The default list radius in units of r (``Settings.list_radius``): pairs beyond r add nothing, so a
#: list of radius r_N = 2r (the paper's) scans 4 times the pairs that can interact in 2-D.  1.25 r,
#: rebuilt after a robot moved 0.125 r, took 0.82–0.90 s where 2 r took 1.16 s (1,000 robots, 1 s,
#: multirate) and 4.3–4.7 s where 2 r took 6.5 s (10,000 robots, 0.25 s).  The whole-step C methods
#: rebuild the list themselves, so it pays at 100 robots too (session 19, the same steps bit for bit):
#: paper-circle-outside, T = 20 s, 9.98–10.54 s against 11.47–11.49 s at r_N (1,906 rebuilds against
#: 473), paper-circle 0.23–0.24 s against 0.25–0.26 s.  A step in Python rebuilds it in Python, a
#: fixed ~0.2 ms that fewer robots do not amortise (scipy's dopri5 on paper-circle: 1.15 s against
#: 1.08–1.09 s at r_N), so there r_N stays below LIST_RADIUS_FROM robots.
LIST_RADIUS = 1.25
LIST_RADIUS_FROM = 1000


def list_radius(gains: Gains, settings: Settings, count: int, c_step: bool = True) -> float:
    """The neighbour list's radius: ``settings.list_radius``, or by default min(r_N, :data:`LIST_RADIUS` r)
    where the step is C (``c_step``: it rebuilds the list itself) or from :data:`LIST_RADIUS_FROM` robots,
    and r_N for a step in Python below that.

    Raises
    ------
    FieldError
        ``settings.list_radius`` is not greater than r.
    """
    if settings.list_radius is None:
        return min(gains.rN, LIST_RADIUS * gains.r) if c_step or count >= LIST_RADIUS_FROM else gains.rN
    if not settings.list_radius > gains.r:
        raise FieldError(f"simulation.list_radius: expected a number > controller.r = {gains.r:g}, got {settings.list_radius!r}")
    return float(settings.list_radius)


@dataclass(frozen=True, kw_only=True)
class Setup:
    """Everything a run needs: the design, the swarm and the settings.

    α_i of (13) has one source, ``gains.alpha`` (the scenario's ``controller.alpha``): one
    number for every robot, or ``count`` of them.  ``alpha`` is kept for older callers and
    may be left out (the default); when given it must equal ``gains.alpha`` for every
    robot, so that the two can never disagree silently.  :attr:`alphas` is α_i of every robot.

    Raises
    ------
    FieldError
        ``gains.alpha`` or ``alpha`` is neither one value nor ``count`` of them, or ``alpha``
        differs from ``gains.alpha``; one line naming the field, the expected and the given.
    """

    name: str
    controller: Controller
    gains: Gains
    count: int
    estimate: tuple[float, ...]
    initial: str | np.ndarray
    initial_velocity: str
    seed: int
    alpha: np.ndarray | float | None = None
    settings: Settings = field(default_factory=Settings)

    def __post_init__(self) -> None:
        from_gains = alpha_values(self.gains.alpha, self.count)
        if self.alpha is None:
            return
        shape = np.shape(self.alpha)
        if len(shape) > 1 or (len(shape) == 1 and shape[0] not in (1, self.count)):
            given = f"{shape[0]} values" if len(shape) == 1 else f"shape {shape}"
            raise FieldError(f"alpha: expected a scalar or count = {self.count} values (one per robot), got {given}")
        check_same_alpha(self.alpha, from_gains, "alpha")

    @property
    def alphas(self) -> np.ndarray:
        """α_i of (13) for every robot, shape (count,), from ``gains.alpha``."""
        return alpha_values(self.gains.alpha, self.count)


def alpha_values(alpha: object, count: int, key: str = "controller.alpha") -> np.ndarray:
    """α_i of (13) for ``count`` robots from one value for all or one per robot.

    Raises
    ------
    FieldError
        One line naming ``key``, the expected length (1 or ``count``) and the given one,
        instead of numpy's broadcast error.
    """
    a = np.asarray(alpha, dtype=float)
    if a.ndim > 1 or (a.ndim == 1 and a.size not in (1, count)):
        given = f"{a.size} values" if a.ndim == 1 else f"shape {a.shape}"
        raise FieldError(f"{key}: expected 1 value or count = {count} values (one per robot), got {given}")
    return np.full(count, float(a.ravel()[0])) if a.size == 1 else a.astype(float).copy()


def check_same_alpha(given: object, from_gains: np.ndarray, key: str) -> None:
    """Refuse an α_i given beside ``gains.alpha`` that differs from it (α has one source, (13))."""
    a = np.broadcast_to(np.asarray(given, dtype=float), from_gains.shape)
    if not np.array_equal(a, from_gains):

        def shown(v: np.ndarray) -> str:
            return f"{v[0]:g}" if np.all(v == v[0]) else "per-robot values " + ", ".join(f"{x:g}" for x in v[:3]) + ", ..."

        raise FieldError(
            f"{key}: expected nothing or gains.alpha's α_i = {shown(from_gains)} (α has one source: Gains.alpha, "
            f"the scenario's controller.alpha), got {shown(np.asarray(a))}"
        )


#: The Result fields with one value per saved sample, and the key of sample_metrics for each.
SAMPLE_SERIES = {
    "lyapunov": "V",
    "vdot": "Vdot",
    "force_sum": "force_sum",
    "min_distance": "min_distance",
    "fraction_inside": "fraction_inside",
    "max_violation": "max_violation",
}


@dataclass(kw_only=True)
class Result:
    """A run: the saved samples, how it ended, and the derived metrics.

    S samples of N robots in n dimensions with p parameters.

    Raises
    ------
    FieldError
        An array whose shape does not match ``times`` and ``X`` (naming the field, the
        expected shape and the given one), or a status outside :class:`Status`.
    """

    name: str
    status: Status
    reason: str
    t_end: float
    times: np.ndarray  # (S,)
    X: np.ndarray  # (S, N, n)
    V: np.ndarray  # (S, N, n)
    H: np.ndarray  # (S, N, p)
    lyapunov: np.ndarray  # V (23) at the samples
    vdot: np.ndarray  # closed form (29) at the samples
    force_sum: np.ndarray  # ‖Σ_i Δρ_i‖ at the samples
    min_distance: np.ndarray  # smallest pair distance at the samples
    fraction_inside: np.ndarray
    max_violation: np.ndarray  # max over robots and objectives of f_l
    placement_spacing: float
    rhs_evaluations: int
    steps: int
    rebuilds: int
    integration_wall_s: float
    list_radius: float | None = None  # the neighbour list's radius the run used (Settings.list_radius), m
    threads: int | None = None  # threads the whole-step C was given (Settings.threads); None: a step in Python
    sample_evaluations: np.ndarray | None = field(default=None, repr=False)  # RHS evaluations so far at each sample
    total_wall_s: float = 0.0
    controller: Controller | None = field(default=None, repr=False)
    gains: Gains | None = field(default=None, repr=False)
    stiff_restarts: int = 0  # times DOPRI5's stiffness test fired and the run went on
    steps_below_floor: int = 0  # step attempts below min_step (sim.state.FLOOR_ATTEMPTS in a row stop the run)
    vdot_integral: np.ndarray | None = None  # ∫₀ᵗ V̇ (29) dt integrated with the state, if asked for
    method: str = "dopri5"
    method_switches: int = 0  # "auto" below AUTO_MULTIRATE robots: hand-overs between DOPRI5 and RKC (sim.rkc)
    method_switch_times: tuple[float, ...] = ()  # the times those hand-overs restarted the run from (s)
    refined_robot_evaluations: int = 0  # multirate: robot evaluations in refinements (N of them = one full)
    warnings: tuple[RunWarning, ...] = ()  # what the samples say beyond the status (sim.diagnose)
    certified: Certificate | None = None  # what V(t) ≤ V(0) certifies, beside what the run reached (sim.certified)
    scenario_table: dict | None = field(default=None, repr=False)  # the scenario's table, recorded in result.json
    # a SIGINT came after the run's last step, while its metrics were computed: the run is
    # whole (its status stands), and `swarmshape simulate` writes it and exits 130
    interrupted_at_end: bool = field(default=False, repr=False, compare=False)
    # the signal that interrupted the run (status interrupted) or came after its last step: SIGINT 2, SIGTERM 15
    interrupt_signal: int | None = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        try:
            self.status = Status(self.status)
        except ValueError:
            raise FieldError(f"status: expected one of {', '.join(Status)}, got {self.status!r}") from None
        S = _expect_shape("times", self.times, "(S,)", 1)[0]
        _, N, n = _expect_shape("X", self.X, f"(S, N, n) with S = {S}", 3, S)
        _expect_shape("V", self.V, f"(S, N, n) = {(S, N, n)}", 3, S, N, n)
        _expect_shape("H", self.H, f"(S, N, p) with S, N = {S}, {N}", 3, S, N)
        for name in (*SAMPLE_SERIES, *(["vdot_integral"] if self.vdot_integral is not None else [])):
            _expect_shape(name, getattr(self, name), f"(S,) = ({S},)", 1, S)

    def save(self, out_dir: str | Path, animate: bool = False) -> list[Path]:
        """Write what ``swarmshape simulate`` writes into ``out_dir``: ``trajectory.npz``, ``snapshots.png``,
        ``lyapunov.png`` (and ``animation.gif``), ``result.json`` last (:func:`sim.output.write_outputs`)."""
        from .output import write_outputs

        return write_outputs(self, Path(out_dir), animate=animate, scenario_raw=self.scenario_table)

    def _repr_html_(self) -> str:
        from .output import result_html

        return result_html(self)

    def __repr__(self) -> str:
        S = len(self.times)
        robots = self.X.shape[1] if S else 0
        return f"Result(name={self.name!r}, status={str(self.status)!r}, robots={robots}, samples={S}, t_end={self.t_end:g})"

    def metrics(self) -> dict[str, object]:
        """The keys of ``result.json`` (see the README); a non-finite value is None."""
        return finite_or_none(self._metrics())

    def _metrics(self) -> dict[str, object]:
        S = len(self.times)
        last = S - 1
        xo_dot = self.controller.path.at(float(self.times[last]))[1] if S else None
        vel_err = float(np.max(np.linalg.norm(self.V[last] - xo_dot, axis=1))) if S else float("nan")
        incr = np.diff(self.lyapunov) / np.maximum(np.abs(self.lyapunov[:-1]), 1e-300) if S > 1 else np.zeros(0)
        names = [str(p) for p in self.controller.model.parameters] if self.controller else []
        return {
            "scenario": self.name,
            "robots": int(self.X.shape[1]) if S else 0,
            "duration": float(self.times[-1] - self.times[0]) if S else 0.0,
            "status": self.status,
            "reason": self.reason,
            "t_end": self.t_end,
            "max_region_violation": float(self.max_violation[last]) if S else None,
            "fraction_inside": float(self.fraction_inside[last]) if S else None,
            "min_pair_distance": float(self.min_distance[last]) if S else None,
            "min_pair_distance_over_time": float(np.min(self.min_distance)) if S else None,
            "initial_spacing": self.placement_spacing,
            "max_velocity_error": vel_err,
            "lyapunov_initial": float(self.lyapunov[0]) if S else None,
            "lyapunov_final": float(self.lyapunov[last]) if S else None,
            "lyapunov_max_increase": float(max(0.0, np.max(incr))) if incr.size else 0.0,
            "max_force_sum": float(np.max(self.force_sum)) if S else None,
            "theta_hat_mean": dict(zip(names, np.mean(self.H[last], axis=0).tolist())) if S else {},
            "rhs_evaluations": self.rhs_evaluations,
            "method": self.method,
            "method_switches": self.method_switches,
            "method_switch_times": list(self.method_switch_times),
            "refined_robot_evaluations": self.refined_robot_evaluations,
            "steps": self.steps,
            "neighbour_rebuilds": self.rebuilds,
            "neighbour_list_radius": self.list_radius,
            "threads": self.threads,
            "stiffness_warnings": self.stiff_restarts,
            "steps_below_floor": self.steps_below_floor,
            "integration_wall_s": self.integration_wall_s,
            "total_wall_s": self.total_wall_s,
            "warnings": [w.as_dict() for w in self.warnings],
            "certified": self.certified.as_dict() if self.certified is not None else None,
        }


def _expect_shape(name: str, value: object, expected: str, ndim: int, *leading: int) -> tuple[int, ...]:
    """The shape of ``value``, refused unless it has ``ndim`` axes that start with ``leading``."""
    shape = np.shape(value)
    if len(shape) != ndim or shape[: len(leading)] != leading:
        raise FieldError(f"{name}: expected shape {expected}, got {shape}")
    return shape


def _to_world(ctrl: Controller, t: float, z: np.ndarray) -> np.ndarray:
    """World positions from frame z = A(t)(x − x_o(t)) (33)."""
    return ctrl.path.at(t)[0] + np.linalg.solve(ctrl.motion.body_map_at(t), z.T).T


def initial_state(setup: Setup) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """X(0), ẋ(0), θ̂(0) and the spacing the initial placement reached."""
    ctrl = setup.controller
    rng = np.random.default_rng(setup.seed)
    n, N = ctrl.dimension, setup.count
    if isinstance(setup.initial, np.ndarray):
        X = np.array(setup.initial, dtype=float)
        if X.shape != (N, n):
            raise ValueError(f"initial: expected {N} rows of {n} numbers, got shape {X.shape}")
        spacing = min_pair_distance(X)
    else:
        place: Placement = (inside if setup.initial == "inside" else outside)(ctrl.region, N, setup.gains.r, rng)
        X = _to_world(ctrl, 0.0, place.points)
        spacing = place.spacing
    V = np.tile(ctrl.path.at(0.0)[1], (N, 1)) if setup.initial_velocity == "path" else np.zeros((N, n))
    H = np.tile(np.asarray(setup.estimate, dtype=float), (N, 1))
    return X, V, H, spacing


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
    solvers took 0.2 s of the command's start).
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
    """``reason`` with :func:`sim.diagnose.collapse_reason`'s account of the last accepted state, if it can be had."""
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
    series = _sample_series(problem.backend, swarm, setup.gains, times, X, V, H)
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


#: Robots (samples × swarm) per batched evaluation of the metrics: one call for many samples (on the
#: compiled backend one C loop, ss_robot_batch; at 100 robots 401 samples took 802 CasADi calls, 0.62 s),
#: in batches that keep the outputs small.
SERIES_ROBOTS = 1 << 16


def _sample_series(backend: codegen.Backend, swarm: codegen.Swarm, gains: Gains, times, X, V, H) -> dict[str, np.ndarray]:
    """The per-sample fields of a Result (:data:`SAMPLE_SERIES`) and ``max_s``: :func:`sample_metrics` at each sample."""
    keys = {**SAMPLE_SERIES, "max_s": "max_s"}  # and max_i ‖s_i‖, for sim.certified
    series = {name: np.zeros(len(times)) for name in keys}
    per = max(1, SERIES_ROBOTS // max(X.shape[1], 1))
    for a in range(0, len(times), per):
        b = min(len(times), a + per)
        m = _metrics(backend, swarm, gains, np.asarray(times[a:b], dtype=float), X[a:b], V[a:b], H[a:b])
        for name, key in keys.items():
            series[name][a:b] = m[key]
    return series


def sample_metrics(backend: codegen.Backend, swarm: codegen.Swarm, gains: Gains, t: float, X, V, H) -> dict[str, float]:
    """V (23), closed-form V̇ (29), ‖Σ Δρ_i‖, spacing and region membership at one state.

    The pair list is every ordered pair closer than r (the only pairs that interact);
    V's pair part is ½ γ k_p Σ_i Σ_j Q_ij over ordered pairs, i.e. each pair once.
    """
    m = _metrics(backend, swarm, gains, np.array([t], dtype=float), X[None], V[None], H[None])
    return {k: float(v[0]) for k, v in m.items()}


def _metrics(backend: codegen.Backend, swarm: codegen.Swarm, gains: Gains, times, X, V, H) -> dict[str, np.ndarray]:
    """:func:`sample_metrics` of K states at once (X, V, H: K × N × ·), in one batched evaluation.

    The K swarms are stacked into one of K N robots with each sample's pairs among its own
    robots, so a state's sums are over the same terms in the same order as one at a time.
    """
    K, N, n = X.shape
    pairs = [both_orders(pairs_within(X[k], gains.r)) for k in range(K)]
    ends = np.cumsum([0, *(len(pi) for pi, _ in pairs)])
    offset = [k * N for k in range(K)]
    pi = np.concatenate([p[0] + o for p, o in zip(pairs, offset)]).astype(np.int64)
    pj = np.concatenate([p[1] + o for p, o in zip(pairs, offset)]).astype(np.int64)
    stacked = codegen.Swarm(np.tile(swarm.alpha, K), np.tile(swarm.theta, (K, 1)))
    flat = (X.reshape(K * N, n), V.reshape(K * N, n), H.reshape(K * N, H.shape[2]))
    out = backend.all_terms(np.repeat(times, N), *flat, pi, pj, stacked)
    f = out["f"].reshape(K, N, -1)
    rho = out["rho"].reshape(K, N, n)
    Vr, Vd, Q = out["V"].reshape(K, N), out["Vdot"].reshape(K, N), out["pair_Q"]
    half = 0.5 * gains.gamma * gains.kp
    # where an f_l is not defined at a robot (log(x1 + 2) at x1 < -2), max(0, f_l) reads
    # NaN as 0 (C's fmax), so V and V-dot would come out finite and wrong: they are NaN
    undefined = np.where(np.all(np.isfinite(f), axis=(1, 2)), 0.0, np.nan)
    return {
        "V": np.array([np.sum(Vr[k]) + half * np.sum(Q[ends[k] : ends[k + 1]]) for k in range(K)]) + undefined,
        "Vdot": np.array([np.sum(Vd[k]) for k in range(K)]) + undefined,
        "force_sum": np.array([np.linalg.norm(np.sum(rho[k], axis=0)) for k in range(K)]),
        "min_distance": np.array([min_pair_distance(X[k]) for k in range(K)]),
        "fraction_inside": np.mean(np.all(f <= 0, axis=2), axis=1),
        "max_violation": np.max(f, axis=(1, 2)),
        "max_s": np.max(np.linalg.norm(out["s"].reshape(K, N, n), axis=2), axis=1),
    }
