"""The verification checks: small named functions of a design, walked by the report.

Each check returns a :class:`Check` with a :class:`~swarmshape.verify.Verdict` (``passed``,
``failed``, ``warning``, ``not applicable``, ``inconclusive``), the measured value, its
tolerance and a one-paragraph detail.  The numeric V̇ identity differentiates V (23) along the closed-loop vector field by
automatic differentiation (CasADi), robot by robot and pair by pair, and compares it
with the closed form (29): nothing of (24)–(29) is assumed.
"""

from __future__ import annotations

import functools
import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import cached_property

import casadi as ca
import mpmath
import numpy as np
import sympy as sp
from swarmshape.sim.neighbours import both_orders
from swarmshape.symbolic import Controller, Gains, RegionError, almost_everywhere, geometry, potentials
from swarmshape.symbolic.checks import curvature_issues, region_values, smoothness_issues
from swarmshape.symbolic.model import definiteness, reference_symbols
from swarmshape.symbolic.motion import GROWTH_SAMPLES
from swarmshape.symbolic.numeric import can_overflow

from swarmshape import codegen, sim

from .remainder import identity_normal_form, judge_remainder, screen_cases, shorten_expression
from .verdict import Verdict

#: The V̇ identity's tolerance on |dV/dt − (29)| over the summed terms' magnitude (the scale of
#: their rounding; :attr:`VdotEvaluator.magnitude`).  Measured at 60 random states: 1.4e-16 to
#: 3.1e-16 for every shipped, paper and trial design whose (29) holds, 2.0e-13 for the bounded
#: potential k(√(1 + f²) − 1) (its cancellation); a left-over term of order 1 beside terms of
#: order 1e9 (a scaling Cassini oval, fed forward: −2γk_pk_ij(ṡ/s)Σ max(0, g)‖x_ij‖²) reads
#: 1e-10 to 8e-9.  Measured against max(|V̇|, |(29)|) at 1e-9 that term passed at 10 states.
VDOT_TOL = 1e-11
ROUNDING_TOL = 1e-12


@dataclass
class Check:
    """One line of the report.

    ``status`` is a :class:`Verdict` (a string naming one is converted, an unknown one
    raises ValueError); ``data`` holds arrays for the report's plots and, under
    ``"files"``, ``{file name: text}`` written beside the report; ``seconds`` is the wall
    time :func:`~swarmshape.verify.run_checks` measured; ``reason``, where the detail's
    first clause is not what decided the verdict, the clause that did (the report's
    summary quotes it).
    """

    name: str
    status: Verdict
    value: float | None
    tolerance: float | None
    detail: str
    data: dict = field(default_factory=dict, repr=False)
    seconds: float | None = None
    reason: str = ""

    def __post_init__(self) -> None:
        self.status = Verdict(self.status)

    def as_json(self) -> dict:
        v = None if self.value is None or not math.isfinite(self.value) else float(self.value)
        return {
            "name": self.name,
            "status": self.status,
            "value": v,
            "tolerance": self.tolerance,
            "detail": self.detail,
            "reason": self.reason or None,
            "seconds": self.seconds,
            "files": sorted(self.data.get("files", {})),
        }


#: The trajectory the trajectory checks judge is the scenario's first TRAJECTORY_DURATION
#: seconds, saved every TRAJECTORY_OUTPUT_STEP or finer: V(t) − V(0) and the integral of V̇
#: (29) are compared at the samples, so they must resolve V's fastest change (the paper's
#: K_s = 30 is a time constant of about 0.03 s, fifteen samples), and the transient in which
#: V̇ ≤ 0 is tested hardest is over well within 5 s, whose 2,500 samples bound the cost.
TRAJECTORY_DURATION = 5.0
TRAJECTORY_OUTPUT_STEP = 0.002


def trajectory_setup(setup: sim.Setup) -> sim.Setup:
    """The run the trajectory checks judge: ``setup`` for at most :data:`TRAJECTORY_DURATION`
    seconds, saved every :data:`TRAJECTORY_OUTPUT_STEP` seconds or finer (a shorter or finer
    scenario is kept as it is)."""
    st = setup.settings
    return replace(
        setup,
        settings=replace(
            st, duration=min(st.duration, TRAJECTORY_DURATION), output_step=min(st.output_step, TRAJECTORY_OUTPUT_STEP)
        ),
    )


def stopped(traj: sim.Result | None) -> str | None:
    """Why the trajectory the checks judge did not reach its duration, or None when it did.

    A run that stopped (diverged, a budget, SIGINT) shows only its samples up to the stop:
    a check that finds its claim broken there has failed, but one that finds it held has
    not shown it for the run, and says ``inconclusive``.
    """
    if traj is None or traj.status == sim.Status.OK:
        return None
    return f"the run stopped ({traj.status}: {traj.reason}), so only its samples to t = {_last_time(traj):.3g} s are judged"


def _last_time(traj: sim.Result) -> float:
    return float(traj.times[-1]) if len(traj.times) else 0.0


def stopped_short(traj: sim.Result | None) -> str | None:
    """``"its trajectory run stopped (diverged) at t = 0.12 s"``, or None when it reached
    its duration: what the report's headline adds, so that a verdict over a stopped run does not
    read as one over the whole run."""
    if traj is None or traj.status == sim.Status.OK:
        return None
    return f"its trajectory run stopped ({traj.status}) at t = {_last_time(traj):.3g} s"


#: Robots in a random state of the numeric identities, at most (a scenario's swarm when smaller).
STATE_ROBOTS = 20


@dataclass(kw_only=True)
class Context:
    """What the checks look at: the design, sampled states, and (lazily) a trajectory.

    Build it with :meth:`from_setup` for a scenario's run; directly (without ``setup``)
    for the design-only checks, or with ``setup`` to judge exactly that run.
    """

    name: str
    controller: Controller
    gains: Gains
    count: int
    alpha: np.ndarray | None = None  # α_i (13): from gains.alpha when left out; when given it must equal it
    setup: sim.Setup | None = None  # the run the trajectory checks simulate (None: no trajectory)
    states: int = 200
    robots: int = 20  # per random state of the numeric identities (from_setup: the scenario's, up to STATE_ROBOTS)
    seed: int = 0
    configuration: np.ndarray | None = None
    progress: Callable[[str], None] | None = None
    #: Called with ``{file name: text}`` a check's progress note names (the budgeted run keeps them).
    keep_files: Callable[[dict[str, str]], None] | None = None
    symbolic_robots: tuple[int, ...] = (2, 3)
    run: sim.Result | None = None  # a finished ``simulate(setup, vdot_integral=True)``, else simulated on demand
    duration: float | None = None  # the scenario's whole run (from_setup; ``setup`` is its first 5 s at most)

    @classmethod
    def from_setup(
        cls,
        setup: sim.Setup,
        *,
        states: int = 200,
        robots: int | None = None,
        seed: int = 0,
        configuration: np.ndarray | None = None,
        symbolic_robots: tuple[int, ...] = (2, 3),
        progress: Callable[[str], None] | None = None,
        run: sim.Result | None = None,
    ) -> Context:
        """The context of a scenario's run, judging the trajectory of :func:`trajectory_setup`.

        ``swarmshape verify``, ``campaign --verify`` and Python callers all build it here,
        so they judge the same trajectory.

        Parameters
        ----------
        setup
            The scenario's run (``Scenario.setup()``); its design, swarm size and α_i (13).
        states, robots, seed
            Random states and robots per state of the numeric identities (default the
            scenario's count, at least 2 and at most :data:`STATE_ROBOTS`), and their seed.
        configuration
            A configuration for ``cancellation_certificate`` (else the trajectory's last).
        symbolic_robots
            Swarm sizes of ``symbolic_vdot_identity``.
        progress
            Called with a short note during long checks.
        run
            ``simulate(trajectory_setup(setup), vdot_integral=True)`` if already done.
        """
        return cls(
            name=setup.name,
            controller=setup.controller,
            gains=setup.gains,
            count=setup.count,
            setup=trajectory_setup(setup),
            states=states,
            robots=robots if robots is not None else max(2, min(STATE_ROBOTS, setup.count)),
            seed=seed,
            configuration=configuration,
            progress=progress,
            symbolic_robots=tuple(symbolic_robots),
            run=run,
            duration=float(setup.settings.duration),
        )

    def __post_init__(self) -> None:
        if self.gains is None:  # a context that only carries a failure to report
            return
        from_gains = sim.alpha_values(self.gains.alpha, self.count)
        if self.alpha is not None:
            sim.check_same_alpha(sim.alpha_values(self.alpha, self.count, "alpha"), from_gains, "alpha")
        self.alpha = from_gains

    @cached_property
    def design(self) -> codegen.Design:
        """The numeric design (built once)."""
        return codegen.build(self.controller, self.gains)

    @cached_property
    def backend(self) -> codegen.Backend:
        """The compiled backend of the design (built once; the simulator's library, so one compile serves both)."""
        return sim.make_backend(self.design, "compiled")

    @property
    def geometry(self):
        return geometry(self.controller.region)

    @cached_property
    def _region_values(self) -> Callable[[np.ndarray], np.ndarray]:
        return region_values(self.controller.region)

    def defined_at(self, Z: np.ndarray) -> np.ndarray:
        """Per body position (the rows of ``Z``, K × n): every f_l is finite there."""
        with np.errstate(all="ignore"):
            return np.all(np.isfinite(self._region_values(Z)), axis=-1)

    @property
    def trajectory(self) -> sim.Result | None:
        if self.run is None and self.setup is not None:
            self.run = sim.simulate(self.setup, vdot_integral=True)
        return self.run


REGISTRY: list[tuple[str, Callable[[Context], Check]]] = []
#: The key of ``Check.data`` under which a check that judged a stopped run says so (:func:`stopped_short`).
RUN_STOPPED = "run_stopped"
#: Checks that depend only on the design (controller and gains) and the Context's
#: sampling settings (states, robots, seed, symbolic_robots), not on the swarm size,
#: the setup or the trajectory: a campaign runs them once per design and worker.
DESIGN_ONLY = frozenset(
    {
        "regressor_identity",
        "skew_symmetry",
        "model_structure",
        "objective_conditions",
        "potential_conditions",
        "region_nonempty_bounded",
        "vdot_identity",
        "pair_antisymmetry",
        "symbolic_vdot_identity",
    }
)


