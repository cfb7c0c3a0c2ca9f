"""The moving reference: path ``x_o(t)`` (2) and the region's rotation and scaling (33).

Body coordinates of robot i for objective l are

    z_il = A(t) (x_i − x_o(t)) − c_l,     A(t) = R(t)ᵀ / s(t),

with R(t) the region's rotation (angle(t) about the axis) and s(t) its scale.  This is
the paper's ``Δx_Ri = R S Δx_i`` of remark (33) with R = R(t)ᵀ and S = 1/s(t): the
region turns by +angle(t) and grows by s(t) in the world.  Without motion A = I and
z_il = x_i − x_ol, the paper's Δx_il.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import sympy as sp

from .errors import DesignError
from .expr import TIME
from .kinks import almost_everywhere


def _time_function(expr: sp.Expr, field: str) -> sp.Expr:
    if not isinstance(expr, sp.Expr):
        raise DesignError(f"{field}: expected a SymPy expression in t, got {type(expr).__name__}")
    extra = expr.free_symbols - {TIME}
    if extra:
        raise DesignError(f"{field}: expected an expression in t only, got also {', '.join(sorted(map(str, extra)))}")
    return expr


@dataclass(frozen=True)
class Path:
    """Reference path ``x_o(t)``; ẋ_o and ẍ_o are exact derivatives (13)–(15).

    Parameters
    ----------
    coordinates
        One SymPy expression in ``t`` per coordinate.
    """

    coordinates: tuple[sp.Expr, ...]

    def __post_init__(self) -> None:
        coords = tuple(self.coordinates)
        if len(coords) not in (2, 3):
            raise DesignError(f"path.x: expected 2 or 3 expressions, got {len(coords)}")
        object.__setattr__(self, "coordinates", tuple(_time_function(c, f"path.x[{i}]") for i, c in enumerate(coords)))

    @property
    def dimension(self) -> int:
        return len(self.coordinates)

    @property
    def position(self) -> sp.Matrix:
        return sp.Matrix(self.coordinates)

    @property
    def velocity(self) -> sp.Matrix:
        return self.position.diff(TIME)

    @property
    def acceleration(self) -> sp.Matrix:
        """ẍ_o, almost everywhere: a kink of Abs/Max/Min in the path (a jump of its velocity) gives a
        DiracDelta, which is 0 off the kink; a kink inside the run is refused where a scenario is read."""
        return almost_everywhere(self.position.diff(TIME, 2))

    @cached_property
    def _numeric(self):
        return sp.lambdify(TIME, [list(self.position), list(self.velocity), list(self.acceleration)], modules="numpy")

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """x_o(t), ẋ_o(t), ẍ_o(t) as float arrays."""
        return tuple(np.array(v, dtype=float) for v in self._numeric(float(t)))  # type: ignore[return-value]

    @classmethod
    def paper(cls, dimension: int = 2) -> Path:
        """The paper's path (t, 2 sin t) of Section 3 (0 in a third coordinate)."""
        coords = [TIME, 2 * sp.sin(TIME)] + [sp.Integer(0)] * (dimension - 2)
        return cls(tuple(coords))


def time_kinks(exprs: Sequence[sp.Expr], duration: float) -> list[tuple[sp.Expr, float]]:
    """(expression, t) for each t in [0, duration] where one of ``exprs`` of t has a jump in its first
    derivative (Abs(t − 1/2) at 0.5, Max(t, 1) at 1): the zeros of its second derivative's DiracDelta arguments."""
    out = []
    for e in exprs:
        for delta in e.diff(TIME, 2).atoms(sp.DiracDelta):
            try:
                zeros = sp.solveset(delta.args[0], TIME, sp.Interval(0, sp.nsimplify(duration)))
            except (NotImplementedError, ValueError, TypeError):
                continue
            if isinstance(zeros, sp.FiniteSet) and zeros:
                out.append((e, min(float(z) for z in zeros)))
    return out


def _generator(dimension: int, axis: Sequence[float]) -> sp.Matrix:
    """K with R(θ) = exp(θ K): J = [[0, −1], [1, 0]] in 2D, the unit axis' cross-product matrix in 3D."""
    if dimension == 2:
        return sp.Matrix([[0, -1], [1, 0]])
    ax = [float(a) for a in axis]
    norm = math.sqrt(sum(a * a for a in ax))
    if len(ax) != 3 or norm == 0 or not all(math.isfinite(a) for a in ax):
        raise DesignError(f"motion.axis: expected 3 finite numbers, not all zero, got {list(axis)!r}")
    k = sp.Matrix([sp.Rational(repr(a / norm)) for a in ax])
    return sp.Matrix([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])


def _rotation(dimension: int, angle: sp.Expr, axis: Sequence[float]) -> sp.Matrix:
    c, s = sp.cos(angle), sp.sin(angle)
    if dimension == 2:
        return sp.Matrix([[c, -s], [s, c]])
    K = _generator(dimension, axis)
    # Rodrigues' formula.
    return sp.eye(3) + s * K + (1 - c) * K * K


def _as_expr(value: object, field: str) -> sp.Expr:
    if isinstance(value, sp.Expr):
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise DesignError(f"{field}: expected a finite number or a SymPy expression, got {value!r}")
    return sp.Integer(value) if isinstance(value, int) else sp.Rational(repr(value))


#: Times on [0, T] at which :meth:`Motion.grows_over` samples ṡ(t) ≥ 0.
GROWTH_SAMPLES = 10_001


