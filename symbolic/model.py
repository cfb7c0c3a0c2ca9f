"""Robot models (1): ``M(x) ẍ + C(x, ẋ) ẋ + D(x) ẋ + g(x) = u`` with parameters θ.

The regressor (19) is extracted automatically as the Jacobian of
``M ẍ_r + C ẋ_r + D ẋ_r + g`` with respect to θ; a model that is not linear in θ is
refused with the offending term.  The structural premises (M symmetric, Ṁ − 2C
skew-symmetric, M positive definite, D positive semidefinite) are checked and reported
by :meth:`RobotModel.properties`: proved symbolically where SymPy can (:func:`definiteness`,
Sylvester's criterion), otherwise checked at random points and reported as such, never assumed.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import sympy as sp

from .errors import ModelError


def robot_symbols(dimension: int, who: str = "i") -> tuple[tuple[sp.Symbol, ...], tuple[sp.Symbol, ...]]:
    """Position ``x_i`` and velocity ``ẋ_i`` symbols of one robot (world frame)."""
    x = tuple(sp.Symbol(f"x_{who}{k + 1}", real=True) for k in range(dimension))
    v = tuple(sp.Symbol(f"xdot_{who}{k + 1}", real=True) for k in range(dimension))
    return x, v


def reference_symbols(dimension: int) -> tuple[tuple[sp.Symbol, ...], tuple[sp.Symbol, ...]]:
    """Placeholders for ẋ_ri and ẍ_ri in the regressor (19)."""
    w = tuple(sp.Symbol(f"xdot_r{k + 1}", real=True) for k in range(dimension))
    a = tuple(sp.Symbol(f"xddot_r{k + 1}", real=True) for k in range(dimension))
    return w, a


def christoffel(M: sp.Matrix, x: Sequence[sp.Symbol], v: Sequence[sp.Symbol]) -> sp.Matrix:
    """C(x, ẋ) from M(x) by Christoffel symbols of the first kind.

    ``C_kj = Σ_l ½ (∂M_kj/∂x_l + ∂M_kl/∂x_j − ∂M_lj/∂x_k) ẋ_l`` makes Ṁ − 2C
    skew-symmetric for every symmetric M(x).
    """
    n = len(x)
    return sp.Matrix(
        n,
        n,
        lambda k, j: sum(
            (sp.Rational(1, 2) * (M[k, j].diff(x[l]) + M[k, l].diff(x[j]) - M[l, j].diff(x[k])) * v[l] for l in range(n)),
            sp.Integer(0),
        ),
    )


@dataclass(frozen=True)
class Property:
    """One structural property of a model and how it was established."""

    name: str
    status: str  # "proved", "numeric", "failed"
    detail: str


@dataclass(frozen=True)
class RobotModel:
    """A fully actuated robot model (1), linear in its parameters θ (19).

    Parameters
    ----------
    name
        Model name.
    dimension
        2 or 3.
    parameters
        The symbols θ, in order.
    true_values
        The plant's true θ (used by the simulator and in V (23) through Δθ).
    M, C, D, g
        Matrices in :func:`robot_symbols` (``x_i``, ``ẋ_i``) and θ.  M, D and g may not
        depend on the velocity.
    """

    name: str
    dimension: int
    parameters: tuple[sp.Symbol, ...]
    true_values: tuple[float, ...]
    M: sp.ImmutableMatrix
    C: sp.ImmutableMatrix
    D: sp.ImmutableMatrix
    g: sp.ImmutableMatrix

    def __post_init__(self) -> None:
        n = self.dimension
        if n not in (2, 3):
            raise ModelError(f"model.dimension: expected 2 or 3, got {n!r}")
        params = tuple(self.parameters)
        if not params:
            raise ModelError("model.parameters: expected at least one parameter, got none")
        if len(set(params)) != len(params):
            raise ModelError(f"model.parameters: expected distinct names, got {[str(p) for p in params]}")
        values = tuple(self.true_values)
        if len(values) != len(params):
            raise ModelError(f"model.true_values: expected {len(params)} numbers, got {len(values)}")
        for p, val in zip(params, values):
            if isinstance(val, bool) or not isinstance(val, (int, float)) or not math.isfinite(val):
                raise ModelError(f"model.parameters.{p}: expected a finite number, got {val!r}")
        object.__setattr__(self, "parameters", params)
        object.__setattr__(self, "true_values", tuple(float(v) for v in values))
        x, v = robot_symbols(n)
        allowed = set(x) | set(v) | set(params)
        for key, shape in (("M", (n, n)), ("C", (n, n)), ("D", (n, n)), ("g", (n, 1))):
            mat = sp.ImmutableMatrix(getattr(self, key))
            if mat.shape != shape:
                raise ModelError(f"model.{key}: expected shape {shape[0]}x{shape[1]}, got {mat.shape[0]}x{mat.shape[1]}")
            extra = mat.free_symbols - allowed
            if key != "C":
                extra |= mat.free_symbols & set(v)
            if extra:
                raise ModelError(
                    f"model.{key}: unexpected symbols {', '.join(sorted(map(str, extra)))}"
                    f" (expected position, {'velocity, ' if key == 'C' else ''}and parameters {', '.join(map(str, params))})"
                )
            object.__setattr__(self, key, mat)
        _ = self.regressor  # refuse a model that is not linear in θ now, not later

    @property
    def state_symbols(self) -> tuple[tuple[sp.Symbol, ...], tuple[sp.Symbol, ...]]:
        return robot_symbols(self.dimension)

    @cached_property
    def regressor(self) -> sp.ImmutableMatrix:
        """Y(x, ẋ, ẋ_r, ẍ_r) with ``Y θ = M ẍ_r + C ẋ_r + D ẋ_r + g`` (19).

        Raises
        ------
        ModelError
            Naming the first term that is not linear in θ (or carries no parameter).
        """
        w, a = reference_symbols(self.dimension)
        W = self.M * sp.Matrix(a) + self.C * sp.Matrix(w) + self.D * sp.Matrix(w) + self.g
        theta = self.parameters
        for row in range(self.dimension):
            for term in sp.Add.make_args(sp.expand(W[row])):
                _, dep = term.as_independent(*theta, as_Add=False)
                if dep == 1:
                    raise ModelError(
                        f"model: expected every term of M ẍ_r + C ẋ_r + D ẋ_r + g to carry exactly one parameter, "
                        f"got the parameter-free term {term} in row {row + 1} (make it a parameter with a known value)"
                    )
                if dep not in theta:
                    raise ModelError(
                        f"model: expected a model linear in the parameters {', '.join(map(str, theta))}, "
                        f"got the term {term} in row {row + 1} (factor {dep} is not linear in them)"
                    )
        Y = W.jacobian(sp.Matrix(theta))
        residual = sp.expand(Y * sp.Matrix(theta) - W)
        if residual != sp.zeros(self.dimension, 1):
            raise ModelError(f"model: regressor extraction left the residual {list(residual)} (not linear in θ)")
        return sp.ImmutableMatrix(Y)

    def properties(self, samples: int = 20, seed: int = 0) -> list[Property]:
        """Symmetry of M, skew-symmetry of Ṁ − 2C, definiteness of M and D (Section 1)."""
        x, v = self.state_symbols
        out = []
        asym = sp.simplify(self.M - self.M.T)
        out.append(
            Property("M symmetric", "proved", "M - M^T simplifies to 0")
            if asym == sp.zeros(*asym.shape)
            else Property("M symmetric", "failed", f"M - M^T = {asym.tolist()}")
        )
        Mdot = sum((self.M.diff(x[k]) * v[k] for k in range(self.dimension)), sp.zeros(self.dimension))
        S = Mdot - 2 * self.C
        sym = sp.simplify(S + S.T)
        if sym == sp.zeros(*sym.shape):
            out.append(Property("Mdot - 2C skew-symmetric", "proved", "(Mdot - 2C) + (Mdot - 2C)^T simplifies to 0"))
        else:
            worst = self._sample_max(sym, samples, seed)
            if worst < 1e-10:
                out.append(
                    Property(
                        "Mdot - 2C skew-symmetric",
                        "numeric",
                        f"not proved symbolically; max |S + S^T| = {worst:.2e} at {samples} random points",
                    )
                )
            else:
                out.append(
                    Property(
                        "Mdot - 2C skew-symmetric", "failed", f"S + S^T = {sym.tolist()}, max |.| = {worst:.3g} at random points"
                    )
                )
        # As verify's model_structure: M positive definite, D positive semidefinite, at the true θ,
        # proved by Sylvester's criterion where SymPy signs the minors, else sampled (and said so).
        true = {p: sp.nsimplify(v, rational=True) for p, v in zip(self.parameters, self.true_values)}
        for key, strict, what in (("M", True, "positive definite"), ("D", False, "positive semidefinite")):
            holds, how = definiteness(getattr(self, key).xreplace(true), strict)
            if holds is not None:
                out.append(Property(f"{key} {what}", "proved" if holds else "failed", f"{how}, at the true parameters"))
                continue
            lo = self._sample_min_eig(getattr(self, key), samples, seed)
            ok = lo > 0 if strict else lo >= -1e-12
            detail = f"not proved by SymPy; smallest eigenvalue of the symmetric part {lo:.4g} over {samples} random points at the true parameters"
            out.append(Property(f"{key} {what}", "numeric" if ok else "failed", detail))
        return out

    def _sample_points(self, samples: int, seed: int) -> list[dict[sp.Symbol, float]]:
        rng = np.random.default_rng(seed)
        x, v = self.state_symbols
        pts = []
        for _ in range(samples):
            sub = {s: float(val) for s, val in zip(x + v, rng.uniform(-3, 3, size=2 * self.dimension))}
            sub.update(dict(zip(self.parameters, self.true_values)))
            pts.append(sub)
        return pts

    def _sample_max(self, mat: sp.Matrix, samples: int, seed: int) -> float:
        fn = sp.lambdify(list(self._sample_points(1, seed)[0]), mat, modules="numpy")
        return max(float(np.max(np.abs(np.asarray(fn(*p.values()), dtype=float)))) for p in self._sample_points(samples, seed))

    def _sample_min_eig(self, mat: sp.Matrix, samples: int, seed: int) -> float:
        fn = sp.lambdify(list(self._sample_points(1, seed)[0]), mat, modules="numpy")
        lows = []
        for p in self._sample_points(samples, seed):
            A = np.asarray(fn(*p.values()), dtype=float)
            lows.append(float(np.min(np.linalg.eigvalsh((A + A.T) / 2))))
        return min(lows)

    def _repr_latex_(self) -> str:
        """LaTeX for a notebook (:func:`~swarmshape.symbolic.latex.model_latex`)."""
        from .latex import model_latex

        return model_latex(self)


def definiteness(mat: sp.Matrix, strict: bool) -> tuple[bool | None, str]:
    """Whether the symmetric part of ``mat`` (numbers substituted for θ) is positive (semi)definite for every x, by SymPy.

    Sylvester's criterion: with ``strict`` every leading principal minor positive (definite),
    else every principal minor non-negative (semidefinite), each decided by SymPy's
    assumptions on the real position symbols.

    Returns
    -------
    tuple
        ``(True, how)`` proved, ``(False, how)`` proved not to hold (a minor that is
        never positive, or negative), ``(None, "")`` when SymPy cannot decide.
    """
    A = (mat + mat.T) / 2
    n = A.shape[0]
    if strict:
        minors = [list(range(k + 1)) for k in range(n)]
    else:
        minors = [list(c) for k in range(1, n + 1) for c in itertools.combinations(range(n), k)]
    verdicts = []
    for idx in minors:
        minor = sp.simplify(A.extract(idx, idx).det())
        holds = minor.is_positive if strict else minor.is_nonnegative
        if holds is False:
            rows = ", ".join(str(i + 1) for i in idx)
            return False, f"the principal minor of rows {rows} is {minor}, {'never positive' if strict else 'negative'}"
        verdicts.append(holds)
    if all(verdicts):
        what = "leading principal minor" if strict else "principal minor"
        return True, f"every {what} is {'positive' if strict else 'non-negative'} for every x (Sylvester)"
    return None, ""


def _params(names: Sequence[str]) -> tuple[sp.Symbol, ...]:
    return tuple(sp.Symbol(n, real=True) for n in names)


def mass_damper(dimension: int = 2, mass: float = 1.0, damping: float = 0.5) -> RobotModel:
    """The paper's simulation model (34): ``M ẍ + β ẋ = u``, θ = (M, β)."""
    m, b = _params(["M", "beta"])
    n = dimension
    return RobotModel("mass-damper", n, (m, b), (mass, damping), m * sp.eye(n), sp.zeros(n), b * sp.eye(n), sp.zeros(n, 1))


