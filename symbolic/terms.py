"""The derived controller of one robot i: its terms, grouped as the paper groups them, and its gains.

A :class:`Controller` (made by :func:`~swarmshape.symbolic.derivation.derive`) holds
:class:`RegionTerms` (2), (4)–(7), :class:`LayeredTerms` (13)–(29), :class:`PlantTerms` (1)
and :class:`PairTerms` (8)–(12), written in symbols; :class:`Gains` are the numbers for
its gain symbols (:meth:`Controller.values`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import sympy as sp

from .bounds import Bounds
from .errors import DesignError, positive_number
from .model import RobotModel
from .motion import Motion, Path
from .region import Region

Layer = tuple[str, sp.Matrix | None, sp.Expr | sp.Matrix]
"""One layer of (7)–(29): its name, the placeholder symbols later layers use for it (or
None), and its definition in the inputs and the placeholders of earlier layers."""


@dataclass(frozen=True)
class Gains:
    """Numeric gains of (4), (11), (13) and (20)–(21), docs/theory.md §9.

    ``Ks`` and ``L`` are diagonals (one value per coordinate / parameter); ``alpha``
    is one value per robot or a single value for all; a single number stands for one
    value.  The defaults are the paper's gains for the circle (``Gains(alpha=50)`` changes
    one of them).
    """

    Ks: tuple[float, ...] = (30.0,)
    kp: float = 1.0
    kij: float = 1.0
    gamma: float = 150.0
    alpha: tuple[float, ...] = (70.0,)
    L: tuple[float, ...] = (0.05,)
    r: float = 0.3
    rN: float = 0.6

    def __post_init__(self) -> None:
        for name in ("Ks", "alpha", "L"):
            given = getattr(self, name)
            try:
                vals = (given,) if isinstance(given, (int, float)) and not isinstance(given, bool) else tuple(given)
            except TypeError:
                raise DesignError(f"controller.{name}: expected a number or a list of numbers, got {given!r}") from None
            if not vals:
                raise DesignError(f"controller.{name}: expected at least one value, got none")
            for v in vals:
                _check_positive(v, f"controller.{name}")
            object.__setattr__(self, name, tuple(float(v) for v in vals))
        for name in ("kp", "kij", "gamma", "r", "rN"):
            object.__setattr__(self, name, _check_positive(getattr(self, name), f"controller.{name}"))
        if self.rN <= self.r:
            raise DesignError(f"controller.rN: expected a number > controller.r = {self.r}, got {self.rN}")


def _check_positive(v: object, field: str) -> float:
    return positive_number(v, field, DesignError)


@dataclass(frozen=True, kw_only=True)
class RegionTerms:
    """Robot i's region terms (2), (4)–(7), in ``(t, x_i, ẋ_i)``.

    Attributes
    ----------
    body
        ``z_il = A(t)(x_i − x_o(t)) − c_l``, one per objective: the body coordinates of
        remark (33) in which f_l is written.
    f
        The objective values f_l(z_il), l = 1..M (2): ≤ 0 inside.
    grad_f
        ``(∂f_l/∂x_i)ᵀ``, one column per objective.
    potential
        P_Gi = Σ_l P_l(max(0, f_l)) (4)–(5); the paper's P_l(f) = (k_l/2) f².
    xi
        Δξ_i = Σ_l P_l′(max(0, f_l)) (∂f_l/∂x_i)ᵀ (6)–(7); the paper's k_l max(0, f_l) ∇f_l.
    xi_dot
        dΔξ_i/dt along the motion, with ḟ_l = ∂f_l/∂t + ∇f_l·ẋ_i; enters Δ̇_i (15).
    objective_potentials
        P_l(f) for f > 0, one per objective, in :data:`~swarmshape.symbolic.potentials.F`
        and the controller's k_l.
    """

    body: tuple[sp.Matrix, ...]
    f: sp.Matrix
    grad_f: tuple[sp.Matrix, ...]
    potential: sp.Expr
    xi: sp.Matrix
    xi_dot: sp.Matrix
    objective_potentials: tuple[sp.Expr, ...]


@dataclass(frozen=True, kw_only=True)
class PairTerms:
    """Per-pair terms (8)–(12) for the ordered pair (i, j), in ``(x_i, x_j, ẋ_i, ẋ_j)``.

    Attributes
    ----------
    xi, xj, vi, vj
        The pair's inputs x_i, x_j, ẋ_i, ẋ_j (symbols).
    g
        g_ij = r² − ‖Δx_ij‖² (8).
    grad_g
        (∂g_ij/∂Δx_ij)ᵀ = −2 Δx_ij.
    force
        k_ij max(0, g_ij) (∂g_ij/∂Δx_ij)ᵀ: robot j's contribution to Δρ_i (12).
    force_dot
        Its time derivative along the motion; robot j's contribution to Δρ̇_i.
    potential
        (k_ij/2) max(0, g_ij)²: one summand of Q_Li (11); with another pair potential Q,
        H(g_ij) Q(‖Δx_ij‖).
    distance_potential
        Q(d) for 0 < d < r, in :data:`~swarmshape.symbolic.potentials.D` and the symbols
        ``r``, ``k_ij``; the paper's (k_ij/2)(r² − d²)².
    unbounded_at_zero
        Whether Q(d) → ∞ as d → 0⁺ (two robots can then never meet).
    potential_name
        ``"paper"``, ``"barrier"`` or ``"expression"``.
    """

    xi: sp.Matrix
    xj: sp.Matrix
    vi: sp.Matrix
    vj: sp.Matrix
    g: sp.Expr
    grad_g: sp.Matrix
    force: sp.Matrix
    force_dot: sp.Matrix
    potential: sp.Expr
    distance_potential: sp.Expr
    unbounded_at_zero: bool
    potential_name: str = "paper"

    @property
    def inputs(self) -> tuple[sp.Symbol, ...]:
        return tuple(self.xi) + tuple(self.xj) + tuple(self.vi) + tuple(self.vj)


@dataclass(frozen=True, kw_only=True)
class LayeredTerms:
    """Robot i's terms (13)–(29), written explicitly in ``(t, x_i, ẋ_i, θ̂_i, Δρ_i, Δρ̇_i)``.

    The paper defines them layer by layer, each in the symbols of the layers before it;
    :attr:`definitions` keeps those forms (:mod:`symbolic.display` prints them), the
    other attributes are the explicit forms obtained by back-substitution.

    Attributes
    ----------
    Delta
        Δ_i = α_i Δξ_i + γ Δρ_i (13).
    Delta_dot
        Δ̇_i = α_i Δξ̇_i + γ Δρ̇_i (15).
    xr_dot
        ẋ_ri = ẋ_o − Δ_i (13); with feedforward of the region's motion w(x_i, t) − Δ_i.
    xr_ddot
        ẍ_ri = ẍ_o − Δ̇_i (15); with feedforward ẇ − Δ̇_i.
    s
        s_i = ẋ_i − ẋ_ri (16).
    Y
        The regressor Y_i(x_i, ẋ_i, ẋ_ri, ẍ_ri) (19).
    u
        The control law u_i = −K_s s_i − k_p Δ_i + Y_i θ̂_i (20).
    theta_hat_dot
        The adaptation law θ̂̇_i = −L Y_iᵀ s_i (21); with parameter bounds its projection
        onto the box (:func:`_adaptive_law_layers`).
    V
        Robot i's share of V (23), without the pair potential:
        ½ s_iᵀ M s_i + ½ Δθ_iᵀ L⁻¹ Δθ_i + α_i k_p P_Gi.
    Vdot
        Robot i's share of the closed form (29): −s_iᵀ K_s s_i − s_iᵀ D s_i − k_p Δ_iᵀ Δ_i.
    projection
        Robot i's share of Π = −(θ_i − θ̂_i)ᵀ L⁻¹ (θ̂̇_i − τ_i), τ_i = −L Y_iᵀ s_i: what the
        projection adds to V̇, V̇ = (29) + Π (0 without bounds; ≤ 0 when every true θ_k lies
        in its bounds).
    definitions
        ``(name, placeholder symbols or None, definition in earlier layers)`` per layer,
        from Δξ (7) to V̇ (29).
    """

    Delta: sp.Matrix
    Delta_dot: sp.Matrix
    xr_dot: sp.Matrix
    xr_ddot: sp.Matrix
    s: sp.Matrix
    Y: sp.Matrix
    u: sp.Matrix
    theta_hat_dot: sp.Matrix
    V: sp.Expr
    Vdot: sp.Expr
    projection: sp.Expr = sp.S.Zero
    definitions: tuple[Layer, ...] = field(repr=False)


@dataclass(frozen=True, kw_only=True)
class PlantTerms:
    """Robot i's true dynamics (1), with the true parameters θ_i: ``M ẍ_i = force``.

    Attributes
    ----------
    M
        M(x_i; θ_i).
    force
        u_i − C(x_i, ẋ_i; θ_i) ẋ_i − D(θ_i) ẋ_i − g(x_i; θ_i), with u_i the law (20).
    """

    M: sp.Matrix
    force: sp.Matrix


@dataclass(frozen=True, kw_only=True)
class Controller:
    """Every derived term of the region-based shape controller for one robot i.

    The design inputs and the symbols the terms are written in come first; the derived
    terms are grouped in :attr:`regional` (2), (4)–(7), :attr:`layered` (13)–(29),
    :attr:`plant` (1) and :attr:`pair` (8)–(12).  See :func:`derive`.

    Attributes
    ----------
    region, path, motion, model
        The design: objectives (2), x_o(t), remark (33) and the robot model (1).
    t, x, v, theta_hat, rho, rho_dot
        Inputs of the per-robot terms: t, x_i, ẋ_i, θ̂_i, Δρ_i, Δρ̇_i.
    alpha, theta
        Per-robot parameters α_i and θ_i (may differ between robots).
    Ks, kp, gamma, L, k, r, kij
        Design-wide gains of (4), (11), (13), (20)–(21) (symbols): the diagonals of K_s
        and L, k_p, γ, the objectives' weights k_l, the minimum distance r and k_ij.
    bounds
        ``{parameter name: (lo, hi)}`` of the projected adaptation law (21); empty for the
        paper's law.
    """

    region: Region
    path: Path
    motion: Motion
    model: RobotModel
    t: sp.Symbol
    x: sp.Matrix
    v: sp.Matrix
    theta_hat: sp.Matrix
    rho: sp.Matrix
    rho_dot: sp.Matrix
    alpha: sp.Symbol
    theta: sp.Matrix
    Ks: sp.Matrix
    kp: sp.Symbol
    gamma: sp.Symbol
    L: sp.Matrix
    k: sp.Matrix
    r: sp.Symbol
    kij: sp.Symbol
    regional: RegionTerms
    layered: LayeredTerms
    plant: PlantTerms
    pair: PairTerms = field(repr=False)
    bounds: Bounds = field(default_factory=dict)

    @property
    def dimension(self) -> int:
        return self.region.dimension

    @property
    def inputs(self) -> tuple[sp.Symbol, ...]:
        """Per-robot inputs (t, x_i, ẋ_i, θ̂_i, Δρ_i, Δρ̇_i), in that order."""
        return (self.t, *self.x, *self.v, *self.theta_hat, *self.rho, *self.rho_dot)

    @property
    def robot_parameters(self) -> tuple[sp.Symbol, ...]:
        """Per-robot parameters (α_i, θ_i): may differ between robots."""
        return (self.alpha, *self.theta)

    @property
    def gain_symbols(self) -> tuple[sp.Symbol, ...]:
        """Design-wide gains, in the order of :meth:`values`."""
        return (*self.Ks, self.kp, self.gamma, *self.L, *self.k, self.r, self.kij)

    def values(self, gains: Gains) -> dict[sp.Symbol, float]:
        """Numbers for :attr:`gain_symbols` from ``gains`` and the region's weights."""
        n, p = self.dimension, len(self.model.parameters)
        Ks = _broadcast(gains.Ks, n, "controller.Ks")
        L = _broadcast(gains.L, p, "controller.L")
        nums = [*Ks, gains.kp, gains.gamma, *L, *(o.k for o in self.region.objectives), gains.r, gains.kij]
        return dict(zip(self.gain_symbols, nums))

    def rates_along_the_path(self) -> list[sp.Expr]:
        """∂f_l/∂t + ∇f_l·ẋ_o for each objective: how fast f_l changes at a point carried by the path.

        Without feedforward it multiplies the left-over term of a moving region,
        V̇ = (29) + Σ_i α_i k_p Σ_l k_l max(0, f_l)(∂f_l/∂t + ∇f_l·ẋ_o) (docs/theory.md §7):
        0 for a pure translation, and for a rotation about a centre the region is symmetric
        about (a circle turning about its centre).
        """
        return [sp.diff(f, self.t) + (g.T * self.path.velocity)[0] for f, g in zip(self.regional.f, self.regional.grad_f)]

    @cached_property  # asked by a run's warnings, its certificate and its figure
    def rotation_leaves_nothing(self) -> bool:
        """Whether every :meth:`rates_along_the_path` is 0: false at once where one is not at one
        of 8 random (t, x) (relative 1e-9), else SymPy's ``simplify`` must prove each 0."""
        rates = self.rates_along_the_path()
        args = [self.t, *self.x]
        rng = np.random.default_rng(0)
        try:
            pairs = [
                (sp.lambdify(args, r, modules="numpy"), sp.lambdify(args, f, modules="numpy"))
                for r, f in zip(rates, self.regional.f)
            ]
            with np.errstate(all="ignore"):
                for point in rng.uniform(-2.0, 2.0, size=(8, len(args))):
                    for rate, f in pairs:
                        v = float(rate(*point))
                        if np.isfinite(v) and abs(v) > 1e-9 * (1.0 + abs(float(f(*point)))):
                            return False
        except (NameError, TypeError, ValueError, ArithmeticError):  # not evaluable here: not shown to vanish
            return False
        return all(sp.simplify(r) == 0 for r in rates)

    def _repr_latex_(self) -> str:
        """LaTeX for a notebook (:func:`~swarmshape.symbolic.latex.controller_latex`)."""
        from .latex import controller_latex

        return controller_latex(self)


def _broadcast(vals: Sequence[float], n: int, field: str) -> tuple[float, ...]:
    vals = tuple(vals)
    if len(vals) == 1:
        return vals * n
    if len(vals) != n:
        raise DesignError(f"{field}: expected 1 or {n} values, got {len(vals)}")
    return vals
