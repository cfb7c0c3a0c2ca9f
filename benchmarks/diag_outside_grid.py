"""Diagnostic: what paper-circle-outside's aims ask of the gains, on a grid around the designed ones.

Run:  python benchmarks/diag_outside_grid.py

``swarmshape design paper-circle-outside --rate 100 --max-force 20`` chooses region ``bounded``,
pair ``barrier``, bounds M ∈ [0.5, 1.5], β ∈ [0, 0.75], K_s 3.14, k_p 0.00828, α 0.35, γ 1.46,
L 0.494.  Each row keeps those and sets the pair potential (the design's ``barrier``, or a linear
spring, :data:`SPRING`), α, γ and K_s, simulates 20 s sampled at 100 Hz with the
20 N limit (saved at every sample), and prints max f and the closest pair at the end (the aims,
docs/guide/design-spec.md: f ≤ 0.05, ≥ 0.2 m), λ over the run (``codegen.rate.run_rate``) with where and which term
sets it, λ of the clipped law (λ_i · max_force/‖u_i‖ where u_i is clipped: the Jacobian of
max_force u/‖u‖ is max_force/‖u‖ times a projection) and the start's largest requested ‖u_i(0)‖.
The numbers are docs/guide/design-spec.md's table under "What is not met".
"""

from __future__ import annotations

import time
import warnings

import numpy as np
from swarmshape.codegen.rate import robot_rates
from swarmshape.sim.diagnose import SwarmshapeWarning
from swarmshape.sim.neighbours import both_orders, pairs_within

from swarmshape import codegen, sim
from swarmshape.scenario import load_scenario

DESIGNED = [
    "region.potential=bounded",
    "robots.bounds={M = [0.5, 1.5], beta = [0.0, 0.75]}",
    "robots.max_force=20",
    "controller.rate=100",
    "controller.kp=0.008280801232482253",
    "controller.L=0.4941193454850421",
    "simulation.output_step=0.01",
]
#: A pair potential of bounded stiffness: the force k_ij (r − d) is linear in the overlap, so ∂²Q/∂d² = k_ij
#: and the tangential stiffness Q′(d)/d = k_ij (r − d)/d is bounded while pairs stay apart; Q(0) is finite.
SPRING = "kij*(r - d)**2/2"
#: (pair potential, α, γ, K_s): the design's, then the grid's rows.
ROWS = [
    ("barrier", 0.35, 1.46, 3.14),
    ("barrier", 0.35, 0.4, 3.14),
    ("barrier", 0.7, 2.5, 3.14),
    ("barrier", 1.0, 2.5, 3.14),
    ("barrier", 1.0, 2.5, 1.45),
    ("barrier", 1.5, 4.0, 3.14),
    (SPRING, 1.0, 5.0, 1.45),
    (SPRING, 2.0, 12.0, 0.75),
    (SPRING, 2.0, 16.0, 0.75),
    (SPRING, 2.0, 10.0, 0.72),
]


def requested_forces(sc, design, res) -> np.ndarray:
    """‖u_i‖ (20) at every saved state and robot, flat (S·N,), the pairs within r."""
    S, N, n = res.X.shape
    theta = np.asarray(sc.model.true_values)
    swarm = codegen.Swarm(np.tile(sc.alpha, S), np.tile(theta, (S * N, 1)))
    pairs = [both_orders(pairs_within(res.X[k], sc.gains.r)) for k in range(S)]
    pi = np.concatenate([p[0] + k * N for k, p in enumerate(pairs)]).astype(np.int64)
    pj = np.concatenate([p[1] + k * N for k, p in enumerate(pairs)]).astype(np.int64)
    flat = (res.X.reshape(-1, n), res.V.reshape(-1, n), res.H.reshape(S * N, -1))
    terms = sim.make_backend(design, "compiled").all_terms(np.repeat(res.times, N), *flat, pi, pj, swarm)
    return np.linalg.norm(np.asarray(terms["u"]).reshape(S * N, n), axis=1)


def main() -> None:
    print(
        "| pair | α | γ | K_s | max f at 20 s | closest pair at 20 s (over the run) | λ over the run (where) | λ, clipped law | λ after 1.5 s | u(0) |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for pair, a, g, k in ROWS:
        keys = [f"pair.potential={pair}", f"controller.alpha={a}", f"controller.gamma={g}", f"controller.Ks={k}"]
        sc = load_scenario("paper-circle-outside", [*DESIGNED, *keys])
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", SwarmshapeWarning)
            res = sc.simulate()
        design = codegen.build(sc.controller, sc.gains)
        slots = sc.loop.slots(sc.gains.r, sc.gains.rN, sc.dimension)
        theta = np.asarray(sc.model.true_values)
        lam, lam_region, lam_pair, *_ = robot_rates(design, res.times, res.X, res.V, res.H, sc.alpha, theta, slots)
        u = requested_forces(sc, design, res)
        clipped = lam * np.minimum(1.0, 20.0 / u)
        N = res.X.shape[1]
        w = int(np.argmax(lam))
        term = "pairs" if lam_pair[w] > lam_region[w] else "region"
        late = float(np.max(lam[np.repeat(res.times, N) > 1.5]))
        shown = "spring" if pair == SPRING else pair
        m = res.metrics()
        print(
            f"| {shown} | {a:g} | {g:g} | {k:g} | {m['max_region_violation']:.3g} | {float(res.min_distance[-1]):.3g} m ({float(np.min(res.min_distance)):.2g} m) "
            f"| {lam[w]:.3g} 1/s (t = {res.times[w // N]:.2g} s, {term}) | {np.max(clipped):.3g} 1/s | {late:.3g} 1/s "
            f"| {float(np.max(u[:N])):.3g} N |  ({m['status']}, {time.perf_counter() - t0:.0f} s)",
            flush=True,
        )


if __name__ == "__main__":
    main()
