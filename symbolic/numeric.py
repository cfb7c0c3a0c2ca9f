"""A user's expression at sampled points, with no value read from an overflow.

numpy evaluates ``-log(exp(-4 f1) + exp(-4 f2))/4`` as +inf once both exponentials
underflow (f1, f2 > 186), and ``f1 - log(1 + exp(-16 x2))/4`` as −inf once the one
overflows (x2 < −44): a soft union read as outside, or as inside, far from where it is.
:func:`robust_lambdify` evaluates in three steps:

1. a stable rewrite: every ``log`` of a sum of positive multiples of exponentials (a
   positive constant is c·e⁰) is evaluated as a log-sum-exp (the largest exponent taken
   out, :func:`numpy.logaddexp`), which neither overflows nor underflows;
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

#: Digits of the mpmath evaluation at the points numpy does not evaluate finitely.
DIGITS = 30


class _LogSumExp(sp.Function):
    """log Σ e^{a_i}, evaluated with the largest a_i taken out (numeric only: never shown)."""


def _logsumexp(*args: np.ndarray) -> np.ndarray:
    out = np.asarray(args[0], dtype=float)
    for a in args[1:]:
        out = np.logaddexp(out, a)
    return out


def _mp_logsumexp(*args):
    top = max(args)
    return top + mpmath.log(mpmath.fsum(mpmath.exp(a - top) for a in args))


def _exponent(term: sp.Expr) -> sp.Expr | None:
    """``a`` with term = e^a (a product of exponentials and a positive constant c: a + log c), else None."""
    c, rest = term.as_coeff_Mul()
    if not (c.is_number and c > 0):
        return None
    a = sp.log(c)
    for fac in sp.Mul.make_args(rest):
        if fac == 1:
            continue
        if isinstance(fac, sp.exp):
            a += fac.args[0]
        elif fac.is_Pow and fac.base == sp.E:
            a += fac.exp
        elif fac.is_Pow and isinstance(fac.base, sp.exp) and fac.exp.is_number:
            a += fac.base.args[0] * fac.exp
        else:
            return None
    return a


def stable_form(expr: sp.Expr) -> sp.Expr:
    """``expr`` with each ``log(Σ c_i e^{a_i})`` (c_i > 0) as a log-sum-exp of a_i + log c_i (module docstring, step 1)."""

    def rewrite(node: sp.Expr) -> sp.Expr:
        if not node.args:
            return node
        args = [rewrite(a) for a in node.args]
        if isinstance(node, sp.log) and isinstance(args[0], sp.Add):
            exps = [_exponent(t) for t in sp.Add.make_args(args[0])]
            if all(e is not None for e in exps) and any(e.free_symbols for e in exps):
                return _LogSumExp(*exps)
        return node.func(*args) if args != list(node.args) else node

    return rewrite(expr)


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
        stable = stable_form(self.expr)
        self._fast = sp.lambdify(self.symbols, stable, modules=[{"_LogSumExp": _logsumexp}, "numpy"])
        self._slow = None
        # NaN is also numpy's value where f has none (log(x1) at x1 < 0): evaluated again only
        # when f can overflow on the way to a finite value (inf − inf, 0 · inf), not for every
        # point of a domain's far side
        self._nan_again = can_overflow(self.expr)

    def _mp(self, coords: Sequence[float]) -> tuple[float, bool]:
        """(value, unknown) at one point, in mpmath."""
        if self._slow is None:
            self._slow = sp.lambdify(self.symbols, stable_form(self.expr), modules=[{"_LogSumExp": _mp_logsumexp}, "mpmath"])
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
            again = [self._mp(p) for p in pts]
            v[bad] = [val for val, _ in again]
            unknown[bad] = [u for _, u in again]
        return v, unknown

    def __call__(self, *coords: np.ndarray) -> np.ndarray:
        return self.evaluate(*coords)[0]


def robust_lambdify(expr: sp.Expr, symbols: Sequence[sp.Symbol]) -> RobustFunction:
    """:class:`RobustFunction` of ``expr``: numpy through a stable rewrite, mpmath where numpy is not finite."""
    return RobustFunction(expr, symbols)
