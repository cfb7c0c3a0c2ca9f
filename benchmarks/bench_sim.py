"""Benchmark: the simulator against a plain numpy + scipy RK45 baseline, and scaling in N.

Run:  python benchmarks/bench_sim.py [--skip-100k]

1. paper-circle, N = 100, T = 20 s, the same initial positions for both:
   swarmshape (compiled right-hand side, exact reused neighbour list, DOPRI5) against
   the hand-written numpy right-hand side (sim.reference) with a KD-tree neighbour list
   built at every evaluation, integrated by scipy's solve_ivp RK45 at the same
   tolerances.  Prints integration wall time, right-hand-side evaluations and V(T).
2. Scaling: a circle with the paper's density (radius 1.5 sqrt(N/100) m), N = 1,000,
   10,000 and 100,000, T = 1 s: wall time per simulated second and the growth per
   doubling of N.

All figures come from one run on this machine (shared: compare ratios).
"""

from __future__ import annotations

import argparse
import math
import os
import tempfile
import time
from dataclasses import replace

import numpy as np
from scipy.integrate import solve_ivp
from scipy.spatial import cKDTree

os.environ.setdefault("SWARMSHAPE_CACHE", tempfile.mkdtemp(prefix="swarmshape-bench-"))

import codegen
import sim
from sim.reference import CircleGains, circle_rhs
from swarmshape import load_scenario


def baseline(setup: sim.Setup, X0, V0, H0) -> tuple[float, int, np.ndarray]:
    g = CircleGains()
    N = setup.count
    evals = [0]

    def f(t, y):
        evals[0] += 1
        X, V, H = y[: 2 * N].reshape(N, 2), y[2 * N : 4 * N].reshape(N, 2), y[4 * N :].reshape(N, 2)
        pairs = cKDTree(X).query_pairs(setup.gains.rN, output_type="ndarray")
        pi = np.concatenate([pairs[:, 0], pairs[:, 1]])
        pj = np.concatenate([pairs[:, 1], pairs[:, 0]])
        A, Hd = circle_rhs(t, X, V, H, pi, pj, g)
        return np.concatenate([V.ravel(), A.ravel(), Hd.ravel()])

    y0 = np.concatenate([X0.ravel(), V0.ravel(), H0.ravel()])
    t0 = time.perf_counter()
    sol = solve_ivp(f, (0.0, setup.settings.duration), y0, method="RK45", rtol=setup.settings.rtol, atol=setup.settings.atol)
    wall = time.perf_counter() - t0
    if not sol.success:
        raise RuntimeError(sol.message)
    return wall, evals[0], sol.y[:, -1]


def lyapunov_at(setup: sim.Setup, y: np.ndarray, t: float) -> float:
    N = setup.count
    design = codegen.build(setup.controller, setup.gains)
    be = codegen.make_backend(design, "compiled")
    swarm = codegen.Swarm(np.asarray(setup.alpha), np.tile(setup.controller.model.true_values, (N, 1)))
    X, V, H = y[: 2 * N].reshape(N, 2), y[2 * N : 4 * N].reshape(N, 2), y[4 * N :].reshape(N, 2)
    return sim.sample_metrics(be, swarm, setup.gains, t, X, V, H)["V"]


def paper_circle() -> None:
    sc = load_scenario("paper-circle")
    setup = sc.setup()
    X0, V0, H0, _ = sim.initial_state(setup)
    setup = replace(setup, initial=X0)
    ours = sim.simulate(setup)
    wall_b, evals_b, yT = baseline(setup, X0, V0, H0)
    V_ours = float(ours.lyapunov[-1])
    V_base = lyapunov_at(setup, yT, setup.settings.duration)
    print("paper-circle, N = 100, T = 20 s, same initial positions, rtol 1e-6, atol 1e-9:")
    print(f"{'':<44}{'integration':>12}{'RHS evals':>12}{'V(T)':>14}")
    print(
        f"{'swarmshape (compiled RHS, DOPRI5)':<44}{ours.integration_wall_s:>10.2f} s{ours.rhs_evaluations:>12d}{V_ours:>14.6g}"
    )
    print(f"{'numpy RHS + KD-tree each call, scipy RK45':<44}{wall_b:>10.2f} s{evals_b:>12d}{V_base:>14.6g}")
    print(
        f"speed-up {wall_b / ours.integration_wall_s:.1f}x; V(T) differs by {abs(V_ours - V_base) / abs(V_base):.2e} (relative)"
    )
    print(f"(swarmshape total wall incl. code generation and metrics at 401 samples: {ours.total_wall_s:.2f} s)")


def scaling(sizes: list[int]) -> None:
    print()
    print("Scaling: circle of radius 1.5 sqrt(N/100) m (the paper's density), T = 1 s, output every 0.25 s:")
    print(f"{'N':>8}{'setup':>10}{'integration':>14}{'per sim. s':>12}{'RHS evals':>11}{'per eval':>11}{'growth/doubling':>17}")
    prev = None
    for N in sizes:
        R = 1.5 * math.sqrt(N / 100)
        t0 = time.perf_counter()
        sc = load_scenario(
            "paper-circle",
            [f"region.radius={R!r}", f"robots.count={N}", "simulation.duration=1.0", "simulation.output_step=0.25"],
        )
        setup = sc.setup()
        X0, _, _, _ = sim.initial_state(setup)
        setup = replace(setup, initial=X0)
        t_setup = time.perf_counter() - t0
        res = sim.simulate(setup)
        if res.status != "ok":
            print(f"{N:>8}  {res.status}: {res.reason}")
            continue
        per = res.integration_wall_s / 1.0
        growth = "" if prev is None else f"{(per / prev[1]) ** (math.log(2) / math.log(N / prev[0])):.2f}x"
        print(
            f"{N:>8}{t_setup:>8.1f} s{res.integration_wall_s:>12.2f} s{per:>10.2f} s{res.rhs_evaluations:>11d}"
            f"{res.integration_wall_s / res.rhs_evaluations * 1e3:>9.3f} ms{growth:>17}"
        )
        prev = (N, per)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--skip-100k", action="store_true", help="stop at 10,000 robots")
    args = ap.parse_args()
    paper_circle()
    scaling([1_000, 10_000] if args.skip_100k else [1_000, 10_000, 100_000])


if __name__ == "__main__":
    main()
