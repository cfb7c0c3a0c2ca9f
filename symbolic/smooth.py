"""Smooth unions and intersections: the log-sum-exp soft minimum and maximum.

``smooth_min(f_1, ..., f_n; c) = −log(Σ exp(−c f_i))/c`` is C^∞ and lies within a fixed
gap below the minimum::

    min_i f_i − log(n)/c ≤ smooth_min ≤ min_i f_i

(the sum holds the term of the smallest f_i, so it is ≥ exp(−c min f), and it holds n terms
each ≤ exp(−c min f)).  Its zero set therefore lies outside {min f_i ≤ 0} by at most
log(n)/(c |∇f|): the union grows by no more than that.  ``smooth_max = −smooth_min(−f)``
likewise lies within ``max ≤ smooth_max ≤ max + log(n)/c``: a rounded intersection,
shrunk by at most log(n)/(c |∇f|).

Both are one SymPy function, :class:`LogSumExp` ``(s, f_1, ..., f_n) = log(Σ exp(s f_i))/s``
(s = −c a soft minimum, s = c a soft maximum), evaluated in its stable form
``M/s + log(Σ exp(s f_i − M))/s`` with ``M = max_i s f_i`` on every backend, so no
``exp`` of a large positive number is ever taken: NumPy (``lambdify``), mpmath, CasADi
and the C it generates (:mod:`swarmshape.codegen.translate`).  Its derivative
∂/∂f_i = exp(s (f_i − LogSumExp)) is the softmax weight (:class:`SoftWeight`), evaluated as
exp(s f_i − M)/Σ exp(s f_j − M): every ``exp`` is of a number ≤ 0, and so are those of
all the higher derivatives SymPy takes from it.
"""

from __future__ import annotations

import math

import mpmath
import numpy as np
import sympy as sp
from sympy.core.function import ArgumentIndexError

#: Sharpness c of a smooth union or intersection when none is given (``a | b`` of regions,
#: ``union(f1, f2)`` in an expression): the gap log(n)/c is 0.087 for two pieces.
DEFAULT_SHARPNESS = 8.0


def _stable(s: float, values: list) -> object:
    """log(Σ exp(s v_i))/s for numbers or NumPy arrays, with the largest s v_i factored out."""
    if all(isinstance(v, float) for v in values):  # one point: the sampled checks call it per point
        scaled = [s * v for v in values]
        if any(math.isnan(v) for v in scaled):
            return math.nan
        m = max(scaled)
        if not math.isfinite(m):
            return m / s
        return (m + math.log(math.fsum(math.exp(v - m) for v in scaled))) / s
    if any(isinstance(v, (mpmath.mpf, mpmath.mpc)) for v in values):
        scaled = [s * v for v in values]
        m = max(scaled)
        if not mpmath.isfinite(m):
            return m / s
        return (m + mpmath.log(mpmath.fsum(mpmath.exp(v - m) for v in scaled))) / s
    arrays = np.broadcast_arrays(*[np.asarray(v, dtype=float) for v in values])
    scaled = s * np.stack(arrays)
    with np.errstate(all="ignore"):
        m = np.max(scaled, axis=0)
        finite = np.isfinite(m)
        shift = np.where(finite, m, 0.0)
        out = (m + np.log(np.sum(np.exp(scaled - shift), axis=0))) / s
        out = np.where(finite, out, m / s)
    return out if out.ndim else float(out)


