"""The multirate Dormand–Prince scheme (sim.multirate): accurate per robot, C = Python.

The whole step in C (CompiledMultirate, sim/c/ss_multirate.c) is tested against the
Python reference MultirateDopri5 (with its refinement in C and in Python): the same
accepted, rejected and refinement steps, the same rebuilds of the neighbour list and
the same failures, states equal to rounding; and against itself on 1 and 2 threads.
"""

from __future__ import annotations

import math
import sys
from dataclasses import replace

import numpy as np
import pytest
from designs import InPython
from swarmshape.codegen import CStatus
from swarmshape.sim.multirate import CompiledMultirate, MultirateDopri5
from swarmshape.sim.state import FLOOR_ATTEMPTS

from swarmshape import codegen, load_scenario, sim
from swarmshape.scenario import parse_scenario, read_toml

RTOL, ATOL = 1e-6, 1e-9
SIM = sys.modules["swarmshape.sim.simulate"]


def _swarm(N: int, T: float) -> sim.Setup:
    """The paper's circle at the paper's density, radius 1.5 √(N/100) m, written with
    |∇f| = 3 on the boundary at every N (the scaling benchmark's region)."""
    raw, _, _ = read_toml("paper-circle")
    del raw["region"]
    raw["constants"] = {"R": 1.5 * math.sqrt(N / 100)}
    raw["objective"] = [{"expr": "3*(x1**2 + x2**2 - R**2)/(2*R)", "k": 1}]
    raw["robots"]["count"] = N
    raw["simulation"] = {"duration": T, "output_step": T}
    setup = parse_scenario(raw, "scaled-circle").setup()
    X0, *_ = sim.initial_state(setup)
    return replace(setup, initial=X0)


def _worst_robot(res: sim.Result, ref: sim.Result) -> float:
    """Largest robot error at the end: root mean square over the robot's 2n + p
    components, in units of atol + rtol |y| (the tolerance a step is held to)."""
    Y, R = (np.concatenate([r.X[-1], r.V[-1], r.H[-1]], axis=1) for r in (res, ref))
    return float(np.sqrt(np.max(np.mean(((Y - R) / (ATOL + RTOL * np.abs(R))) ** 2, axis=1))))


def _integrator(setup: sim.Setup, bound: float | None = None, **kw) -> tuple[MultirateDopri5, sim.FlatRHS]:
    """The scheme on the compiled right-hand side of ``setup``, started at its initial
    state; ``bound`` overrides the neighbour list's exactness radius."""
    backend = sim.make_backend(codegen.build(setup.controller, setup.gains), "compiled")
    X0, V0, H0, _ = sim.initial_state(setup)
    nl = sim.NeighbourList(setup.gains.r, setup.gains.rN)
    theta = np.tile(setup.controller.model.true_values, (setup.count, 1))
    swarm = codegen.Swarm(np.asarray(setup.alpha, float), theta)
    flat = sim.FlatRHS(backend, swarm, nl, bound or nl.max_displacement, symmetric=True)
    md = MultirateDopri5(flat, flat, setup.gains.r, RTOL, ATOL, 1e-12, **kw)
    md.set_initial_value(np.concatenate([X0.ravel(), V0.ravel(), H0.ravel()]), 0.0)
    return md, flat


def test_multirate_is_accurate_robot_by_robot():
    # 300 robots for 0.3 s from rest (the start transient, with many pair events), against
    # DOPRI5 at rtol 1e-10.  Measured (max_fraction 0.2): the worst robot is 132 tolerance
    # units off with the multirate scheme and 1,521 with DOPRI5 at the same rtol, whose
    # root-mean-square norm over all 5N components lets one robot's error grow like √N;
    # positions 1.0e-5 m and 4.0e-5 m off.  (With max_fraction 0.05: 330 units, 7e-6 m.)
    setup = _swarm(300, 0.3)
    run = {m: sim.simulate(replace(setup, settings=replace(setup.settings, method=m))) for m in ("dopri5", "multirate")}
    ref = sim.simulate(replace(setup, settings=replace(setup.settings, rtol=1e-10, atol=1e-13)))
    assert all(r.status == "ok" for r in (*run.values(), ref))
    mr, dp = run["multirate"], run["dopri5"]
    assert mr.method == "multirate" and mr.refined_robot_evaluations > 0 and mr.steps < dp.steps
    assert _worst_robot(mr, ref) < 1000 and np.max(np.abs(mr.X[-1] - ref.X[-1])) < 2e-5
    assert _worst_robot(mr, ref) < _worst_robot(dp, ref)
    assert mr.metrics()["method"] == "multirate"


