"""Benchmark: sampled control against continuous control, per simulated second.

Run:  python benchmarks/bench_sampled.py [duration]

paper-ring, 100 robots, 2 s (or ``duration``): once continuous (the default integrator) and
once sampled at the rate its export header gives (``control_rate(design, 12).hertz``),
both after a warm-up that compiles the libraries.  Prints the rate, the wall time of each
run and their ratio, the time per control sample and where it goes (neighbour search,
controller, plant), and the largest distance of a robot between the two runs at the end
(one run each, same machine: the machine is shared, so compare ratios).
"""

from __future__ import annotations

import sys
import time

import numpy as np
from swarmshape.codegen import build
from swarmshape.codegen.rate import control_rate
from swarmshape.sim import simulate

from swarmshape.scenario import load_scenario


def _setup(duration: float, rate: float | None = None):
    sets = [f"simulation.duration={duration:g}", "simulation.output_step=0.05"]
    return load_scenario("paper-ring", sets + ([f"controller.rate={rate:.6g}"] if rate else [])).setup()


def main(duration: float = 2.0) -> None:
    setup = _setup(duration)
    hz = control_rate(build(setup.controller, setup.gains), 12).hertz
    simulate(_setup(0.05)), simulate(_setup(0.05, hz))  # compile both
    t0 = time.perf_counter()
    cont = simulate(setup)
    t_cont = time.perf_counter() - t0
    t0 = time.perf_counter()
    samp = simulate(_setup(duration, hz))
    t_samp = time.perf_counter() - t0
    samples = samp.sampled.times.size
    worst = float(np.max(np.linalg.norm(samp.X[-1] - cont.X[-1], axis=1)))
    print(f"paper-ring, 100 robots, {duration:g} s; header rate {hz:.6g} Hz ({samples} samples)")
    print(f"  continuous ({cont.method}): {t_cont:.3f} s wall, {t_cont / duration:.3f} s per simulated s")
    print(
        f"  sampled: {t_samp:.3f} s wall, {t_samp / duration:.3f} s per simulated s, {1e6 * samp.integration_wall_s / samples:.0f} µs per sample"
    )
    print(f"  sampled / continuous: {t_samp / t_cont:.2f}")
    print(f"  largest distance between the runs at {duration:g} s: {worst * 1e3:.3g} mm")


if __name__ == "__main__":
    main(float(sys.argv[1]) if len(sys.argv) > 1 else 2.0)
