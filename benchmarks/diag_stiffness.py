"""Diagnostic: where the stiffness of the closed loop sits, and what the Rosenbrock-W method makes of it.

Run:  python benchmarks/diag_stiffness.py [--part spectra|windows|runs|all]   (all: about 15 min)

1. spectra: the exact Jacobian J of dy/dt (sim.jacobian.SwarmJacobian: CasADi's
   derivatives of the robot and pair functions; checked against central differences of
   the compiled right-hand side at the first state) at the start of paper-circle, at
   its state after 5 s, at the start of paper-circle-outside and later in it, at a start
   1.6–4.7 m outside the circle, and along superellipse-outside (examples/).  For each:
   the spectral radius ρ(J) and the largest real part of J's eigenvalues; the largest
   over robots of ρ of the robot's own diagonal block (own terms plus Δρ_i's dependence
   on x_i, ẋ_i), and of the block with Δρ_i held fixed (the region and adaptation terms
   only); ρ(J − block diagonal), what a per-robot block method leaves explicit (the full
   sparse J leaves nothing); the pairs closer than r and the estimates' range.  Beside
   them the boundary estimates (codegen.rate): α k_p k |∇f|² on the circle's boundary (630 1/s) and
   γ 4 k_ij r² per overlapping neighbour (54 1/s).  And at each state the step size
   DOPRI5's stability allows (3.3/ρ(J)) against the largest single step the Rosenbrock
   method accepts from it at rtol 1e-6 (block and full Jacobian).
2. windows: from DOPRI5 states inside the stiff phase, over a short window, DOPRI5 and
   the Rosenbrock method (full, block, full without ∂f/∂t) against a DOPRI5 reference at
   rtol 1e-11: RHS evaluations, steps, wall time, worst robot in units of the tolerance.
3. runs: whole runs through sim.simulate, DOPRI5 and "rosenbrock", one each: paper-circle
   (T = 20 s), paper-circle-outside (DOPRI5 T = 20 s; Rosenbrock until it stops), the
   superellipse at the default tolerances and at rtol 1e-10 (with a step budget), the V̇
   quadrature (vdot_integral) under both, and the scaled circle of 1,000 robots for 0.2 s.

All figures come from one run on this machine (shared: compare ratios).
"""

from __future__ import annotations

import argparse
import importlib
import math
import os
import tempfile
import time
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy.integrate import ode

os.environ.setdefault("SWARMSHAPE_CACHE", tempfile.mkdtemp(prefix="swarmshape-bench-"))

from swarmshape.sim.jacobian import SwarmJacobian, rows_index
from swarmshape.sim.rosenbrock import Rosenbrock

from swarmshape import load_scenario, sim

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
SUPERELLIPSE = str(EXAMPLES / "superellipse-outside.toml")


# ----------------------------------------------------------------------------- helpers


def dopri5(flat: sim.FlatRHS, y0: np.ndarray, t0: float, t1: float, rtol: float = 1e-6, atol: float = 1e-9):
    """Hairer's DOPRI5 from t0 to t1, continued past its stiffness notes: (y, steps, wall)."""
    steps = [0]
    solver = ode(flat).set_integrator("dopri5", rtol=rtol, atol=atol, nsteps=2**31 - 1)
    solver.set_solout(lambda t, y: steps.__setitem__(0, steps[0] + 1))
    solver.set_initial_value(y0, t0)
    wall = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        y = solver.integrate(t1)
        while solver.get_return_code() == -4:
            solver.set_initial_value(solver.y, solver.t)
            y = solver.integrate(t1)
    return y, steps[0], time.perf_counter() - wall


_STATES: dict[tuple[str, float], tuple[float, np.ndarray]] = {}


def state_at(scenario: str, flat: sim.FlatRHS, y0: np.ndarray, t: float) -> np.ndarray:
    """DOPRI5's state at time t (rtol 1e-6, atol 1e-9), continued from the latest earlier one computed."""
    earlier = [(tk, yk) for (name, tk), (_, yk) in _STATES.items() if name == scenario and tk <= t]
    t0, y = max(earlier, key=lambda e: e[0]) if earlier else (0.0, y0)
    if t > t0:
        y = dopri5(flat, y, t0, t)[0]
    _STATES[(scenario, t)] = (t, y)
    return y


def worst_robot(y: np.ndarray, ref: np.ndarray, layout: sim.StateLayout, rtol: float, atol: float) -> float:
    """Largest over robots of the RMS of (y − ref)/(atol + rtol |ref|) over the robot's components."""
    return math.sqrt(float(np.max(layout.per_robot_sq_norm((y - ref) / (atol + rtol * np.abs(ref))))) / layout.per_robot)