def test_refinement_in_c_equals_the_python_recursion():
    setup = _swarm(300, 0.05)
    ends = {}
    for in_c in (True, False):
        md, _ = _integrator(setup, refine_in_c=in_c)
        ends[in_c] = (md.integrate(0.05), md.steps, md.refined_steps)
        assert md.get_return_code() == 1 and md.t == 0.05 and md.refined_steps > 0
    (yc, sc, rc), (yp, sp, rp) = ends[True], ends[False]
    assert (sc, rc) == (sp, rp)  # the same steps and refinements
    # The same arithmetic in another order (C loops, numpy matrix products): rounding,
    # grown over 0.05 s of pair events, in units of the tolerance each step is held to.
    assert np.max(np.abs(yc - yp) / (ATOL + RTOL * np.abs(yp))) < 0.2


@pytest.mark.slow
def test_paper_circle_with_multirate_reproduces_like_dopri5():
    # Fig. 4 with the multirate scheme: the same checks as test_paper_scenarios_reproduce.
    res = sim.simulate(load_scenario("paper-circle", ["simulation.method=multirate"]).setup())
    m = res.metrics()
    assert m["status"] == "ok" and m["method"] == "multirate"
    assert m["max_region_violation"] <= 0.02 and m["min_pair_distance"] >= 0.26 and m["max_velocity_error"] <= 0.1
    assert m["lyapunov_max_increase"] <= 1e-6 and m["max_force_sum"] <= 1e-12


def test_refinement_that_leaves_the_exact_list_rebuilds_it():
    # With a neighbour list exact only within 3 mm of where it was built, refinements
    # keep leaving it (robots move ~0.1 m in 0.05 s): each time the step is redone from a
    # list rebuilt at its start.  The result is the same run to integration error (two
    # step sequences; largest difference measured 1.4e-4, in a velocity of 0.82 m/s).
    setup = _swarm(100, 0.05)
    out = {}
    for bound in (None, 0.003):
        md, flat = _integrator(setup, bound)
        out[bound] = (md.integrate(0.05), flat.rebuilds, md.rejected)
        assert md.get_return_code() == 1
    assert out[0.003][1] > 10 * out[None][1]
    np.testing.assert_allclose(out[0.003][0], out[None][0], rtol=1e-3, atol=1e-5)


@pytest.mark.parametrize("in_c", [True, False])
def test_refinement_steps_count_against_the_budget(in_c):
    md, _ = _integrator(_swarm(300, 0.05), refine_in_c=in_c, max_steps=5)
    md.integrate(0.05)
    assert md.get_return_code() == -7 and not md.successful() and md.t < 0.05


def test_auto_picks_multirate_for_large_swarms_only():
    for N, expected in ((sim.AUTO_MULTIRATE, "multirate"), (100, "dopri5")):
        setup = _swarm(N, 0.005)
        assert setup.settings.method == "auto"
        assert sim.simulate(setup).method == expected


def test_dopri5_tableau_satisfies_the_order_conditions():
    # Derived by hand from the Taylor expansion of the exact solution: a Runge–Kutta
    # method is of order 4 when Σ b = 1, Σ b c = 1/2, Σ b c² = 1/3, Σ b a c = 1/6,
    # Σ b c³ = 1/4, Σ b c a c = 1/8, Σ b a c² = 1/12, Σ b a a c = 1/24 (with Σ_q a_sq = c_s,
    # the row-sum condition), and of order 5 when also Σ b c⁴ = 1/5.  Checked in exact
    # rational arithmetic on the 7 stages (b_7 = 0 for the propagated solution, whose 7th
    # stage is the next step's first; b̂ = b + e for the embedded one).
    from fractions import Fraction

    from swarmshape.sim.tableau import DOPRI5

    c = DOPRI5.nodes
    A = [list(row) + [Fraction(0)] * (6 - len(row)) for row in DOPRI5.matrix] + [list(DOPRI5.weights)]
    b = [*DOPRI5.weights, Fraction(0)]
    b_hat = [x + e for x, e in zip(b, DOPRI5.error)]
    assert [sum(row) for row in A] == list(c)

    def dot(u, v):
        return sum(x * y for x, y in zip(u, v))

    def a(v):  # (A v)_s over the 7 stages
        return [dot(row, v) for row in A]

    c2, c3 = [x**2 for x in c], [x**3 for x in c]
    conditions = [
        (lambda w: dot(w, [1] * 7), Fraction(1)),
        (lambda w: dot(w, c), Fraction(1, 2)),
        (lambda w: dot(w, c2), Fraction(1, 3)),
        (lambda w: dot(w, a(c)), Fraction(1, 6)),
        (lambda w: dot(w, c3), Fraction(1, 4)),
        (lambda w: dot([x * y for x, y in zip(w, c)], a(c)), Fraction(1, 8)),
        (lambda w: dot(w, a(c2)), Fraction(1, 12)),
        (lambda w: dot(w, a(a(c))), Fraction(1, 24)),
    ]
    for weights in (b, b_hat):
        assert [cond(weights) for cond, _ in conditions] == [value for _, value in conditions]
    assert dot(b, [x**4 for x in c]) == Fraction(1, 5)
    assert dot(b_hat, [x**4 for x in c]) != Fraction(1, 5)  # the embedded solution is of order 4 only
    assert sum(DOPRI5.error) == 0
    # The continuous extension at θ = 1 is the propagated solution: Σ_q P_sq = b_s.
    assert [sum(row) for row in DOPRI5.dense] == b
    # The doubles both recursions use are the nearest doubles of these rationals.
    assert DOPRI5.c.tolist() == [float(x) for x in c] and DOPRI5.b.tolist() == [float(x) for x in DOPRI5.weights]
    assert "static const double ss_P[7][4] = {{1.0, " in DOPRI5.c_source()


