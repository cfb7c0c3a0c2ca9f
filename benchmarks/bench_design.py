"""Benchmark: gains designed from a specification against the paper's and hand-picked soft gains.

Run:  python benchmarks/bench_design.py [rate_hz] [max_force_n]

paper-circle, 100 robots, 20 s.  ``swarmshape design paper-circle --rate 100 --max-force 20``
(``Scenario.design``, without its verify step, with its runs) chooses the gains; then the paper's gains, the
hand-picked soft gains (K_s 8, α 8, γ 15, the barrier pair potential, the other gains the
paper's) and the designed ones are each simulated sampled at the rate with the force limit.
Prints per design: max f, the closest pair at the end and over the run, the velocity error at the
end, the fraction inside, λ over the run (``codegen.rate.run_rate``: λ dt against the rate), the
share of robot-time saturated, the wall time of the design step and of the optimisation alone (one run
each, same machine).
The numbers are docs/guide/design-spec.md's table.
"""

from __future__ import annotations

import sys
import tempfile
import time
import warnings

import numpy as np
from swarmshape.codegen import build
from swarmshape.codegen.rate import run_rate
from swarmshape.sim.diagnose import SwarmshapeWarning

from swarmshape.design import Spec
from swarmshape.design_check import choose, options
from swarmshape.scenario import load_scenario

SOFT = ["controller.Ks=8", "controller.alpha=8", "controller.gamma=15", "pair.potential=barrier"]


def _row(label: str, sc) -> str:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SwarmshapeWarning)
        res = sc.simulate()
    m = res.metrics()
    slots = sc.loop.slots(sc.gains.r, sc.gains.rN, sc.dimension)
    rr = run_rate(
        build(sc.controller, sc.gains), res.times, res.X, res.V, res.H, sc.alpha, np.asarray(sc.model.true_values), slots=slots
    )
    return (
        f"| {label} | {m['status']} | {m['max_region_violation']:.3g} | {float(res.min_distance[-1]):.3g} m "
        f"({m['min_pair_distance_over_time']:.3g} m) | {m['max_velocity_error']:.3g} m/s | {m['fraction_inside']:.0%} | "
        f"{rr.rate:.4g} 1/s (λ dt {rr.rate / sc.loop.rate:.2f}) | {m.get('saturated_share', 0.0):.2%} |"
    )


def main(rate: float = 100.0, max_force: float = 20.0) -> None:
    loop = [f"controller.rate={rate:g}", f"robots.max_force={max_force:g}"]
    paper = load_scenario("paper-circle", loop)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as out:
        outcome = paper.design(rate=rate, max_force=max_force, out=out, verify=False)
    wall = time.perf_counter() - t0
    print(f"paper-circle, 100 robots, 20 s, sampled at {rate:g} Hz, max_force {max_force:g} N; design step {wall:.1f} s")
    print(
        "| gains | status | max f | closest pair at the end (over the run) | velocity error | inside | λ over the run | saturated |"
    )
    print("|---|---|---|---|---|---|---|---|")
    print(_row("the paper's", paper))
    print(_row("hand-picked (K_s 8, α 8, γ 15, barrier)", load_scenario("paper-circle", loop + SOFT)))
    print(_row("designed", outcome.scenario))
    g = outcome.scenario.gains
    print(
        f"designed gains: K_s {g.Ks[0]:.3g}, k_p {g.kp:.3g}, α {g.alpha[0]:.3g}, γ {g.gamma:.3g}, L {g.L[0]:.3g}, "
        f"pair {outcome.scenario.pair_potential}, bounds {outcome.scenario.bounds}; runs {len(outcome.run['rounds'])} per option"
    )
    t0 = time.perf_counter()
    spec = Spec(rate=rate, max_force=max_force)
    cands, failed = options(paper, spec)
    choose(cands, spec, failed)
    print(f"the optimisation alone (every option's constants and program, no run): {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main(*(float(a) for a in sys.argv[1:3]))
