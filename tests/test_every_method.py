"""The simulator's method-independent properties under every method (every
simulator test passes under each method).

test_sim.py checks them under the default ``auto`` (DOPRI5 in C below 1,000 robots); here the
same properties under each named method: the paper scenarios' metrics (designs.check_paper_run)
and V(T) against a tight reference, relabelling the robots, the reused neighbour list, and a run
that cannot go on saying why.
"""

from __future__ import annotations

from dataclasses import replace
from functools import cache

import numpy as np
import pytest
from designs import PAPER, check_paper_run

from swarmshape import load_scenario, sim

#: Every method a user can name, "auto" aside (test_sim.py runs it).
METHODS = ["dopri5", "dopri5-scipy", "rkc", "multirate", "rosenbrock"]


def _with(setup: sim.Setup, **settings) -> sim.Setup:
    return replace(setup, settings=replace(setup.settings, **settings))


@cache
def _tight_v_final(name: str) -> float:
    """V(20 s) of the paper scenario by DOPRI5 at rtol 1e-10, atol 1e-13: the reference the
    methods at rtol 1e-6 are held to (rtol 1e-9 moved it by 7e-9 relative on paper-circle,
    463.794915 against 463.794918, so its own error is far below the 1e-4 asked)."""
    res = sim.simulate(_with(load_scenario(name).setup(), method="dopri5", rtol=1e-10, atol=1e-13))
    assert res.status == sim.Status.OK
    return float(res.lyapunov[-1])


#: Relative difference of V(T) from the tight reference allowed at the default rtol 1e-6 (the
#: target for the paper scenarios).  Measured, paper-circle: dopri5 1.6e-5,
#: dopri5-scipy 2.1e-5, rkc 1.5e-5, multirate 9e-6, rosenbrock 1.5e-4; paper-ring: dopri5 3.5e-5,
#: rosenbrock 1e-6.  ROS34PW2 is third order and holds each robot's local error, not the
#: global one: on paper-circle its V(T) misses 1e-4, so it is held to 2e-4 (README, Benchmarks).
V_FINAL_RTOL = {"rosenbrock": 2e-4}


@pytest.mark.slow
@pytest.mark.parametrize("name", list(PAPER))
@pytest.mark.parametrize("method", [m for m in METHODS if m != "rosenbrock"])
def test_paper_scenarios_reproduce_under_every_method(name, method):
    res = sim.simulate(_with(load_scenario(name).setup(), method=method))
    assert res.method == method
    check_paper_run(name, res)
    ref = _tight_v_final(name)
    assert abs(res.lyapunov[-1] - ref) <= V_FINAL_RTOL.get(method, 1e-4) * ref


@pytest.mark.slow
def test_paper_circle_reproduces_under_rosenbrock():
    # 43 s here (69,183 evaluations, 3-9 ms a step in Python): one paper scenario, the one whose
    # V(T) it is farthest from the reference on (the ring's is 1e-6 from it; 40 s each).
    res = sim.simulate(_with(load_scenario("paper-circle").setup(), method="rosenbrock"))
    check_paper_run("paper-circle", res)
    ref = _tight_v_final("paper-circle")
    assert abs(res.lyapunov[-1] - ref) <= V_FINAL_RTOL["rosenbrock"] * ref


def _short(name: str, *overrides: str) -> sim.Setup:
    return load_scenario(name, list(overrides)).setup()


@pytest.mark.parametrize("method", METHODS)
def test_relabelling_robots_relabels_the_result_under_every_method(method):
    """Robots are anonymous: permuting the initial rows permutes the trajectory, to the tolerance."""
    setup = _with(_short("paper-ring", "robots.count=30", "simulation.duration=1.0", "simulation.output_step=0.5"), method=method)
    X0, _, _, _ = sim.initial_state(setup)
    perm = np.random.default_rng(7).permutation(30)
    a = sim.simulate(replace(setup, initial=X0))
    b = sim.simulate(replace(setup, initial=X0[perm]))
    assert a.status == b.status == "ok" and a.method == b.method == method
    # simulate integrates in Morton order of the initial cells, so a permutation changes the
    # labels only: the same run, to rounding (measured: 0 for every method but RKC, 3.2e-13 m).
    np.testing.assert_allclose(b.X[-1], a.X[-1][perm], rtol=0, atol=1e-10)
    assert b.lyapunov[-1] == pytest.approx(a.lyapunov[-1], rel=1e-12)


@pytest.mark.parametrize("method", METHODS)
def test_reused_neighbour_list_matches_rebuilding_every_time_under_every_method(monkeypatch, method):
    """Reusing the list (proof in sim.neighbours) changes the run within the tolerance at most."""
    setup = _with(
        _short("paper-circle", "robots.count=40", "simulation.duration=0.5", "simulation.output_step=0.25"), method=method
    )
    X0, _, _, _ = sim.initial_state(setup)
    setup = replace(setup, initial=X0)
    reused = sim.simulate(setup)
    monkeypatch.setattr(sim.NeighbourList, "max_displacement", property(lambda self: 0.0))
    every = sim.simulate(setup)
    assert reused.status == every.status == "ok"
    assert every.rebuilds > 10 * max(reused.rebuilds, 1)
    # Pairs beyond r add exactly zero, so the step sees the same right-hand side: the same run
    # bit for bit for the single-step methods.  The multirate scheme rejects a step whose
    # refinement left the list's margin, so its run differs, within the tolerance (3.2e-8 m).
    if method == "multirate":
        np.testing.assert_allclose(reused.X[-1], every.X[-1], rtol=0, atol=1e-6)
    else:
        np.testing.assert_array_equal(reused.X[-1], every.X[-1])


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize(
    ("settings", "status", "reason"),
    [
        ({"max_steps": 30}, sim.Status.FAILED, "step budget exhausted"),
        ({"min_step": 0.01}, sim.Status.DIVERGED, "below the floor 0.01 s"),
    ],
)
def test_a_run_that_cannot_go_on_says_why_under_every_method(method, settings, status, reason):
    setup = _with(_short("paper-circle", "robots.count=20", "simulation.duration=2"), method=method, **settings)
    res = sim.simulate(setup)
    assert res.status == status and reason in res.reason and res.t_end < 2.0, res.reason
    assert np.all(np.isfinite(res.X)) and np.all(np.isfinite(res.lyapunov))  # what was saved is kept