def _compiled(setup: sim.Setup, bound: float | None = None, **kw) -> tuple[CompiledMultirate, sim.FlatRHS]:
    """:class:`CompiledMultirate` on the same right-hand side and start as :func:`_integrator`'s."""
    md, flat = _integrator(setup, bound)
    kw = {"min_step": 1e-12, "max_steps": 2**62, "threads": 1, "call_seconds": 0.0} | kw  # no time slice: one call to T
    cm = CompiledMultirate(flat, r=setup.gains.r, rtol=RTOL, atol=ATOL, **kw)
    return cm.set_initial_value(md.y, 0.0), flat


def _counts(solver, flat: sim.FlatRHS) -> tuple[int, ...]:
    return solver.steps, solver.rejected, solver.refined_steps, solver.refined_robot_evaluations, flat.evaluations, flat.rebuilds


def _tol_units(y: np.ndarray, ref: np.ndarray) -> float:
    return float(np.max(np.abs(y - ref) / (ATOL + RTOL * np.abs(ref))))


@pytest.mark.parametrize("T", [1e-3, 0.05])
def test_whole_step_in_c_takes_the_steps_of_the_python_reference(T):
    setup = _swarm(300, 0.05)
    cm, cflat = _compiled(setup)
    assert cm.advance(T) == CStatus.OK and cm.t == T
    for in_c in (True, False):
        md, flat = _integrator(setup, refine_in_c=in_c)
        y = md.integrate(T)
        assert md.get_return_code() == 1 and md.refined_steps > 0
        # The same steps, rejections, refinement steps and right-hand side evaluations; the
        # refined robot evaluations are counted as ss_refine counts them (the Python
        # recursion counts its last evaluation of each level too).
        assert _counts(cm, cflat)[:3] == _counts(md, flat)[:3] and cflat.evaluations == flat.evaluations
        if in_c:
            assert _counts(cm, cflat) == _counts(md, flat)
        # The same arithmetic in another order (C loops, numpy's matrix products).  After
        # 3 steps (T = 1e-3) that is rounding: measured 3e-9 tolerance units.  Over 0.05 s,
        # rounding grows through 56 steps with 1,800 refinement steps of pair events:
        # measured 0.14 units against either Python variant.
        assert _tol_units(cm.y, y) < (1e-6 if T < 0.01 else 1.0)


def test_whole_step_in_c_rebuilds_the_list_as_the_python_reference():
    # The neighbour list exact only within 3 mm: it is found stale by global stages (rebuilt
    # at the stage's positions, the stage resumed) and by refinements (rebuilt at the step's
    # start, the step redone at H / 2), as in MultirateDopri5.  Measured: 58 steps, 17
    # rejections, 81 rebuilds and 774 refinement steps in both, states 0.04 tolerance units
    # apart (a flagged robot whose estimate is within rounding of 1 may decide differently:
    # 722 and 728 refinement steps measured, hence the 2 % below).
    setup = _swarm(100, 0.05)
    cm, cflat = _compiled(setup, 0.003)
    md, flat = _integrator(setup, 0.003)
    assert cm.advance(0.05) == CStatus.OK
    y = md.integrate(0.05)
    assert md.get_return_code() == 1 and flat.rebuilds > 10
    assert (cm.steps, cm.rejected, cflat.rebuilds) == (md.steps, md.rejected, flat.rebuilds)
    assert abs(cm.refined_steps - md.refined_steps) <= 0.02 * md.refined_steps
    np.testing.assert_allclose(cm.y, y, rtol=1e-3, atol=1e-5)