class LogSumExp(sp.Function):
    """``log(Σ exp(s f_i))/s``: a soft maximum of the f_i for s > 0, a soft minimum for s < 0.

    Built by :func:`smooth_min` and :func:`smooth_max` (s = ∓ sharpness); see the module
    docstring for the gap to min/max and the stable evaluation.
    """

    is_real = True

    @classmethod
    def eval(cls, s: sp.Expr, *args: sp.Expr) -> sp.Expr | None:
        if not args:
            raise ValueError("LogSumExp: expected at least one function after the sharpness")
        if not (s.is_number and s.is_real and s != 0):
            raise ValueError(f"LogSumExp: expected a non-zero real sharpness, got {s}")
        if len(args) == 1:
            return args[0]
        if all(a.is_number for a in args):
            return sp.log(sp.Add(*(sp.exp(s * a) for a in args))) / s
        return None

    @property
    def sharpness(self) -> sp.Expr:
        """s (the first argument): −c for a soft minimum, c for a soft maximum."""
        return self.args[0]

    @property
    def pieces(self) -> tuple[sp.Expr, ...]:
        return self.args[1:]

    @property
    def gap(self) -> float:
        """log(n)/|s|: how far the value lies from min f_i (s < 0) or max f_i (s > 0) at most."""
        return math.log(len(self.pieces)) / abs(float(self.sharpness))

    def fdiff(self, argindex: int = 1) -> sp.Expr:
        if argindex == 1:  # the sharpness is a number (eval refuses a symbol)
            raise ArgumentIndexError(self, argindex)
        return SoftWeight(sp.Integer(argindex - 2), *self.args)

    def _eval_evalf(self, prec: int) -> sp.Expr | None:
        vals = [a.evalf(prec) for a in self.args]
        if not all(v.is_Number for v in vals):
            return None
        with mpmath.workprec(prec):
            out = _stable(mpmath.mpf(vals[0]), [mpmath.mpf(v) for v in vals[1:]])
        return sp.Float(out, precision=prec)

    def _eval_is_finite(self) -> bool | None:
        return True if all(a.is_finite for a in self.pieces) else None

    def _sympystr(self, printer) -> str:
        s = self.sharpness
        name = "smooth_min" if s.is_negative else "smooth_max"
        inner = ", ".join(printer._print(a) for a in self.pieces)
        return f"{name}({inner}, sharpness={printer._print(abs(s))})"

    def _latex(self, printer) -> str:
        s = self.sharpness
        name = r"\operatorname{smin}" if s.is_negative else r"\operatorname{smax}"
        inner = ", ".join(printer._print(a) for a in self.pieces)
        return rf"{name}_{{{printer._print(abs(s))}}}\left({inner}\right)"

    # lambdify's namespace takes a function's _imp_ first: every module ("numpy", "math",
    # "mpmath") evaluates the stable form, and the printed call stays one call (no argument
    # text repeated, however deep the nesting).
    _imp_ = staticmethod(lambda s, *values: _stable(s, list(values)))


def _weights(s: float, values: list) -> list:
    """The softmax weights exp(s v_k − M)/Σ exp(s v_j − M), M = max s v_j, for numbers, mpmath numbers or arrays."""
    if all(isinstance(v, float) for v in values):  # one point, as _stable
        scaled = [s * v for v in values]
        m = max(scaled)
        if not math.isfinite(m) or any(math.isnan(v) for v in scaled):
            return [math.nan] * len(values)
        e = [math.exp(v - m) for v in scaled]
        total = math.fsum(e)
        return [x / total for x in e]
    if any(isinstance(v, (mpmath.mpf, mpmath.mpc)) for v in values):
        scaled = [s * v for v in values]
        m = max(scaled)
        e = [mpmath.exp(v - m) for v in scaled]
        total = mpmath.fsum(e)
        return [x / total for x in e]
    arrays = np.broadcast_arrays(*[np.asarray(v, dtype=float) for v in values])
    scaled = s * np.stack(arrays)
    with np.errstate(all="ignore"):
        e = np.exp(scaled - np.max(scaled, axis=0))
        w = e / np.sum(e, axis=0)
    return [x if x.ndim else float(x) for x in w]


