"""The swarm right-hand side (sim.rhs) and its C: status codes, calling conventions, and a
pair term that is not finite."""

from __future__ import annotations

import re
from dataclasses import replace

import numpy as np
import pytest
import swarmshape.codegen as cg
import swarmshape.symbolic as S
import sympy as sp
from designs import gains
from swarmshape.sim.csource import make_backend, refinement_source
from swarmshape.sim.multirate import REFINE
from swarmshape.sim.rhs import FlatRHS, SubsetRHS, failure_message

from swarmshape import load_scenario, sim


def _declared(signature: cg.CSignature, source: str) -> list[tuple[str, str]]:
    """(C type, name) of the parameters of ``signature.name``'s definition in ``source``."""
    match = re.search(rf"CASADI_SYMBOL_EXPORT\s+int\s+{signature.name}\(([^)]*)\)\s*\{{", source)
    assert match, signature.name
    params = [" ".join(p.split()) for p in match.group(1).split(",")]
    return [tuple(p.rsplit(" ", 1)) for p in params]


def test_the_c_definitions_agree_with_the_python_signatures():
    """Each exported function's C definition takes exactly the arguments of its table (the
    ctypes argtypes come from the same table, and the generated prelude declares it, so
    the compiler checks the types too)."""
    assert _declared(cg.SWARM_RHS, cg.package_c("swarmshape.codegen", "ss_driver.c")) == list(cg.SWARM_RHS.args)
    assert _declared(REFINE, cg.package_c("swarmshape.sim", "ss_refine.c")) == list(REFINE.args)
    assert len(cg.SWARM_RHS.ctypes_args()) == 14 and len(REFINE.ctypes_args()) == 19


def test_status_codes_are_distinct_and_emitted_from_the_enum():
    source = cg.generate_source(cg.build(S.derive(S.circle(1.5)), gains()), (refinement_source(),))
    for status in cg.CStatus:
        assert f"#define SS_{status.name} {int(status)}\n" in source
    assert len({int(s) for s in cg.CStatus}) == len(cg.CStatus)
    # The hand-written C names every status; no other SS_ constant is left undefined.
    defined = set(re.findall(r"#define (SS_\w+)", source))
    used = set(re.findall(r"\bSS_[A-Z0-9_]+\b", re.sub(r"/\*.*?\*/", "", source, flags=re.S)))
    assert used <= defined, used - defined
    assert cg.SWARM_RHS.declaration() in source and REFINE.declaration() in source


def _unit_vector_pair(ctrl: S.Controller) -> S.Controller:
    """The paper's pair force (12) written with the unit vector: k max(0, g) (−2 Δx/‖Δx‖) r.

    Finite wherever robots are apart, 0/0 (NaN) where two robots coincide.
    """
    pt = ctrl.pair
    dx, dv = pt.xi - pt.xj, pt.vi - pt.vj
    d = sp.sqrt((dx.T * dx)[0])
    force = pt.force * ctrl.r / d
    force_dot = pt.force_dot * ctrl.r / d - pt.force * ctrl.r * (dx.T * dv)[0] / d**3
    return replace(ctrl, pair=replace(pt, force=force, force_dot=force_dot))


def _coincident_state(N: int = 10, i: int = 3, j: int = 7):
    setup = load_scenario("paper-circle", [f"robots.count={N}"]).setup()
    X, V, H, _ = sim.initial_state(setup)
    X[j] = X[i]
    return setup, X, V, H


