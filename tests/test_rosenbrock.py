"""The linearly implicit Rosenbrock-W method (sim.rosenbrock): order, Jacobian, accuracy, failures."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from designs import scipy_dopri5
from scipy.integrate import solve_ivp
from swarmshape.sim.jacobian import SwarmJacobian, rows_index
from swarmshape.sim.rosenbrock import ROS34PW2, Rosenbrock, rosenbrock_step
from swarmshape.symbolic.checks import RegionWarning

from swarmshape import load_scenario, sim

ROOT = Path(__file__).resolve().parents[1]


def _dense_solver(W: np.ndarray, h: float):
    """v ↦ (I/(hγ) − W)⁻¹ v for a small dense W."""
    M = np.eye(len(W)) / (h * ROS34PW2.gamma) - W
    return lambda v: np.linalg.solve(M, v)


def _slopes(errors: list[float]) -> np.ndarray:
    """Observed orders log2(e_k / e_{k+1}) for step sizes halved each time."""
    e = np.asarray(errors)
    return np.log2(e[:-1] / e[1:])


def test_order_3_on_a_stiff_linear_problem():
    # y' = A y with A = S D S⁻¹, D = diag(−1, −3, −10⁴, −10⁶): two slow and two stiff modes,
    # mixed by a non-orthogonal S.  Since A^k = S D^k S⁻¹, e^{At} = S e^{Dt} S⁻¹, so the exact
    # solution is y(1) = S diag(e^{-1}, e^{-3}, e^{-10⁴}, e^{-10⁶}) S⁻¹ y0.  With the exact
    # Jacobian W = A the method is L-stable (hλ up to 10⁵ here) and its global error is O(h³).
    rng = np.random.default_rng(0)
    S = np.eye(4) + 0.5 * rng.normal(size=(4, 4))
    d = np.array([-1.0, -3.0, -1e4, -1e6])
    A = S @ np.diag(d) @ np.linalg.inv(S)
    y0 = np.ones(4)
    exact = S @ (np.exp(d) * np.linalg.solve(S, y0))
    errors = []
    for k in range(6):
        h = 0.1 / 2**k
        y, t, solve = y0.copy(), 0.0, _dense_solver(A, h)
        for _ in range(round(1 / h)):
            y, _ = rosenbrock_step(lambda t, y: A @ y, t, y, A @ y, np.zeros(4), h, solve)
            t += h
        errors.append(np.linalg.norm(y - exact))
    slopes = _slopes(errors)
    assert np.all(np.abs(slopes[-3:] - 3.0) < 0.15), slopes


@pytest.mark.parametrize("which", ["exact", "zero", "wrong"])
def test_order_3_for_any_w_and_an_embedded_estimate_of_order_2(which):
    # The pendulum y1' = y2, y2' = −sin y1, one step of size h from y0: a method of order 3
    # has local error O(h⁴), and the embedded solution of order 2 makes the estimate
    # y1 − ŷ1 O(h³).  A W-method keeps both for any W (Rang & Angermann 2005): the exact
    # Jacobian, zero (the explicit limit) and an unrelated matrix.  The reference y(h)
    # comes from an independent integrator (DOP853 at rtol 1e-13).
    def f(t, y):
        return np.array([y[1], -np.sin(y[0])])

    y0 = np.array([1.0, 0.5])
    W = {
        "exact": np.array([[0.0, 1.0], [-np.cos(y0[0]), 0.0]]),
        "zero": np.zeros((2, 2)),
        "wrong": np.array([[1.0, 2.0], [0.0, 3.0]]),
    }[which]
    local, estimate = [], []
    for k in range(5):
        h = 0.1 / 2**k
        ref = solve_ivp(f, (0.0, h), y0, method="DOP853", rtol=1e-13, atol=1e-15).y[:, -1]
        y1, err = rosenbrock_step(f, 0.0, y0, f(0.0, y0), np.zeros(2), h, _dense_solver(W, h))
        local.append(np.linalg.norm(y1 - ref))
        estimate.append(np.linalg.norm(err))
    assert np.all(np.abs(_slopes(local)[-2:] - 4.0) < 0.2), _slopes(local)
    assert np.all(np.abs(_slopes(estimate)[-2:] - 3.0) < 0.2), _slopes(estimate)


def test_jacobian_blocks_equal_central_differences_of_the_right_hand_side():
    # A crowded, moving state: 40 robots of the paper's circle squeezed and shifted (pairs
    # closer than r, some robots outside), with velocities and estimates away from their
    # start, so that region, pair and adaptation terms all enter.  Central differences of
    # the compiled FlatRHS (step 1e-6 relative) are the independent reference, in t as
    # well (the moving region).
    flat, y = sim.swarm_rhs(load_scenario("paper-circle", ["robots.count=40"]).setup())
    rng = np.random.default_rng(1)
    N = flat.N
    X, V, H = (a.copy() for a in flat.layout.split(y))
    X = 0.75 * X + np.array([0.8, 0.0]) + 0.02 * rng.normal(size=X.shape)
    y = flat.layout.join(X, rng.normal(size=V.shape), H + rng.normal(size=H.shape))
    t = 0.3
    flat(t, y)
    J = SwarmJacobian(flat)(t, y)
    f = np.max(flat.backend.robot_terms(t, X, *flat.layout.split(y)[1:], 0 * X, 0 * X, flat.swarm)["f"], axis=1)
    assert len(J.pi) > 0 and np.any(f > 0), "the state must have pairs in contact and robots outside"
    idx = rows_index(N, flat.n, flat.p).ravel()
    dense = J.dense()
    fd = np.zeros_like(dense)
    for k, c in enumerate(idx):
        e = 1e-6 * max(1.0, abs(y[c]))
        yp, ym = y.copy(), y.copy()
        yp[c] += e
        ym[c] -= e
        fd[:, k] = ((flat(t, yp) - flat(t, ym)) / (2 * e))[idx]
    scale = np.max(np.abs(dense))
    assert np.max(np.abs(dense - fd)) < 1e-6 * scale
    dt_fd = ((flat(t + 1e-6, y) - flat(t - 1e-6, y)) / 2e-6)[idx].reshape(N, -1)
    assert np.max(np.abs(J.dt - dt_fd)) < 1e-6 * max(1.0, np.max(np.abs(J.dt)))
    # The own blocks are the diagonal blocks of the whole Jacobian.
    w = flat.layout.per_robot
    for i in range(N):
        np.testing.assert_array_equal(J.own[i], dense[i * w : (i + 1) * w, i * w : (i + 1) * w])


@pytest.mark.parametrize("jacobian", ["full", "block"])
def test_the_solve_is_w_inverse(jacobian):
    # (I/(hγ) − J)⁻¹ v from the position-eliminated sparse LU (full) or the batched block
    # inverses (block) against numpy's dense solve of the same matrix.
    flat, y = sim.swarm_rhs(load_scenario("paper-circle", ["robots.count=30"]).setup())
    y = y.copy()
    y[: flat.N * flat.n] *= 1.2  # some robots outside, pairs closer
    ro = Rosenbrock(flat, flat, 1e-6, 1e-9, 1e-12, jacobian=jacobian)
    ro.set_initial_value(y, 0.0)
    flat(0.0, y)
    ro.J = ro.evaluate_jacobian()
    idx = ro.rows.ravel()
    dense = ro.J.dense()
    if jacobian == "block":
        dense = np.zeros_like(dense)
        w = flat.layout.per_robot
        for i in range(flat.N):
            dense[i * w : (i + 1) * w, i * w : (i + 1) * w] = ro.J.own[i]
    v = np.random.default_rng(2).normal(size=y.size)
    for h in (1e-5, 1e-2):
        u = ro.linear_solver(h)(v)
        ref = np.linalg.solve(np.eye(len(dense)) / (h * ROS34PW2.gamma) - dense, v[idx])
        assert np.max(np.abs(u[idx] - ref)) < 1e-10 * np.max(np.abs(ref))


def _worst_robot(y: np.ndarray, ref: np.ndarray, layout: sim.StateLayout, rtol: float, atol: float) -> float:
    """Largest over robots of the RMS of (y − ref)/(atol + rtol |ref|) over the robot's components."""
    return float(np.sqrt(np.max(layout.per_robot_sq_norm((y - ref) / (atol + rtol * np.abs(ref)))) / layout.per_robot))


