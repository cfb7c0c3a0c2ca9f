"""A small library of canonical designs shared by the tests (like PyDy's models)."""

from __future__ import annotations

import ctypes
import os
import subprocess
import warnings
from pathlib import Path

import numpy as np
import swarmshape.codegen as cg
import swarmshape.symbolic as S
import sympy as sp
from scipy.integrate import ode
from swarmshape.codegen.cache import find_compiler

X1, X2 = S.body_symbols(2)


def gains(n_alpha: int = 1, r: float = 0.3) -> S.Gains:
    """The paper's circle gains, with a chosen minimum distance."""
    return S.Gains(Ks=(30.0,), kp=1.0, kij=1.0, gamma=150.0, alpha=(70.0,) * n_alpha, L=(0.05,), r=r, rN=2 * r)


def egg() -> S.Region:
    """A user-defined shape, not built in: x1²/1.8² + x2² exp(0.4 x1) − 1 ≤ 0."""
    return S.Region((S.Objective(X1**2 / sp.Rational(81, 25) + X2**2 * sp.exp(sp.Rational(2, 5) * X1) - 1, 2, 0.5),), "egg")


def all_designs() -> list[tuple[str, S.Controller]]:
    """Every built-in shape with the mass–damper, plus the egg, other models and motion."""
    out = []
    for shape in S.SHAPES.values():
        if shape.name == "half-plane":
            reg = S.half_plane((1.0, 0.0), 1.0) & S.circle(2.0)  # alone it is unbounded
        else:
            reg = shape.build(**shape.parameters)
        out.append((shape.name, S.derive(reg)))
    out.append(("egg", S.derive(egg())))
    out.append(("egg-rotating-scaling", S.derive(egg(), motion=S.Motion(2, angle=S.TIME / 5, scale=1 + S.TIME / 10))))
    out.append(("egg-rotating-feedforward", S.derive(egg(), motion=S.Motion(2, angle=S.TIME / 5, feedforward=True))))
    out.append(("ring-added-mass", S.derive(S.ring(), model=S.added_mass(2))))
    out.append(("crescent-gravity", S.derive(S.crescent(), model=S.anisotropic_gravity(2))))
    out.append(
        (
            "shell-3d-added-mass-helix",
            S.derive(
                S.shell(),
                path=S.Path((sp.cos(S.TIME), sp.sin(S.TIME), S.TIME / 3)),
                motion=S.Motion(3, angle=S.TIME / 4, axis=(1.0, 1.0, 0.0)),
                model=S.added_mass(3),
            ),
        )
    )
    return out