@pytest.mark.parametrize(
    ("kw", "status", "code"),
    [({"max_steps": 100}, CStatus.BUDGET, -7), ({"min_step": 1e-3}, CStatus.STEP_TOO_SMALL, -3)],
)
def test_whole_step_in_c_fails_where_the_python_reference_fails(kw, status, code):
    # 100 refinement steps are spent in the 4th global step; with a floor of 1e-3 s, steps
    # and halves below it are needed from the start and held there, 100 attempts in a row by
    # t = 0.042 s.  Both stop at the start of that step, with the same counts.
    setup = _swarm(300, 0.05)
    cm, cflat = _compiled(setup, **kw)
    md, flat = _integrator(setup, max_steps=kw.get("max_steps", 2**62))
    md.min_step = kw.get("min_step", 1e-12)
    assert cm.advance(0.05) == status
    md.integrate(0.05)
    assert md.get_return_code() == code and 0 < md.t < 0.05
    assert _counts(cm, cflat) == _counts(md, flat)
    assert cm.t == pytest.approx(md.t, rel=1e-6)  # step sizes from error estimates equal to rounding
    if status == CStatus.BUDGET:
        assert cm.budget_kind == "refinement steps"
    else:
        assert cm.floor_run == md.floor_run == FLOOR_ATTEMPTS and cm.floor_steps == md.floor_steps


def test_a_floor_the_steps_dip_below_for_a_few_attempts_changes_nothing():
    """With a floor of 1e-4 s, 678 global and refinement attempts of the 300-robot run over
    [0, 0.05] s are below it, never 100 in a row: the C and the Python reference go on, count
    the same attempts, and take the steps of the run whose floor (1e-12 s) they never reach,
    bit for bit: the floor decides only whether a run stops."""
    setup = _swarm(300, 0.05)
    cm, cflat = _compiled(setup, min_step=1e-4)
    low, lflat = _compiled(setup)
    md, flat = _integrator(setup)
    md.min_step = 1e-4
    assert cm.advance(0.05) == low.advance(0.05) == CStatus.OK
    md.integrate(0.05)
    assert md.get_return_code() == 1
    assert cm.floor_steps == md.floor_steps > 100 and low.floor_steps == 0
    assert _counts(cm, cflat) == _counts(low, lflat) == _counts(md, flat)
    assert np.array_equal(cm.y, low.y)


def test_whole_step_in_c_paused_after_every_step_is_the_same_run():
    # call_steps = 1: the C returns PAUSE before each global step and resumes from its
    # state arrays; the run is the one taken in a single call, bit for bit.
    setup = _swarm(100, 0.02)
    whole, wflat = _compiled(setup)
    assert whole.advance(0.02) == CStatus.OK
    paused, pflat = _compiled(setup, call_steps=1)
    calls = 1
    while (code := paused.advance(0.02)) == CStatus.PAUSE:
        calls += 1
    assert code == CStatus.OK and calls == whole.steps + whole.rejected > 5  # one attempt per call
    assert np.array_equal(paused.y, whole.y) and _counts(paused, pflat) == _counts(whole, wflat)


def test_whole_step_in_c_pauses_after_its_time_slice():
    # A slice of a microsecond of processor time: every call takes one step and pauses,
    # whatever call_steps says (the C checks the clock before each step) -- the SIGINT
    # path at 100,000 robots, where one step takes seconds.
    setup = _swarm(100, 0.02)
    cm, _ = _compiled(setup, call_seconds=1e-6)
    calls = 1
    while (code := cm.advance(0.02)) == CStatus.PAUSE:
        calls += 1
    assert code == CStatus.OK and calls >= cm.steps + cm.rejected > 5


def test_whole_step_in_c_does_not_depend_on_the_thread_count():
    # Every refinement level evaluated in parallel (refine_par_min lowered to 1; the global
    # loops stay on one thread at 300 robots, below SS_PAR_MIN = 1,000): the same steps and
    # states, bit for bit.
    setup = _swarm(300, 0.05)
    out = []
    for threads in (1, 2):
        cm, flat = _compiled(setup, threads=threads, refine_par_min=1)
        assert cm.advance(0.05) == CStatus.OK and cm.refined_steps > 0
        out.append((cm.y.copy(), _counts(cm, flat)))
    assert np.array_equal(out[0][0], out[1][0]) and out[0][1] == out[1][1]


