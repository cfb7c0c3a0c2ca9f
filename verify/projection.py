"""The projected adaptation law's share of V̇, proved on one robot (docs/theory.md, "The projection").

With parameter bounds the law (21) is θ̂̇_k = τ_k (1 − up_k − down_k), τ = −L Yᵀ s, each switch a
product of two steps (``symbolic/derivation.py``).  The law changes the closed loop's field in θ̂_i
alone: the robot's force (1), (20) holds θ̂_i but not θ̂̇_i.  So, by the chain rule,

    V̇(projected) − V̇(τ) = Σ_i Σ_k ∂V/∂θ̂_ik (θ̂̇_ik − τ_ik),

and when θ̂_i enters V (23) only through robot i's share V_i (the pair potential (11) holds no θ̂),

    V̇ − (29) − Π = [V̇(τ) − (29)] + Σ_i [Σ_k ∂V_i/∂θ̂_ik (θ̂̇_ik − τ_ik) − Π_i].

The first bracket is the unprojected law's identity (N = 2, 3 and the every-N structure); the
second is robot i's alone, an identity in its own symbols and the placeholders ρ_i, ρ̇_i of its
neighbours' terms, proved here in every case of its steps (each step an activation, H² = H; the
region's own step H(f) in τ among them).  The identity at N = 3 with the steps as activations
multiplies the cases by 2⁴ per bounded parameter per robot; this split proves the same for every N
at the cost of the unprojected one.
"""

from __future__ import annotations

from dataclasses import replace

import sympy as sp

from .remainder import identity_normal_form, judge_remainder, screen_cases


def _steps(c, expr: sp.Expr | sp.Matrix) -> list[sp.Heaviside]:
    """The projection's "on a bound" steps H(θ̂_k − hi_k), H(lo_k − θ̂_k) in ``expr``."""
    theta_hat = set(c.theta_hat)
    return sorted((h for h in expr.atoms(sp.Heaviside) if h.args[0].free_symbols & theta_hat), key=str)


def unprojected_law(c) -> sp.Matrix:
    """τ = −L Yᵀ s (21): the projected law with every "on a bound" step 0 (the interior of the box)."""
    law = c.layered.theta_hat_dot
    return law.xreplace({h: sp.Integer(0) for h in _steps(c, law)})


def unprojected(c):
    """The design with the law τ and no Π: the first bracket of the split (module docstring)."""
    return replace(c, layered=replace(c.layered, theta_hat_dot=unprojected_law(c), projection=sp.Integer(0)))


def split_applies(c) -> str:
    """Why the split does not apply to the design ("" when it does): the force or the pair potential
    holding the law's steps or θ̂."""
    if _steps(c, c.plant.force):
        return "the robot's force holds a step of the projected law"
    if c.pair.potential.free_symbols & set(c.theta_hat):
        return "the pair potential holds θ̂"
    return ""  # robot i's share V_i is written in robot i's symbols alone


def projection_share(c, values: dict) -> tuple[sp.Expr, list[sp.Symbol]]:
    """Robot i's Σ_k ∂V_i/∂θ̂_k (θ̂̇_k − τ_k) − Π_i, each step of the law an activation symbol ``h{k}``."""
    law, tau = c.layered.theta_hat_dot, unprojected_law(c)
    V = c.layered.V
    share = sum((sp.diff(V, th) * (law[k] - tau[k]) for k, th in enumerate(c.theta_hat)), sp.Integer(0))
    share -= c.layered.projection
    steps = sorted(share.atoms(sp.Heaviside), key=str)
    acts = [sp.Symbol(f"h{k}") for k in range(len(steps))]
    return share.xreplace(dict(zip(steps, acts))).xreplace(values), acts


def prove_projection_share(c, values: dict, rng, points: int) -> tuple[str, str]:
    """(the line said, the verdict: "proved", "non-zero" or "undecided") for robot i's share of the
    projection (module docstring)."""
    share, acts = projection_share(c, values)
    total = 2 ** len(acts)
    screened = screen_cases(share, acts, rng, points, first_nonzero=True)
    shown = [(case, j) for case, j in screened if j.nonzero]
    what = "robot i's Σ_k ∂V_i/∂θ̂_k (θ̂̇_k − τ_k) − Π_i"
    if shown:
        case, j = shown[0]
        label = ",".join(f"{a}={v}" for a, v in zip(acts, case))
        return f"projection: {what} is shown non-zero in case [{label}] of its {len(acts)} steps: {j.describe()}", "non-zero"
    rem = identity_normal_form(share, acts)
    if rem == 0:
        return f"projection: {what} reduces to 0 in all {total} cases of its {len(acts)} steps", "proved"
    j = judge_remainder(rem, rng, points)
    if j.nonzero:
        return f"projection: {what} is shown non-zero: {j.describe()}", "non-zero"
    return f"projection: {what} leaves a remainder the reduction cannot decide: {j.describe()}", "undecided"
