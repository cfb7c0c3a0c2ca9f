"""What a :class:`~swarmshape.scenario.Scenario` does: simulate, verify, export.

The methods :meth:`Scenario.simulate`, :meth:`Scenario.verify` and :meth:`Scenario.codegen`
call these, and so does the ``swarmshape`` command (its ``simulate``, ``verify`` and
``codegen`` are shells over exactly these calls), so Python and the command line run the
same code.  Overrides are the command's: ``robots``, ``duration``, ``seed``, ``initial``
and ``set`` (``{"controller.alpha": 50}`` or ``["controller.alpha=50"]``).
"""

from __future__ import annotations

import copy
import warnings
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from swarmshape import sim

if TYPE_CHECKING:  # the verifier is imported by verify() only
    from swarmshape.verify.outcome import Report

from .scenario import (
    SHORTHANDS,
    Scenario,
    ScenarioError,
    build_scenario,
    command_line_error,
    distinct_assignments,
    one_value,
    parse_assignment,
    parse_scenario,
    set_key,
)


def _assignments(assignments: Mapping[str, Any] | Sequence[str]) -> list[tuple[str, Any]]:
    if isinstance(assignments, Mapping):
        return list(assignments.items())
    if isinstance(assignments, str):
        assignments = [assignments]
    return [parse_assignment(a) for a in assignments]


def with_overrides(
    sc: Scenario,
    *,
    robots: int | None = None,
    duration: float | None = None,
    seed: int | None = None,
    initial: str | np.ndarray | None = None,
    assignments: Mapping[str, Any] | Sequence[str] = (),
) -> Scenario:
    """``sc`` with the command's overrides (``--set`` first, then the shorthands), validated again.

    Raises
    ------
    ScenarioError
        Naming the key of a malformed override, or of a shorthand that ``assignments``
        sets to another value (``robots=7`` with ``{"robots.count": 3}``), as the CLI.
    """
    pairs = _assignments(assignments)
    assigned = [(key, value, f"set {key}={value!r}") for key, value in pairs]
    distinct_assignments(assigned)
    if isinstance(duration, int):
        duration = float(duration)
    if initial is not None:
        initial = initial.tolist() if isinstance(initial, np.ndarray) else str(Path(initial).resolve())
    given = {"robots": robots, "duration": duration, "seed": seed, "initial": initial}
    for name, key in SHORTHANDS.items():
        if (value := given[name]) is not None:  # as the CLI: a shorthand must not silently win over set=
            one_value(assigned, key, value, f"{name}={value!r}")
            pairs.append((key, value))
    if not pairs:
        return sc
    raw = copy.deepcopy(dict(sc.raw))
    for key, value in pairs:
        set_key(raw, key, value)
    try:
        if sc.built:
            box = {name: (lo, hi) for name, lo, hi in sc.bounds}
            return build_scenario(raw, sc.region, sc.path, sc.motion, sc.model, sc.pair_potential, box)
        return parse_scenario(raw, source=sc.source, base_dir=sc.base_dir)
    except ScenarioError as exc:  # sc itself was accepted: the overrides are why, said as the CLI says it
        said = [f"{key}={value!r}" for key, value in pairs]
        raise command_line_error(exc, sc.source, said, lambda: sc, python=True) from None


def simulate(sc: Scenario, progress: Callable[[float], None] | None = None) -> sim.Result:
    """Simulate ``sc`` (:func:`sim.simulate` of ``sc.setup()``); the result records the scenario's table.

    Each kind of the run's warnings (``result.warnings``) is issued once through :mod:`warnings`,
    as its :class:`~swarmshape.sim.SwarmshapeWarning` subclass (``EstimateDriftWarning``, ...).
    """
    result = sim.simulate(sc.setup(), progress=progress)
    result.scenario_table = dict(sc.raw)
    sim.issue_warnings(result.warnings, f"{sc.name}: ", stacklevel=3)
    return result


#: ``verify``'s time per check (``--budget``, ``budget=``), s.  The slowest check of a shipped or
#: README design, the symbolic identity of the rotating egg at N = 2 and 3, takes 66 s on a loaded
#: machine, and the other checks together 10–40 s: every one verifies in under 80 s
#: (benchmarks/bench_verify_all.py).
DEFAULT_BUDGET = 90.0


def verify(
    sc: Scenario,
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


def export(sc: Scenario, out_dir: Path, neighbours: int = 12, prefix: str = "swarmshape") -> list[Path]:
    """Write the C99 controller of ``sc`` for one robot, its example and build files into ``out_dir``
    (every exported symbol and macro named after ``prefix``)."""
    from swarmshape import codegen
    from swarmshape.codegen.export import export_controller

    design = codegen.build(sc.controller, sc.gains)
    return export_controller(design, Path(out_dir), neighbours, sc.name, prefix=prefix)
