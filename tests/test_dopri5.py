"""The whole-step DOPRI5 in C (sim.dopri5, sim/c/ss_dopri5.c) against Python references.

* One step of given size: the C's y(t + h) against the same Dormand–Prince step taken in
  numpy over the compiled right-hand side (sim.multirate.dormand_prince_step): the arithmetic is the
  same up to the order of the pair sums, so they agree to rounding.
* The step sequence: dopri5.f's controller and HINIT, written once in C, take the same
  accepted steps as scipy's dopri5 (Hairer's Fortran) on the same problem.
* Thread-count independence: every sum in a fixed order, so the parallel code on 1, 2 and 3
  threads gives the serial code's trajectories bit for bit (at a size where the parallel
  loops do run, >= SS_PAR_MIN).
* Dense output: samples between steps within the tolerance of a tight reference.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from designs import InPython
from scipy.integrate import ode
from swarmshape.codegen import CStatus
from swarmshape.sim.dopri5 import CompiledDopri5
from swarmshape.sim.multirate import dormand_prince_step
from swarmshape.sim.setup import list_radius
from swarmshape.sim.state import FLOOR_ATTEMPTS

from swarmshape import ScenarioError, load_scenario, sim


class _Problem:
    """paper-circle's right-hand side (compiled, exact reused neighbour list) and y(0)."""

    def __init__(self, setup: sim.Setup) -> None:
        self.flat, self.y0 = sim.swarm_rhs(setup)


def _problem(count: int = 12, duration: float = 1.0, **settings):
    sets = [f"robots.count={count}", f"simulation.duration={duration!r}"]
    setup = load_scenario("paper-circle", sets).setup()
    setup = replace(setup, settings=replace(setup.settings, **settings))
    return setup, _Problem(setup)


def _solver(
    problem, st, duration: float, first_step: float = 0.0, call_steps: int | None = None, call_seconds: float = 0.0
) -> CompiledDopri5:
    # By default no time slice (call_seconds = 0): a call returns at T, or after call_steps steps.
    return CompiledDopri5(
        problem.flat, rtol=st.rtol, atol=st.atol, min_step=st.min_step, max_steps=st.max_steps, duration=duration,
        threads=1, call_steps=call_steps, call_seconds=call_seconds,
    ).set_initial_value(problem.y0, 0.0, first_step=first_step)  # fmt: skip


@pytest.mark.parametrize("h", [1e-4, 3e-3])
def test_one_step_equals_the_numpy_dormand_prince_step(h):
    setup, problem = _problem()
    # A run whose end is t = h takes exactly one step of size h (the last step is cut to the end).
    solver = _solver(problem, setup.settings, duration=h, first_step=h)
    assert solver.advance(h) == CStatus.OK
    assert solver.accepted == 1
    flat = problem.flat
    y0 = problem.y0.copy()
    y1, _ = dormand_prince_step(flat, 0.0, y0, flat(0.0, y0), h)
    np.testing.assert_allclose(solver.y_out, y1, rtol=1e-12, atol=1e-14 * np.max(np.abs(y1)))
    assert not np.allclose(y1, y0)  # the step moved the state


def test_step_sequence_is_scipy_dopri5s():
    setup, problem = _problem(duration=0.5)
    st = setup.settings
    # scipy's dopri5 (dopri5.f) in one call to the end: its accepted step times via solout.
    flat, y0 = problem.flat, problem.y0.copy()
    times: list[float] = []
    ref = ode(lambda t, y: flat(t, y)).set_integrator("dopri5", rtol=st.rtol, atol=st.atol, nsteps=10**6)
    ref.set_solout(lambda t, y: times.append(t))
    ref.set_initial_value(y0, 0.0)
    y_ref = ref.integrate(0.5)
    assert ref.successful()
    scipy_steps = np.diff(times if times[0] == 0.0 else [0.0, *times])  # dopri5 reports its start too
    # The C, one step per call (call_steps = 1: it pauses after every step), to the same end.
    solver = _solver(problem, st, duration=0.5, call_steps=1)
    c_times = []
    while (code := solver.advance(0.5)) == CStatus.PAUSE:
        if not c_times or solver.t > c_times[-1]:  # a pause after a rejected attempt is at the same t
            c_times.append(solver.t)
    assert code == CStatus.OK
    c_steps = np.diff([0.0, *c_times, 0.5])
    assert len(c_steps) == len(scipy_steps) > 20
    np.testing.assert_allclose(c_steps, scipy_steps, rtol=1e-8)
    np.testing.assert_allclose(solver.y_out, y_ref, rtol=1e-9, atol=1e-12)