@dataclass(frozen=True)
class Motion:
    """Rotation angle(t) (about ``axis`` in 3D) and scale(t) of the region, remark (33).

    Parameters
    ----------
    dimension
        2 or 3.
    angle, scale
        The rotation angle (radians, counter-clockwise) and the scale s(t) > 0, in ``t``.
    axis
        The rotation axis in 3D.
    feedforward
        Feed the region's material velocity w(x_i, t) forward in the reference velocity,
        ẋ_ri = w(x_i, t) − Δ_i instead of ẋ_o − Δ_i (13) (docs/theory.md §7): a rotating
        region then keeps (29) exactly, a scaling one leaves a pair term.  Default off,
        the paper's (13).
    """

    dimension: int
    angle: sp.Expr = sp.Integer(0)  # noqa: RUF009 (immutable)
    scale: sp.Expr = sp.Integer(1)  # noqa: RUF009 (immutable)
    axis: tuple[float, ...] = (0.0, 0.0, 1.0)
    feedforward: bool = False

    def __post_init__(self) -> None:
        if self.dimension not in (2, 3):
            raise DesignError(f"motion.dimension: expected 2 or 3, got {self.dimension!r}")
        object.__setattr__(self, "angle", _time_function(_as_expr(self.angle, "motion.angle"), "motion.angle"))
        object.__setattr__(self, "scale", _time_function(_as_expr(self.scale, "motion.scale"), "motion.scale"))
        if self.scale.is_number and not self.scale > 0:
            raise DesignError(f"motion.scale: expected a positive scale, got {self.scale}")
        object.__setattr__(self, "axis", tuple(self.axis))
        _rotation(self.dimension, sp.Integer(0), self.axis)
        if not isinstance(self.feedforward, bool):
            raise DesignError(f"motion.feedforward: expected True or False, got {self.feedforward!r}")

    @property
    def is_static(self) -> bool:
        """True when the region neither rotates nor scales (A(t) = I)."""
        return self.angle == 0 and self.scale == 1

    @property
    def rotates(self) -> bool:
        return not self.angle.is_number

    @property
    def scales(self) -> bool:
        return not self.scale.is_number

    @property
    def leaves_pair_term(self) -> bool:
        """Fed forward and scaling: V̇ = (29) + L with L = γ k_p (ṡ/s) Σ_pairs Q′(d) d, the pairs'
        term, ≤ 0 while the region grows (docs/theory.md §7)."""
        return bool(self.feedforward and self.scales)

    def grows_over(self, duration: float) -> bool:
        """Whether the scale never decreases on [0, duration]: ṡ(t) ≥ 0 where SymPy proves it
        (a rate it knows non-negative), else at :data:`GROWTH_SAMPLES` evenly spaced times
        (sampled, not proved; a non-finite rate there is not growth)."""
        rate = self.scale.diff(TIME)
        if rate.is_nonnegative:
            return True
        ts = np.linspace(0.0, float(duration), GROWTH_SAMPLES)
        with np.errstate(all="ignore"):
            values = np.asarray(sp.lambdify(TIME, rate, modules="numpy")(ts), dtype=float) * np.ones_like(ts)
        return bool(np.all(np.isfinite(values)) and np.all(values >= 0))

    @property
    def body_map(self) -> sp.Matrix:
        """A(t) = R(t)ᵀ / s(t), mapping world offsets to body coordinates (33)."""
        if self.is_static:
            return sp.eye(self.dimension)
        return _rotation(self.dimension, self.angle, self.axis).T / self.scale

    @property
    def velocity_gradient(self) -> sp.Matrix:
        """W(t) = Ṙ Rᵀ + (ṡ/s) I, the gradient ∂w/∂x of the material velocity (docs/theory.md §7).

        With R(t) = exp(angle(t) K), Ṙ Rᵀ = angle'(t) K exactly (K = J = [[0, −1], [1, 0]]
        in 2D, the axis' cross-product matrix in 3D): skew, and free of sines and cosines.
        """
        n = self.dimension
        if self.is_static:
            return sp.zeros(n, n)
        return self.angle.diff(TIME) * _generator(n, self.axis) + self.scale.diff(TIME) / self.scale * sp.eye(n)

    def material_velocity(self, path: Path, x: sp.Matrix) -> sp.Matrix:
        """w(x, t) = ẋ_o + W(t)(x − x_o(t)): the world velocity of the body point at x (33).

        Differentiate x = x_o + s R (z + c_l) at fixed z and eliminate z.  Every objective
        is constant along it: ∂f_l/∂t + ∇f_l·w = 0 (docs/theory.md §7).

        Parameters
        ----------
        path
            The reference path x_o(t).
        x
            The world point (a column of symbols or expressions).
        """
        return path.velocity + self.velocity_gradient * (sp.Matrix(x) - path.position)

    @cached_property
    def _numeric_map(self):
        return sp.lambdify(TIME, self.body_map, modules="numpy")

    @cached_property
    def _numeric_gradient(self):
        return sp.lambdify(TIME, self.velocity_gradient, modules="numpy")

    def body_map_at(self, t: float) -> np.ndarray:
        """A(t) as a float array."""
        return np.array(self._numeric_map(float(t)), dtype=float)

    def velocity_gradient_at(self, t: float) -> np.ndarray:
        """W(t) = Ṙ Rᵀ + (ṡ/s) I as a float array."""
        return np.array(self._numeric_gradient(float(t)), dtype=float)
