"""paper-circle-outside-designed: the paper's failing start, fixed by design.

The start and the gains are Fig. 5's (paper-circle-outside); only the region potential
(bounded slope), the pair potential (barrier) and the projection of (21) differ.  At
T = 20 s it must reach what Fig. 5 shows: every robot inside or within 1 cm (for the
circle f = |z|² − R², 1 cm outside is f = 1.51² − 1.5² ≈ 0.030; the target is f ≤ 0.02),
no two robots closer than 0.25 m at the end and none ever closer than the certified
bound, velocity error ≤ 0.1 m/s, V non-increasing.
"""

from __future__ import annotations

import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from designs import exported_control, exported_library
from scipy.integrate import solve_ivp
from swarmshape.codegen import build
from swarmshape.codegen.rate import run_rate
from swarmshape.sim.diagnose import SwarmshapeWarning

from swarmshape import load_scenario, sim
from swarmshape.cli import main


@pytest.mark.slow
def test_the_designed_outside_start_reaches_fig_5():
    sc = load_scenario("paper-circle-outside-designed")
    paper = load_scenario("paper-circle-outside")
    assert sc.gains == paper.gains and sc.count == paper.count and sc.estimate == paper.estimate
    res = sim.simulate(sc.setup())
    m = res.metrics()
    assert m["status"] == "ok"
    assert m["max_region_violation"] <= 0.02, m["max_region_violation"]
    assert m["min_pair_distance"] >= 0.25, m["min_pair_distance"]
    assert m["max_velocity_error"] <= 0.1, m["max_velocity_error"]
    assert m["lyapunov_max_increase"] <= 1e-9
    cert = {b["quantity"]: b for b in m["certified"]["bounds"]}
    assert m["certified"]["applies"] and not res.certified.broken
    assert 0 < cert["pair distance"]["bound"] <= m["min_pair_distance_over_time"]
    for name, (lo, hi) in {"M": (0.2, 5.0), "beta": (0.0, 2.0)}.items():
        k = [str(p) for p in sc.model.parameters].index(name)
        # projection: θ̂ leaves its box only by the integration step that crosses a bound (its rate
        # times the step; β̂ starts at ~10⁴/s: 2.003 measured), here under 0.5 % of the box
        slack = 0.005 * (hi - lo)
        assert lo - slack <= res.H[:, :, k].min() and res.H[:, :, k].max() <= hi + slack, name


def test_the_exported_controller_in_a_closed_loop_matches_the_simulator(tmp_path):
    """Four robots under the designed controller, its u (20) and projected θ̂̇ (21) computed by
    the exported C (``swarmshape codegen``) and the plant (34) M ẍ + β ẋ = u integrated by
    scipy, against ``sim.simulate`` of the same start.  The start exercises every change: a
    pair 0.2 m apart (barrier), a robot 0.6 m outside (bounded potential) and β̂ on its lower
    bound (projection)."""
    out = tmp_path / "ctrl"
    assert main(["codegen", "paper-circle-outside-designed", "--out", str(out), "--neighbours", "4"]) == 0
    lib = exported_library(out)
    sc = load_scenario("paper-circle-outside-designed")
    X0 = np.array([[0.0, 0.0], [0.2, 0.0], [-0.7, 0.6], [2.1, 0.0]])
    settings = sim.Settings(duration=0.3, output_step=0.1, rtol=1e-10, atol=1e-12)
    setup = replace(sc.setup(), count=4, initial=X0, alpha=np.full(4, 70.0), settings=settings)
    ref = sim.simulate(setup)
    assert ref.status == "ok"
    N, n, p = 4, 2, 2
    mass, beta = sc.model.true_values

    def rhs(t, y):
        X, V, H = y[: N * n].reshape(N, n), y[N * n : 2 * N * n].reshape(N, n), y[2 * N * n :].reshape(N, p)
        acc, thd = np.zeros((N, n)), np.zeros((N, p))
        for i in range(N):
            others = [j for j in range(N) if j != i]
            flag, u, thd[i] = exported_control(lib, t, X[i], V[i], H[i], 70.0, X[others], V[others])
            assert flag == 0
            acc[i] = (u - beta * V[i]) / mass
        return np.concatenate([V.ravel(), acc.ravel(), thd.ravel()])

    y0 = np.concatenate([X0.ravel(), np.zeros(N * n), np.tile(sc.estimate, N)])
    got = solve_ivp(rhs, (0.0, float(ref.times[-1])), y0, method="DOP853", rtol=1e-10, atol=1e-12, t_eval=ref.times)
    assert got.success
    Y = got.y.T
    np.testing.assert_allclose(Y[:, : N * n].reshape(-1, N, n), ref.X, rtol=0, atol=1e-6)
    np.testing.assert_allclose(Y[:, 2 * N * n :].reshape(-1, N, p), ref.H, rtol=0, atol=1e-6)
    beta_hat = ref.H[:, :, 1]
    assert beta_hat.min() >= -1e-6  # β̂ started on its lower bound 0 and the projection kept it there or above


@pytest.mark.slow
def test_the_spring_example_reaches_fig_5_on_a_100_hz_20_n_loop():
    """examples/outside-spring.toml: Fig. 5's start, sampled at 100 Hz with u ≤ 20 N, meets the aims of
    docs/guide/design-spec.md at 20 s (every robot within f ≤ 0.05, pairs ≥ 0.2 m apart) with the start's force
    within the limit and λ dt < 1 over the run.  Measured: max f 0.041, 0.272 m, 19.7 N, λ dt 0.94."""
    sc = load_scenario(str(Path(__file__).resolve().parents[1] / "examples" / "outside-spring.toml"))
    sc = sc.with_overrides(set={"simulation.output_step": 1.0 / sc.loop.rate})  # λ judged at every sample
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SwarmshapeWarning)  # u is saturated on arrival: said in the metrics
        res = sc.simulate()
    m = res.metrics()
    assert m["status"] == "ok"
    assert m["max_region_violation"] <= 0.05
    assert float(res.min_distance[-1]) >= 0.2
    assert float(res.sampled.u_requested[0]) <= 20.0
    slots = sc.loop.slots(sc.gains.r, sc.gains.rN, sc.dimension)
    rr = run_rate(
        build(sc.controller, sc.gains), res.times, res.X, res.V, res.H, sc.alpha, np.asarray(sc.model.true_values), slots=slots
    )
    assert rr.rate / sc.loop.rate < 1.0, rr.rate
    # what the spring is for: with the barrier and the same gains, the robots arriving at about 1 s
    # press pairs together where Q″ grows like 1/d⁴, and λ is far above the rate (measured 838 1/s)
    barrier = sc.with_overrides(set={"pair.potential": "barrier"})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SwarmshapeWarning)
        rb = barrier.simulate()
    rr_b = run_rate(
        build(barrier.controller, barrier.gains),
        rb.times,
        rb.X,
        rb.V,
        rb.H,
        barrier.alpha,
        np.asarray(barrier.model.true_values),
        slots=slots,
    )
    assert rr_b.rate / barrier.loop.rate > 2.0, rr_b.rate
