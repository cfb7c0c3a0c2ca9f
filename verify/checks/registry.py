"""What every check shares: :class:`Check`, :class:`Context`, the registry and its decorator.

A check is a function of a :class:`Context` registered with ``@check(name)`` in :data:`REGISTRY`,
in the order the topic modules are imported (``verify/checks/__init__.py``); it returns a
:class:`Check` with a :class:`~swarmshape.verify.Verdict`, the measured value, its tolerance and a
one-paragraph detail.  Also here: the tolerances, the trajectory the trajectory checks judge, and
the seeded random generators and time horizons the sampling checks draw from.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np
from swarmshape.symbolic import Controller, Gains, geometry
from swarmshape.symbolic.checks import region_values

from swarmshape import codegen, sim

from ..verdict import Verdict

#: The V̇ identity's tolerance on |dV/dt − (29)| over the summed terms' magnitude (the scale of
#: their rounding; ``VdotEvaluator.magnitude`` in :mod:`.vdot`).  Measured at 60 random states:
#: 1.4e-16 to 3.1e-16 for every shipped and paper design whose (29) holds, 2.0e-13 for the bounded
#: potential k(√(1 + f²) − 1) (its cancellation); a left-over term of order 1 beside terms of
#: order 1e9 (a scaling Cassini oval, fed forward: −2γk_pk_ij(ṡ/s)Σ max(0, g)‖x_ij‖²) reads
#: 1e-10 to 8e-9 (measured against max(|V̇|, |(29)|) instead, at a tolerance of 1e-9, it passes at 10 states).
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
    scenario is kept as it is), under continuous control: (29) is the continuous loop's, and a
    sampled scenario's sampled run is the loop checks' (``verify/checks/loop.py``)."""
    st = setup.settings
    return replace(
        setup,
        settings=replace(
            st,
            duration=min(st.duration, TRAJECTORY_DURATION),
            output_step=min(st.output_step, TRAJECTORY_OUTPUT_STEP),
            control="continuous" if setup.control == "sampled" else st.control,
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
    sampled_run: sim.Result | None = None  # the sampled run of ``setup`` (the loop checks), simulated on demand
    control: str = "continuous"  # the scenario's control (from_setup: Setup.control); "sampled": the loop checks' run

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
            control=setup.control,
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


def seeded_rng(ctx: Context, salt: int) -> np.random.Generator:
    """The generator of a check's random draws: the context's seed and the check's own ``salt``."""
    return np.random.default_rng([ctx.seed, salt])


def identity_horizon(ctx: Context) -> float:
    """The times t in [0, horizon] of :func:`~.vdot.random_state`: the scenario's run where it is
    known (a motion need not be defined past it: a scale 1 − t/9 of a 4 s run is 0 at 9 s),
    else 10 s."""
    return run_duration(ctx) or 10.0


def run_duration(ctx: Context) -> float:
    """The run's duration: the context's, else its setup's (the first 5 s only), else 0."""
    return float(ctx.duration if ctx.duration is not None else ctx.setup.settings.duration if ctx.setup is not None else 0.0)