class SoftWeight(sp.Function):
    """``SoftWeight(k, s, f_1, ..., f_n)`` = exp(s (f_k − LogSumExp(s, f))): ∂LogSumExp/∂f_k, the k-th softmax weight (from 0).

    Its own derivative is written without cancellation: ∂w_k/∂f_k = s w_k Σ_{j≠k} w_j (not
    s w_k (1 − w_k)) and ∂w_k/∂f_j = −s w_k w_j, so each term of a Hessian carries the
    product of two different weights, small wherever one piece dominates: the Hessian is
    exact to rounding relative to itself (s w_k (∇f_k − Σ w_j ∇f_j) lost 1e-9 of a p = 6
    superellipse's far-out Hessian, |∇f| ~ 1e5, to cancellation).
    """

    is_real = True

    @classmethod
    def eval(cls, k: sp.Expr, s: sp.Expr, *args: sp.Expr) -> sp.Expr | None:
        if len(args) == 1:
            return sp.Integer(1)
        if all(a.is_number for a in args):
            return sp.exp(s * (args[int(k)] - LogSumExp(s, *args)))
        return None

    def fdiff(self, argindex: int = 1) -> sp.Expr:
        if argindex <= 2:  # the index and the sharpness are numbers
            raise ArgumentIndexError(self, argindex)
        k, s, fs = int(self.args[0]), self.args[1], self.args[2:]
        j = argindex - 3
        w = [SoftWeight(sp.Integer(i), s, *fs) for i in range(len(fs))]
        if j == k:
            return sp.Add(*(s * w[k] * w[i] for i in range(len(fs)) if i != k))
        return -s * w[k] * w[j]

    def _eval_evalf(self, prec: int) -> sp.Expr | None:
        vals = [a.evalf(prec) for a in self.args[1:]]
        if not all(v.is_Number for v in vals):
            return None
        with mpmath.workprec(prec):
            ws = _weights(mpmath.mpf(vals[0]), [mpmath.mpf(v) for v in vals[1:]])
        return sp.Float(ws[int(self.args[0])], precision=prec)

    def _sympystr(self, printer) -> str:
        inner = ", ".join(printer._print(a) for a in self.args[2:])
        return f"softmax_weight({printer._print(self.args[0])}, {inner}, sharpness={printer._print(self.args[1])})"

    def _latex(self, printer) -> str:
        inner = ", ".join(printer._print(a) for a in self.args[2:])
        return rf"w_{{{printer._print(self.args[0])}}}\left({inner}\right)"

    _imp_ = staticmethod(lambda k, s, *values: _weights(s, list(values))[int(k)])


def _sharpness(value: object, field: str) -> sp.Expr:
    from .errors import ExpressionError

    if isinstance(value, sp.Expr):
        if not value.is_number:
            raise ExpressionError(f"{field}: expected sharpness to be a number, got {value}")
        number = float(value)
    elif isinstance(value, (int, float)) and not isinstance(value, bool):
        number = float(value)
        value = sp.Rational(repr(number)) if isinstance(value, float) else sp.Integer(value)
    else:
        raise ExpressionError(f"{field}: expected sharpness to be a positive number, got {value!r}")
    if not (math.isfinite(number) and 0 < number <= 1e6):
        raise ExpressionError(f"{field}: expected sharpness in (0, 1e6], got {number:g}")
    return sp.nsimplify(value) if isinstance(value, sp.Float) else value


def smooth_min(*pieces: sp.Expr, sharpness: object = DEFAULT_SHARPNESS, field: str = "smooth_min") -> sp.Expr:
    """The soft minimum ``−log(Σ exp(−c f_i))/c`` of the pieces (a smooth union of {f_i ≤ 0}).

    ``min f_i − log(n)/c ≤ smooth_min ≤ min f_i``: the union's zero set lies outside
    {min f_i ≤ 0} by at most log(n)/(c |∇f|).  Nested soft minima of the same sharpness are
    flattened (one sum, gap log(n)/c for all n pieces).

    Parameters
    ----------
    pieces
        Two or more SymPy expressions.
    sharpness
        c > 0 (at most 1e6); :data:`DEFAULT_SHARPNESS` when not given.
    field
        What the expression is, for error messages.
    """
    return _soft(pieces, -_sharpness(sharpness, field), field)