def far_outside_setup() -> tuple[sim.Setup, str]:
    """paper-circle-outside's cluster shrunk to 0.8 and moved along −x1 so that its nearest robot is 1.6 m outside."""
    setup = load_scenario("paper-circle-outside").setup()
    X, _, _, _ = sim.initial_state(setup)
    c = X.mean(axis=0)
    X = c + 0.8 * (X - c)
    out = np.linalg.norm(X, axis=1) - 1.5
    X = X + np.array([-(1.6 - out.min()), 0.0])
    out = np.linalg.norm(X, axis=1) - 1.5
    return replace(setup, initial=X), f"{out.min():.1f}–{out.max():.1f} m outside"


def largest_step(flat: sim.FlatRHS, t: float, y: np.ndarray, jacobian: str, rtol: float = 1e-6, atol: float = 1e-9) -> float:
    """The largest h on a log grid (1e-11 .. 0.1, 4 per decade) whose single Rosenbrock step from (t, y) is accepted."""
    ro = Rosenbrock(flat, flat, rtol, atol, 1e-16, jacobian=jacobian)
    ro.set_initial_value(y, t)
    ro.f0 = flat(t, y)
    ro.J = ro.evaluate_jacobian()
    best = 0.0
    for h in np.logspace(-11, -1, 41):
        _, err = ro.attempt_step(float(h))
        if err is not None and err <= 1.0:
            best = float(h)
    return best


# ----------------------------------------------------------------------------- 1. spectra


def spectrum_row(label: str, flat: sim.FlatRHS, t: float, y: np.ndarray) -> None:
    flat(t, y)  # the neighbour list exact at y
    J = SwarmJacobian(flat)(t, y)
    N, w = flat.N, flat.layout.per_robot
    dense = J.dense()
    lam = np.linalg.eigvals(dense)
    own = np.max(np.abs(np.linalg.eigvals(J.own)), axis=1)
    region = np.max(np.abs(np.linalg.eigvals(J.region)), axis=1)
    bd = np.zeros_like(dense)
    for i in range(N):
        bd[i * w : (i + 1) * w, i * w : (i + 1) * w] = J.own[i]
    off = float(np.max(np.abs(np.linalg.eigvals(dense - bd)))) if len(J.pi) else 0.0
    pairs = len(J.pi) // 2
    most = int(np.max(np.bincount(J.pi, minlength=N))) if len(J.pi) else 0
    H = flat.layout.split(y)[2]
    rho = float(np.max(np.abs(lam)))
    big = lam[np.abs(lam) > 0.1 * rho]  # real or complex: RKC (sim.rkc) is stable near the real axis only
    print(
        f"{label:<40}{rho:>10.3g}{np.max(lam.real):>11.3g}{np.max(np.abs(big.imag)):>13.3g}{np.max(own):>10.3g}{np.median(own):>9.3g}{np.max(region):>10.3g}"
        f"{off:>10.3g}{pairs:>7d}{most:>5d}   M̂ {H[:, 0].min():.3g}..{H[:, 0].max():.3g}, β̂ {H[:, 1].min():.3g}..{H[:, 1].max():.3g}"
        f"   {3.3 / rho:>8.2g}{largest_step(flat, t, y, 'block'):>9.2g}{largest_step(flat, t, y, 'full'):>9.2g}",
        flush=True,
    )


def finite_difference_check(flat: sim.FlatRHS, t: float, y: np.ndarray) -> float:
    """max |J − central differences of FlatRHS| / max |J| at (t, y)."""
    flat(t, y)
    dense = SwarmJacobian(flat)(t, y).dense()
    idx = rows_index(flat.N, flat.n, flat.p).ravel()
    fd = np.zeros_like(dense)
    for k, c in enumerate(idx):
        e = 1e-6 * max(1.0, abs(y[c]))
        yp, ym = y.copy(), y.copy()
        yp[c] += e
        ym[c] -= e
        fd[:, k] = ((flat(t, yp) - flat(t, ym)) / (2 * e))[idx]
    return float(np.max(np.abs(dense - fd)) / np.max(np.abs(dense)))