def anisotropic_gravity(
    dimension: int = 2, mass: float = 1.0, damping: Sequence[float] | None = None, gravity: float = 9.81
) -> RobotModel:
    """Point mass with one damping coefficient per axis and gravity on the last axis.

    ``m ẍ + diag(b_1..b_n) ẋ + m g₀ e_n = u`` with θ = (m, b_1, ..., b_n); g₀ is a known
    number, so ``m g₀`` keeps the model linear in θ (19).
    """
    n = dimension
    damping = list(damping) if damping is not None else [0.5, 0.8, 1.1][:n]
    syms = _params(["m"] + [f"b{k + 1}" for k in range(n)])
    m, bs = syms[0], syms[1:]
    g = sp.zeros(n, 1)
    g[n - 1] = m * sp.Rational(repr(float(gravity)))
    return RobotModel("anisotropic-gravity", n, syms, (mass, *damping), m * sp.eye(n), sp.zeros(n), sp.diag(*bs), g)


def added_mass(dimension: int = 2, mass: float = 1.0, added: float = 0.2, damping: float = 0.5) -> RobotModel:
    """Vehicle whose added mass grows with the last coordinate (e.g. depth).

    ``M(x) = (m + a x_n²) I``, ``D = β I``, C from the Christoffel symbols of M, so
    ``Ṁ − 2C`` is skew-symmetric; θ = (m, a, β).  A model with a configuration-
    dependent inertia, to exercise the C and Ṁ terms of (22)–(29).
    """
    n = dimension
    m, a, b = _params(["m", "a", "beta"])
    x, v = robot_symbols(n)
    M = (m + a * x[n - 1] ** 2) * sp.eye(n)
    return RobotModel("added-mass", n, (m, a, b), (mass, added, damping), M, christoffel(M, x, v), b * sp.eye(n), sp.zeros(n, 1))


MODELS = {"mass-damper": mass_damper, "anisotropic-gravity": anisotropic_gravity, "added-mass": added_mass}


def model_from_matrices(
    name: str,
    dimension: int,
    parameters: Mapping[str, float],
    M: sp.Matrix,
    D: sp.Matrix,
    g: sp.Matrix,
    C: sp.Matrix | None = None,
) -> RobotModel:
    """A general model from matrices in :func:`robot_symbols` and parameter symbols.

    When ``C`` is omitted it is computed from M by :func:`christoffel`.
    """
    syms = _params(list(parameters))
    x, v = robot_symbols(dimension)
    if C is None:
        C = christoffel(sp.Matrix(M), x, v)
    return RobotModel(name, dimension, syms, tuple(parameters.values()), M, C, D, g)
