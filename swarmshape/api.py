"""What a :class:`~swarmshape.scenario.Scenario` does: simulate, verify, export.

The methods :meth:`Scenario.simulate <swarmshape.scenario.Scenario.simulate>`,
:meth:`~swarmshape.scenario.Scenario.verify` and :meth:`~swarmshape.scenario.Scenario.codegen`
call these, and so does the ``swarmshape`` command (its ``simulate``, ``verify`` and
``codegen`` are shells over exactly these calls), so Python and the command line run the
same code.  The scenario is taken as it is (:class:`ScenarioLike`, what these calls use of
it): this module imports no scenario code, and :mod:`swarmshape.scenario` imports it.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from swarmshape import sim
from swarmshape.symbolic import Controller, Gains

if TYPE_CHECKING:  # the verifier is imported by verify() only
    from swarmshape.sim.loop import Loop
    from swarmshape.verify.outcome import Report

from .reading import ScenarioError


class ScenarioLike(Protocol):
    """What :func:`simulate`, :func:`verify` and :func:`export` use of a :class:`~swarmshape.scenario.Scenario`."""

    name: str
    raw: Mapping[str, Any]
    gains: Gains
    dimension: int
    estimate: tuple[float, ...]
    loop: Loop

    @property
    def controller(self) -> Controller: ...

    def setup(self) -> sim.Setup: ...

    def with_overrides(self, **overrides: Any) -> ScenarioLike: ...


def simulate(sc: ScenarioLike, progress: Callable[[float], None] | None = None) -> sim.Result:
    """Simulate ``sc`` (:func:`sim.simulate` of ``sc.setup()``); the result records the scenario's table.

    Each kind of the run's warnings (``result.warnings``) is issued once through :mod:`warnings`,
    as its :class:`~swarmshape.sim.SwarmshapeWarning` subclass (``EstimateDriftWarning``, ...).
    """
    result = sim.simulate(sc.setup(), progress=progress)
    result.scenario_table = dict(sc.raw)
    sim.issue_warnings(result.warnings, f"{sc.name}: ", stacklevel=3)
    return result


#: ``verify``'s time per check (``--budget``, ``budget=``), s.  The slowest check of a shipped or
#: example design, the symbolic identity of the rotating egg at N = 2 and 3, takes 66 s on a loaded
#: machine, and the other checks together 10–40 s: every one verifies in under 80 s
#: (benchmarks/bench_verify_all.py).
DEFAULT_BUDGET = 90.0


def verify(
    sc: ScenarioLike,
    *,
    states: int = 200,
    only: Sequence[str] | None = None,
    skip: Sequence[str] | None = None,
    budget: float | None = DEFAULT_BUDGET,
    configuration: np.ndarray | None = None,
    symbolic_robots: Sequence[int] = (2, 3),
    progress: Callable[[str], None] | None = None,
    done: Callable[[Any], None] | None = None,
    **overrides: Any,
) -> Report:
    """Run the checks of :mod:`swarmshape.verify` on ``sc`` (with ``overrides``), as ``swarmshape verify`` does.

    Each check runs in a forked child stopped after ``budget`` seconds (:data:`DEFAULT_BUDGET`, the
    CLI's; then ``inconclusive``); ``budget=None`` runs them in this process without a limit.
    A check whose status is ``warning`` is issued as a :class:`~swarmshape.sim.CheckWarning`, and each
    kind of the warnings of the run the checks judged as its :class:`~swarmshape.sim.SwarmshapeWarning`.

    Raises
    ------
    ScenarioError
        ``states`` below 1 or a malformed override; :class:`~swarmshape.verify.CheckNameError`
        for an unknown name in ``only`` or ``skip``.
    """
    from swarmshape import verify as vf

    if isinstance(states, bool) or not isinstance(states, int) or states < 1:
        raise ScenarioError(f"verify: states: expected an integer >= 1, got {states!r}")
    sc = sc.with_overrides(**overrides)
    vf.select_checks(list(only) if only else None, list(skip) if skip else None)  # names checked before any work
    ctx = vf.Context.from_setup(sc.setup(), states=states, configuration=configuration, symbolic_robots=tuple(symbolic_robots))
    checks = vf.run_checks(
        ctx, only=list(only) if only else None, skip=list(skip) if skip else None, budget=budget, progress=progress, done=done
    )
    report = vf.Report(context=ctx, checks=checks)
    for check in checks:
        if check.status == vf.Verdict.WARNING:
            warnings.warn(f"{sc.name}: {check.name}: {check.detail}", sim.CheckWarning, stacklevel=3)
    if isinstance(ctx.run, sim.Result):
        sim.issue_warnings(ctx.run.warnings, f"{sc.name} (verify's run of {float(ctx.run.times[-1]):g} s): ", stacklevel=3)
    return report


def export(
    sc: ScenarioLike, out_dir: Path, neighbours: int | None = None, prefix: str = "swarmshape", rate_run: float | None = None
) -> list[Path]:
    """Write the C99 controller of ``sc`` for one robot, its example and build files into ``out_dir``
    (every exported symbol and macro named after ``prefix``), with the scenario's loop: K =
    ``neighbours`` when given, else ``sc.loop.slots(r, rN, n)``; ``max_force``, the rate, α_i and θ̂(0).

    ``rate_run`` (s): simulate that long of the design, continuous control, and state the
    control rate from λ over the run (:func:`~swarmshape.codegen.rate.run_rate`) beside the
    boundary estimate; None: the boundary estimate alone.
    """
    from swarmshape import codegen
    from swarmshape.codegen.export import export_controller

    design = codegen.build(sc.controller, sc.gains)
    g, lp = sc.gains, sc.loop
    if neighbours is not None:
        K, slots = neighbours, "--neighbours"
    elif lp.neighbours is not None:
        K, slots = lp.neighbours, "[controller] neighbours"
    else:
        K = lp.slots(g.r, g.rN, sc.dimension)
        slots = f"the design's packing: the most robots within r_N = {g.rN:g} m when none is closer than r = {g.r:g} m"
    run: dict[str, Any] = {}
    if rate_run is not None:
        run = _run_rate(sc, design, rate_run, K)
    return export_controller(
        design, Path(out_dir), K, sc.name, prefix=prefix, estimate=sc.estimate, max_force=lp.max_force, rate=lp.rate,
        slots=slots, **run,
    )  # fmt: skip


def _run_rate(sc: ScenarioLike, design: Any, duration: float, slots: int) -> dict[str, Any]:
    """λ over a continuous run of ``duration`` s of ``sc`` (:func:`~swarmshape.codegen.rate.run_rate`), as
    :func:`~swarmshape.codegen.export.export_sources`' ``run_rate``, ``run_duration`` and ``run_detail``."""
    from swarmshape.codegen import CodegenError
    from swarmshape.codegen.rate import run_rate

    if isinstance(duration, bool) or not isinstance(duration, (int, float)) or not np.isfinite(duration) or duration <= 0:
        raise CodegenError(f"--rate-run: expected a duration in s > 0, got {duration!r}")
    setup = sc.with_overrides(duration=float(duration), set=["simulation.control=continuous"]).setup()
    result = sim.simulate(setup)
    theta = np.asarray(setup.controller.model.true_values, dtype=float)
    rr = run_rate(design, result.times, result.X, result.V, result.H, setup.alphas, theta, slots=slots)
    detail = f"reached at t = {rr.time:g} s by robot {rr.robot + 1}, set by the {rr.term} term"
    if rr.time >= float(result.times[-1]) and len(result.times) > 1:
        detail += " (the run's last saved state: a longer run may reach a faster one)"
    if result.status != "ok":
        detail += f"; the run stopped at {result.t_end:g} s: {result.reason}"
    return {"run_rate": rr.rate, "run_duration": float(result.times[-1]), "run_detail": detail}