def test_every_robot_within_the_tolerance_of_a_tight_reference():
    # paper-circle with 12 robots for 1 s, against DOPRI5 at rtol 1e-12 from the same start:
    # each robot's final state on its own, in units of atol + rtol |y| of the run.  The
    # error is global (accumulated over ~400 steps, through pair contacts where Δρ̇ jumps),
    # so a small multiple of the tolerance, not below it (DOPRI5 at the same tolerance is
    # about 18 in this comparison, measured); and it falls with the tolerance: at rtol
    # 1e-8 it is more than 20x smaller in absolute terms.
    worst = {}
    for rtol, atol in ((1e-6, 1e-9), (1e-8, 1e-11)):
        setup = load_scenario(
            "paper-circle",
            ["robots.count=12", "simulation.duration=1", "simulation.method=rosenbrock", f"simulation.rtol={rtol}",
             f"simulation.atol={atol}"],
        ).setup()  # fmt: skip
        res = sim.simulate(setup)
        assert res.status == "ok" and res.method == "rosenbrock" and res.steps > 0
        flat, y0 = sim.swarm_rhs(setup)
        ref = scipy_dopri5(flat, y0, 0.0, 1.0, 1e-12, 1e-14)
        # Result rows are in the caller's order, as initial_state's and so the reference's.
        y = flat.layout.join(res.X[-1], res.V[-1], res.H[-1])
        worst[rtol] = _worst_robot(y, ref, flat.layout, 1e-6, 1e-9)
    assert worst[1e-6] < 50.0
    assert worst[1e-8] < worst[1e-6] / 20


