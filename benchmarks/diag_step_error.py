"""Diagnostic: which robots and state components set the integrator's step at scale.

Run:  python benchmarks/diag_step_error.py [N ...]      (default 1000 10000)

Simulates the scaled circle (|∇f| = 1 on the boundary, the paper's density) for 0.5 s,
then integrates [0.5, 0.6] s with scipy's RK45 (the same Dormand–Prince pair and RMS
error norm as DOPRI5) and sums each component's share of the squared error estimate over
all attempted steps. Prints the shares of x, v, M̂ and β̂, the share of the worst 1 % of
robots, and where the worst five robots are (distance from the centre over R).
"""

from __future__ import annotations

import math
import os
import sys
import tempfile

import numpy as np
from scipy.integrate import RK45

os.environ.setdefault("SWARMSHAPE_CACHE", tempfile.mkdtemp(prefix="swarmshape-bench-"))

from bench_sim import _scaled_circle

import codegen
import sim


class Recording(RK45):
    """RK45 that keeps each attempted step's squared, scaled error estimate per component."""

    def __init__(self, *args, **kwargs) -> None:
        self.shares: list[np.ndarray] = []
        super().__init__(*args, **kwargs)

    def _estimate_error_norm(self, K, h, scale):
        e = self._estimate_error(K, h) / scale
        self.shares.append(e**2)
        return np.linalg.norm(e) / e.size**0.5


def main(sizes: list[int]) -> None:
    for N in sizes:
        setup = _scaled_circle(N, 0.5, normalised=True)
        res = sim.simulate(setup)
        design = codegen.build(setup.controller, setup.gains)
        backend = codegen.make_backend(design)
        swarm = codegen.Swarm(np.asarray(setup.alpha, float), np.tile(setup.controller.model.true_values, (N, 1)))
        nl = sim.NeighbourList(setup.gains.r, setup.gains.rN)
        flat = codegen.FlatRHS(backend, swarm, nl, nl.max_displacement, symmetric=True)
        y0 = np.concatenate([res.X[-1].ravel(), res.V[-1].ravel(), res.H[-1].ravel()])
        solver = Recording(flat, 0.5, y0, 0.6, rtol=1e-6, atol=1e-9)
        shares = solver.shares
        steps = 0
        while solver.status == "running":
            solver.step()
            steps += 1
        tot = np.sum(shares, axis=0)
        Nn = 2 * N
        parts = {
            "x": tot[:Nn].sum(),
            "v": tot[Nn : 2 * Nn].sum(),
            "M": tot[2 * Nn :: 2].sum(),
            "beta": tot[2 * Nn + 1 :: 2].sum(),
        }
        total = sum(parts.values())
        per_robot = tot[:Nn].reshape(N, 2).sum(1) + tot[Nn : 2 * Nn].reshape(N, 2).sum(1) + tot[2 * Nn :].reshape(N, 2).sum(1)
        worst = np.argsort(per_robot)[::-1]
        R = 1.5 * math.sqrt(N / 100)
        radius = np.linalg.norm(res.X[-1] - setup.controller.path.at(0.5)[0], axis=1) / R
        top = per_robot[worst[: max(1, N // 100)]].sum() / per_robot.sum()
        print(
            f"N = {N}: {steps} steps, {len(shares)} attempts on [0.5, 0.6] s; error share "
            + ", ".join(f"{k} {v / total:.2f}" for k, v in parts.items())
            + f"; worst 1 % of robots {top:.2f}; worst five at r/R = {np.round(radius[worst[:5]], 2).tolist()}"
        )


if __name__ == "__main__":
    main([int(a) for a in sys.argv[1:]] or [1000, 10000])