def random_states(ctrl: S.Controller, N: int, rng: np.random.Generator):
    """Robots inside and outside the region, some pairs overlapping, some separated."""
    n, p = ctrl.dimension, len(ctrl.theta_hat)
    t = float(rng.uniform(0, 4))
    xo = np.array([float(e) for e in ctrl.path.position.subs(ctrl.t, t)])
    X = xo + rng.normal(scale=1.6, size=(N, n))
    X[N // 2 :: 3] = X[N // 2 - 1 :: 3][: len(X[N // 2 :: 3])] + rng.normal(scale=0.1, size=(len(X[N // 2 :: 3]), n))
    V = rng.normal(size=(N, n))
    H = rng.uniform(0, 2, size=(N, p))
    ii, jj = np.triu_indices(N, 1)
    near = np.linalg.norm(X[ii] - X[jj], axis=1) < 0.6
    pi = np.concatenate([ii[near], jj[near]])
    pj = np.concatenate([jj[near], ii[near]])
    swarm = cg.Swarm(rng.uniform(10, 80, size=N), np.tile(ctrl.model.true_values, (N, 1)))
    return t, X, V, H, pi, pj, swarm


def close(a: np.ndarray, b: np.ndarray) -> bool:
    """1e-12 relative, or 1e-12 absolute near zero (scaled by the term's size)."""
    scale = max(1.0, float(np.max(np.abs(b))))
    return bool(np.all(np.abs(a - b) <= 1e-12 * np.maximum(np.abs(b), scale)))


# C¹ regions written with non-smooth atoms: their Hessians carry DiracDelta
# terms that derive() removes (symbolic.kinks).  a = R = 1: two half-disks of radius 1
# joined by the square |x1| ≤ 1, |x2| ≤ 1; the kinks are the lines x1 = ±1.
STADIUM_A, STADIUM_R, STADIUM_K = 1, 1, 2


def stadium_max() -> S.Region:
    """The stadium as Max(x1 − a, 0)² + Max(−x1 − a, 0)² + x2² − R² ≤ 0 (C¹, kinks at x1 = ±a)."""
    a, R = STADIUM_A, STADIUM_R
    f = sp.Max(X1 - a, 0) ** 2 + sp.Max(-X1 - a, 0) ** 2 + X2**2 - R**2
    return S.Region((S.Objective(f, 2, STADIUM_K),), "stadium-max")


def stadium_abs() -> S.Region:
    """The same stadium as Max(|x1| − a, 0)² + x2² − R² ≤ 0 (also a kink at x1 = 0, where f < 0)."""
    a, R = STADIUM_A, STADIUM_R
    return S.Region((S.Objective(sp.Max(sp.Abs(X1) - a, 0) ** 2 + X2**2 - R**2, 2, STADIUM_K),), "stadium-abs")


def cylinder(radius: float = 1.0, half_height: float = 1.0) -> S.Region:
    """A 3D cylinder: the tube x1² + x2² − R² ∩ a C¹ slab Max(|x3| − h/2, 0)² − (h/2)² (|x3| ≤ h)."""
    z1, z2, z3 = S.body_symbols(3)
    R, h = sp.Rational(repr(radius)), sp.Rational(repr(half_height))
    tube = S.Objective(z1**2 + z2**2 - R**2, 3, label="tube")
    slab = S.Objective(sp.Max(sp.Abs(z3) - h / 2, 0) ** 2 - (h / 2) ** 2, 3, label="slab")
    return S.Region((tube, slab), "cylinder")


def not_c1_square() -> S.Region:
    """Max(|x1|, |x2|) − 1 ≤ 0: a square whose gradient jumps on the diagonals, at the corners too."""
    return S.Region((S.Objective(sp.Max(sp.Abs(X1), sp.Abs(X2)) - 1, 2),), "square-max-abs")


def kinked_designs() -> list[tuple[str, S.Controller]]:
    """The C¹ designs with non-smooth atoms: both stadiums, a rotating one, the 3D cylinder."""
    return [
        ("stadium-max", S.derive(stadium_max())),
        ("stadium-abs", S.derive(stadium_abs())),
        ("stadium-rotating", S.derive(stadium_max(), motion=S.Motion(2, angle=S.TIME / 5))),
        ("cylinder-3d", S.derive(cylinder(), path=S.Path.paper(3))),
    ]


def exported_library(out: Path, prefix: str = "swarmshape") -> ctypes.CDLL:
    """The controller ``swarmshape codegen`` exported into ``out``, built as a shared library."""
    cc = find_compiler()
    assert cc, "no C compiler: the exported controller cannot be built"
    lib = out / f"lib{prefix}.so"
    cmd = [cc, "-std=c99", "-O2", "-shared", "-fPIC", "-o", str(lib), str(out / f"{prefix}_controller.c"), "-lm"]
    subprocess.run(cmd, check=True, capture_output=True)
    return ctypes.CDLL(os.fspath(lib))


def exported_control(lib: ctypes.CDLL, t: float, x, v, theta_hat, alpha: float, neighbour_x, neighbour_v):
    """One call of the exported ``swarmshape_control``: (its status, u (20), θ̂̇ (21))."""
    dbl = ctypes.POINTER(ctypes.c_double)
    arr = [np.ascontiguousarray(a, dtype=float) for a in (x, v, theta_hat, neighbour_x, neighbour_v)]
    u, thd = (ctypes.c_double * len(arr[0]))(), (ctypes.c_double * len(arr[2]))()
    ptrs = [a.ctypes.data_as(dbl) for a in arr]
    flag = lib.swarmshape_control(ctypes.c_double(t), *ptrs[:3], ctypes.c_double(alpha), len(arr[3]), *ptrs[3:], u, thd)
    return flag, np.array(u), np.array(thd)


class InPython:
    """A neighbour function that is not a ``sim.NeighbourList``: the whole-step C then
    returns STALE and the list is rebuilt in Python (FlatRHS.rebuild, cKDTree)."""

    def __init__(self, nl) -> None:
        self.nl = nl

    def __call__(self, X):
        return self.nl(X)


def scipy_dopri5(flat, y0: np.ndarray, t0: float, t1: float, rtol: float, atol: float) -> np.ndarray:
    """Hairer's DOPRI5 (scipy) over a right-hand side from (t0, y0) to t1, continued past its
    stiffness notes (as sim.simulate): a reference integration for the integrators' tests."""
    solver = ode(flat).set_integrator("dopri5", rtol=rtol, atol=atol, nsteps=10**9)
    solver.set_initial_value(y0, t0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # "problem is probably stiff": the return code says it
        y = solver.integrate(t1)
        while solver.get_return_code() == -4:
            solver.set_initial_value(solver.y, solver.t)
            y = solver.integrate(t1)
    assert solver.successful()
    return y


# The paper's five scenarios (docs/theory.md §9), 100 robots, 20 s.  Tolerances, measured
# and documented: "within a margin" is max_l f_l at the final time, converted to metres by
# dividing by |∇f| = 2 x radius.  Capacity: the circle holds ~90-110 robots at 0.3 m
# (hexagonal packing), the fine ring is 100 x 0.3 m around, the crescent holds ~85: they
# are at or over capacity, so a few robots sit a few millimetres outside, pushed out by
# their neighbours, and the spacing ends near, not at, r.
PAPER = {
    # name: (margin on f, min final spacing, max velocity error)
    "paper-circle": (0.02, 0.26, 0.1),  # 0.02 / 3.0 m: 7 mm outside at most
    "paper-ring": (0.02, 0.27, 0.1),  # 0.02 / 3.4: 6 mm
    "paper-fine-ring": (0.002, 0.27, 0.1),  # 0.002 / 9.56: 0.2 mm
    "paper-crescent": (0.06, 0.26, 0.1),  # 0.06 / 2.2: 3 cm into the inner disk at most
}


def check_paper_run(name: str, res) -> None:
    """What a run of the paper scenario ``name`` (defaults: 100 robots, 20 s) must reach, whatever the method."""
    margin, spacing, vel = PAPER[name]
    m = res.metrics()
    assert m["status"] == "ok" and m["duration"] == 20.0 and m["robots"] == 100, m["reason"]
    assert m["max_region_violation"] <= margin
    assert m["min_pair_distance"] >= spacing
    assert m["max_velocity_error"] <= vel
    assert m["lyapunov_max_increase"] <= 1e-6  # V never increases beyond integration error
    assert np.all(np.diff(res.lyapunov) <= 1e-6 * np.abs(res.lyapunov[:-1]))
    assert m["max_force_sum"] <= 1e-12  # Σ Δρ_i = 0 to rounding
    assert m["lyapunov_final"] < m["lyapunov_initial"]
    # At capacity, not over it; no pair closer than r/10, no estimate swept away (sim.diagnose).
    assert not {"over_capacity", "near_collision", "estimate_drift"} & {w.kind for w in res.warnings}