def spectra() -> None:
    print("1. Where the fastest modes sit (1/s; N robots, w = 2n + p = 6 components each; rtol 1e-6, atol 1e-9):")
    g = load_scenario("paper-circle").setup().gains
    print(
        f"   issue's estimates: α k_p k |∇f|² on the circle's boundary = {g.alpha[0] * g.kp * 1.0 * (2 * 1.5) ** 2:.0f}; "
        f"γ · 4 k_ij r² per overlapping neighbour = {g.gamma * 4 * g.kij * g.r**2:.0f}"
    )
    print(
        f"{'state':<40}{'ρ(J)':>10}{'max Re λ':>11}{'max |Im| of big':>13}{'own max':>10}{'median':>9}{'Δρ fixed':>10}{'J − BD':>10}"
        f"{'pairs':>7}{'nbrs':>5}   estimates                          {'3.3/ρ(J)':>8}{'ros blk':>9}{'ros full':>9}"
    )
    setup = load_scenario("paper-circle").setup()
    flat, y0 = sim.swarm_rhs(setup)
    print(
        f"   (J against central differences of the compiled RHS at paper-circle t = 0: {finite_difference_check(flat, 0.0, y0):.1e} relative)"
    )
    spectrum_row("paper-circle, t = 0", flat, 0.0, y0)
    spectrum_row("paper-circle, t = 5 s", flat, 5.0, state_at("paper-circle", flat, y0, 5.0))

    flat, y0 = sim.swarm_rhs(load_scenario("paper-circle-outside").setup())
    spectrum_row("paper-circle-outside, t = 0", flat, 0.0, y0)
    for t in (1e-4, 1e-3, 0.01, 0.1, 1.0, 5.0, 20.0):
        spectrum_row(f"paper-circle-outside, t = {t:g} s", flat, t, state_at("paper-circle-outside", flat, y0, t))

    setup, span = far_outside_setup()
    flat, y = sim.swarm_rhs(setup)
    spectrum_row(f"circle, start {span}, t = 0", flat, 0.0, y)

    flat, y0 = sim.swarm_rhs(load_scenario(SUPERELLIPSE).setup())
    spectrum_row("superellipse-outside, t = 0", flat, 0.0, y0)
    for t in (1e-5, 1e-4, 1e-3, 0.01, 0.1, 1.0, 3.0):
        spectrum_row(f"superellipse-outside, t = {t:g} s", flat, t, state_at(SUPERELLIPSE, flat, y0, t))
    print(
        "   max |Im| of big: the largest imaginary part among eigenvalues of modulus above 0.1 ρ(J) (0: a real spectrum); "
        "own: largest |eigenvalue| of a robot's own block (Δρ_i's dependence on x_i, ẋ_i included); Δρ fixed: the same "
        "with Δρ_i, Δρ̇_i held; J − BD: J without its diagonal blocks; ros blk/full: the largest single step of "
        "ROS34PW2 accepted from the state."
    )


# ----------------------------------------------------------------------------- 2. windows


def no_time_derivative(ro: Rosenbrock) -> Rosenbrock:
    """The same method with ∂f/∂t left out (zero), as a W-method allows."""
    jac = ro.evaluate_jacobian

    def without() -> object:
        J = jac()
        ro.ft[:] = 0.0
        return J

    ro.evaluate_jacobian = without
    return ro


def window(label: str, scenario: str, ta: float, tb: float, rtol: float, atol: float) -> None:
    flat, y0 = sim.swarm_rhs(load_scenario(scenario).setup())
    ya = state_at(scenario, flat, y0, ta)
    ref = dopri5(flat, ya, ta, tb, 1e-11, 1e-13)[0]
    print(f"   {label}, [{ta:g}, {tb:g}] s from DOPRI5's state, rtol {rtol:g}, atol {atol:g}:")
    flat.evaluations = 0
    y, steps, wall = dopri5(flat, ya, ta, tb, rtol, atol)
    print(
        f"{'dopri5':>28}{flat.evaluations:>10d}{steps:>8d}{'':>8}{wall:>9.2f} s{worst_robot(y, ref, flat.layout, rtol, atol):>10.3g}"
    )
    for name, jacobian, ft in (
        ("rosenbrock full", "full", True),
        ("rosenbrock block", "block", True),
        ("full, no ∂f/∂t", "full", False),
    ):
        flat.evaluations = 0
        ro = Rosenbrock(flat, flat, rtol, atol, 1e-14, jacobian=jacobian)
        if not ft:
            no_time_derivative(ro)
        ro.set_initial_value(ya, ta)
        wall = time.perf_counter()
        y = ro.integrate(tb)
        wall = time.perf_counter() - wall
        print(
            f"{name:>28}{flat.evaluations:>10d}{ro.steps:>8d}{ro.rejected:>8d}{wall:>9.2f} s"
            f"{worst_robot(y, ref, flat.layout, rtol, atol):>10.3g}",
            flush=True,
        )


def windows() -> None:
    print()
    print("2. Inside the stiff phase (counts; worst robot against DOPRI5 at rtol 1e-11, in units of the tolerance):")
    print(f"{'':>28}{'RHS evals':>10}{'steps':>8}{'rejects':>8}{'wall':>11}{'worst':>10}")
    window("superellipse-outside", SUPERELLIPSE, 1.0, 1.1, 1e-6, 1e-9)
    window("superellipse-outside", SUPERELLIPSE, 0.1, 0.3, 1e-6, 1e-9)
    window("superellipse-outside", SUPERELLIPSE, 1.0, 1.1, 1e-10, 1e-12)
    window("paper-circle-outside", "paper-circle-outside", 5.0, 5.1, 1e-6, 1e-9)
    window("paper-circle (inside)", "paper-circle", 5.0, 5.5, 1e-6, 1e-9)