def check(name: str):
    def register(fn: Callable[[Context], Check]):
        @functools.wraps(fn)
        def run(ctx: Context) -> Check:
            out = fn(ctx)
            # a check that judged a stopped run carries the stop to the report's headline
            if ctx.run is not None and (why := stopped_short(ctx.run)):
                out.data.setdefault(RUN_STOPPED, why)
            return out

        REGISTRY.append((name, run))
        return run

    return register


def _rng(ctx: Context, salt: int) -> np.random.Generator:
    return np.random.default_rng([ctx.seed, salt])


# ----------------------------------------------------------------------------- model


@check("regressor_identity")
def regressor_identity(ctx: Context) -> Check:
    """Y θ = M ẍ_r + C ẋ_r + D ẋ_r + g (19), symbolically and at random points."""
    m = ctx.controller.model
    n = m.dimension
    w, a = (sp.Matrix(s) for s in reference_symbols(n))
    diff = m.regressor * sp.Matrix(m.parameters) - (m.M * a + m.C * w + m.D * w + m.g)
    symbolic_zero = sp.simplify(diff) == sp.zeros(n, 1)
    x, v = m.state_symbols
    args = [*x, *v, *w, *a, *m.parameters]
    fn = sp.lambdify(args, diff, modules="numpy")
    rng = _rng(ctx, 1)
    worst = 0.0
    for _ in range(50):
        pt = rng.uniform(-3, 3, size=len(args))
        worst = max(worst, float(np.max(np.abs(np.asarray(fn(*pt), dtype=float)))))
    ok = symbolic_zero and worst <= 1e-9
    detail = (
        "symbolically zero; " if symbolic_zero else f"symbolic remainder {list(sp.simplify(diff))}; "
    ) + f"max |Yθ − (Mẍ_r + Cẋ_r + Dẋ_r + g)| = {worst:.2e} at 50 random points"
    return Check("regressor_identity", Verdict.PASSED if ok else Verdict.FAILED, worst, 1e-9, detail)


@check("skew_symmetry")
def skew_symmetry(ctx: Context) -> Check:
    """Ṁ − 2C skew-symmetric (Section 1): proved symbolically, or checked numerically."""
    prop = {p.name: p for p in ctx.controller.model.properties(samples=30, seed=ctx.seed)}["Mdot - 2C skew-symmetric"]
    status = {"proved": Verdict.PASSED, "numeric": Verdict.PASSED, "failed": Verdict.FAILED}[prop.status]
    how = {
        "proved": "proved symbolically",
        "numeric": "symbolic simplification inconclusive; holds numerically",
        "failed": "fails",
    }[prop.status]
    return Check("skew_symmetry", status, None, 1e-10, f"{how}: {prop.detail}")


def sampled_horizon(ctx: Context) -> float:
    """The times t in [0, horizon] at which :func:`_sampled_eigenvalue` samples: 10 s, or the
    run's duration when it is longer (from a trial: a D that turns indefinite where the path
    reaches at t = 14 s passed on samples over [0, 10] s of a 20 s run)."""
    return max(10.0, _run_duration(ctx))


def identity_horizon(ctx: Context) -> float:
    """The times t in [0, horizon] of :func:`random_state`: the scenario's run where it is
    known (a motion need not be defined past it: a scale 1 − t/9 of a 4 s run is 0 at 9 s),
    else 10 s."""
    return _run_duration(ctx) or 10.0


def grows_fed_forward(ctx: Context) -> bool:
    """A region fed forward that scales and grows over :func:`identity_horizon`: V̇ = (29) + L
    with L, the pairs' scaling term (:data:`SCALING_TERM`), ≤ 0 (docs/theory.md §7)."""
    m = ctx.controller.motion
    return m.leaves_pair_term and m.grows_over(identity_horizon(ctx))


def _run_duration(ctx: Context) -> float:
    """The run's duration: the context's, else its setup's (the first 5 s only), else 0."""
    return float(ctx.duration if ctx.duration is not None else ctx.setup.settings.duration if ctx.setup is not None else 0.0)


def _sampled_eigenvalue(ctx: Context, mat: sp.Matrix, samples: int = 200) -> tuple[float, list[float]]:
    """The smallest eigenvalue of the symmetric part of ``mat`` (θ substituted) over the region's box, and where.

    Positions drawn uniformly in the box of twice the region's extent about its interior
    point, mapped to the world frame at times t in [0, :func:`sampled_horizon`] along the
    path and motion (33).
    """
    c = ctx.controller
    x, _ = c.model.state_symbols
    fn = sp.lambdify(x, (mat + mat.T) / 2, modules="numpy")
    geo, rng = ctx.geometry, _rng(ctx, 4)
    worst, where = math.inf, []
    horizon = sampled_horizon(ctx)
    for _ in range(samples):
        t = float(rng.uniform(0, horizon))
        z = geo.interior_point + rng.uniform(-2, 2, size=c.dimension) * geo.bounding_radius
        X = c.path.at(t)[0] + np.linalg.solve(c.motion.body_map_at(t), z)
        low = float(np.min(np.linalg.eigvalsh(np.asarray(fn(*X), dtype=float))))
        if low < worst:
            worst, where = low, (np.round(X, 4) + 0.0).tolist()
    return worst, where


@check("model_structure")
def model_structure(ctx: Context) -> Check:
    """The model premises of Section 1: M symmetric, M positive definite, D positive semidefinite, g of the dimension.

    M and D are taken at the true parameters θ; definiteness is proved by Sylvester's
    criterion where SymPy can (:func:`~swarmshape.symbolic.model.definiteness`), else sampled over the region's box
    (:func:`_sampled_eigenvalue`) and said so.  ``failed`` names each premise that does not
    hold; the value is how many fail.
    """
    m = ctx.controller.model
    n = m.dimension
    true = dict(zip(m.parameters, (sp.nsimplify(v, rational=True) for v in m.true_values)))
    x, _ = m.state_symbols
    lines, failed = [], []
    asym = sp.simplify(m.M - m.M.T)
    symmetric = asym == sp.zeros(n, n)
    if symmetric:
        lines.append("M symmetric: proved (M − Mᵀ simplifies to 0)")
    else:
        failed.append("M symmetric")
        lines.append(f"M symmetric: FAILED, M − Mᵀ = {asym.tolist()} (the paper's M is an inertia matrix, symmetric)")
    for key, strict, what in (("M", True, "positive definite"), ("D", False, "positive semidefinite")):
        mat = sp.Matrix(getattr(m, key)).xreplace(true)
        sym = "" if symmetric and key == "M" else " (its symmetric part)"
        holds, how = definiteness(mat, strict)
        how += ", proved" if holds else ""
        if holds is None:
            low, where = _sampled_eigenvalue(ctx, mat)
            holds = low > 0 if strict else low >= -ROUNDING_TOL
            how = (
                f"not proved by SymPy; sampled at 200 positions over twice the region's box along the path for t in "
                f"[0, {sampled_horizon(ctx):g}] s: smallest eigenvalue "
                f"{low:.4g}" + ("" if holds else f" at x = {where}")
            )
        if not holds:
            failed.append(f"{key} {what}")
        lines.append(f"{key} {what}{sym} at the true parameters: {'holds' if holds else 'FAILED'}, {how}")
    g_syms = m.g.free_symbols - set(x) - set(m.parameters)
    g_ok = m.g.shape == (n, 1) and not g_syms and n == ctx.controller.dimension
    if not g_ok:
        failed.append("g of the dimension")
    lines.append(
        f"g: {m.g.shape[0]}×{m.g.shape[1]} in x_i and θ for a {n}D model of a {ctx.controller.dimension}D design"
        + (
            ""
            if g_ok
            else f" (FAILED: expected {ctx.controller.dimension}×1 in x_i and θ{f', got {sorted(map(str, g_syms))}' if g_syms else ''})"
        )
    )
    status = Verdict.FAILED if failed else Verdict.PASSED
    head = f"fails: {', '.join(failed)}; " if failed else ""
    return Check("model_structure", status, float(len(failed)), 0.0, head + "; ".join(lines))


# ----------------------------------------------------------------------------- region


