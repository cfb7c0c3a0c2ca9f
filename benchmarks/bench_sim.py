"""Benchmark: the simulator against a plain numpy + scipy RK45 baseline, and scaling in N.

Run:  python benchmarks/bench_sim.py [--skip-100k] [--max-robots N] [--parts paper,outside,threads,scaling]

1. paper-circle, N = 100, T = 20 s, the same initial positions for all:
   swarmshape (compiled right-hand side, exact reused neighbour list, DOPRI5 with the
   whole step in C, sim.dopri5; and scipy's dopri5 over the same right-hand side,
   method "dopri5-scipy") against the hand-written numpy right-hand side
   (sim.reference) with a KD-tree neighbour list built at every evaluation, integrated
   by scipy's solve_ivp RK45 at the same tolerances.  Prints integration wall time,
   right-hand-side evaluations and V(T); then the whole ``swarmshape simulate
   paper-circle`` process with a warm cache, and where its time goes.
   Outside starts ("outside"): paper-circle-outside (T = 20 s) and the superellipse of
   examples/superellipse-outside.toml at the default rtol and at rtol 1e-10.
   Threads ("threads"): the scaled circle at 1,000 and 10,000 robots, DOPRI5 and
   multirate, at 1 and 2 threads; the parallel fraction p from Amdahl's law
   (speed-up s2 = 1/((1 - p) + p/2)) and what it projects for 8 and 16 cores.  By default
   both methods run their serial code below 3 threads (simulation.parallel_from), so the
   parallel code is timed with parallel_from = 1 on 1 and 2 threads, beside the serial
   code on 1: p is the parallel code's, and the projection is against the serial code.
2. Scaling: a circle with the paper's density (radius 1.5 sqrt(N/100) m), N = 1,000,
   10,000 and 100,000 for T = 1 s: wall time per simulated second and the growth per
   doubling of N, for the same disk written with |∇f| = 3 on the boundary at every N,
   as the paper's f has at N = 100 (the scaling benchmark: only N changes), with
   DOPRI5 and with the multirate scheme (sim.multirate; "refined" counts its
   refinement work in full evaluations), and for the paper's f = ‖Δx‖² − R² (1,000 and
   10,000 only, DOPRI5), whose stiffness grows with R².  16 minutes in all on 2026-12-19,
   21 on 2026-12-20 (a slower machine), 13 on 2026-12-24.

All figures come from one run on this machine (shared: compare ratios).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp
from scipy.spatial import cKDTree

os.environ.setdefault("SWARMSHAPE_CACHE", tempfile.mkdtemp(prefix="swarmshape-bench-"))

from swarmshape.sim.reference import CircleGains, circle_rhs

from swarmshape import codegen, load_scenario, sim
from swarmshape.scenario import apply_override, parse_scenario, read_toml

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
#: Runs of each row of the paper-circle table (and of its numpy baseline), the fastest kept.
REPEATS = 3
#: Methods compared on the outside starts ("auto" below 1,000 robots: DOPRI5 handing stiff stretches to RKC).
METHODS_OUTSIDE = ("dopri5", "auto")


def baseline(setup: sim.Setup, X0, V0, H0) -> tuple[float, int, np.ndarray]:
    g = CircleGains()
    layout = sim.StateLayout(N=setup.count, n=2, p=2)
    evals = [0]

    def f(t, y):
        evals[0] += 1
        X, V, H = layout.split(y)
        pairs = cKDTree(X).query_pairs(setup.gains.rN, output_type="ndarray")
        pi = np.concatenate([pairs[:, 0], pairs[:, 1]])
        pj = np.concatenate([pairs[:, 1], pairs[:, 0]])
        A, Hd = circle_rhs(t, X, V, H, pi, pj, g)
        return layout.join(V, A, Hd)

    y0 = layout.join(X0, V0, H0)
    t0 = time.perf_counter()
    sol = solve_ivp(f, (0.0, setup.settings.duration), y0, method="RK45", rtol=setup.settings.rtol, atol=setup.settings.atol)
    wall = time.perf_counter() - t0
    if not sol.success:
        raise RuntimeError(sol.message)
    return wall, evals[0], sol.y[:, -1]


def lyapunov_at(setup: sim.Setup, y: np.ndarray, t: float) -> float:
    N = setup.count
    design = codegen.build(setup.controller, setup.gains)
    be = sim.make_backend(design, "compiled")
    swarm = codegen.Swarm(setup.alphas, np.tile(setup.controller.model.true_values, (N, 1)))
    X, V, H = sim.StateLayout(N=N, n=2, p=2).split(y)
    return sim.sample_metrics(be, swarm, setup.gains, t, X, V, H)["V"]


def _with(setup: sim.Setup, **settings) -> sim.Setup:
    return replace(setup, settings=replace(setup.settings, **settings))


def paper_circle() -> None:
    sc = load_scenario("paper-circle")
    setup = sc.setup()
    X0, V0, H0, _ = sim.initial_state(setup)
    setup = replace(setup, initial=X0)
    # Each row is the fastest of REPEATS runs, the baseline's too: a run of 0.3 s is easily
    # caught by another process on a shared machine, and the ratio is of best to best.
    # The runs are interleaved so that a slow stretch of the machine falls on every row.
    configs = {
        "swarmshape: DOPRI5 step in C, 1 thread": _with(setup, method="dopri5", threads=1),
        "swarmshape: DOPRI5 step in C, 2 threads": _with(setup, method="dopri5", threads=2),
        "swarmshape: scipy dopri5 over the C RHS": _with(setup, method="dopri5-scipy"),
    }
    runs: dict[str, sim.Result] = {}
    best_b = None
    for _ in range(REPEATS):
        for label, config in configs.items():
            res = sim.simulate(config)
            if label not in runs or res.integration_wall_s < runs[label].integration_wall_s:
                runs[label] = res
        got = baseline(setup, X0, V0, H0)
        best_b = got if best_b is None or got[0] < best_b[0] else best_b
    wall_b, evals_b, yT = best_b
    V_base = lyapunov_at(setup, yT, setup.settings.duration)
    print(f"paper-circle, N = 100, T = 20 s, same initial positions, rtol 1e-6, atol 1e-9 (each row the best of {REPEATS}):")
    print(f"{'':<44}{'integration':>12}{'RHS evals':>12}{'steps':>8}{'V(T)':>14}{'speed-up':>10}")
    for label, res in runs.items():
        V = float(res.lyapunov[-1])
        print(
            f"{label:<44}{res.integration_wall_s:>10.2f} s{res.rhs_evaluations:>12d}{res.steps:>8d}{V:>14.7g}"
            f"{wall_b / res.integration_wall_s:>9.1f}x"
        )
    print(f"{'numpy RHS + KD-tree each call, scipy RK45':<44}{wall_b:>10.2f} s{evals_b:>12d}{'':>8}{V_base:>14.7g}")
    ref = float(runs["swarmshape: scipy dopri5 over the C RHS"].lyapunov[-1])
    for label, res in runs.items():
        print(f"V(T) of {label!r} against scipy dopri5's: {abs(float(res.lyapunov[-1]) - ref) / abs(ref):.2e} (relative)")
    res = runs["swarmshape: DOPRI5 step in C, 2 threads"]
    print(f"(swarmshape total wall of simulate() incl. code generation and metrics at 401 samples: {res.total_wall_s:.2f} s)")
    process()


def process() -> None:
    """The whole ``swarmshape simulate paper-circle`` process, warm cache (run once to warm it)."""
    with tempfile.TemporaryDirectory() as out:
        # -P: the installed package, not the source folder of the working directory
        cmd = [sys.executable, "-P", "-m", "swarmshape", "simulate", "paper-circle", "--out", out]
        subprocess.run(cmd, check=True, capture_output=True)
        wall = math.inf
        for _ in range(REPEATS):  # the fastest, as the table's rows
            t0 = time.perf_counter()
            subprocess.run(cmd, check=True, capture_output=True)
            wall = min(wall, time.perf_counter() - t0)
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-P", "-c", "import swarmshape.cli"], check=True)
        imports = time.perf_counter() - t0
        metrics = json.loads((Path(out) / "result.json").read_text())
    print(
        f"`swarmshape simulate paper-circle`, warm cache (best of {REPEATS}): {wall:.2f} s in all; importing the CLI {imports:.2f} s, "
        f"integration {metrics['integration_wall_s']:.2f} s, simulate() {metrics['total_wall_s']:.2f} s"
    )
    with tempfile.TemporaryDirectory() as out:
        stages = subprocess.run([sys.executable, "-P", "-c", _STAGES, out], check=True, capture_output=True, text=True)
    print(f"the same steps in one process: {stages.stdout.strip()}")
    # What any run path that writes the figures pays before its first step, SymPy, CasADi and
    # SciPy aside: the interpreter, numpy and matplotlib's Agg figure (the target's floor).
    floor = math.inf
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        subprocess.run(
            [sys.executable, "-P", "-c", "import numpy, matplotlib.figure, matplotlib.backends.backend_agg"], check=True
        )
        floor = min(floor, time.perf_counter() - t0)
    print(f"a process importing only numpy and matplotlib's Agg figure (best of {REPEATS}): {floor:.2f} s")


#: The CLI's steps for ``simulate paper-circle``, each timed (run in a fresh process, warm cache).
_STAGES = """
import sys, time
from pathlib import Path
t0 = time.perf_counter()
import swarmshape.cli
t1 = time.perf_counter()
from swarmshape import load_scenario
sc = load_scenario("paper-circle")
t2 = time.perf_counter()
res = sc.simulate()
t3 = time.perf_counter()
import matplotlib.figure
t4 = time.perf_counter()
res.save(Path(sys.argv[1]))
t5 = time.perf_counter()
print(f"import {t1 - t0:.2f} s, read the scenario {t2 - t1:.2f} s, derive + build + simulate {t3 - t2:.2f} s "
      f"(integration {res.integration_wall_s:.2f} s), import matplotlib {t4 - t3:.2f} s, write the outputs {t5 - t4:.2f} s")
