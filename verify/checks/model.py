"""The model checks: the regressor identity (19), Ṁ − 2C skew-symmetric, and the premises of Section 1."""

from __future__ import annotations

import math

import numpy as np
import sympy as sp
from swarmshape.symbolic.model import definiteness, reference_symbols

from ..verdict import Verdict
from .registry import ROUNDING_TOL, Check, Context, check, run_duration, seeded_rng


@check("regressor_identity")
def regressor_identity(ctx: Context) -> Check:
    """Y θ = M ẍ_r + C ẋ_r + D ẋ_r + g (19), symbolically and at random points."""
    m = ctx.controller.model
    n = m.dimension
    w, a = (sp.Matrix(s) for s in reference_symbols(n))
    diff = m.regressor * sp.Matrix(m.parameters) - (m.M * a + m.C * w + m.D * w + m.g)
    symbolic_zero = sp.simplify(diff) == sp.zeros(n, 1)
    x, v = m.state_symbols
    args = [*x, *v, *w, *a, *m.parameters]
    fn = sp.lambdify(args, diff, modules="numpy")
    rng = seeded_rng(ctx, 1)
    worst = 0.0
    for _ in range(50):
        pt = rng.uniform(-3, 3, size=len(args))
        worst = max(worst, float(np.max(np.abs(np.asarray(fn(*pt), dtype=float)))))
    ok = symbolic_zero and worst <= 1e-9
    detail = (
        "symbolically zero; " if symbolic_zero else f"symbolic remainder {list(sp.simplify(diff))}; "
    ) + f"max |Yθ − (Mẍ_r + Cẋ_r + Dẋ_r + g)| = {worst:.2e} at 50 random points"
    return Check("regressor_identity", Verdict.PASSED if ok else Verdict.FAILED, worst, 1e-9, detail)


@check("skew_symmetry")
def skew_symmetry(ctx: Context) -> Check:
    """Ṁ − 2C skew-symmetric (Section 1): proved symbolically, or checked numerically."""
    prop = {p.name: p for p in ctx.controller.model.properties(samples=30, seed=ctx.seed)}["Mdot - 2C skew-symmetric"]
    status = {"proved": Verdict.PASSED, "numeric": Verdict.PASSED, "failed": Verdict.FAILED}[prop.status]
    how = {
        "proved": "proved symbolically",
        "numeric": "symbolic simplification inconclusive; holds numerically",
        "failed": "fails",
    }[prop.status]
    return Check("skew_symmetry", status, None, 1e-10, f"{how}: {prop.detail}")


def sampled_horizon(ctx: Context) -> float:
    """The times t in [0, horizon] at which :func:`_sampled_eigenvalue` samples: 10 s, or the
    run's duration when it is longer (a D that turns indefinite where the path reaches at
    t = 14 s of a 20 s run is then sampled there)."""
    return max(10.0, run_duration(ctx))


def _sampled_eigenvalue(ctx: Context, mat: sp.Matrix, samples: int = 200) -> tuple[float, list[float]]:
    """The smallest eigenvalue of the symmetric part of ``mat`` (θ substituted) over the region's box, and where.

    Positions drawn uniformly in the box of twice the region's extent about its interior
    point, mapped to the world frame at times t in [0, :func:`sampled_horizon`] along the
    path and motion (33).
    """
    c = ctx.controller
    x, _ = c.model.state_symbols
    fn = sp.lambdify(x, (mat + mat.T) / 2, modules="numpy")
    geo, rng = ctx.geometry, seeded_rng(ctx, 4)
    worst, where = math.inf, []
    horizon = sampled_horizon(ctx)
    for _ in range(samples):
        t = float(rng.uniform(0, horizon))
        z = geo.interior_point + rng.uniform(-2, 2, size=c.dimension) * geo.bounding_radius
        X = c.path.at(t)[0] + np.linalg.solve(c.motion.body_map_at(t), z)
        low = float(np.min(np.linalg.eigvalsh(np.asarray(fn(*X), dtype=float))))
        if low < worst:
            worst, where = low, (np.round(X, 4) + 0.0).tolist()
    return worst, where


@check("model_structure")
def model_structure(ctx: Context) -> Check:
    """The model premises of Section 1: M symmetric, M positive definite, D positive semidefinite, g of the dimension.

    M and D are taken at the true parameters θ; definiteness is proved by Sylvester's
    criterion where SymPy can (:func:`~swarmshape.symbolic.model.definiteness`), else sampled over the region's box
    (:func:`_sampled_eigenvalue`) and said so.  ``failed`` names each premise that does not
    hold; the value is how many fail.
    """
    m = ctx.controller.model
    n = m.dimension
    true = dict(zip(m.parameters, (sp.nsimplify(v, rational=True) for v in m.true_values)))
    x, _ = m.state_symbols
    lines, failed = [], []
    asym = sp.simplify(m.M - m.M.T)
    symmetric = asym == sp.zeros(n, n)
    if symmetric:
        lines.append("M symmetric: proved (M − Mᵀ simplifies to 0)")
    else:
        failed.append("M symmetric")
        lines.append(f"M symmetric: FAILED, M − Mᵀ = {asym.tolist()} (the paper's M is an inertia matrix, symmetric)")
    for key, strict, what in (("M", True, "positive definite"), ("D", False, "positive semidefinite")):
        mat = sp.Matrix(getattr(m, key)).xreplace(true)
        sym = "" if symmetric and key == "M" else " (its symmetric part)"
        holds, how = definiteness(mat, strict)
        how += ", proved" if holds else ""
        if holds is None:
            low, where = _sampled_eigenvalue(ctx, mat)
            holds = low > 0 if strict else low >= -ROUNDING_TOL
            how = (
                f"not proved by SymPy; sampled at 200 positions over twice the region's box along the path for t in "
                f"[0, {sampled_horizon(ctx):g}] s: smallest eigenvalue "
                f"{low:.4g}" + ("" if holds else f" at x = {where}")
            )
        if not holds:
            failed.append(f"{key} {what}")
        lines.append(f"{key} {what}{sym} at the true parameters: {'holds' if holds else 'FAILED'}, {how}")
    g_syms = m.g.free_symbols - set(x) - set(m.parameters)
    g_ok = m.g.shape == (n, 1) and not g_syms and n == ctx.controller.dimension
    if not g_ok:
        failed.append("g of the dimension")
    lines.append(
        f"g: {m.g.shape[0]}×{m.g.shape[1]} in x_i and θ for a {n}D model of a {ctx.controller.dimension}D design"
        + (
            ""
            if g_ok
            else f" (FAILED: expected {ctx.controller.dimension}×1 in x_i and θ{f', got {sorted(map(str, g_syms))}' if g_syms else ''})"
        )
    )
    status = Verdict.FAILED if failed else Verdict.PASSED
    head = f"fails: {', '.join(failed)}; " if failed else ""
    return Check("model_structure", status, float(len(failed)), 0.0, head + "; ".join(lines))
