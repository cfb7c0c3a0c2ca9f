"""Benchmark: sampled control against continuous control, per simulated second.

Run:  python benchmarks/bench_sampled.py [duration]

paper-ring, 100 robots, 2 s (or ``duration``): once continuous (the default integrator), and
sampled at the rate its export header gives (``control_rate(design, 12).hertz``) and at 500 Hz,
a rate robots run at, each twice: the loop in Python (``whole_step=False``, the reference) and
in C (:mod:`sim.sampled_c`), every run after a warm-up that compiles its library.  Prints a
Markdown table: the wall time of each run, per simulated second, per control sample, its ratio
to the continuous run, and the largest distance of a robot from the continuous run at the end
(one run each, same machine: the machine is shared, so compare ratios).
"""

from __future__ import annotations

import sys
import time

import numpy as np
from swarmshape.codegen import build
from swarmshape.codegen.rate import control_rate
from swarmshape.sim import simulate
from swarmshape.sim.sampled import simulate_sampled

from swarmshape.scenario import load_scenario

#: A loop rate robots run at (the header's rate is 10 λ).
ROBOT_RATE = 500.0


def _setup(duration: float, rate: float | None = None):
    sets = [f"simulation.duration={duration:g}", "simulation.output_step=0.05"]
    return load_scenario("paper-ring", sets + ([f"controller.rate={rate:.6g}"] if rate else [])).setup()


def _timed(run, setup):
    t0 = time.perf_counter()
    res = run(setup)
    return res, time.perf_counter() - t0


def main(duration: float = 2.0) -> None:
    setup = _setup(duration)
    hz = control_rate(build(setup.controller, setup.gains), 12).hertz
    simulate(_setup(0.05)), simulate(_setup(0.05, hz)), simulate_sampled(_setup(0.05, hz), whole_step=False)  # compile
    cont, t_cont = _timed(simulate, setup)
    print(f"paper-ring, {setup.count} robots, {duration:g} s, output every 0.05 s; header rate {hz:.6g} Hz\n")
    print("| run | status | wall | per simulated s | per sample | vs continuous | largest distance from continuous at the end |")
    print("|---|---|---|---|---|---|---|")
    print(f"| continuous ({cont.method}) | {cont.status} | {t_cont:.3f} s | {t_cont / duration:.3f} s | | 1 | |")
    for rate in (hz, ROBOT_RATE):
        for label, run in (("Python", lambda s: simulate_sampled(s, whole_step=False)), ("C", simulate_sampled)):
            res, wall = _timed(run, _setup(duration, rate))
            samples = res.sampled.times.size
            worst = float(np.max(np.linalg.norm(res.X[-1] - cont.X[-1], axis=1))) if res.status == "ok" else float("nan")
            print(
                f"| sampled at {rate:.6g} Hz, {label} | {res.status} | {wall:.3f} s | {wall / duration:.3f} s "
                f"| {1e6 * res.integration_wall_s / samples:.1f} µs | {wall / t_cont:.2f} | {worst * 1e3:.3g} mm |"
            )


if __name__ == "__main__":
    main(float(sys.argv[1]) if len(sys.argv) > 1 else 2.0)
