"""Sampled control in the simulator (sim.sampled): the controller every 1/rate with u held,
checked against a discrete loop written here by hand, against continuous runs, and on the
robot's limits (rate, force, neighbour slots, data age)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import swarmshape.codegen as cg
import swarmshape.symbolic as S
from designs import gains
from swarmshape.codegen.rate import control_rate
from swarmshape.sim import simulate
from swarmshape.sim.loop import Loop
from swarmshape.sim.sampled import Plant
from swarmshape.sim.setup import FieldError, Settings, Setup
from swarmshape.sim.state import Status

from swarmshape.scenario import load_scenario

# The paper's circle (36), R = 1.5 m, path x_o = (t, 2 sin t), mass–damper (34) with M = 1 kg,
# β = 0.5, gains of docs/theory.md §9.
R, K_L, KS, KP, KIJ, GAMMA, ALPHA, LGAIN, R_MIN, R_N, M, BETA = 1.5, 1.0, 30.0, 1.0, 1.0, 150.0, 70.0, 0.05, 0.3, 0.6, 1.0, 0.5


def _hand_control(t, X, V, H, Xd, Vd, pairs):
    """u (20) and θ̂̇ (21) of every robot, written from docs/theory.md by hand.

    Robot i's own state is (X[i], V[i]); neighbour j's data are (Xd[j], Vd[j]); ``pairs`` lists (i, j).
    Δξ = 2 k max(0, f) Δx (7) with f = ‖Δx‖² − R², d/dt Δξ = 2 k [H(f) ḟ Δx + max(0, f) Δẋ], ḟ = 2 Δx·Δẋ;
    robot j's term of Δρ_i (12): −2 k_ij max(0, g) d with d = x_i − x_j, g = r² − ‖d‖², and its
    derivative −2 k_ij [H(g) ġ d + max(0, g) w], w = ẋ_i − ẋ_j, ġ = −2 d·w;
    Δ = α Δξ + γ Δρ, ẋ_r = ẋ_o − Δ (13), ẍ_r = ẍ_o − Δ̇, s = ẋ − ẋ_r (16);
    u = −K_s s − k_p Δ + M̂ ẍ_r + β̂ ẋ_r (20), θ̂̇ = −L (ẍ_r·s, ẋ_r·s) (21).
    """
    xo, vo, ao = np.array([t, 2 * np.sin(t)]), np.array([1.0, 2 * np.cos(t)]), np.array([0.0, -2 * np.sin(t)])
    dx, dv = X - xo, V - vo
    f = np.sum(dx * dx, axis=1) - R**2
    fdot = 2 * np.sum(dx * dv, axis=1)
    xi = 2 * K_L * np.maximum(f, 0)[:, None] * dx
    xi_dot = 2 * K_L * ((f > 0) * fdot)[:, None] * dx + 2 * K_L * np.maximum(f, 0)[:, None] * dv
    rho, rhod = np.zeros_like(X), np.zeros_like(X)
    for i, j in pairs:
        d, w = X[i] - Xd[j], V[i] - Vd[j]
        g = R_MIN**2 - d @ d
        rho[i] += -2 * KIJ * max(g, 0) * d
        rhod[i] += -2 * KIJ * ((g > 0) * (-2 * d @ w) * d + max(g, 0) * w)
    Delta, Delta_dot = ALPHA * xi + GAMMA * rho, ALPHA * xi_dot + GAMMA * rhod
    xr_dot, xr_ddot = vo - Delta, ao - Delta_dot
    s = V - xr_dot
    u = -KS * s - KP * Delta + H[:, :1] * xr_ddot + H[:, 1:] * xr_dot
    th_dot = -LGAIN * np.stack([np.sum(xr_ddot * s, axis=1), np.sum(xr_dot * s, axis=1)], axis=1)
    return u, th_dot


def _held(x0, v0, u, t):
    """The mass–damper (34) under a held u, exactly: M v̇ = u − β v gives
    v(t) = u/β + (v0 − u/β) e^{−βt/M}, and integrating, x(t) = x0 + (u/β) t + (v0 − u/β)(M/β)(1 − e^{−βt/M})."""
    e = np.exp(-BETA * t / M)
    return x0 + u / BETA * t + (v0 - u / BETA) * (M / BETA) * (1 - e), u / BETA + (v0 - u / BETA) * e


def hand_loop(X, V, H, rate, steps, K=None, lag=0):
    """The discrete loop: every 1/rate the K nearest within r_N (by ‖x_i − x_j^data‖, data ``lag`` samples
    old, the initial state before t = 0), u and θ̂̇ by hand, θ̂ += dt θ̂̇, the plant exactly with u held.
    The states after each sample."""
    dt, N = 1.0 / rate, len(X)
    past = [(X.copy(), V.copy())] * (lag + 1)
    out = []
    for k in range(steps):
        Xd, Vd = past[0]
        pairs = []
        for i in range(N):
            d = np.linalg.norm(X[i] - Xd, axis=1)
            near = [j for j in np.argsort(d, kind="stable") if j != i and d[j] < R_N]
            pairs += [(i, j) for j in near[: K or N]]
        u, th_dot = _hand_control(k * dt, X, V, H, Xd, Vd, pairs)
        X, V = _held(X, V, u, dt)
        H = H + dt * th_dot
        past = [*past[1:], (X.copy(), V.copy())]
        out.append((X, V, H))
    return out


def loop_setup(X0, rate, duration, output_step, **loop):
    return Setup(
        name="hand", controller=S.derive(S.circle(R)), gains=gains(), count=len(X0), estimate=(0.5, 0.0),
        initial=np.asarray(X0, dtype=float), initial_velocity="zero", seed=0,
        settings=Settings(duration=duration, output_step=output_step), loop=Loop(rate=rate, **loop),
    )  # fmt: skip


# Six robots: one just outside the circle (f = 0.01), two pairs closer than r.
SIX = [[0.0, 0.0], [0.2, 0.05], [1.0, 0.3], [1.1, 0.45], [1.5, 0.1], [-0.4, -1.0]]


def test_a_sampled_run_equals_the_hand_written_discrete_loop():
    res = simulate(loop_setup(SIX, rate=200.0, duration=0.1, output_step=0.02))
    assert res.status == Status.OK and res.sampled is not None
    ref = hand_loop(np.array(SIX), np.zeros((6, 2)), np.tile([0.5, 0.0], (6, 1)), 200.0, 20)
    for q, t in enumerate(res.times[1:], start=1):
        X, V, H = ref[round(t * 200) - 1]
        scale = max(1.0, np.max(np.abs(V)))
        assert np.max(np.abs(res.X[q] - X)) < 1e-8 * scale, t
        assert np.max(np.abs(res.V[q] - V)) < 1e-8 * scale, t
        assert np.max(np.abs(res.H[q] - H)) < 1e-8 * max(1.0, np.max(np.abs(H))), t
    assert res.sampled.times.size == 20 and np.allclose(res.sampled.times, np.arange(20) / 200)


def test_an_output_grid_finer_than_the_samples_splits_the_intervals():
    # Output every 2 ms at 200 Hz (5 ms): t = 0.002 lies inside the first interval, where u(0) is held.
    res = simulate(loop_setup(SIX, rate=200.0, duration=0.01, output_step=0.002))
    ref_u, _ = _hand_control(0.0, np.array(SIX), np.zeros((6, 2)), np.tile([0.5, 0.0], (6, 1)), np.array(SIX), np.zeros((6, 2)),
                             [(i, j) for i in range(6) for j in range(6) if i != j and np.linalg.norm(np.subtract(SIX[i], SIX[j])) < R_N])  # fmt: skip
    X, V = _held(np.array(SIX), np.zeros((6, 2)), ref_u, 0.002)
    assert np.allclose(res.times, [0, 0.002, 0.004, 0.006, 0.008, 0.01])
    assert np.max(np.abs(res.X[1] - X)) < 1e-10 and np.max(np.abs(res.V[1] - V)) < 1e-8


def test_the_plant_step_is_the_exact_mass_damper_solution_with_u_held():
    design = cg.build(S.derive(S.circle(R)), gains())
    plant = Plant(design, 3, compiled=True)
    X0, V0 = np.array([[0.0, 1.0], [2.0, -1.0], [0.5, 0.5]]), np.array([[1.0, 0.0], [-3.0, 2.0], [0.0, 0.0]])
    U, theta = np.array([[5.0, -2.0], [0.0, 40.0], [-630.0, 1.0]]), np.tile([M, BETA], (3, 1))
    X, V = X0, V0
    for _ in range(10):
        X, V = plant.step(X, V, U, theta, 0.001)
    Xe, Ve = _held(X0, V0, U, 0.01)
    assert np.max(np.abs(X - Xe)) < 1e-12 and np.max(np.abs(V - Ve)) < 1e-10
    # rows of a transposed array (as the initial placement gives) step the same
    Xf, _ = plant.step(np.asfortranarray(X0), np.asfortranarray(V0), np.asfortranarray(U), theta, 0.001)
    assert np.array_equal(Xf, _first_step(plant, X0, V0, U, theta)[0])
    assert plant.substeps(X, V, U, theta, 0.01) == 1  # β/M = 0.5 1/s: h λ = 0.005
    assert plant.substeps(X, V, U, theta, 1.0) == 10  # h λ ≤ 0.05


def _first_step(plant, X0, V0, U, theta):
    return plant.step(np.ascontiguousarray(X0), np.ascontiguousarray(V0), np.ascontiguousarray(U), theta, 0.001)


def test_k_slots_take_the_k_nearest_neighbours():
    # Three robots on a line inside the circle, K = 1: robot 1's nearest is 2 (0.1 m, not 3 at 0.25 m),
    # robot 2's is 1 (0.1 m against 3 at 0.15 m), robot 3's is 2 (0.15 m against 1 at 0.25 m), so robot 1
    # does not see robot 3 although it is within r: pairs (1, 2), (2, 1), (3, 2).  Every robot has two
    # candidates within r_N, one more than its slot.
    X0 = np.array([[0.0, 0.0], [0.1, 0.0], [0.25, 0.0]])
    res = simulate(loop_setup(X0, rate=100.0, duration=0.01, output_step=0.01, neighbours=1))
    u, _ = _hand_control(0.0, X0, np.zeros((3, 2)), np.tile([0.5, 0.0], (3, 1)), X0, np.zeros((3, 2)), [(0, 1), (1, 0), (2, 1)])
    X, V = _held(X0, np.zeros((3, 2)), u, 0.01)
    assert np.max(np.abs(res.X[-1] - X)) < 1e-10 and np.max(np.abs(res.V[-1] - V)) < 1e-8
    assert res.sampled.overflowed.tolist() == [3] and res.sampled.candidates.tolist() == [2]
    slots = [w for w in res.warnings if w.kind == "slots_overflow"]
    assert slots and "K = 1 slots" in slots[0].message and "the most 2" in slots[0].message


def test_neighbour_delay_uses_the_data_of_earlier_samples():
    # 7.5 ms at 200 Hz (5 ms): the latest sample at or before t_k − 7.5 ms is t_{k−2}; before t = 0, the
    # initial state.  The hand loop with data two samples old matches; with current data it does not.
    X0 = np.array(SIX)
    res = simulate(loop_setup(X0, rate=200.0, duration=0.05, output_step=0.05, neighbour_delay=0.0075))
    H0 = np.tile([0.5, 0.0], (6, 1))
    X, V, _ = hand_loop(X0, np.zeros((6, 2)), H0, 200.0, 10, lag=2)[-1]
    assert np.max(np.abs(res.X[-1] - X)) < 1e-8 * max(1.0, np.max(np.abs(V)))
    X_now, _, _ = hand_loop(X0, np.zeros((6, 2)), H0, 200.0, 10)[-1]
    assert np.max(np.abs(X_now - X)) > 1e-4
    assert res.metrics()["sampled"]["neighbour_delay"] == 0.0075


def test_a_rate_with_one_sample_longer_than_the_run_is_refused():
    with pytest.raises(FieldError, match=r"controller.rate: expected at least 1/simulation.duration = 10 Hz .* got 5 Hz"):
        simulate(loop_setup(SIX, rate=5.0, duration=0.1, output_step=0.05))


def test_the_vdot_quadrature_is_refused_in_sampled_control():
    with pytest.raises(FieldError, match="vdot_integral.*'sampled'"):
        simulate(loop_setup(SIX, rate=200.0, duration=0.1, output_step=0.05), vdot_integral=True)


def test_a_sampled_run_saves_its_record(tmp_path):
    res = simulate(loop_setup(SIX, rate=200.0, duration=0.05, output_step=0.05, max_force=20.0))
    res.save(tmp_path)
    saved = json.loads((tmp_path / "result.json").read_text())
    assert saved["control"] == "sampled" and saved["sampled"]["rate"] == 200.0 and saved["sampled"]["samples"] == 10
    assert saved["saturated_share"] == pytest.approx(res.sampled.saturated_share) and saved["saturated_share"] > 0
    with np.load(tmp_path / "trajectory.npz") as npz:
        assert npz["sampled_u_requested"].shape == (10,) and np.all(npz["sampled_u_applied"] <= 20.0 + 1e-9)
        assert npz["sampled_theta_min"].shape == (10, 2) and npz["sampled_robot_saturated"].shape == (6,)


def paper_scenario(name, *sets):
    return load_scenario(name, [f"simulation.{k}" if not k.startswith(("controller.", "robots.")) else k for k in sets])


@pytest.mark.slow
def test_paper_ring_sampled_at_its_header_rate_matches_continuous_to_a_millimetre():
    sc = paper_scenario("paper-ring", "duration=2", "output_step=0.5")
    design = cg.build(sc.setup().controller, sc.setup().gains)
    hz = control_rate(design, 12).hertz
    cont = simulate(sc.setup())
    samp = simulate(paper_scenario("paper-ring", "duration=2", "output_step=0.5", f"controller.rate={hz:.6g}").setup())
    assert cont.status == samp.status == Status.OK and samp.sampled is not None
    worst = float(np.max(np.linalg.norm(samp.X[-1] - cont.X[-1], axis=1)))
    assert worst <= 1e-3, worst


def test_paper_circle_at_250_hz_stops_and_names_the_rate_it_needs():
    res = simulate(paper_scenario("paper-circle", "duration=0.3", "output_step=0.05", "controller.rate=250").setup())
    assert res.status == Status.DIVERGED
    assert res.reason.startswith("diverged at t = ") and "at 250 Hz" in res.reason
    assert "needs ≥ " in res.reason and "(λ dt < 2)" in res.reason
    need = float(res.reason.split("needs ≥ ")[1].split(" Hz")[0])
    assert 250 < need < 1000
    rise = [w for w in res.warnings if w.kind == "sampled_rise"]
    assert rise and rise[0].message.startswith("V rose by ") and "samples, 250 Hz" in rise[0].message


def test_paper_circle_at_1_khz_holds():
    res = simulate(paper_scenario("paper-circle", "duration=0.3", "output_step=0.05", "controller.rate=1000").setup())
    assert res.status == Status.OK and np.all(np.isfinite(res.X))
    assert res.sampled.u_requested.max() < 1e4


def test_paper_circle_with_a_force_limit_saturates_at_the_start_and_says_how_long():
    res = simulate(
        paper_scenario("paper-circle", "duration=0.5", "output_step=0.05", "controller.rate=1000", "robots.max_force=50").setup()
    )
    rec = res.sampled
    assert res.status == Status.OK and rec.saturated[0] > 0
    assert np.all(rec.u_applied <= 50 * (1 + 1e-12)) and rec.u_requested[0] > 50
    sat = [w for w in res.warnings if w.kind == "saturated"]
    until = rec.times[np.flatnonzero(rec.saturated)[-1]] + rec.period
    assert sat and "from t = 0 s until t = " in sat[0].message and f"{until:.4g} s" in sat[0].message
    assert res.metrics()["saturated_share"] == pytest.approx(rec.saturated.sum() / (rec.times.size * 100))


@pytest.mark.slow
def test_the_designed_outside_start_keeps_every_estimate_inside_its_bounds():
    sc = paper_scenario("paper-circle-outside-designed", "duration=0.5", "output_step=0.1")
    setup = sc.setup()
    hz = control_rate(cg.build(setup.controller, setup.gains), 12).hertz
    res = simulate(
        paper_scenario("paper-circle-outside-designed", "duration=0.5", "output_step=0.1", f"controller.rate={hz:.6g}").setup()
    )
    rec, bounds = res.sampled, setup.controller.bounds
    assert res.status == Status.OK and bounds and rec.times.size == round(0.5 * hz)
    for j, name in enumerate(rec.parameters):
        if name in bounds:
            lo, hi = bounds[name]
            assert np.all(rec.theta_min[:, j] >= lo) and np.all(rec.theta_max[:, j] <= hi), name


def test_the_command_refuses_a_rate_slower_than_the_run_in_one_line(tmp_path, capsys):
    from swarmshape.cli import main

    args = ["simulate", "paper-circle", "--robots", "3", "--duration", "0.2", "--out", str(tmp_path / "o")]
    assert main([*args, "--set", "controller.rate=4"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("swarmshape: error: controller.rate: expected at least 1/simulation.duration")
    assert main([*args, "--set", "controller.rate=500"]) == 0
    assert "(sampled control at 500 Hz, plant rk4, " in capsys.readouterr().out.splitlines()[0]


def test_an_estimate_beyond_the_exported_steps_sanity_range_stops_the_run_naming_it():
    """L = 1e15 on 6 robots at rest, apart and inside: s(0) = −ẋ_r(0) = −ẋ_o(0) = −(1, 2), and the damping
    column of the mass–damper's regressor (34) is ẋ_r, so the first update of β̂ is dt L |ẋ_o(0)|² =
    1e-3 · 1e15 · 5 = 5e12, past THETA_SANE = 1e12, where the exported NAME_step returns −2."""
    from swarmshape.codegen.export import THETA_SANE

    sc = paper_scenario(
        "paper-circle", "duration=0.05", "output_step=0.01", "controller.rate=1000", "robots.count=6", "controller.L=1e15"
    )
    res = simulate(sc.setup())
    assert res.status == Status.DIVERGED
    assert "the estimate " in res.reason and f"beyond the sanity range {THETA_SANE:g}" in res.reason
    assert "the estimate beta of robot " in res.reason and "= 5e+12" in res.reason and "at 1000 Hz" in res.reason
    assert res.t_end == 0.0