def test_a_call_pauses_after_its_time_slice_and_the_run_is_the_same():
    # A microsecond of processor time per call: the C pauses before every step (the
    # SIGINT path of a large swarm); the run is the one taken in a single call.
    setup, problem = _problem(duration=0.2)
    whole = _solver(problem, setup.settings, duration=0.2)
    assert whole.advance(0.2) == CStatus.OK
    sliced = _solver(problem, setup.settings, duration=0.2, call_seconds=1e-6)
    calls = 1
    while (code := sliced.advance(0.2)) == CStatus.PAUSE:
        calls += 1
    assert code == CStatus.OK and calls >= whole.accepted + whole.rejected > 5
    assert np.array_equal(sliced.y_out, whole.y_out) and sliced.accepted == whole.accepted


@pytest.mark.parametrize(("threads", "parallel_from"), [(1, 1), (2, 1), (3, 3)])
def test_trajectories_do_not_depend_on_the_thread_count(threads, parallel_from):
    # 1,000 robots (the paper's density): at SS_PAR_MIN, so from simulation.parallel_from threads the pair
    # and robot loops run in parallel (pair forces gathered per robot through the incidence list) and
    # below it on the serial path (scattered in list order): the incidence list orders each robot's
    # pairs as the list does, so they give the same sums bit for bit.  The parallel code on 1, 2 and 3
    # threads against the serial code on 1 (3 threads on 2 cores: slower, the same).
    runs = []
    for sets in ([], [f"simulation.threads={threads}", f"simulation.parallel_from={parallel_from}"]):
        sets = [*sets, "robots.count=1000", "region.radius=4.75", "simulation.duration=0.01", "simulation.method=dopri5"]
        sets.append("simulation.list_radius=0.302")  # the C rebuilds the list and its incidence lists
        setup = load_scenario("paper-circle", ["simulation.threads=1", *sets]).setup()
        res = sim.simulate(setup)
        assert res.status == sim.Status.OK
        runs.append(res)
    a, b = runs
    assert (a.metrics()["threads"], b.metrics()["threads"]) == (1, threads)  # recorded in result.json
    assert a.rhs_evaluations == b.rhs_evaluations and a.steps == b.steps and a.rebuilds == b.rebuilds > 3
    for name in ("X", "V", "H", "lyapunov"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


@pytest.mark.parametrize("value", ["0", "-1", "1.5", "true", "'3'"])
def test_parallel_from_must_be_a_positive_integer(value):
    with pytest.raises(ScenarioError, match=r"simulation\.parallel_from: expected an integer"):
        load_scenario("paper-circle", [f"simulation.parallel_from={value}"])
    setup = load_scenario("paper-circle", ["robots.count=3", "simulation.duration=0.01"]).setup()
    bad = replace(setup, settings=replace(setup.settings, parallel_from=0, method="dopri5"))
    with pytest.raises(ValueError, match=r"simulation\.parallel_from: expected an integer >= 1, got 0"):
        sim.simulate(bad)


def _rebuild_counted(flat: sim.FlatRHS) -> list:
    calls: list = []
    rebuild = flat.rebuild
    flat.rebuild = lambda X: (calls.append(1), rebuild(X))[-1]
    return calls


@pytest.mark.parametrize("symmetric", [True, False])
def test_the_list_the_c_rebuilds_is_the_list_python_rebuilds(symmetric):
    # The C rebuilds a stale radius list itself (a grid of cells no smaller than r_N, each
    # robot's neighbours sorted): the same pairs in the same order as FlatRHS.rebuild from
    # cKDTree -- each pair once (half, i < j) or in both orders -- so the same run, bit for bit,
    # as one whose list is rebuilt in Python, with Python entered once for the first list.
    setup, problem = _problem(count=40, duration=1.0)
    base = problem.flat
    nl = sim.NeighbourList(setup.gains.r, 1.05 * setup.gains.r)  # stale after 0.0075 m: many rebuilds
    runs = []
    for neighbours in (nl, InPython(nl)):
        flat = sim.FlatRHS(base.backend, base.swarm, neighbours, nl.max_displacement, symmetric=symmetric)
        calls = _rebuild_counted(flat)
        solver = CompiledDopri5(
            flat, rtol=1e-6, atol=1e-9, min_step=1e-12, max_steps=10**6, duration=1.0, threads=1, call_seconds=0.0
        )  # fmt: skip
        # Started where the robots are 10x farther apart, the first list holds no pair and the
        # C's arrays have no room; moved back to the real start, the C's first rebuild
        # finds them too small and returns to Python, which makes room for half as many pairs again.
        spread = problem.y0.copy()
        spread[: flat.N * flat.n] *= 10.0
        solver.set_initial_value(spread, 0.0)
        assert flat.pair_table.shape[1] == 0
        np.copyto(solver.y, problem.y0)
        assert solver.advance(1.0) == CStatus.OK
        runs.append((solver.y_out.copy(), flat.pair_table.copy(), flat.list_positions.copy(), flat.rebuilds, len(calls)))
        assert flat.half == symmetric
    (y_c, pairs_c, x0_c, built_c, calls_c), (y_py, pairs_py, x0_py, built_py, calls_py) = runs
    # Python's rebuilds: the first list and the overflow (C), or every one
    assert built_c == built_py > 20 and calls_c == 2 and calls_py == built_py
    assert np.array_equal(pairs_c, pairs_py) and np.array_equal(x0_c, x0_py) and np.array_equal(y_c, y_py)


def test_dense_output_holds_the_tolerance_between_steps():
    setup, _ = _problem(duration=2.0, output_step=0.002)
    res = sim.simulate(setup)
    ref = sim.simulate(replace(setup, settings=replace(setup.settings, rtol=1e-11, atol=1e-13)))
    assert res.status == ref.status == sim.Status.OK and res.steps < len(res.times)  # several samples per step
    err = np.max(np.abs(res.X - ref.X))
    # rtol 1e-6 on positions of about 1 m: a global error of a few 1e-6 is the tolerance's own scale.
    assert err < 2e-5, err


def test_the_list_radius_changes_the_cost_not_the_run():
    # Pairs beyond r add exactly nothing (8) and a stale list is rebuilt at the stage's own positions,
    # so a list of radius 1.02 r (rebuilt after a robot moved 0.01 r) and one of r_N = 2 r give the same
    # DOPRI5 run bit for bit: only the number of rebuilds differs.
    runs = []
    for radius in (0.306, 0.6):
        sets = ["robots.count=60", "simulation.duration=0.5", "simulation.method=dopri5", f"simulation.list_radius={radius}"]
        res = sim.simulate(load_scenario("paper-circle", sets).setup())
        assert res.status == sim.Status.OK
        runs.append(res)
    tight, wide = runs
    assert (tight.metrics()["neighbour_list_radius"], wide.metrics()["neighbour_list_radius"]) == (0.306, 0.6)
    assert tight.rebuilds > 5 * max(wide.rebuilds, 1)
    assert tight.steps == wide.steps and tight.rhs_evaluations == wide.rhs_evaluations
    for name in ("X", "V", "H", "lyapunov"):
        assert np.array_equal(getattr(tight, name), getattr(wide, name)), name


@pytest.mark.parametrize("radius", [0.3, 0.1])
def test_a_list_radius_not_above_r_is_refused(radius):
    with pytest.raises(ScenarioError, match=r"simulation\.list_radius: expected a number > controller\.r = 0\.3"):
        load_scenario("paper-circle", [f"simulation.list_radius={radius}"])
    setup = load_scenario("paper-circle", ["robots.count=4"]).setup()
    bad = replace(setup, settings=replace(setup.settings, list_radius=radius))
    with pytest.raises(ValueError, match=r"simulation\.list_radius: expected a number > controller\.r = 0\.3"):
        sim.simulate(bad)


def test_the_default_list_radius_is_1_25_r_for_a_c_step_and_r_n_for_a_python_step_below_1000_robots():
    gains = load_scenario("paper-circle").setup().gains  # r = 0.3, r_N = 0.6
    st = sim.Settings()
    assert list_radius(gains, st, 100) == list_radius(gains, st, 1000) == 1.25 * 0.3  # the C rebuilds the list
    assert list_radius(gains, st, 999, c_step=False) == 0.6 and list_radius(gains, st, 1000, c_step=False) == 1.25 * 0.3
    assert list_radius(replace(gains, rN=0.35), st, 1000) == 0.35  # never beyond r_N by default
    assert list_radius(gains, replace(st, list_radius=0.5), 1000) == 0.5
    assert list_radius(gains, replace(st, list_radius=0.5), 10, c_step=False) == 0.5


@pytest.mark.parametrize(
    ("method", "radius"), [("auto", 0.375), ("dopri5", 0.375), ("rkc", 0.375), ("multirate", 0.375), ("dopri5-scipy", 0.6)]
)
def test_a_run_records_the_list_radius_and_threads_its_step_used(method, radius):
    sets = ["robots.count=6", "simulation.duration=0.05", f"simulation.method={method}"]
    res = sim.simulate(load_scenario("paper-circle", [*sets, "simulation.threads=2"]).setup())
    assert res.status == sim.Status.OK and res.metrics()["neighbour_list_radius"] == radius
    # the threads the whole-step C was given; a step in Python has none of its own
    assert res.metrics()["threads"] == (None if method == "dopri5-scipy" else 2)


def test_dopri5_off_the_compiled_backend_is_scipys_and_is_recorded_so():
    # The whole step in C needs the compiled backend; elsewhere "dopri5" runs scipy's dopri5,
    # whose steps differ from the C step's (it cuts them at the output times), and says so.
    sets = ["robots.count=12", "simulation.duration=0.2", "simulation.method=dopri5"]
    vm = sim.simulate(load_scenario("paper-circle", [*sets, "simulation.backend=casadi"]).setup())
    c = sim.simulate(load_scenario("paper-circle", sets).setup())
    ref = sim.simulate(load_scenario("paper-circle", [*sets[:2], "simulation.method=dopri5-scipy"]).setup())
    assert (vm.method, c.method, ref.method) == ("dopri5-scipy", "dopri5", "dopri5-scipy")
    assert vm.metrics()["method"] == "dopri5-scipy"
    assert vm.steps == ref.steps != c.steps


def test_the_rounding_of_t_stops_a_step_whatever_the_floor():
    """dopri5.f's test t + h/10 = t stops the step even under a floor it never reaches.

    12 robots outside the superellipse example with α = 10⁵ need steps of ~10⁻¹⁵ s (their
    region terms' rate is ~10¹⁵ 1/s); started at t = 1000 s, where 10 ε t = 2.2e-12 s, the
    step reaches the rounding of t long before the floor 1e-300 s, and stops there at once,
    not after FLOOR_ATTEMPTS attempts below the floor (there are none).
    """
    path = str(Path(__file__).resolve().parents[1] / "examples" / "superellipse-outside.toml")
    setup = load_scenario(path, ["controller.alpha=1e5"]).setup()
    flat, y0 = sim.swarm_rhs(setup)
    solver = CompiledDopri5(
        flat, rtol=1e-6, atol=1e-9, min_step=1e-300, max_steps=10**6, duration=1001.0, threads=1, call_seconds=0.0
    ).set_initial_value(y0, 1000.0)  # fmt: skip
    assert solver.advance(1001.0) == CStatus.STEP_TOO_SMALL
    assert solver.floor_run == solver.floor_steps == 0
    assert solver.t < 1000.0 + 1e-9 and solver.accepted < FLOOR_ATTEMPTS