@pytest.mark.slow
def test_superellipse_outside_after_its_transient_takes_far_fewer_evaluations():
    # Past the first millisecond, where the robots fly in at 10⁴ m/s and the estimates
    # sweep to θ̂ = (78, 12,000) (a transient that no method can step over: the Jacobian
    # has eigenvalues with real parts up to +10⁸ 1/s there, benchmarks/diag_stiffness.py),
    # the loop is stiff: |λ| ≈ 4·10⁴ 1/s.  Over [1.0, 1.1] s at rtol 1e-6: the Rosenbrock
    # method against DOPRI5 in RHS evaluations (counts, not time), and both against a
    # DOPRI5 reference at rtol 1e-11.
    setup = load_scenario(str(ROOT / "examples" / "superellipse-outside.toml")).setup()
    flat, y0 = sim.swarm_rhs(setup)
    layout = flat.layout
    y1 = scipy_dopri5(flat, y0, 0.0, 1.0, 1e-6, 1e-9)
    ref = scipy_dopri5(flat, y1, 1.0, 1.1, 1e-11, 1e-13)
    flat.evaluations = 0
    ro = Rosenbrock(flat, flat, 1e-6, 1e-9, 1e-12)
    ro.set_initial_value(y1, 1.0)
    y = ro.integrate(1.1)
    assert ro.successful()
    ours = flat.evaluations
    flat.evaluations = 0
    yd = scipy_dopri5(flat, y1, 1.0, 1.1, 1e-6, 1e-9)
    theirs = flat.evaluations
    assert ours * 5 < theirs, (ours, theirs)
    # Global error after ~140 steps: within a small multiple of the per-step tolerance
    # (DOPRI5's own is about 1 here, measured).
    assert _worst_robot(y, ref, layout, 1e-6, 1e-9) < 20.0
    assert _worst_robot(yd, ref, layout, 1e-6, 1e-9) < 20.0


# sim.certified evaluates f at the saved samples without np.errstate (its own matter, not
# the integrator's); in a subprocess, as tests/test_sim.py runs this case, it goes unseen.
@pytest.mark.filterwarnings("ignore:invalid value encountered in log:RuntimeWarning")
def test_non_finite_objective_is_diverged_with_the_robot(tmp_path):
    # f = ‖x‖² − 2 + log(x1 + 1.2) is not defined for x1 ≤ −1.2; robots 3 and 4 (lines 3, 4) start there.
    scen = tmp_path / "logx.toml"
    scen.write_text(
        'dimension = 2\n[[objective]]\nexpr = "x1**2 + x2**2 - 2 + log(x1 + 1.2)"\n[robots]\ncount = 4\ninitial = "start.csv"\n'
        '[simulation]\nmethod = "rosenbrock"\nduration = 1\n'
    )
    (tmp_path / "start.csv").write_text("0,0\n0.5,0\n-1.5,0.2\n-1.6,-0.3\n")
    with pytest.warns(RegionWarning, match="not defined"):
        setup = load_scenario(str(scen)).setup()
    res = sim.simulate(setup)
    assert res.status == "diverged" and "objective values of robot 3 not finite at t = 0" in res.reason  # start.csv line 3
    assert np.all(np.isfinite(res.X))


@pytest.mark.parametrize(
    ("override", "status", "reason"),
    [
        ("simulation.min_step=0.01", "diverged", "below the floor 0.01 s"),
        ("simulation.max_steps=50", "failed", "step budget exhausted: 50 steps"),
    ],
)
def test_step_floor_and_budget_stop_the_run_with_a_reason(override, status, reason):
    setup = load_scenario(
        "paper-circle", ["robots.count=20", "simulation.duration=2", "simulation.method=rosenbrock", override]
    ).setup()
    res = sim.simulate(setup)
    assert res.status == status and reason in res.reason and res.t_end < 2.0
    assert np.all(np.isfinite(res.X)) and res.times[-1] <= res.t_end


def test_the_integrator_itself_stops_below_its_floor():
    # Without sim.simulate's per-step checks: a floor above every step the tolerance allows
    # (rtol 1e-12 on the paper's circle) ends integrate with code −3, the state kept finite.
    flat, y0 = sim.swarm_rhs(load_scenario("paper-circle", ["robots.count=10"]).setup())
    ro = Rosenbrock(flat, flat, 1e-12, 1e-15, 0.05)
    ro.set_initial_value(y0, 0.0)
    y = ro.integrate(1.0)
    assert ro.get_return_code() == -3 and not ro.successful() and ro.t < 1.0 and np.all(np.isfinite(y))


def test_settings_accept_rosenbrock_and_refuse_others():
    setup = load_scenario("paper-circle", ["simulation.method=rosenbrock"]).setup()
    assert setup.settings.method == "rosenbrock"
    with pytest.raises(ValueError, match="simulation.method"):
        load_scenario("paper-circle", ["simulation.method=radau"])