@check("objective_conditions")
def objective_conditions(ctx: Context) -> Check:
    """C¹ objectives, radially unbounded potential, bounded f ⇒ bounded ∇f, ∇²f (Section 2)."""
    region = ctx.controller.region
    notes, failed, warn = [], False, False
    kinked, unbounded, broken = set(), set(), []  # broken: the notes that fail it, for the summary
    for l, obj in enumerate(region.objectives):
        for issue in smoothness_issues(obj):
            # A kink where f < 0 is masked by max(0, f); an edge of f's domain is harmless only
            # where f rises without bound towards it (the potential keeps robots off it).
            harmless = issue.barrier if issue.edge else issue.masked
            notes.append(
                f"objective {l + 1}: {issue.description}" + (" (masked: f < 0 there)" if issue.masked and not issue.edge else "")
            )
            failed |= not harmless
            warn |= harmless
            if not harmless:
                broken.append(notes[-1])
            if not issue.masked:
                kinked.add(l)
        for issue in curvature_issues(obj):  # C¹ but not bounded in ∇²f where f ≥ 0 (Section 2)
            notes.append(f"objective {l + 1}: {issue.description}")
            broken.append(notes[-1])
            failed = True
            unbounded.add(l)  # no finite Hessian bound to sample
    try:
        geo = geometry(region)
    except RegionError as exc:
        return Check("objective_conditions", Verdict.FAILED, None, None, str(exc))
    pot = geo.potential_growth
    failed |= not pot.unbounded
    notes.append(f"the summed potential P_G is {'' if pot.unbounded else 'not '}radially unbounded ({pot.how})")
    if not pot.unbounded:
        broken.append(notes[-1])
    if pot.unbounded and not all(geo.objective_unbounded):
        notes.append("not every |f_l| -> inf, but their summed potential does: " + "; ".join(geo.bounded_objectives()))
    # Bounded f ⇒ bounded derivatives, on a box of twice the region's extent.
    worst_g = worst_h = 0.0
    undecided = 0  # sampled points where f, ∇f or ∇²f has no decided value
    rng = _rng(ctx, 2)
    for l, obj in enumerate(region.objectives):
        if l in kinked or l in unbounded:  # its Hessian has DiracDelta terms, or grows without bound
            notes.append(f"objective {l + 1}: derivative bounds not sampled ({'not C¹' if l in kinked else '∇²f unbounded'})")
            continue
        z = obj.symbols
        grad = sp.Matrix([obj.expr]).jacobian(z)
        hess = almost_everywhere(sp.hessian(obj.expr, z))  # C¹ here: the kinks are a null set
        fn = sp.lambdify(z, [obj.expr, grad, hess], modules="numpy")
        slow, overflows = None, can_overflow(obj.expr)
        pts = geo.interior_point + rng.uniform(-2, 2, size=(2000, len(z))) * geo.bounding_radius + np.asarray(obj.offset)
        for p in pts:
            with np.errstate(all="ignore"):
                f, g, h = fn(*p)
                g, h = np.asarray(g, dtype=float), np.asarray(h, dtype=float)
            infinite = np.isinf(f) or np.any(np.isinf(g)) or np.any(np.isinf(h))
            if infinite or (overflows and not (np.isfinite(f) and np.all(np.isfinite(g)) and np.all(np.isfinite(h)))):
                # a ratio of underflowed exponentials (a soft union's gradient far out) is 0/0 in
                # floats: evaluated again at 30 digits, and where that does not decide, said so
                slow = slow or sp.lambdify(z, [obj.expr, grad, hess], modules="mpmath")
                f, g, h, known = _at_30_digits(slow, p, f, g, h)
                if not known:
                    undecided += 1
                    continue
            if np.isfinite(f) and abs(f) <= 10:
                worst_g = max(worst_g, float(np.linalg.norm(g)))
                worst_h = max(worst_h, float(np.linalg.norm(h)))
    bounded = math.isfinite(worst_g) and math.isfinite(worst_h)
    failed |= not bounded
    sampled = len(region.objectives) - len(kinked | unbounded)
    if sampled:  # "max |∇²f| = 0" of no objective read as a bound (from a trial)
        others = " of the others" if sampled < len(region.objectives) else ""
        notes.append(
            f"where |f_l| <= 10 on a box of twice the region's extent: max |∇f|{others} = {worst_g:.3g}, max |∇²f| = {worst_h:.3g}"
        )
        if not bounded:
            broken.append(notes[-1])
    if undecided:
        notes.append(f"could not decide f, ∇f or ∇²f at {undecided} of the sampled points (not finite, nor at 30 digits)")
    status = Verdict.FAILED if failed else Verdict.INCONCLUSIVE if undecided else Verdict.WARNING if warn else Verdict.PASSED
    return Check(
        "objective_conditions",
        status,
        worst_g,
        None,
        "; ".join(notes),
        reason="; ".join(broken) or (notes[-1] if undecided else ""),
    )


def _at_30_digits(fn, p: np.ndarray, f, g: np.ndarray, h: np.ndarray) -> tuple[float, np.ndarray, np.ndarray, bool]:
    """(f, ∇f, ∇²f, known) at ``p`` in mpmath: an infinite float value stays (a true pole) where mpmath
    cannot evaluate it, a NaN is not known."""
    try:
        with mpmath.workdps(30):
            vals = fn(*(mpmath.mpf(float(c)) for c in p))
            flat = [vals[0], *np.asarray(vals[1], dtype=object).ravel(), *np.asarray(vals[2], dtype=object).ravel()]
            if any(isinstance(v, mpmath.mpc) and abs(v.imag) > 1e-25 * max(1, abs(v.real)) for v in flat):
                return math.nan, g, h, True  # no real value here (log of a negative number): not sampled
            flat = [float(mpmath.re(v)) for v in flat]
        f2, g2, h2 = flat[0], np.array(flat[1 : 1 + g.size]).reshape(g.shape), np.array(flat[1 + g.size :]).reshape(h.shape)
    except (ZeroDivisionError, ValueError, TypeError, OverflowError):
        nan = np.isnan(f) or np.any(np.isnan(g)) or np.any(np.isnan(h))
        return float(f), g, h, not nan
    known = not (math.isnan(f2) or np.any(np.isnan(g2)) or np.any(np.isnan(h2)))
    return f2, g2, h2, known


@check("potential_conditions")
def potential_conditions(ctx: Context) -> Check:
    """The region potentials P_l (4) and the pair potential Q (11) meet the conditions (23)–(29) use.

    P_l(0) = 0, P_l′(0⁺) = 0, P_l′ > 0 on f > 0, P_l C¹ with P_l″ a.e.; Q(r) = 0, Q′(r) = 0,
    Q′ ≤ 0 on (0, r), Q C¹ on (0, r] (:mod:`~swarmshape.symbolic.potentials`), with the
    design's k_l, r and k_ij; one line per potential saying what was proved and what sampled.
    """
    c = ctx.controller
    values = c.values(ctx.gains)
    reports = [
        potentials.region_conditions(
            P.xreplace({c.k[l]: potentials.K}), values[c.k[l]], subject=f"objective {l + 1} ({obj.label or 'f'}) P(f)"
        )
        for l, (obj, P) in enumerate(zip(c.region.objectives, c.regional.objective_potentials))
    ]
    reports.append(potentials.pair_conditions(c.pair.distance_potential, ctx.gains.r, ctx.gains.kij, subject="pair Q(d)"))
    failed = [rep for rep in reports if not rep.ok]
    sampled = sum(1 for rep in reports for cond in rep.conditions if cond.how != "proved")
    return Check(
        "potential_conditions",
        Verdict.FAILED if failed else Verdict.PASSED,
        float(len(failed)),
        0.0,
        "; ".join(rep.describe() for rep in reports)
        + f" ({sampled} condition{'' if sampled == 1 else 's'} sampled, the others proved)",
    )


@check("region_nonempty_bounded")
def region_nonempty_bounded(ctx: Context) -> Check:
    try:
        geo = geometry(ctx.controller.region)
    except RegionError as exc:
        return Check("region_nonempty_bounded", Verdict.FAILED, None, None, str(exc))
    return Check("region_nonempty_bounded", Verdict.PASSED, geo.bounding_radius, None, geo.summary())


def _smallest_scale(ctx: Context) -> tuple[float, float]:
    """(t, s): where over [0, duration] the region's world scale s(t) = |det A(t)|^(-1/n) (33) is smallest (201 samples)."""
    duration = _run_duration(ctx)
    if ctx.controller.motion.is_static or not duration > 0:
        return 0.0, 1.0
    ts = np.linspace(0.0, duration, 201)
    scales = [sim.diagnose.world_scale(ctx.controller, float(t)) for t in ts]
    k = int(np.argmin(scales))
    return float(ts[k]), float(scales[k])


@check("capacity")
def capacity(ctx: Context) -> Check:
    """Can N robots keep pairwise distance r in the region? (hexagonal / FCC packing bound)"""
    r, n, N = ctx.gains.r, ctx.controller.dimension, ctx.count
    cell = sim.diagnose.packing_cell(r, n)  # area (volume) per robot in the densest packing
    # A scaling region (33) is judged where it is smallest over the run (from a trial: verify passed
    # a shrinking circle that simulate, at the run's end, said was over capacity).
    t, s = _smallest_scale(ctx)
    # One area for the region, the one region_nonempty_bounded states; the grown one as the simulator's warnings count it.
    area, grown = s**n * ctx.geometry.area, s**n * sim.diagnose.grown_measure(ctx.controller.region, r / (2 * s))
    low, high = area / cell, grown / cell
    what = "area" if n == 2 else "volume"
    when = "" if abs(s - 1) < 1e-12 else f" at its smallest over the run (t = {t:g} s, scaled by {s:.3g})"
    detail = (
        f"{N} robots at distance >= {r:g} m; {what} {area:.4g}{when} holds about {low:.0f} by "
        f"{'hexagonal' if n == 2 else 'FCC'} packing of the centres, {high:.0f} counting the half-distance margin around it"
    )
    if N > high:
        return Check("capacity", Verdict.WARNING, N / high, 1.0, f"infeasible: {detail}; the robots cannot all keep r")
    if N > 0.9 * low:
        return Check("capacity", Verdict.WARNING, N / low, 0.9, f"tight: {detail}")
    return Check("capacity", Verdict.PASSED, N / low, 0.9, detail)


# ----------------------------------------------------------------------------- V̇ identity