"""


def outside() -> None:
    print()
    print("Outside starts (one run each):")
    print(
        f"{'case':<46}{'method':>13}{'status':>10}{'integration':>13}{'RHS evals':>11}{'steps':>9}{'V(T)':>13}"
        f"{'ΔV rel':>9}{'switches':>9}{'below floor':>12}"
    )
    cases = [
        ("paper-circle-outside, T = 20 s", load_scenario("paper-circle-outside").setup(), {}),
        ("superellipse-outside, 12 robots, T = 3 s", load_scenario(str(EXAMPLES / "superellipse-outside.toml")).setup(), {}),
        (
            "superellipse-outside, rtol 1e-10",
            load_scenario(str(EXAMPLES / "superellipse-outside.toml")).setup(),
            {"rtol": 1e-10, "atol": 1e-12},
        ),
    ]
    for label, setup, settings in cases:
        first = None
        for method in METHODS_OUTSIDE:
            res = sim.simulate(_with(setup, method=method, **settings))
            v = float(res.lyapunov[-1])
            first = v if first is None else first
            diff = f"{abs(v - first) / abs(first):.1e}" if res.status == sim.Status.OK else ""
            print(
                f"{label:<46}{res.method:>13}{res.status:>10}{res.integration_wall_s:>11.2f} s{res.rhs_evaluations:>11d}"
                f"{res.steps:>9d}{v:>13.6g}{diff:>9}{res.method_switches:>9d}{res.steps_below_floor:>12d}",
                flush=True,
            )
            if res.status != sim.Status.OK:
                print(f"{'':<46}  {res.reason[:160]}")


def threads(sizes: list[int]) -> None:
    """Serial code on 1 thread against the parallel code (``parallel_from = 1``) on 1 and 2.

    The parallel fraction p comes from the parallel code's own speed-up s2 at 2 threads,
    s2 = 1/((1 - p) + p/2); Amdahl's projection to k cores is then its time on one thread
    times (1 - p) + p/k, quoted against the serial code (what ``parallel_from`` chooses
    between).  By default both methods run the serial code below 3 threads."""
    print()
    print("Threads: the scaled circle (3(|x|^2 - R^2)/(2R)), T = 0.25 s from rest (one run each):")
    print(
        f"{'method':>10}{'N':>8}{'serial':>9}{'parallel 1':>12}{'parallel 2':>12}{'s2':>7}{'p':>6}"
        f"{'8 cores vs serial':>19}{'16 cores':>10}"
    )
    for method in ("dopri5", "multirate"):
        for N in sizes:
            setup = scaled_circle(N, 0.25, True)
            X0, _, _, _ = sim.initial_state(setup)
            setup = replace(setup, initial=X0)
            serial = sim.simulate(_with(setup, method=method, threads=1)).integration_wall_s
            par = [sim.simulate(_with(setup, method=method, threads=k, parallel_from=1)).integration_wall_s for k in (1, 2)]
            s2 = par[0] / par[1]
            p = min(1.0, max(0.0, 2.0 * (1.0 - 1.0 / s2)))

            def projected(k: int, p: float = p, one: float = par[0], serial: float = serial) -> float:
                return serial / (one * ((1.0 - p) + p / k))

            print(
                f"{method:>10}{N:>8}{serial:>7.2f} s{par[0]:>10.2f} s{par[1]:>10.2f} s{s2:>6.2f}x{p:>6.2f}"
                f"{projected(8):>18.1f}x{projected(16):>9.1f}x",
                flush=True,
            )


def scaled_circle(N: int, T: float, normalised: bool) -> sim.Setup:
    """The paper's circle at the paper's density, radius R = 1.5 sqrt(N/100) m.

    ``normalised`` writes the same disk as (3/(2R))(‖Δx‖² − R²) ≤ 0: at N = 100 it is
    the paper's f, and at every N its gradient has norm 3 on the boundary, as the
    paper's has at R = 1.5 m; the paper's f itself has 2R there, which makes the region
    term's stiffness α k_p |∇f|² grow like R² ∝ N.
    """
    R = 1.5 * math.sqrt(N / 100)
    sets = [f"robots.count={N}", f"simulation.duration={T!r}", f"simulation.output_step={T / 4!r}"]
    if not normalised:
        return load_scenario("paper-circle", [f"region.radius={R!r}", *sets]).setup()
    raw, _, _ = read_toml("paper-circle")
    del raw["region"]
    raw["constants"] = {"R": R}
    raw["objective"] = [{"expr": "3*(x1**2 + x2**2 - R**2)/(2*R)", "k": 1}]
    for o in sets:
        apply_override(raw, o)
    return parse_scenario(raw, "scaled-circle").setup()


def scaling(sizes: list[tuple[int, float]], paper_sizes: list[tuple[int, float]]) -> None:
    print()
    print("Scaling: circle of radius 1.5 sqrt(N/100) m (the paper's density), output every T/4:")
    print(
        f"{'objective':>22}{'method':>11}{'N':>8}{'T':>6}{'setup':>9}{'integration':>13}{'per sim. s':>12}{'steps':>8}"
        f"{'RHS evals':>11}{'refined':>9}{'per eval':>11}{'growth/doubling':>17}"
    )
    runs = [(False, "dopri5", paper_sizes), (True, "dopri5", sizes), (True, "multirate", sizes)]
    for normalised, method, todo in runs:
        label = "3(|x|^2 - R^2)/(2R)" if normalised else "|x|^2 - R^2 (paper)"
        prev = None
        for N, T in todo:
            t0 = time.perf_counter()
            setup = scaled_circle(N, T, normalised)
            X0, _, _, _ = sim.initial_state(setup)
            setup = replace(setup, initial=X0, settings=replace(setup.settings, method=method))
            t_setup = time.perf_counter() - t0
            res = sim.simulate(setup)
            if res.status != sim.Status.OK:
                print(f"{label:>22}{method:>11}{N:>8}  {res.status}: {res.reason}")
                continue
            per = res.integration_wall_s / T
            growth = "" if prev is None else f"{(per / prev[1]) ** (math.log(2) / math.log(N / prev[0])):.2f}x"
            refined = res.refined_robot_evaluations / N
            print(
                f"{label:>22}{method:>11}{N:>8}{T:>6g}{t_setup:>7.1f} s{res.integration_wall_s:>11.2f} s{per:>10.2f} s"
                f"{res.steps:>8d}{res.rhs_evaluations:>11d}{refined:>9.0f}"
                f"{res.integration_wall_s / (res.rhs_evaluations + refined) * 1e3:>9.3f} ms{growth:>17}",
                flush=True,
            )
            prev = (N, per)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--skip-100k", action="store_true", help="stop at 10,000 robots")
    ap.add_argument("--max-robots", type=int, default=100_000, help="scale only up to this N (1000: a two-minute check)")
    ap.add_argument("--parts", default="paper,outside,threads,scaling", help="comma-separated parts to run")
    args = ap.parse_args()
    parts = set(args.parts.split(","))
    top = min(args.max_robots, 10_000 if args.skip_100k else 100_000)
    if "paper" in parts:
        paper_circle()
    if "outside" in parts:
        outside()
    if "threads" in parts:
        threads([N for N in (1_000, 10_000) if N <= top])
    if "scaling" in parts:
        sizes = [(N, 1.0) for N in (1_000, 10_000, 100_000) if N <= top]
        # The paper's f at N = 100,000 (R = 47 m, boundary stiffness ~ 6e5 1/s) would take
        # hours even for 0.1 s: it is not run; its trend is clear from 1,000 and 10,000.
        scaling(sizes, [s for s in sizes if s[0] <= 10_000])


if __name__ == "__main__":
    main()
