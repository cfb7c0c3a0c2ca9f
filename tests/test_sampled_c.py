"""Sampled control in C (sim.sampled_c): the same trajectory and record as the loop in Python
(sim.sampled, the reference), on paper scenarios, at the robot's limits, and on ties."""

from __future__ import annotations

import numpy as np
import pytest
import swarmshape.codegen as cg
from swarmshape.codegen.rate import control_rate
from swarmshape.sim.result import SampledRecord
from swarmshape.sim.sampled import simulate_sampled
from swarmshape.sim.state import Status
from test_sampled import SIX, hand_loop, loop_setup, paper_scenario

RECORD = ("times", "u_requested", "u_applied", "saturated", "overflowed", "candidates", "theta_min", "theta_max",
          "lyapunov", "robot_saturated")  # fmt: skip


def _relative(a, b) -> float:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    assert a.shape == b.shape
    return float(np.max(np.abs(a - b)) / max(1.0, np.max(np.abs(a)))) if a.size else 0.0


def _both(setup):
    """The run with the loop in Python and in C, checked to agree to 1e-12 relative."""
    ref, fast = simulate_sampled(setup, whole_step=False), simulate_sampled(setup)
    assert fast.status == ref.status and fast.reason == ref.reason and fast.t_end == ref.t_end
    assert np.array_equal(fast.times, ref.times)
    for q in ("X", "V", "H"):
        assert _relative(getattr(ref, q), getattr(fast, q)) <= 1e-12, q
    for k in RECORD:
        assert _relative(getattr(ref.sampled, k), getattr(fast.sampled, k)) <= 1e-12, k
    assert fast.steps == ref.steps and fast.rhs_evaluations == ref.rhs_evaluations
    assert [w.message for w in fast.warnings] == [w.message for w in ref.warnings]
    return ref, fast


def _header(name, *sets):
    setup = paper_scenario(name, *sets).setup()
    return control_rate(cg.build(setup.controller, setup.gains), 12).hertz


def test_paper_ring_in_c_is_the_python_loop():
    hz = _header("paper-ring")
    sets = ("duration=0.2", "output_step=0.05", "robots.count=20", f"controller.rate={hz:.6g}")
    ref, _ = _both(paper_scenario("paper-ring", *sets).setup())
    assert ref.status == Status.OK and ref.sampled.times.size == round(0.2 * hz)


def test_a_bounded_saturated_design_in_c_is_the_python_loop():
    name = "paper-circle-outside-designed"
    hz = _header(name)
    sets = ("duration=0.1", "output_step=0.02", "robots.count=20", "robots.max_force=50", f"controller.rate={hz:.6g}")
    ref, _ = _both(paper_scenario(name, *sets).setup())
    rec = ref.sampled
    assert ref.status == Status.OK and rec.saturated.sum() > 0 and np.all(rec.u_applied <= 50 * (1 + 1e-12))
    bounded = [j for j, k in enumerate(rec.parameters) if k in ref.controller.bounds]
    assert bounded and any(np.any(rec.theta_min[:, j] == ref.controller.bounds[rec.parameters[j]][0]) for j in bounded)


def test_fewer_slots_than_neighbours_in_c_is_the_python_loop():
    sets = ("duration=0.2", "output_step=0.05", "robots.count=20", "controller.rate=4000", "controller.neighbours=2")
    ref, _ = _both(paper_scenario("paper-ring", *sets).setup())
    assert ref.sampled.overflowed.max() > 0 and ref.sampled.candidates.max() > 2


@pytest.mark.parametrize(
    "loop",
    [{"max_force": 20.0}, {"max_force": (20.0, 5.0)}, {"neighbours": 1}, {"neighbour_delay": 0.0075}],
    ids=["norm-limit", "axis-limits", "one-slot", "data-two-samples-old"],
)
def test_six_robots_in_c_are_the_python_loop(loop):
    _both(loop_setup(SIX, rate=200.0, duration=0.05, output_step=0.0125, **loop))


def test_delayed_data_in_c_are_the_python_loop():
    # Data 1.5 samples old (the sample two back), K = 2 slots for more candidates within r_N.
    sets = ("duration=0.1", "output_step=0.05", "robots.count=40", "controller.rate=2000", "controller.neighbours=2")
    ref, _ = _both(paper_scenario("paper-circle", *sets, "controller.neighbour_delay=0.00075").setup())
    assert ref.status == Status.OK and ref.sampled.delay == 0.00075 and ref.sampled.overflowed.max() > 0
    current = simulate_sampled(paper_scenario("paper-circle", *sets).setup())
    assert np.max(np.abs(current.X[-1] - ref.X[-1])) > 1e-9


def test_equal_distances_take_the_lower_index_in_both_loops():
    # A cross: robot 3 at (0.1, 0) has robot 1 at 0.1 m, robots 2 (0, 0.1) and 5 (0, −0.1) both at
    # √0.02 m, and robot 4 at 0.2 m.  With K = 2 it takes 1 and 2; the hand loop (a stable sort of
    # the distances) does too.
    X0 = np.array([[0.0, 0.0], [0.0, 0.1], [0.1, 0.0], [-0.1, 0.0], [0.0, -0.1]])
    ref, fast = _both(loop_setup(X0, rate=200.0, duration=0.01, output_step=0.01, neighbours=2))
    X, V, _ = hand_loop(X0, np.zeros((5, 2)), np.tile([0.5, 0.0], (5, 1)), 200.0, 2, K=2)[-1]
    for res in (ref, fast):
        assert np.max(np.abs(res.X[-1] - X)) < 1e-10 and np.max(np.abs(res.V[-1] - V)) < 1e-8


def test_a_diverging_run_in_c_stops_where_the_python_loop_does():
    ref, _ = _both(
        paper_scenario("paper-circle", "duration=0.1", "output_step=0.05", "robots.count=20", "controller.rate=250").setup()
    )
    assert ref.status == Status.DIVERGED and "beyond the sanity range" in ref.reason


def test_an_estimate_beyond_its_sanity_range_stops_the_c_loop_where_the_python_loop_stops():
    sets = ("duration=0.05", "output_step=0.01", "controller.rate=1000", "robots.count=6", "controller.L=1e15")
    ref, _ = _both(paper_scenario("paper-circle", *sets).setup())
    assert ref.status == Status.DIVERGED and "the estimate beta of robot " in ref.reason and ref.t_end == 0.0


def test_a_record_longer_than_its_room_grows(monkeypatch):
    empty = SampledRecord.empty.__func__
    monkeypatch.setattr(SampledRecord, "empty", classmethod(lambda cls, **kw: empty(cls, **{**kw, "samples": 1})))
    ref, _ = _both(loop_setup(SIX, rate=200.0, duration=0.05, output_step=0.05))
    assert ref.sampled.times.size == 10