class VdotEvaluator:
    """dV/dt along the closed loop by AD, robot by robot and pair by pair, and (29).

    Calling it at a state of the swarm (as :func:`random_state` draws) gives the
    derivative of V (23) by automatic differentiation along the closed loop (20)–(21)
    and the closed form (29); the ``vdot_identity`` check compares the two.

    Parameters
    ----------
    ctx
        The design, gains and sampling settings.

    Attributes
    ----------
    magnitude
        After a call, the sum of the absolute values of every term summed into dV/dt and
        into (29): the scale their rounding error is relative to.
    """

    magnitude: float = 0.0

    def __init__(self, ctx: Context) -> None:
        d = ctx.design
        self.ctx, self.design = ctx, d
        ins = d.robot.sx_in()
        outs = dict(zip(codegen.ROBOT_OUTPUTS, d.robot.call(ins)))
        t, x, v, th, rho = ins[:5]
        Vi = outs["V"]
        grads = [ca.gradient(Vi, z) for z in (t, x, v, th, rho)]
        self.robot = ca.Function("vdot_robot", ins, [outs["acc"], outs["thetahat_dot"], outs["Vdot"], Vi, *grads])
        pin = d.pair.sx_in()
        pout = d.pair.call(pin)
        Q = pout[2]
        self.pair = ca.Function(
            "vdot_pair",
            pin,
            [
                pout[0],
                pout[1],
                ca.gradient(Q, pin[0]),
                ca.gradient(Q, pin[1]),
                ca.jacobian(pout[0], pin[0]),
                ca.jacobian(pout[0], pin[1]),
            ],
        )
        self._rmap: dict[int, ca.Function] = {}
        self._pmap: dict[int, ca.Function] = {}
        self._projection = codegen.projection_function(d) if ctx.controller.bounds else None
        self._last: tuple = ()

    def projection(self) -> np.ndarray:
        """Each robot's Π (:attr:`~swarmshape.symbolic.LayeredTerms.projection`) at the state of the last call.

        V̇ = (29) + Π under the projected adaptation law (21); all 0 without bounds.
        """
        t, X, V, H, rho, rhod, alpha, theta = self._last
        if self._projection is None:
            return np.zeros(len(X))
        fm = self._projection.map(len(X), "serial")
        return np.asarray(fm(np.full((1, len(X)), t), X.T, V.T, H.T, rho.T, rhod.T, alpha[None, :], theta.T)).ravel()

    def __call__(self, t: float, X, V, H, alpha, theta, pi, pj) -> tuple[float, float, float]:
        """(dV/dt by AD, closed form (29), V) at one state of the swarm."""
        N, n = X.shape
        g = self.ctx.gains
        P = len(pi)
        if P:
            ii, jj = codegen.backends.pad_pairs(pi, pj)
            cap = len(ii)
            if cap not in self._pmap:
                self._pmap[cap] = self.pair.map(cap, "serial")
            fm = self._pmap[cap]
            F, Fd, dQi, dQj, Ji, Jj = (np.asarray(o) for o in fm(X[ii].T, X[jj].T, V[ii].T, V[jj].T))
            F, Fd, dQi, dQj = F.T[:P], Fd.T[:P], dQi.T[:P], dQj.T[:P]
            # Mapped n x n Jacobians come side by side, (n, n * cap): block k is pair k.
            Ji = Ji.reshape(n, cap, n).transpose(1, 0, 2)[:P]
            Jj = Jj.reshape(n, cap, n).transpose(1, 0, 2)[:P]
        else:
            F = Fd = dQi = dQj = np.zeros((0, n))
            Ji = Jj = np.zeros((0, n, n))
        rho = np.zeros((N, n))
        rhod = np.zeros((N, n))
        np.add.at(rho, pi, F)
        np.add.at(rhod, pi, Fd)
        self._last = (t, X, V, H, rho, rhod, alpha, theta)
        if N not in self._rmap:
            self._rmap[N] = self.robot.map(N, "serial")
        rm = self._rmap[N]
        acc, thd, vdot, Vi, dt, dx, dv, dth, drho = (
            np.asarray(o) for o in rm(np.full((1, N), t), X.T, V.T, H.T, rho.T, rhod.T, alpha[None, :], theta.T)
        )
        acc, thd, dx, dv, dth, drho = acc.T, thd.T, dx.T, dv.T, dth.T, drho.T
        # True time derivative of ρ_i along the motion, from the AD Jacobians of the force.
        rho_true = np.zeros((N, n))
        if P:
            np.add.at(rho_true, pi, np.einsum("kab,kb->ka", Ji, V[pi]) + np.einsum("kab,kb->ka", Jj, V[pj]))
        dV = float(np.sum(dt) + np.sum(dx * V) + np.sum(dv * acc) + np.sum(dth * thd) + np.sum(drho * rho_true))
        # Pair part of (23): ½ γ k_p Σ over ordered pairs of Q_ij.
        half = 0.5 * g.gamma * g.kp
        dV += half * float(np.sum(dQi * V[pi]) + np.sum(dQj * V[pj]))
        Vtot = float(np.sum(Vi))
        # the size of what was summed: the scale of the rounding in dV and (29)
        self.magnitude = float(
            np.sum(np.abs(dt)) + np.sum(np.abs(dx * V)) + np.sum(np.abs(dv * acc)) + np.sum(np.abs(dth * thd))
            + np.sum(np.abs(drho * rho_true)) + half * (np.sum(np.abs(dQi * V[pi])) + np.sum(np.abs(dQj * V[pj])))
            + np.sum(np.abs(vdot))
        )  # fmt: skip
        return dV, float(np.sum(vdot)), Vtot


#: Scatter of a random state's robots about the region's interior point, in bounding radii:
#: in and out of the region (``FAR``), or at it, inside and just outside (``NEAR``).
FAR, NEAR = 0.8, 0.25


def spread_of_state(k: int) -> float:
    """The scatter of the identities' k-th random state: every other one a swarm at the region.

    Far out the terms of a steep f (a quartic's α k_p |Δξ|² reaches 1e18) dilute a left-over
    term to 1e-10 of (29) (from a trial), so ``vdot_identity`` and ``moving_region_identity``
    judge states at the region too.
    """
    return NEAR if k % 2 else FAR