def test_multirate_trajectories_do_not_depend_on_the_thread_count():
    # 1 and 2 threads, bit for bit, through sim.simulate.  At 300 robots the loops behind
    # SS_PAR_MIN = 1,000 stay on one thread: the parallel right-hand side is tested at
    # 1,000 robots in test_dopri5.py, the parallel refinement levels in the test above.
    setup = _swarm(300, 0.1)
    runs = [sim.simulate(replace(setup, settings=replace(setup.settings, method="multirate", threads=k))) for k in (1, 2)]
    a, b = runs
    assert a.status == b.status == sim.Status.OK and a.refined_robot_evaluations > 0
    assert (a.steps, a.rhs_evaluations, a.refined_robot_evaluations) == (b.steps, b.rhs_evaluations, b.refined_robot_evaluations)
    for name in ("X", "V", "H", "lyapunov"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


def test_the_lists_the_c_rebuilds_are_the_lists_python_rebuilds():
    # The multirate C rebuilds a stale list itself, with its incidence and both-order lists
    # (found stale by a global stage, or inside the refinement: the step retried at H / 2):
    # the same run, bit for bit, as one whose lists are rebuilt in Python.
    setup = _swarm(300, 0.05)
    nl = sim.NeighbourList(setup.gains.r, 1.05 * setup.gains.r)
    runs = []
    for neighbours in (nl, InPython(nl)):
        cm, flat = _compiled(setup)
        flat.neighbours = neighbours
        flat.max_disp2 = nl.max_displacement**2
        cm = CompiledMultirate(flat, r=setup.gains.r, rtol=RTOL, atol=ATOL, min_step=1e-12, max_steps=2**62,
                               threads=1, call_seconds=0.0).set_initial_value(cm.y.copy(), 0.0)  # fmt: skip
        calls: list = []
        rebuild = flat.rebuild
        flat.rebuild = lambda X, calls=calls, rebuild=rebuild: (calls.append(1), rebuild(X))[-1]
        assert cm.advance(0.05) == CStatus.OK and cm.refined_steps > 0
        runs.append((cm.y.copy(), _counts(cm, flat), flat.pair_table.copy(), len(calls)))
    (y_c, counts_c, pairs_c, calls_c), (y_py, counts_py, pairs_py, calls_py) = runs
    # rebuilds: the two starts (in Python), then every one in C, or in Python
    assert counts_c == counts_py and counts_c[-1] > 10 and calls_c == 0 and calls_py == counts_py[-1] - 2
    assert np.array_equal(pairs_c, pairs_py) and np.array_equal(y_c, y_py)


@pytest.mark.slow
def test_the_parallel_loops_give_the_serial_numbers():
    # At 1,000 robots (SS_PAR_MIN) the multirate scheme's loops (global right-hand side, stage
    # combinations, error norms, refinement levels) run in parallel from parallel_from threads
    # (3 by default) and on one thread below: serial code on 1 and 2 threads, the parallel code
    # on 1 and 2 threads (parallel_from = 1: one thread in each parallel region, and 2) and on 3.
    # The same steps and states, bit for bit.
    setup = _swarm(1000, 0.01)
    out = []
    for threads, parallel_from in ((1, 3), (2, 3), (1, 1), (2, 1), (3, 3)):
        cm, flat = _compiled(setup, threads=threads, parallel_from=parallel_from)
        assert cm.advance(0.01) == CStatus.OK
        out.append((cm.y.copy(), _counts(cm, flat)))
    for y, counts in out[1:]:
        assert np.array_equal(out[0][0], y) and out[0][1] == counts


@pytest.mark.parametrize(("backend", "in_c"), [("compiled", True), ("casadi", False)])
def test_simulate_runs_the_multirate_step_in_c_on_the_compiled_backend(monkeypatch, backend, in_c):
    made = []

    class Spy(CompiledMultirate):
        def __init__(self, *args, **kw):
            made.append(self)
            super().__init__(*args, **kw)

    monkeypatch.setattr(SIM, "CompiledMultirate", Spy)
    setup = _swarm(12, 0.02)
    res = sim.simulate(replace(setup, settings=replace(setup.settings, method="multirate", backend=backend)))
    assert res.status == sim.Status.OK and res.method == "multirate" and res.steps > 0
    assert len(made) == in_c
    if in_c:
        assert res.steps == made[0].steps and res.refined_robot_evaluations == made[0].refined_robot_evaluations


def test_refinement_budget_is_named_in_the_reason():
    setup = _swarm(300, 0.05)
    res = sim.simulate(replace(setup, settings=replace(setup.settings, method="multirate", max_steps=100)))
    assert res.status == sim.Status.FAILED and "step budget exhausted: 100 refinement steps by t = " in res.reason
    assert 0 < res.t_end < 0.05