# ----------------------------------------------------------------------------- 3. runs


def run_line(label: str, setup: sim.Setup, method: str, v_ref: float | None = None) -> sim.Result:
    res = sim.simulate(replace(setup, settings=replace(setup.settings, method=method)))
    v = float(res.lyapunov[-1])
    diff = f"{abs(v - v_ref) / abs(v_ref):.1e}" if v_ref is not None and res.status == "ok" else ""
    print(
        f"{label:<44}{method:>11}{res.integration_wall_s:>9.2f} s{res.rhs_evaluations:>11d}{res.steps:>9d}"
        f"{res.t_end:>10.4g}{v:>14.6g}{diff:>10}  {res.status}: {res.reason[:110]}",
        flush=True,
    )
    return res


def vdot_quadrature(setup: sim.Setup, method: str) -> tuple[float, float, int]:
    """(max over samples of |q(t) − (V(t) − V(0))| / V(0), wall, RHS evaluations) with the V̇ quadrature."""
    simulate_module = importlib.import_module("swarmshape.sim.simulate")
    choose = simulate_module.choose_method
    # sim.simulate integrates q with DOPRI5 always; here the method is forced, to measure it.
    simulate_module.choose_method = lambda settings, count, vdot_integral=False: method
    try:
        res = sim.simulate(setup, vdot_integral=True)
    finally:
        simulate_module.choose_method = choose
    drift = np.abs(res.vdot_integral - (res.lyapunov - res.lyapunov[0])) / abs(res.lyapunov[0])
    return float(np.max(drift)), res.integration_wall_s, res.rhs_evaluations


def runs() -> None:
    print()
    print("3. Whole runs through sim.simulate (one each):")
    print(f"{'run':<44}{'method':>11}{'wall':>11}{'RHS evals':>11}{'steps':>9}{'t_end':>10}{'V(t_end)':>14}{'ΔV rel':>10}")
    pc = load_scenario("paper-circle").setup()
    ref = run_line("paper-circle N = 100, T = 20 s", pc, "dopri5")
    run_line("paper-circle N = 100, T = 20 s", pc, "rosenbrock", float(ref.lyapunov[-1]))

    pco = load_scenario("paper-circle-outside").setup()
    run_line("paper-circle-outside N = 100, T = 20 s", pco, "dopri5")
    run_line(
        "paper-circle-outside, T = 0.05 s",
        replace(pco, settings=replace(pco.settings, duration=0.05, output_step=0.01)),
        "rosenbrock",
    )

    se = load_scenario(SUPERELLIPSE).setup()
    ref = run_line("superellipse-outside N = 12, T = 3 s", se, "dopri5")
    run_line("superellipse-outside N = 12, T = 3 s", se, "rosenbrock", float(ref.lyapunov[-1]))
    tight = replace(se.settings, rtol=1e-10, atol=1e-12, max_steps=50_000)
    run_line("superellipse-outside, rtol 1e-10, ≤ 50k steps", replace(se, settings=tight), "dopri5")
    run_line("superellipse-outside, rtol 1e-10, ≤ 50k steps", replace(se, settings=tight), "rosenbrock")

    scaled = importlib.import_module("bench_sim").scaled_circle(1000, 0.2, normalised=True)
    X0 = sim.initial_state(scaled)[0]
    scaled = replace(scaled, initial=X0)
    ref = run_line("scaled circle N = 1,000, T = 0.2 s", scaled, "dopri5")
    run_line("scaled circle N = 1,000, T = 0.2 s", scaled, "multirate", float(ref.lyapunov[-1]))
    run_line("scaled circle N = 1,000, T = 0.2 s", scaled, "rosenbrock", float(ref.lyapunov[-1]))

    print()
    print("V̇ quadrature (vdot_integral): max over samples of |q(t) − (V(t) − V(0))| / V(0), at rtol 1e-6, atol 1e-9:")
    short = load_scenario("paper-circle", ["simulation.duration=2"]).setup()
    for method in ("dopri5", "rosenbrock"):
        drift, wall, evals = vdot_quadrature(short, method)
        print(f"   paper-circle N = 100, T = 2 s, {method:>10}: {drift:.2e}  ({wall:.2f} s, {evals} RHS evaluations)", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", choices=("spectra", "windows", "runs", "all"), default="all")
    part = ap.parse_args().part
    if part in ("spectra", "all"):
        spectra()
    if part in ("windows", "all"):
        windows()
    if part in ("runs", "all"):
        runs()


if __name__ == "__main__":
    main()