def smooth_max(*pieces: sp.Expr, sharpness: object = DEFAULT_SHARPNESS, field: str = "smooth_max") -> sp.Expr:
    """The soft maximum ``log(Σ exp(c f_i))/c`` (a rounded intersection of {f_i ≤ 0}).

    ``max f_i ≤ smooth_max ≤ max f_i + log(n)/c``: the intersection shrinks by at most
    log(n)/(c |∇f|).  Parameters as :func:`smooth_min`.
    """
    return _soft(pieces, _sharpness(sharpness, field), field)


def _soft(pieces: tuple, s: sp.Expr, field: str) -> sp.Expr:
    from .errors import ExpressionError

    if len(pieces) < 2:
        raise ExpressionError(f"{field}: expected at least 2 functions, got {len(pieces)}")
    flat: list[sp.Expr] = []
    for p in pieces:
        p = sp.sympify(p)
        if isinstance(p, LogSumExp) and p.sharpness == s:
            flat.extend(p.pieces)
        else:
            flat.append(p)
    return LogSumExp(s, *flat)


def _exp_terms(arg: sp.Expr) -> list[sp.Expr] | None:
    """The a_j of a sum Σ k_j exp(a_j) (k_j > 0 numbers, a bare k_j is k_j exp(0)) as a_j + log k_j, or None."""
    out = []
    for term in sp.Add.make_args(arg):
        coeff, rest = term.as_coeff_Mul()
        if not (coeff.is_number and coeff.is_positive):
            return None
        factors = sp.Mul.make_args(rest) if rest != 1 else ()
        if not all(isinstance(f, sp.exp) for f in factors):
            return None
        out.append(sp.Add(*(f.args[0] for f in factors)) + sp.log(coeff))
    return out


def stable_log_sum_exp(expr: sp.Expr) -> sp.Expr:
    """``expr`` with every ``log(Σ k_j exp(a_j))`` of two or more terms written as LogSumExp(1, a_j + log k_j).

    The same function, evaluated without overflow: ``f1 − log(1 + exp(−4 (f2 − f1)))/4`` read
    −inf far out (exp overflowed) and ``−log(exp(−4 f1) + exp(−4 f2))/4`` +inf (both underflowed).
    """

    def rewrite(node: sp.Expr) -> sp.Expr:
        terms = _exp_terms(node.args[0])
        return LogSumExp(sp.Integer(1), *terms) if terms is not None else node

    def wanted(node: sp.Basic) -> bool:
        return (
            isinstance(node, sp.log)
            and isinstance(node.args[0], sp.Add)
            and any(isinstance(f, sp.exp) for t in node.args[0].args for f in sp.Mul.make_args(t))
        )

    return expr.replace(wanted, rewrite) if expr.has(sp.log) else expr


def gap_lines(exprs: list[sp.Expr]) -> list[str]:
    """One line per objective holding soft minima or maxima: how many, and their gaps log(n)/c."""
    out = []
    for l, expr in enumerate(exprs):
        nodes = [e for e in sp.preorder_traversal(expr) if isinstance(e, LogSumExp)]
        if not nodes:
            continue
        parts = []
        for kind, bound, grows in (
            ("smooth_min", "min - log(n)/c <= f <= min", "grows"),
            ("smooth_max", "max <= f <= max + log(n)/c", "shrinks"),
        ):
            these = [e for e in nodes if (e.sharpness.is_negative if kind == "smooth_min" else e.sharpness.is_positive)]
            if not these:
                continue
            gap = max(e.gap for e in these)
            parts.append(
                f"{len(these)} {kind} ({bound}; log(n)/c <= {gap:.3g}: the set {grows} by about {gap:.3g}/|grad f| where "
                "|grad f| is well away from 0, and further where it is not, as where two pieces' boundaries meet)"
            )
        out.append(f"f_{l + 1} holds " + " and ".join(parts))
    return out
