"""Why a zero remainder of V̇ − (29) at N = 3 robots is a zero remainder for every N.

``symbolic_vdot_identity`` proves V̇ − (29) ≡ 0 for N = 2 and N = 3 symbolic robots in every
activation case.  :func:`structure` checks, on the design's own per-robot and per-pair terms,
what makes N = 3 enough (docs/theory.md §6, "Every N"):

1. robot i's terms (V_i, the closed loop, θ̂̇_i, its share of (29) and Π) are written in robot
   i's inputs ``(t, x_i, ẋ_i, θ̂_i, Δρ_i, Δρ̇_i)``, its parameters and the design's gains only,
   and the pair terms (g_ij, Δρ_ij, its rate, Q_ij) in ``(x_i, x_j, ẋ_i, ẋ_j)`` and the gains
   only: nothing else couples robots;
2. robot i's remainder W_i, V̇_i − (29)_i with Δρ_i, Δρ̇_i and the true dΔρ_i/dt as free
   symbols (:func:`robot_remainder`), is a polynomial of degree ≤ 2 in them: its third
   derivative along a ray through 0, d³/dλ³ W_i(…, λΔρ_i, λΔρ̇_i, λσ_i), vanishes.

Then V̇ − (29) over N robots is Σ_i A(i) + Σ_{i≠j} B(i, j) + Σ_{i,j,k distinct} C(i, j, k), the
same A, B, C for every index, and each sum over a sub-swarm of at most three robots is what the
N = 3 proof proves zero.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import sympy as sp

from ..symbolic import Controller
from .remainder import identity_normal_form, judge_remainder, shorten_expression

#: Robot i's terms the N-robot remainder is assembled from, by name as a message says them.
ROBOT_TERMS = (
    ("V_i (23)", lambda c: c.layered.V),
    ("the closed loop's force (1), (20)", lambda c: c.plant.force),
    ("M_i (1)", lambda c: c.plant.M),
    ("θ̂̇_i (21)", lambda c: c.layered.theta_hat_dot),
    ("(29)_i", lambda c: c.layered.Vdot),
    ("Π_i", lambda c: c.layered.projection),
)
#: The pair (i, j)'s terms, by name.
PAIR_TERMS = (
    ("g_ij (8)", lambda p: p.g),
    ("Δρ_ij (12)", lambda p: p.force),
    ("dΔρ_ij/dt", lambda p: p.force_dot),
    ("Q_ij (11)", lambda p: p.potential),
)


@dataclass(frozen=True)
class Structure:
    """What :func:`structure` established.

    Attributes
    ----------
    holds
        Both conditions hold: a zero remainder at N = 3 in every case is one for every N.
    reason
        Why not, naming the term (empty when it holds).
    degree
        The degree of robot i's remainder in (Δρ_i, Δρ̇_i, σ_i) (``math.inf`` when it is not a
        polynomial in them; ``None`` when the symbols already fail).
    remainder
        Robot i's remainder W_i (:func:`robot_remainder`), its steps in Δρ_i, Δρ̇_i as symbols.
    sigma
        The symbols σ_i standing for the true dΔρ_i/dt in it.
    steps
        ``{symbol: Heaviside(u)}``: each step of robot i's terms whose u depends on Δρ_i or
        Δρ̇_i (the projection's H(τ_k)), a 0/1 symbol of robot i's as the prover's atoms are.
    """

    holds: bool
    reason: str
    degree: float | None
    remainder: sp.Expr | None = None
    sigma: sp.Matrix | None = None
    steps: dict[sp.Symbol, sp.Expr] = field(default_factory=dict)

    def describe(self) -> str:
        """The structure in words, for a check's detail."""
        if self.holds:
            steps = (
                f", its {len(self.steps)} steps in Δρ̇_i taken as robot i's 0/1 symbols, as the prover's atoms"
                if self.steps
                else ""
            )
            return (
                f"robot i's V̇ − (29) is of degree {int(self.degree)} in Δρ_i, Δρ̇_i{steps} (its third derivative is 0) "
                "and every term is in one robot's or one pair's symbols: V̇ − (29) is a sum of terms over at most "
                "three robots, each of which the N = 3 proof shows zero in every activation case (docs/theory.md §6)"
            )
        return self.reason


def _names(symbols) -> str:
    return ", ".join(sorted(str(s) for s in symbols))


def foreign_symbols(c: Controller) -> str:
    """The first term of ``c`` with a symbol that is neither its robot's (or pair's) nor a gain, in words; '' when none."""
    gains = {*c.gain_symbols, c.t}
    robot = {*c.inputs, *c.robot_parameters, *gains}
    for name, get in ROBOT_TERMS:
        extra = sp.sympify(get(c)).free_symbols - robot
        if extra:
            return (
                f"robot i's {name} has {_names(extra)}, none of robot i's inputs (t, x_i, ẋ_i, θ̂_i, Δρ_i, Δρ̇_i), "
                "parameters (α_i, θ_i) or the gains: it couples robot i to what the N = 3 proof does not see"
            )
    p = c.pair
    pair = {*p.inputs, *gains}
    for name, get in PAIR_TERMS:
        extra = sp.sympify(get(p)).free_symbols - pair
        if extra:
            return (
                f"the pair term {name} has {_names(extra)}, neither robot i's nor robot j's (x_i, x_j, ẋ_i, ẋ_j) nor a gain: "
                "it couples more than the pair's two robots"
            )
    return ""


def robot_remainder(c: Controller) -> tuple[sp.Expr, sp.Matrix]:
    """Robot i's share of V̇ − (29) − Π, with Δρ_i, Δρ̇_i and the true dΔρ_i/dt free.

    W_i = ∂V_i/∂t + ∂V_i/∂x_i ẋ_i + ∂V_i/∂ẋ_i M⁻¹ (force) + ∂V_i/∂θ̂_i θ̂̇_i + ∂V_i/∂Δρ_i σ_i
    − (29)_i − Π_i, with σ_i a symbol for the true dΔρ_i/dt (so that nothing is assumed of the
    design's Δρ̇_i).  The N-robot V̇ − (29) − Π is Σ_i W_i at Δρ_i = Σ_j Δρ_ij,
    Δρ̇_i = Σ_j dΔρ_ij/dt (the design's), σ_i = Σ_j d/dt Δρ_ij (the true), plus
    γ k_p Σ_{i<j} dQ_ij/dt (less L of a scaling region fed forward, also over pairs).

    Returns
    -------
    (sympy.Expr, sympy.Matrix)
        W_i and the symbols σ_i.
    """
    sigma = sp.Matrix([sp.Symbol(f"sigma_i{k + 1}", real=True) for k in range(c.dimension)])
    V = c.layered.V
    acc = c.plant.M.LUsolve(c.plant.force)
    W = sp.diff(V, c.t)
    for z, rate in (*zip(c.x, c.v), *zip(c.v, acc), *zip(c.theta_hat, c.layered.theta_hat_dot), *zip(c.rho, sigma)):
        W += sp.diff(V, z) * rate
    return W - c.layered.Vdot - c.layered.projection, sigma


def _steps_in(expr: sp.Expr, z: set[sp.Symbol]) -> dict[sp.Expr, sp.Symbol]:
    """Each Heaviside(u) of ``expr`` whose u depends on ``z``, to a fresh symbol."""
    found = [h for h in expr.atoms(sp.Heaviside) if h.args[0].free_symbols & z]
    return {h: sp.Symbol(f"h_i{k + 1}") for k, h in enumerate(sorted(found, key=sp.default_sort_key))}


def polynomial_degree(expr: sp.Expr, z: set[sp.Symbol], memo: dict | None = None) -> tuple[float, sp.Expr | None]:
    """An upper bound of ``expr``'s degree in the symbols ``z``, read off its tree, and a node that is not polynomial in them.

    Sums take the largest of their terms' degrees, products the sum, integer powers the
    multiple; a node free of ``z`` is of degree 0.  Any other node that depends on ``z`` (a
    function of it, a negative or fractional power) is of degree ``math.inf`` and returned.
    A bound of at most 2 proves that every third derivative in ``z`` vanishes.
    """
    memo = {} if memo is None else memo
    if expr in memo:
        return memo[expr]
    if not expr.free_symbols & z:
        out = (0, None)
    elif expr in z:
        out = (1, None)
    elif expr.is_Add or expr.is_Mul:
        parts = [polynomial_degree(a, z, memo) for a in expr.args]
        bad = next((node for _, node in parts if node is not None), None)
        degrees = [d for d, _ in parts]
        out = (max(degrees) if expr.is_Add else sum(degrees), bad)
    elif expr.is_Pow and expr.exp.is_Integer and expr.exp >= 0:
        d, bad = polynomial_degree(expr.base, z, memo)
        out = (d * int(expr.exp), bad)
    else:
        out = (math.inf, expr)
    memo[expr] = out
    return out


def _term_degree(term: sp.Expr | sp.Matrix, z: set[sp.Symbol]) -> float:
    """The largest :func:`polynomial_degree` of a term's entries, its steps in ``z`` taken as symbols."""
    entries = list(term) if isinstance(term, sp.MatrixBase) else [sp.sympify(term)]
    return max(polynomial_degree(e.xreplace(_steps_in(e, z)), z)[0] for e in entries)


def structure(c: Controller) -> Structure:
    """Check that V̇ − (29) of ``c`` over any N robots is a sum of terms over at most three robots.

    Parameters
    ----------
    c
        The design.

    Returns
    -------
    Structure
        ``holds`` when every term is in its robot's or its pair's symbols
        (:func:`foreign_symbols`) and robot i's remainder (:func:`robot_remainder`) is of
        degree ≤ 2 in Δρ_i, Δρ̇_i and σ_i, proved by d³/dλ³ W_i(…, λΔρ_i, λΔρ̇_i, λσ_i) = 0;
        otherwise ``reason`` names the term that couples more robots, or is of higher degree.
    """
    foreign = foreign_symbols(c)
    if foreign:
        return Structure(False, foreign, None)
    try:
        W, sigma = robot_remainder(c)
    except (ArithmeticError, ValueError, TypeError, NotImplementedError) as e:  # M⁻¹ not formed symbolically
        return Structure(False, f"robot i's V̇ − (29) could not be formed symbolically ({type(e).__name__}: {e})", None)
    z = {*c.rho, *c.rho_dot, *sigma}
    steps = _steps_in(W, z)
    W = W.xreplace(steps)
    degree, bad = polynomial_degree(W, z)
    named = {v: k for k, v in steps.items()}
    if bad is not None:
        return Structure(
            False,
            f"robot i's V̇ − (29) is not a polynomial in Δρ_i, Δρ̇_i: it has {shorten_expression(sp.sstr(bad), 80)}, so Δρ_i = Σ_j Δρ_ij "
            "couples every neighbour of robot i",
            math.inf,
            W,
            sigma,
            named,
        )
    lam = sp.Symbol("lambda")
    third = sp.diff(W.xreplace({s: lam * s for s in z}), lam, 3)
    if third != 0:
        third = identity_normal_form(third, [*steps.values()])  # its steps 0/1, sin² + cos² = 1
    if third != 0:
        degree = 3 + max(float(t.as_coeff_exponent(lam)[1]) for t in sp.Add.make_args(sp.expand(third)))
        shown = judge_remainder(third, np.random.default_rng(0)).nonzero
        worst = max(((name, _term_degree(get(c), {*c.rho, *c.rho_dot})) for name, get in ROBOT_TERMS), key=lambda item: item[1])
        return Structure(
            False,
            f"robot i's V̇ − (29) is of degree {degree:g} in Δρ_i, Δρ̇_i and dΔρ_i/dt (its third derivative is "
            f"{'not 0' if shown else 'not shown to be 0'}; "
            f"{worst[0]} is of degree {worst[1]:g} in them): a product of three pair terms Δρ_ij Δρ_ik Δρ_il "
            "couples four robots, which N = 3 does not see",
            degree,
            W,
            sigma,
            named,
        )
    return Structure(True, "", min(degree, 2), W, sigma, named)
