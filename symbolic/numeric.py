"""A user's expression at sampled points, with no value read from an overflow.

numpy evaluates ``-log(exp(-4 f1) + exp(-4 f2))/4`` as +inf once both exponentials
underflow (f1, f2 > 186), and ``f1 - log(1 + exp(-16 x2))/4`` as −inf once the one
overflows (x2 < −44): a soft union read as outside, or as inside, far from where it is.
:func:`robust_lambdify` evaluates in three steps:

1. a stable rewrite: every ``log`` of a sum of positive multiples of exponentials (a
   positive constant is c·e⁰) is evaluated as a log-sum-exp with the largest exponent
   taken out (:func:`symbolic.smooth.stable_log_sum_exp`, the parser's own rewrite), which
   neither overflows nor underflows;
2. numpy at every point;
3. mpmath (exponent range unbounded, 30 digits) at the points where numpy's value is
   infinite (and NaN, for an expression with an exponential), through ``sympy.lambdify(modules="mpmath")``: a true value beyond a double is
   ±inf with its true sign, a complex one (log of a negative number) is NaN, as numpy's.

A point that mpmath cannot evaluate either (a pole: ZeroDivisionError) is *unknown*:
:meth:`RobustFunction.evaluate` says where, and ``__call__`` gives NaN there (no
comparison takes NaN inside the region), so each caller decides what an unknown value
means for its verdict (the certified set E counts it inside E).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import mpmath
import numpy as np
import sympy as sp

from .limits import Budget
from .smooth import stable_log_sum_exp

#: Digits of the mpmath evaluation at the points numpy does not evaluate finitely.
DIGITS = 30
#: Processor seconds one function may spend in mpmath over its life: a value such as
#: x1**(x2**100) far out takes mpmath minutes a point, and the points left past it are unknown.
MP_SECONDS = 2.0


def can_overflow(expr: sp.Expr) -> bool:
    """Whether ``expr`` holds an exponential (or a power with a variable exponent), the atoms whose
    overflow makes a NaN of a finite value."""
    return any(
        isinstance(n, (sp.exp, sp.sinh, sp.cosh, sp.tanh)) or (n.is_Pow and n.exp.free_symbols)
        for n in sp.preorder_traversal(expr)
    )


class RobustFunction:
    """A scalar expression of ``symbols`` as a vectorised function of their values (module docstring)."""

    def __init__(self, expr: sp.Expr, symbols: Sequence[sp.Symbol]) -> None:
        self.expr = sp.sympify(expr)
        self.symbols = tuple(symbols)
        self._stable = stable_log_sum_exp(self.expr)
        self._fast = sp.lambdify(self.symbols, self._stable, modules="numpy")
        self._slow = None
        self._mp_budget = Budget(MP_SECONDS)
        # NaN is also numpy's value where f has none (log(x1) at x1 < 0): evaluated again only
        # when f can overflow on the way to a finite value (inf − inf, 0 · inf), not for every
        # point of a domain's far side
        self._nan_again = can_overflow(self.expr)

    def _mp(self, coords: Sequence[float]) -> tuple[float, bool]:
        """(value, unknown) at one point, in mpmath."""
        if self._slow is None:
            self._slow = sp.lambdify(self.symbols, self._stable, modules="mpmath")
        try:
            with mpmath.workdps(DIGITS):
                v = self._slow(*(mpmath.mpf(float(c)) for c in coords))
                if isinstance(v, mpmath.mpc):
                    if abs(v.imag) > 1e-25 * max(1, abs(v.real)):
                        return math.nan, False  # no real value here (log, sqrt of a negative number)
                    v = v.real
                v = mpmath.mpf(v)
                if mpmath.isnan(v):
                    return math.nan, True
                return float(v), False  # beyond a double: ±inf with its true sign
        except (ZeroDivisionError, ValueError, TypeError, OverflowError, ArithmeticError):
            return math.nan, True

    def evaluate(self, *coords: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(values, unknown) at the broadcast points ``coords``: NaN and True where no evaluation decides."""
        arrays = [np.asarray(c, dtype=float) for c in coords]
        shape = np.broadcast_shapes(*(a.shape for a in arrays)) if arrays else ()
        with np.errstate(all="ignore"):
            v = np.broadcast_to(np.asarray(self._fast(*arrays), dtype=float), shape).copy()
        unknown = np.zeros(shape, dtype=bool)
        bad = np.isinf(v) | (np.isnan(v) if self._nan_again else False)
        if bad.any():
            pts = np.stack([np.broadcast_to(a, shape)[bad] for a in arrays], axis=-1) if arrays else np.zeros((1, 0))
            again = [self._mp_budget.run(self._mp, p, default=(math.nan, True)) for p in pts]
            v[bad] = [val for val, _ in again]
            unknown[bad] = [u for _, u in again]
        return v, unknown

    def __call__(self, *coords: np.ndarray) -> np.ndarray:
        return self.evaluate(*coords)[0]


def robust_lambdify(expr: sp.Expr, symbols: Sequence[sp.Symbol]) -> RobustFunction:
    """:class:`RobustFunction` of ``expr``: numpy through a stable rewrite, mpmath where numpy is not finite."""
    return RobustFunction(expr, symbols)