def random_state(ctx: Context, rng: np.random.Generator, N: int, spread: float = FAR) -> tuple:
    """A random state of N robots at which the identities of the paper are sampled.

    Robots in and out of the region (scattered ``spread`` bounding radii about its interior
    point: :data:`FAR`, or :data:`NEAR` for a swarm at the region, where a run spends its
    time), a quarter of them closer than r to another (so
    the pair terms (8)–(12) are active), random velocities about the path's and random
    estimates θ̂ about the true parameters; only where every f_l is defined
    (:meth:`Context.defined_at`).

    Returns
    -------
    tuple
        ``(t, X, V, H, alpha, theta, pi, pj)``: time, positions, velocities, estimates
        (N, n), (N, n), (N, p), gains α_i (N,), true parameters (N, p), and the ordered
        neighbour pairs within r_N.
    """
    c = ctx.controller
    n, p = c.dimension, len(c.theta_hat)
    t = float(rng.uniform(0, identity_horizon(ctx)))
    geo = ctx.geometry
    A = c.motion.body_map_at(t)
    xo, vo, _ = c.path.at(t)
    Z = geo.interior_point + rng.normal(scale=spread * geo.bounding_radius, size=(N, n))
    X = xo + np.linalg.solve(A, Z.T).T
    k = max(1, N // 4)
    X[:k] = X[k : 2 * k] + rng.normal(scale=0.5 * ctx.gains.r, size=(k, n))  # pairs closer than r
    # A robot where an f_l is not defined (log(x1 + 0.5) at x1 < -0.5) is not a state of the
    # closed loop (a run there diverges): drawn again, so (29) is judged where it has a value.
    # A design defined everywhere draws nothing more, so its states are the same.
    for _ in range(100):
        bad = ~ctx.defined_at((X - xo) @ A.T)
        if not bad.any():
            break
        Z = geo.interior_point + rng.normal(scale=spread * geo.bounding_radius, size=(int(bad.sum()), n))
        X[bad] = xo + np.linalg.solve(A, Z.T).T
    V = vo + rng.normal(size=(N, n))
    H = np.asarray(c.model.true_values) * rng.uniform(0, 2, size=(N, p)) + rng.normal(scale=0.1, size=(N, p))
    alpha = rng.uniform(0.5, 1.5, size=N) * float(np.mean(ctx.gains.alpha))
    theta = np.tile(c.model.true_values, (N, 1))
    nl = sim.NeighbourList(ctx.gains.r, ctx.gains.rN)
    pi, pj = nl(X)
    return t, X, V, H, alpha, theta, pi, pj


def on_the_bounds(ctx: Context, H: np.ndarray, rng: np.random.Generator, beyond: bool) -> np.ndarray:
    """``H`` with each bounded θ̂_k of every robot put exactly on lo_k or hi_k, or (``beyond``) past it.

    The states where the projected adaptation law (21) switches: on a bound the step
    H(θ̂_k − hi_k; 1) is 1, so the projection acts whenever τ_k points outwards.
    """
    H = H.copy()
    names = [str(s) for s in ctx.controller.theta]
    for name, (lo, hi) in ctx.controller.bounds.items():
        k = names.index(name)
        upper = rng.random(len(H)) < 0.5
        past = rng.uniform(0, 0.5, size=len(H)) * (hi - lo) if beyond else 0.0
        H[:, k] = np.where(upper, hi + past, lo - past)
    return H


def _vdot_residuals(ctx: Context, K: int, salt: int):
    """V̇ by AD against (29) + Π at K random states (:func:`random_state`).

    With parameter bounds a third of the states have every bounded θ̂_k on a bound and a
    third beyond one (:func:`on_the_bounds`, from a generator of its own, so the states of
    a design without bounds are today's).  Returns the residuals of V̇ = (29) + Π (+ L)
    relative to the summed terms' magnitude, V̇, (29), per state the summed Π and the
    number of robots with Π ≠ 0, and the scaling term L of a region fed forward that
    scales (:func:`_moving_left_over`; 0 otherwise).
    """
    ev = VdotEvaluator(ctx)
    rng = _rng(ctx, salt)
    placer = _rng(ctx, salt + 1000)
    left_over = _moving_left_over(ctx) if ctx.controller.motion.leaves_pair_term else None
    res, dvs, cls, pis, active, lefts = [], [], [], [], [], []
    for k in range(K):
        t, X, V, H, alpha, theta, pi, pj = random_state(ctx, rng, ctx.robots, spread_of_state(k))
        if ctx.controller.bounds and k % 3:
            H = on_the_bounds(ctx, H, placer, beyond=k % 3 == 2)
        dV, closed, _ = ev(t, X, V, H, alpha, theta, pi, pj)
        proj = ev.projection()
        Pi = float(np.sum(proj))
        L = left_over(t, X, alpha) if left_over is not None else 0.0
        res.append(abs(dV - closed - Pi - L) / max(ev.magnitude, 1.0))
        dvs.append(dV)
        cls.append(closed)
        pis.append(Pi)
        active.append(int(np.count_nonzero(proj)))
        lefts.append(L)
        if ctx.progress and k % 50 == 0:
            ctx.progress(f"vdot_identity {k}/{K}")
    return np.array(res), np.array(dvs), np.array(cls), np.array(pis), np.array(active), np.array(lefts)


def bounds_violations(ctx: Context) -> list[str]:
    """The true parameters outside their bounds, each as 'name = value outside [lo, hi]'."""
    c = ctx.controller
    true = dict(zip((str(s) for s in c.theta), c.model.true_values))
    return [
        f"{name} = {true[name]:g} outside [{lo:g}, {hi:g}]" for name, (lo, hi) in c.bounds.items() if not lo <= true[name] <= hi
    ]


@check("vdot_identity")
def vdot_identity(ctx: Context) -> Check:
    """dV/dt along the closed loop (AD, including ∂V/∂t) equals the closed form (29) + Π.

    Π is what the projected adaptation law (21) adds (0 without bounds; derived by hand
    from V (23) in ``symbolic/controller.py``, :attr:`~swarmshape.symbolic.LayeredTerms.projection`); it
    must be ≤ 0, which holds when every true θ_k lies in its bounds: a true parameter
    outside them fails the check, named.
    """
    res, dv, closed, pis, active, lefts = _vdot_residuals(ctx, ctx.states, 10)
    worst = float(np.max(res))
    status = Verdict.PASSED if worst <= VDOT_TOL else Verdict.FAILED
    detail = (
        f"{ctx.states} random states of {ctx.robots} robots (t random; robots in and out of the region, every other "
        f"state a swarm at it; pairs closer than r, random velocities and estimates): largest relative residual {worst:.2e} (|dV/dt − (29)| over "
        f"the summed terms' magnitude)"
    )
    if ctx.controller.bounds:
        box = ", ".join(f"{k} in [{lo:g}, {hi:g}]" for k, (lo, hi) in ctx.controller.bounds.items())
        outside = bounds_violations(ctx)
        positive = float(np.max(pis))
        detail = (
            f"{detail} of V̇ = (29) + Π under the projection onto {box} (a third of the states with every bounded θ̂ "
            f"on a bound, a third beyond one); Π from {float(np.min(pis)):.3g} to {positive:.3g} (must be <= 0), "
            f"active (Π ≠ 0) at {int(np.count_nonzero(active))} of {ctx.states} states, {int(np.sum(active))} robot-states"
        )
        reason = ""
        if outside:
            status = Verdict.FAILED
            reason = "true parameter " + ", ".join(outside) + ": Π ≤ 0 needs every true θ_k inside its bounds"
        elif positive > 0:
            status = Verdict.FAILED
            reason = f"Π > 0 at {int(np.sum(pis > 0))} states"
        detail += f"; {reason}" if reason else ""
    else:
        reason = ""
    if ctx.controller.motion.leaves_pair_term:
        # as Π: V̇ = (29) + L, and V̇ ≤ (29) needs L ≤ 0, which holds while the region grows
        T = identity_horizon(ctx)
        detail = detail.replace("|dV/dt − (29)|", "|dV/dt − (29) − L|")
        detail += (
            f"; of V̇ = (29) + L, L = {SCALING_TERM} the scaling region's term (fed forward), from {float(np.min(lefts)):.3g} "
            f"to {float(np.max(lefts)):.3g} at t in [0, {T:g}] s (must be <= 0)"
        )
        if float(np.max(lefts)) > 0 and status == Verdict.PASSED:
            status = Verdict.FAILED
            reason = f"L > 0 at {int(np.sum(lefts > 0))} states: the region shrinks during [0, {T:g}] s, so V may increase"
            detail += f"; {reason}"
    if status == Verdict.FAILED and not reason:
        reason = f"largest relative residual {worst:.2e} of (29) (tolerance {VDOT_TOL:g} of the summed terms)"
    data = {"residuals": res, "numeric": dv, "closed": closed, "projection": pis, "scaling": lefts}
    return Check("vdot_identity", status, worst, VDOT_TOL, detail, data, reason=reason)


@check("force_cancellation")
def force_cancellation(ctx: Context) -> Check:
    """Σ_i Δρ_i = 0 (the interaction forces cancel in pairs), at random states and along the run."""
    rng = _rng(ctx, 11)
    be = ctx.backend
    worst = 0.0
    for _ in range(max(10, ctx.states // 10)):
        _, X, V, _, _, _, pi, pj = random_state(ctx, rng, ctx.robots)
        rho, _ = be.interactions(X, V, pi, pj)
        worst = max(worst, float(np.linalg.norm(rho.sum(axis=0)) / max(np.abs(rho).sum(), 1e-300)))
    traj = ctx.trajectory
    along = float(np.max(traj.force_sum)) if traj is not None and len(traj.times) else float("nan")
    status = Verdict.PASSED if worst <= ROUNDING_TOL and (not math.isfinite(along) or along <= 1e-9) else Verdict.FAILED
    detail = f"max ‖Σ Δρ_i‖ / Σ‖Δρ_i‖ = {worst:.2e} at random states; max ‖Σ Δρ_i‖ along the trajectory {along:.2e}"
    if why := stopped(traj):  # the random states decide; the samples to the stop are what there is
        detail += f" ({why})"
    return Check(
        "force_cancellation", status, worst, ROUNDING_TOL, detail, {"force_sum": None if traj is None else traj.force_sum}
    )


@check("pair_antisymmetry")
def pair_antisymmetry(ctx: Context) -> Check:
    """(9)–(10) for the generated pair term: g_ij = g_ji and the forces are opposite."""
    rng = _rng(ctx, 12)
    n = ctx.controller.dimension
    P = 512
    xi = rng.normal(scale=ctx.gains.r, size=(P, n))
    xj = xi + rng.normal(scale=0.6 * ctx.gains.r, size=(P, n))
    vi, vj = rng.normal(size=(P, n)), rng.normal(size=(P, n))
    fm = ctx.design.pair.map(P, "serial")
    a = [np.asarray(o) for o in fm(xi.T, xj.T, vi.T, vj.T)]
    b = [np.asarray(o) for o in fm(xj.T, xi.T, vj.T, vi.T)]
    scale = max(float(np.max(np.abs(a[0]))), 1e-300)
    worst = max(
        float(np.max(np.abs(a[0] + b[0]))) / scale, float(np.max(np.abs(a[2] - b[2]))) / max(float(np.max(np.abs(a[2]))), 1e-300)
    )
    status = Verdict.PASSED if worst <= ROUNDING_TOL else Verdict.FAILED
    return Check(
        "pair_antisymmetry",
        status,
        worst,
        ROUNDING_TOL,
        f"{P} random pairs, {int(np.sum(np.linalg.norm(xi - xj, axis=1) < ctx.gains.r))} closer than r: max |Δρ_ij + Δρ_ji| and |Q_ij − Q_ji| relative {worst:.2e}",
    )


# ----------------------------------------------------------------------------- symbolic V̇


def symbolic_difference(ctx: Context, N: int) -> tuple[sp.Expr, list[sp.Symbol]]:
    """V̇ − (29) − Π (Section 3) for N robots, unexpanded, and its activation symbols.

    V (23) of N symbolic robots (positions ``X{i}_k``, velocities ``V{i}_k``, estimates
    ``H{i}_k``) differentiated along the closed loop (20)–(21), less the closed form (29)
    and less Π, what a projected adaptation law (21) adds (0 without bounds; its steps in
    θ̂ and τ stay Heaviside atoms, which the prover treats with H² = H).
    Each max(0, f_l) of robot i is replaced by ``a{i}_{l}`` f_l and each pair's max(0, g_ij)
    by ``b{i}_{j}`` g_ij: with the activations 0 or 1, every case is one polynomial identity.
    """
    c = ctx.controller
    n = c.dimension
    # Exact gains: a float would leave rounding remainders that are not zero symbolically.
    values = {k: sp.Rational(repr(float(v))) for k, v in c.values(ctx.gains).items()}
    p = c.pair
    robots = []
    for i in range(N):
        X = sp.Matrix(sp.symbols(f"X{i}_1:{n + 1}", real=True))
        Vv = sp.Matrix(sp.symbols(f"V{i}_1:{n + 1}", real=True))
        H = sp.Matrix(sp.symbols(f"H{i}_1:{len(c.theta_hat) + 1}", real=True))
        robots.append((X, Vv, H))
    act_f = [[sp.Symbol(f"a{i}_{l}") for l in range(len(c.k))] for i in range(N)]
    act_g = {(i, j): sp.Symbol(f"b{i}_{j}") for i, j in itertools.combinations(range(N), 2)}

    def activate(expr, acts: list[tuple[sp.Expr, sp.Symbol]]):
        rep = {}
        for node in sp.preorder_traversal(expr):
            if isinstance(node, (sp.Max, sp.Heaviside)):
                arg = node.args[1] if isinstance(node, sp.Max) else node.args[0]
                for val, sym in acts:
                    if sp.expand(arg - val) == 0:
                        rep[node] = sym * arg if isinstance(node, sp.Max) else sym
        return expr.xreplace(rep)

    exprs = []
    for i in range(N):
        Xi, Vi, Hi = robots[i]
        F = sp.zeros(n, 1)
        Fd = sp.zeros(n, 1)
        for j in range(N):
            if j == i:
                continue
            Xj, Vj, _ = robots[j]
            sub = {**dict(zip(p.xi, Xi)), **dict(zip(p.xj, Xj)), **dict(zip(p.vi, Vi)), **dict(zip(p.vj, Vj))}
            key = act_g[(min(i, j), max(i, j))]
            gval = p.g.xreplace(sub)
            F += activate(p.force.xreplace(sub), [(gval, key)])
            Fd += activate(p.force_dot.xreplace(sub), [(gval, key)])
        sub = {
            **dict(zip(c.x, Xi)),
            **dict(zip(c.v, Vi)),
            **dict(zip(c.theta_hat, Hi)),
            **dict(zip(c.rho, F)),
            **dict(zip(c.rho_dot, Fd)),
        }
        fvals = [fl.xreplace(sub) for fl in c.regional.f]
        acts = list(zip(fvals, act_f[i]))
        terms = {
            "V": c.layered.V,
            "Vdot": c.layered.Vdot + c.layered.projection,
            "plant_force": c.plant.force,
            "theta_hat_dot": c.layered.theta_hat_dot,
        }
        e = {k: activate(term.xreplace(sub).xreplace(values), acts) for k, term in terms.items()}
        e["M"] = c.plant.M.xreplace(sub).xreplace(values)
        exprs.append(e)
    V = sum((e["V"] for e in exprs), sp.Integer(0))
    for (i, j), key in act_g.items():
        sub = {**dict(zip(p.xi, robots[i][0])), **dict(zip(p.xj, robots[j][0]))}
        gval = p.g.xreplace(sub).xreplace(values)
        V += activate((values[c.gamma] * values[c.kp] * p.potential.xreplace(sub)).xreplace(values), [(gval, key)])
    state = [s for X, Vv, H in robots for s in (*X, *Vv, *H)]
    field_ = []
    for (_, Vv, _), e in zip(robots, exprs):
        field_ += [*Vv, *(e["M"].LUsolve(e["plant_force"])), *e["theta_hat_dot"]]
    alpha_vals = {c.alpha: sp.Rational(repr(float(np.mean(ctx.gains.alpha))))}
    theta_vals = dict(zip(c.theta, c.model.true_values))
    dV = sp.diff(V, c.t) + sum(sp.diff(V, s) * f for s, f in zip(state, field_))
    closed = sum((e["Vdot"] for e in exprs), sp.Integer(0))
    if c.motion.leaves_pair_term:
        # L = γ k_p (ṡ/s) Σ_pairs Q′(d) d (SCALING_TERM), written as γ k_p (ṡ/s) Σ_pairs F_ijᵀ (x_i − x_j)
        # with F_ij = ∂Q/∂x_i the design's own pair force (its atoms, 1/d² of a barrier, are then
        # those of V̇), each pair with its activation b_ij
        rate = c.motion.scale.diff(c.t) / c.motion.scale
        for (i, j), key in act_g.items():
            Xi, Xj = robots[i][0], robots[j][0]
            sub = {**dict(zip(p.xi, Xi)), **dict(zip(p.xj, Xj)), **dict(zip(p.vi, robots[i][1])), **dict(zip(p.vj, robots[j][1]))}
            F = activate(p.force.xreplace(sub), [(p.g.xreplace(sub), key)])
            closed += (values[c.gamma] * values[c.kp] * rate * (F.T * (Xi - Xj))[0]).xreplace(values)
    diff = (dV - closed).xreplace({**alpha_vals, **{k: sp.Rational(repr(v)) for k, v in theta_vals.items()}})
    acts_all = [a for row in act_f for a in row] + list(act_g.values())
    return diff, acts_all


def _case_label(acts: list[sp.Symbol], case: tuple[int, ...]) -> str:
    return ",".join(f"{a}={v}" for a, v in zip(acts, case))


def _symbolic_for(
    ctx: Context, N: int, rng: np.random.Generator, note: Callable[[str], None]
) -> tuple[str, int, int, dict[str, str]]:
    """One swarm size of ``symbolic_vdot_identity``: (line, cases shown non-zero, cases left undecided, files)."""
    diff, acts = symbolic_difference(ctx, N)
    screened = screen_cases(diff, acts, rng, SYMBOLIC_POINTS, first_nonzero=True)
    total = 2 ** len(acts)
    shown = [(case, j) for case, j in screened if j.nonzero]
    if not shown:
        note(
            f"N = {N}: none of the {total} cases is non-zero at {SYMBOLIC_POINTS} random rational points (50 digits); "
            "reducing V̇ − (29) to prove it"
        )
    if shown:
        case, j = shown[0]
        rem = diff.xreplace(dict(zip(acts, case)))
        name = f"symbolic_remainder_N{N}_" + _case_label(acts, case).replace(",", "_").replace("=", "-") + ".txt"
        text = f"# V̇ − (29), N = {N}, case [{_case_label(acts, case)}], unexpanded ({j.describe()})\n{sp.sstr(rem)}\n"
        rest = f"; the other {total - len(screened):,} cases are not screened" if len(screened) < total else ""
        line = (
            f"N = {N}: case {len(screened):,} of {total:,}, [{_case_label(acts, case)}], is shown non-zero: {j.describe()}"
            f"{rest}; the remainder (unexpanded, in {name}): {shorten_expression(sp.sstr(rem), 200)}"
        )
        return line, len(shown), 0, {name: text}
    normal = identity_normal_form(diff, acts)
    if normal == 0:
        return f"N = {N}: all {total} activation cases proved (V̇ − (29) reduces to 0)", 0, 0, {}
    # atoms holding an activation (sqrt(1 + a² f²)) only simplify once it is 0 or 1: reduce case by case
    rems = {case: identity_normal_form(normal.xreplace(dict(zip(acts, case))), acts) for case, _ in screened}
    left = [(case, rem) for case, rem in rems.items() if rem != 0]
    if not left:
        return f"N = {N}: all {total} activation cases proved (V̇ − (29) reduces to 0 in each)", 0, 0, {}
    judged = [(case, rem, judge_remainder(rem, rng, SYMBOLIC_POINTS)) for case, rem in left]
    bad = [x for x in judged if x[2].nonzero]
    case, rem, j = (bad or judged)[0]
    name = f"symbolic_remainder_N{N}_" + _case_label(acts, case).replace(",", "_").replace("=", "-") + ".txt"
    files = {name: f"# V̇ − (29), N = {N}, case [{_case_label(acts, case)}], reduced ({j.describe()})\n{sp.sstr(rem)}\n"}
    quote = f"e.g. [{_case_label(acts, case)}]: {j.describe()}; remainder (in {name}): {shorten_expression(sp.sstr(rem), 200)}"
    if bad:
        return f"N = {N}: {len(bad)} of {total} cases leave a remainder shown non-zero, {quote}", len(bad), 0, files
    return (
        f"N = {N}: {total - len(left)} of {total} cases proved; the reduction left a remainder in {len(left)} that evaluates to 0 (a zero it cannot see), {quote}",
        0,
        len(left),
        files,
    )


#: Random rational points at which every case is evaluated (and a remainder SymPy leaves is judged).
SYMBOLIC_POINTS = 3


@check("symbolic_vdot_identity")
def symbolic_vdot_identity(ctx: Context) -> Check:
    """For N = 2 and 3 robots, V̇ − (29) − Π is identically zero in every activation case.

    Π is the projection's share (:func:`symbolic_difference`; 0 for the paper's law (21)).

    Each case is first evaluated at random rational points at 50 digits: the first one shown
    non-zero fails the check at once, without any expansion, the remaining cases and swarm
    sizes not run (whatever the time budget left).  Otherwise V̇ − (29) is expanded as a
    polynomial and reduced modulo a² = a and sin² + cos² = 1
    (:func:`~swarmshape.verify.remainder.identity_normal_form`): ``passed`` when it reduces
    to 0, ``failed`` when a case's remainder is shown non-zero at a random rational point,
    ``inconclusive`` when every remainder left evaluates to 0 there (a zero the reduction
    cannot see).  The first remainder per N is in
    ``data["files"]``, written beside the report, and handed to the report as soon as a
    line names it (``ctx.keep_files``), so that a check stopped by its budget keeps it.
    """
    c = ctx.controller
    rng = _rng(ctx, 13)
    lines, shown, undecided, total, files = [], 0, 0, 0, {}

    def note(text: str) -> None:  # what is established so far: kept by a time budget that stops the check
        if ctx.progress:
            ctx.progress(text)

    for N in (2, 3):
        if shown:
            lines.append(f"N = {N}: not run (a smaller swarm already shows V̇ − (29) non-zero)")
            continue
        if N not in ctx.symbolic_robots:
            terms = len(c.k) * N + N * (N - 1) // 2
            lines.append(f"N = {N}: not run ({2**terms} activation cases; ask with --symbolic-robots 2 3)")
            continue
        line, bad, left, written = _symbolic_for(ctx, N, rng, lambda text: note("; ".join([*lines, text])))
        lines.append(line)
        shown, undecided, total, files = shown + bad, undecided + left, total + 1, {**files, **written}
        if written and ctx.keep_files:
            ctx.keep_files(written)
        note("; ".join(lines))
    status = (
        Verdict.NOT_APPLICABLE
        if not total
        else Verdict.FAILED
        if shown
        else Verdict.INCONCLUSIVE
        if undecided
        else Verdict.PASSED
    )
    detail = "; ".join(lines)
    if c.bounds:
        detail += " (here V̇ − (29) less Π, the projection's share, with its steps in θ̂ and τ)"
    if c.motion.leaves_pair_term:
        detail += f" (here V̇ − (29) less L = {SCALING_TERM}, the scaling region's pair term, each pair with its activation)"
    return Check("symbolic_vdot_identity", status, float(shown), 0.0, detail, {"files": files})


# ----------------------------------------------------------------------------- trajectory


@check("vdot_nonpositive_trajectory")
def vdot_nonpositive_trajectory(ctx: Context) -> Check:
    """Along a simulated run V never increases, and V(t) − V(t_s) = ∫ V̇ dt with V̇ from (29).

    The integral q(t) of the closed form (29) is integrated with the state under the same
    error control (``simulate(..., vdot_integral=True)``), so the identity is checked at
    every saved time rather than by differencing V between samples.  The verdict is on
    t ≥ t_s, after the first transient (0.25 s or 5 % of the run): while robots metres
    outside are pulled in at 10^3–10^4 m/s, DOPRI5 takes ~10^5 stability-limited steps
    in a few milliseconds and its global error, not the identity, dominates the gap
    (measured on paper-circle-outside: 1.3e-2 of V(0) at rtol 1e-5, 5e-4 at 1e-6). The
    gap over the whole run is stated too; the identity at such states is what
    ``vdot_identity`` checks exactly.
    """
    traj = ctx.trajectory
    if traj is None or len(traj.times) < 3 or traj.vdot_integral is None:
        if why := stopped(traj):  # a run that stopped before its third sample is not "no trajectory"
            return Check("vdot_nonpositive_trajectory", Verdict.INCONCLUSIVE, None, None, f"{why}: fewer than 3 samples")
        return Check("vdot_nonpositive_trajectory", Verdict.NOT_APPLICABLE, None, None, "no trajectory")
    V, t, closed, q = traj.lyapunov, traj.times, traj.vdot, traj.vdot_integral
    incr = float(max(0.0, np.max(np.diff(V) / np.maximum(np.abs(V[:-1]), 1e-300))))
    s = int(np.searchsorted(t, t[0] + max(0.25, 0.05 * (t[-1] - t[0]))))
    if len(t) - s < 3:
        s = 0
    drop, integral = V[s:] - V[s], q[s:] - q[s]
    scale = max(float(np.max(np.abs(drop))), float(np.max(np.abs(integral))), 1e-300)
    # With projection V̇ = (29) + Π, Π ≤ 0: V(t) − V(t_s) ≤ ∫ (29) dt, the difference being ∫ Π;
    # a scaling region fed forward adds L (SCALING_TERM), ≤ 0 while it grows: one-sided the same way
    scaling = ctx.controller.motion.leaves_pair_term
    projected = bool(ctx.controller.bounds) or scaling
    excess = np.maximum(drop - integral, 0.0) if projected else np.abs(drop - integral)
    k = int(np.argmax(excess))
    gap = float(excess[k] / scale)
    whole = float(np.max(np.abs(V - V[0] - q)) / max(abs(float(V[0])), 1e-300))
    # DOPRI5 at rtol 1e-6 leaves up to 1e-4 of the change (measured on the five paper
    # scenarios and ball3d; fine ring worst); a sign-flipped adaptation law gives ~2.
    tol_gap = 1e-3
    status = Verdict.PASSED if incr <= 1e-6 and gap <= tol_gap else Verdict.FAILED
    extra = "Π" if not scaling else "L" if not ctx.controller.bounds else "Π + L"
    against = (
        f"V(t) − V(t_s) ≤ ∫ V̇ (29) dt (V̇ = (29) + {extra}, and {extra} ≤ 0 where the premise holds: "
        "projection onto bounds holding θ, a region that grows; the smallest V(t) − V(t_s) − ∫ (29) dt is "
        f"{float(np.min(drop - integral)) / scale:.2e} of the change): largest excess"
        if projected
        else "V(t) − V(t_s) against ∫ V̇ (29) dt: max difference"
    )
    detail = (
        f"{len(t)} samples over {t[-1]:.3g} s (status {traj.status}): largest relative increase of V {incr:.2e} (tolerance 1e-6); "
        f"from t_s = {t[s]:.3g} s, {against} {gap:.2e} of the change {scale:.3g} "
        f"(tolerance {tol_gap:g}), worst at t = {t[s + k]:.3g} s; from t = 0: {whole:.2e} of V(0) = {V[0]:.3g}"
    )
    data = {
        "t": t, "V": V, "fd": np.gradient(V, t), "closed": closed, "integral": q, "t_s": s, "change": scale, "tolerance": tol_gap,
    }  # fmt: skip
    if (why := stopped(traj)) and status == Verdict.PASSED:
        status, detail = Verdict.INCONCLUSIVE, f"{why}: {detail}"
    broke = [f"V rose by {incr:.2e} of itself between samples (tolerance 1e-6)"] if incr > 1e-6 else []
    if gap > tol_gap:
        broke.append(f"V(t) − V(t_s) and ∫ V̇ (29) dt differ by {gap:.2e} of the change (tolerance {tol_gap:g})")
    return Check("vdot_nonpositive_trajectory", status, gap, tol_gap, detail, data, reason=" and ".join(broke))


@check("certified_bounds")
def certified_bounds(ctx: Context) -> Check:
    """The bounds V(t) ≤ V(0) certifies (:mod:`swarmshape.sim.certified`), against the run.

    f_l, the distance outside the region, ‖s_i‖, ‖θ̂_i − θ_i‖ and, with a pair potential
    that grows without bound at 0, the smallest pair distance.  ``failed`` when the
    simulated run goes past one (beyond integration error): the run and its derivation
    disagree; ``not applicable`` when the design's V may increase (a scaling region, a
    rotation not fed forward).  The detail says how loose each bound was.
    """
    traj = ctx.trajectory
    cert = None if traj is None else traj.certified
    if cert is None or not cert.applies:
        why = "no trajectory" if cert is None else cert.reason
        return Check("certified_bounds", Verdict.NOT_APPLICABLE, None, None, f"nothing certified: {why}")
    parts = []
    for b in cert.bounds:
        sign = "≤" if b.kind == "max" else "≥"
        if b.bound is None:
            parts.append(f"{b.quantity}: not bounded ({b.how}), reached {b.observed:.3g}")
        else:
            loose = f", {b.looseness:.3g}× loose" if b.looseness else ""
            parts.append(f"{b.quantity} {sign} {b.bound:.3g} (reached {b.observed:.3g}{loose})")
    broken = cert.broken
    whole = _run_duration(ctx)
    part = f" (verify's run, of the scenario's {whole:g} s)" if whole > float(traj.times[-1]) + 1e-9 else ""
    head = f"V(0) = {cert.lyapunov_initial:.4g} over {traj.times[-1]:.3g} s{part}: "
    if broken:
        names = ", ".join(f"{b.quantity} reached {b.observed:.6g} past {b.bound:.6g}" for b in broken)
        return Check("certified_bounds", Verdict.FAILED, float(len(broken)), 0.0, head + f"BROKEN: {names}; " + "; ".join(parts))
    if why := stopped(traj):
        return Check(
            "certified_bounds",
            Verdict.INCONCLUSIVE,
            0.0,
            0.0,
            f"{why}: " + head + "; ".join(parts),
            {"certified": cert.as_dict()},
        )
    return Check("certified_bounds", Verdict.PASSED, 0.0, 0.0, head + "; ".join(parts), {"certified": cert.as_dict()})


@check("cancellation_certificate")
def cancellation_certificate(ctx: Context) -> Check:
    """Can the region forces of the robots outside balance, Σ λ_i Δξ_i = 0 (31)–(32)? An LP decides."""
    import cvxpy as cp

    if ctx.configuration is not None:
        X, t, where = ctx.configuration, 0.0, "the given configuration at t = 0"
    else:
        traj = ctx.trajectory
        if traj is None or not len(traj.times):
            return Check("cancellation_certificate", Verdict.NOT_APPLICABLE, None, None, "no configuration")
        X, t, where = traj.X[-1], float(traj.times[-1]), f"the final state (t = {float(traj.times[-1]):g} s)"
        if why := stopped(traj):  # the LP decides about that configuration whatever came after it
            where = f"the last saved state (t = {t:g} s; {why})"
    N, n = X.shape
    be = ctx.backend
    zeros = np.zeros((N, n))
    out = be.robot_terms(
        t,
        X,
        zeros,
        np.zeros((N, ctx.design.p)),
        zeros,
        zeros,
        codegen.Swarm(np.ones(N), np.tile(ctx.controller.model.true_values, (N, 1))),
    )
    xi = out["xi"]
    outside = np.where(np.linalg.norm(xi, axis=1) > 0)[0]
    if len(outside) == 0:
        return Check(
            "cancellation_certificate",
            Verdict.PASSED,
            0.0,
            None,
            f"{where}: no robot outside the region, so every Δξ_i = 0 already",
        )
    G = xi[outside] / np.linalg.norm(xi[outside], axis=1, keepdims=True)
    w = cp.Variable(n)
    sep = cp.Problem(cp.Minimize(0), [G @ w >= 1])
    sep.solve()
    if sep.status in ("optimal", "optimal_inaccurate"):
        wv = w.value / np.linalg.norm(w.value)
        margin = float(np.min(G @ wv))
        return Check(
            "cancellation_certificate", Verdict.PASSED, margin, 0.0,
            f"{where}: {len(outside)} robot{'s' if len(outside) != 1 else ''} outside; direction w = {(np.round(wv, 4) + 0.0).tolist()} has wᵀΔξ_i >= {margin:.3g}|Δξ_i| > 0 "
            "for all of them, so Σ α_i Δξ_i ≠ 0 for any α > 0: the step from (32) to Δξ_i = 0 holds",
        )  # fmt: skip
    lam = cp.Variable(len(outside))
    bal = cp.Problem(cp.Minimize(0), [lam >= 0, cp.sum(lam) == 1, G.T @ lam == 0])
    bal.solve()
    lv = np.maximum(lam.value, 0)
    support = outside[lv > 1e-8]
    return Check(
        "cancellation_certificate", Verdict.WARNING, float(np.linalg.norm(G.T @ lv)), 1e-8,
        f"{where}: the region forces of robots {(support + 1).tolist()} can balance (weights {(np.round(lv[lv > 1e-8], 4) + 0.0).tolist()} on unit forces); "
        "the paper's step to 'every Δξ_i = 0' fails for such a configuration unless the α_i are reweighted (e.g. raise α for one of these robots)",
    )  # fmt: skip


INSIDE_TOL = 1e-3  # m: the theorem gives f_l -> 0 from outside, so "inside" is a limit


@check("steady_state")
def steady_state(ctx: Context) -> Check:
    """The theorem's conclusions at the end of the run, each with the robots that violate it."""
    traj = ctx.trajectory
    if traj is None or not len(traj.times):
        return Check("steady_state", Verdict.NOT_APPLICABLE, None, None, "no trajectory")
    k = len(traj.times) - 1
    t = float(traj.times[k])
    X, V, H = traj.X[k], traj.V[k], traj.H[k]
    N, _n = X.shape
    pairs = sim.pairs_within(X, ctx.gains.r)
    pi, pj = both_orders(pairs)
    sw = codegen.Swarm(np.asarray(ctx.alpha, dtype=float), np.tile(ctx.controller.model.true_values, (N, 1)))
    out = ctx.backend.all_terms(t, X, V, H, pi, pj, sw)
    motion = ctx.controller.motion
    xo, xo_dot, _ = ctx.controller.path.at(t)
    # With feedforward the theorem's limit is ẋ_i → w(x_i, t), the region's material velocity (docs/theory.md §7).
    ref = xo_dot + (X - xo) @ motion.velocity_gradient_at(t).T if motion.feedforward else xo_dot
    delta = np.linalg.norm(out["Delta"], axis=1)
    verr = np.linalg.norm(V - ref, axis=1)
    fmax = np.max(out["f"], axis=1)
    outside = sim.diagnose.distance_outside(ctx.controller, t, X)[1]
    dists = np.linalg.norm(X[pairs[:, 0]] - X[pairs[:, 1]], axis=1) if len(pairs) else np.zeros(0)
    # The theorem gives g_ij -> 0 from above as a limit, as it gives f_l -> 0: a pair closing on r
    # from below is counted only when it is more than INSIDE_TOL short of it.
    closer = pairs[dists <= ctx.gains.r - INSIDE_TOL]  # as pairs_within(X, r - INSIDE_TOL)
    zero_force_close = int(np.sum(dists < 1e-3 * ctx.gains.r))
    drift = np.max(np.abs(H - np.asarray(ctx.setup.estimate if ctx.setup else H[0])), axis=0)
    # (conclusion, what is measured, measured, tolerance, the robots (arrays) or pairs (lists) violating it, 0-based)
    parts = [
        ("Δ_i → 0", "max", float(np.max(delta)), 0.05, np.where(delta > 0.05)[0]),
        ("ẋ_i − w(x_i) → 0" if motion.feedforward else "Δẋ_i → 0", "max", float(np.max(verr)), 0.1, np.where(verr > 0.1)[0]),
        (
            f"inside, to {INSIDE_TOL * 1e3:g} mm (distance to the region, sim.distance; max f_l {np.max(fmax):.3g})",
            "max",
            float(np.max(outside)),
            INSIDE_TOL,
            np.where(outside > INSIDE_TOL)[0],
        ),
        ("pairs at distance >= r, to 1 mm", "pairs closer", float(len(closer)), 0.0, (closer[:10] + 1).tolist()),
    ]
    lines, met = [], True
    for name, what, val, tol, who in parts:
        ok = val <= tol
        met &= ok
        # Robots numbered from 1, as everywhere a user reads them.
        shown = f"robots {(who[:10] + 1).tolist()}" if isinstance(who, np.ndarray) else f"pairs {who}"
        measured = f"max {val:.3g}" if what == "max" else f"{val:.0f} {what}"  # a count is not a maximum
        lines.append(f"{name}: {'met' if ok else 'NOT met'} ({measured}, tolerance {tol:g}{'' if ok else f'; e.g. {shown}'})")
    lines.append(
        f"pairs at distance < 1e-3 r, where Δρ_ij ≈ 0 although g_ij > 0 (the proof's step from Δρ_i = 0 to 'distance r' misses them): {zero_force_close}"
    )
    lines.append(f"θ̂ bounded: drift from θ̂(0) up to {(np.round(drift, 4) + 0.0).tolist()}")
    cap = capacity(ctx)
    lines.append(f"capacity: {cap.detail}")
    status = Verdict.PASSED if met else Verdict.WARNING
    detail = f"at t = {t:g} s: " + "; ".join(lines)
    if why := stopped(traj):  # the last sample of a stopped run is not where the theorem's limits are
        status, detail = Verdict.INCONCLUSIVE, f"{why}: {detail}"
    return Check("steady_state", status, float(np.max(delta)), 0.05, detail)


#: The left-over terms of (29) under region motion (docs/theory.md §7), as the report names them.
REGION_TERM = "Σ_i α_i k_p Σ_l k_l max(0, f_l)(∂f_l/∂t + ∇f_l·ẋ_o)"
SCALING_TERM = "γ k_p (ṡ/s) Σ_pairs Q′(d_ij) d_ij"


def _moving_left_over(ctx: Context) -> Callable[[float, np.ndarray, np.ndarray], float]:
    """The predicted V̇ − (29) at (t, X, α) for the design's motion (docs/theory.md §7).

    Without feedforward, Σ_i α_i k_p Σ_l k_l max(0, f_l)(∂f_l/∂t + ∇f_l·ẋ_o), from the
    derived f_l.  With the material velocity fed forward the region part cancels exactly
    and only the pair part γ k_p Σ_i Δρ_iᵀ w(x_i) is left, which regrouped by pairs is
    γ k_p (ṡ/s) Σ_pairs Q′(d_ij) d_ij (each pair within r once; the paper's Q gives
    −2 γ k_p k_ij (ṡ/s) Σ_pairs max(0, g_ij) d_ij²; the rotation part vanishes because Ṙ Rᵀ
    is skew); it is evaluated here from the positions, with the design's Q.
    """
    c = ctx.controller
    values = c.values(ctx.gains)
    if c.motion.feedforward:
        rate = sp.lambdify(c.t, c.motion.scale.diff(c.t) / c.motion.scale, modules="numpy")
        g = ctx.gains
        Q = c.pair.distance_potential.xreplace({potentials.R: sp.Float(g.r), potentials.KIJ: sp.Float(g.kij)})
        slope = sp.lambdify(potentials.D, sp.diff(Q, potentials.D) * potentials.D, modules="numpy")

        def pairs_term(t: float, X: np.ndarray, alpha: np.ndarray) -> float:
            pairs = sim.pairs_within(X, g.r)
            d = np.linalg.norm(X[pairs[:, 0]] - X[pairs[:, 1]], axis=1)
            d = d[d < g.r]
            each = np.broadcast_to(np.asarray(slope(d), dtype=float), d.shape) if len(d) else np.zeros(0)
            return float(g.gamma * g.kp * float(rate(t)) * np.sum(each))

        return pairs_term
    rates = c.rates_along_the_path()
    left = sum(
        (c.alpha * c.kp * c.k[l] * sp.Max(0, c.regional.f[l]) * rates[l] for l in range(len(c.k))),
        sp.Integer(0),
    )
    fn = sp.lambdify([c.t, *c.x, c.alpha, *c.gain_symbols], left, modules=[{"Max": np.maximum}, "numpy"])
    gains = [values[s] for s in c.gain_symbols]

    def region_term(t: float, X: np.ndarray, alpha: np.ndarray) -> float:
        return float(np.sum(np.broadcast_to(fn(t, *X.T, alpha, *gains), (len(X),))))

    return region_term


def _moving_verdict(ctx: Context, r: float, u: float, size: float, states: int) -> tuple[str, str]:
    """(cause, detail) of a failed ``moving_region_identity``: which term is left, how large."""
    measured = (
        f"At {states} random states (this check takes max(20, states/10)) it reaches {size:.3g} "
        f"(relative residual of (29) up to {r:.2e}); "
        f"the named term explains the residual to {u:.2e}"
    )
    if ctx.controller.motion.feedforward:
        return "scaling", (
            f"computed: (29) does not hold. With the region's material velocity fed forward the region part cancels and "
            f"rotation leaves nothing, but scaling leaves V̇ = (29) + {SCALING_TERM} (each pair within r once): negative while "
            f"the region grows, positive while it shrinks, zero once no pair is closer than r. {measured}"
        )
    return "no feedforward", (
        f"computed: (29) does not hold. V̇ = (29) + {REGION_TERM}, a term of either sign that vanishes only when "
        f"∂f_l/∂t = −∇f_l·ẋ_o (a pure translation, or a rotation about an axis of the region's symmetry). {measured}; with [motion] feedforward = true the region's material "
        f"velocity is fed forward in ẋ_r, which cancels this term (a rotation then keeps (29), a scaling leaves "
        f"{SCALING_TERM} while pairs overlap)"
    )


@check("moving_region_identity")
def moving_region_identity(ctx: Context) -> Check:
    """Rotation/scaling (33): does (29) still hold?  If not, the left-over term and its size (docs/theory.md §7)."""
    c = ctx.controller
    if c.motion.is_static:
        return Check("moving_region_identity", "not applicable", None, None, "the region neither rotates nor scales")
    left_over = _moving_left_over(ctx)
    ev = VdotEvaluator(ctx)
    rng = _rng(ctx, 20)
    resid, unexplained, sizes = [], [], []
    for k in range(max(20, ctx.states // 10)):
        t, X, V, H, alpha, theta, pi, pj = random_state(ctx, rng, ctx.robots, spread_of_state(k))
        dV, closed, _ = ev(t, X, V, H, alpha, theta, pi, pj)
        L = left_over(t, X, alpha)
        scale = max(ev.magnitude, 1.0)  # as vdot_identity's
        resid.append(abs(dV - closed) / scale)
        unexplained.append(abs(dV - closed - L) / scale)
        sizes.append(abs(L))
    r, u = float(np.max(resid)), float(np.max(unexplained))
    if r <= VDOT_TOL:
        how = "(29) still holds"
        if c.motion.feedforward:
            how = "with the region's material velocity fed forward in ẋ_r, (29) holds: rotation leaves nothing (Ṙ Rᵀ is skew)"
            if not c.motion.scales:
                how += f" and the region does not scale, so the scaling term {SCALING_TERM} is 0"
        return Check(
            "moving_region_identity", "passed", r, VDOT_TOL,
            f"computed: {how} (largest relative residual {r:.2e} at {len(resid)} random states, max(20, states/10))",
        )  # fmt: skip
    if u <= VDOT_TOL and grows_fed_forward(ctx):
        T = identity_horizon(ctx)
        how = "proved" if c.motion.scale.diff(c.t).is_nonnegative else f"sampled at {GROWTH_SAMPLES:,} times"
        return Check(
            "moving_region_identity", "passed", u, VDOT_TOL,
            f"computed: V̇ = (29) + L with L = {SCALING_TERM}, the scaling region's pair term (fed forward; the region "
            f"part cancels and rotation leaves nothing), which explains the residual of (29) to {u:.2e} at {len(resid)} "
            f"random states (max(20, states/10)); L ≤ 0 because Q′ ≤ 0 and the region grows over [0, {T:g}] s "
            f"(ṡ ≥ 0 {how}), so V̇ ≤ (29) ≤ 0 as with projection; |L| reaches {max(sizes):.3g}",
            {"cause": "scaling", "explained": True, "left_over": max(sizes)},
        )  # fmt: skip
    cause, verdict = _moving_verdict(ctx, r, u, max(sizes), len(resid))
    traj = ctx.trajectory
    if traj is not None and len(traj.times):
        steps = range(0, len(traj.times), max(1, len(traj.times) // 50))
        along = max(abs(left_over(float(traj.times[k]), traj.X[k], ctx.alpha)) for k in steps)
        verdict += f"; along the trajectory its size reaches {along:.3g}"
    data = {"cause": cause, "explained": u <= VDOT_TOL, "left_over": max(sizes)}
    return Check("moving_region_identity", "failed", r, VDOT_TOL, verdict, data)