@pytest.mark.parametrize("backend", ["compiled", "numpy"])
def test_a_nonfinite_pair_force_is_reported_with_its_robots(backend):
    setup, X, V, H = _coincident_state()
    design = cg.build(_unit_vector_pair(setup.controller), setup.gains)
    be = make_backend(design, backend)
    swarm = cg.Swarm(np.full(10, 70.0), np.tile(setup.controller.model.true_values, (10, 1)))
    pi, pj = np.array([0, 3, 1, 7]), np.array([1, 7, 0, 3])
    y = np.concatenate([X.ravel(), V.ravel(), H.ravel()])
    for symmetric in (False, True):
        flat = FlatRHS(be, swarm, lambda _: (pi, pj), np.inf, symmetric=symmetric)
        assert np.all(np.isnan(flat(0.0, y)))
        assert flat.nonfinite_pair == (3, 7) and flat.nonfinite_robot is None
    # Apart, the same pair is finite and equals the paper's force times r/‖Δx‖.
    X2 = X.copy()
    X2[7] = X[3] + [0.1, 0.0]
    flat = FlatRHS(be, swarm, lambda _: (pi, pj), np.inf)
    assert np.all(np.isfinite(flat(0.0, np.concatenate([X2.ravel(), V.ravel(), H.ravel()]))))
    assert flat.nonfinite_pair is None
    # The multirate refinement's evaluation of a few robots gives NaN for them too.
    sub = SubsetRHS(be, swarm.alpha[[3, 7]], swarm.theta[[3, 7]], 1, np.array([0]), np.array([1]))
    assert np.all(np.isnan(sub(0.0, np.concatenate([X[[3, 7]].ravel(), V[[3, 7]].ravel(), H[[3, 7]].ravel()]))))


@pytest.mark.parametrize("backend", ["compiled", "numpy"])
def test_a_run_meeting_a_nonfinite_pair_force_diverges_naming_the_pair(backend):
    setup, X, _, _ = _coincident_state()
    setup = replace(setup, initial=X, settings=replace(setup.settings, duration=0.02, output_step=0.01, backend=backend))
    res = sim.simulate(replace(setup, controller=_unit_vector_pair(setup.controller)))
    assert res.status == "diverged", res.reason
    assert res.reason == "pair force of robots 4 and 8 not finite at t = 0 s"  # rows 3 and 7, numbered from 1
    assert res.rebuilds == 1  # not mistaken for a stale neighbour list
    # The paper's force (12) is finite at coincidence (Δx = 0): the same start runs.
    assert sim.simulate(setup).status == "ok"


def test_the_simulators_c_is_part_of_the_library_and_of_its_cache_key(tmp_path, monkeypatch):
    monkeypatch.setenv("SWARMSHAPE_CACHE", str(tmp_path))
    design = cg.build(S.derive(S.circle(1.5)), gains(r=0.33))
    plain = cg.CompiledBackend(design)
    with_sim = make_backend(design, "compiled")
    assert plain.library.path != with_sim.library.path and with_sim.library.built
    assert callable(with_sim.c_function(REFINE))
    with pytest.raises(cg.CodegenError, match="ss_refine: expected in the compiled library"):
        plain.c_function(REFINE)
    again = make_backend(design, "compiled")
    assert again.library.path == with_sim.library.path and not again.library.built


def test_a_signature_that_disagrees_with_the_c_is_a_compile_error(tmp_path, monkeypatch):
    """The prelude declares ss_swarm_rhs from SWARM_RHS, so a table whose types differ
    from the C definition (here the last pointer's type) is refused by the compiler."""
    monkeypatch.setenv("SWARMSHAPE_CACHE", str(tmp_path))
    wrong = replace(cg.SWARM_RHS, args=(*cg.SWARM_RHS.args[:-1], ("double*", "where")))
    source = cg.generate_source(cg.build(S.derive(S.circle(1.5)), gains()))
    with pytest.raises(cg.CodegenError, match="conflicting types for .ss_swarm_rhs"):
        cg.compile_shared(source.replace(cg.SWARM_RHS.declaration(), wrong.declaration()), "ss_wrong")


def test_a_failed_compiled_function_names_the_robots_in_the_callers_numbering():
    """The solver integrates rows in Morton order; row k is the caller's robot labels[k], said from 1."""
    from swarmshape.codegen import CStatus

    labels = np.array([4, 0, 2, 1, 3])  # row 0 holds the caller's robot index 4, i.e. robot 5
    robot = failure_message(CStatus.ROBOT_FAILED, np.array([0, -1]), labels)
    assert robot.endswith("the robot function failed for robot 5")
    pair = failure_message(CStatus.PAIR_FAILED, np.array([1, 3]), labels)
    assert pair.endswith("the pair function failed for robots 1 and 2")
    assert failure_message(CStatus.ROBOT_FAILED, np.array([0, -1])).endswith("for robot 1")  # rows are the caller's
