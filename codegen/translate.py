"""SymPy to CasADi translation, node by node.

Every construct the symbolic layer produces has an explicit rule here; anything else
is a :class:`CodegenError` naming it, never a silent wrong result.  Shared
subexpressions are translated once (the walk is memoised on the SymPy node).

Switching conventions, identical in every backend: ``Max(0, f)`` is ``fmax(0, f)``;
``Heaviside(f, h0)`` is 1 for f > 0, h0 at f = 0 and 0 for f < 0 (the symbolic layer
uses h0 = 0 for max(0, f_l) and max(0, g_ij); SymPy writes h0 = 1/2 for the derivative
of a ``Max``/``Min`` inside an objective); ``sign(0)`` is 0 and ``Abs`` is ``fabs``;
``Piecewise`` is a chain of ``if_else`` taken in order.  A soft minimum or maximum
(``LogSumExp(s, f_1, ..., f_n)``) is ``(M + log Σ exp(s f_i − M))/s`` with ``M = max s f_i``,
written out node by node so the generated C holds the stable form; its derivative's softmax
weight ``SoftWeight(k, s, f)`` is ``exp(s f_k − M)/Σ exp(s f_i − M)``.  A ``DiracDelta`` is refused:
the symbolic layer has removed those of C¹ objectives (``symbolic.kinks``).
"""

from __future__ import annotations

from collections.abc import Mapping
from functools import reduce

import casadi as ca
import sympy as sp
from swarmshape.symbolic.errors import SwarmshapeError
from swarmshape.symbolic.smooth import LogSumExp, SoftWeight


class CodegenError(SwarmshapeError, ValueError):
    """A construct that cannot be translated, or a failed build."""


_UNARY = {
    sp.sin: ca.sin,
    sp.cos: ca.cos,
    sp.tan: ca.tan,
    sp.asin: ca.asin,
    sp.acos: ca.acos,
    sp.atan: ca.atan,
    sp.sinh: ca.sinh,
    sp.cosh: ca.cosh,
    sp.tanh: ca.tanh,
    sp.exp: ca.exp,
    sp.log: ca.log,
    sp.Abs: ca.fabs,
    sp.sign: ca.sign,
}
_RELATIONS = {
    sp.StrictGreaterThan: lambda a, b: a > b,
    sp.StrictLessThan: lambda a, b: a < b,
    sp.GreaterThan: lambda a, b: a >= b,
    sp.LessThan: lambda a, b: a <= b,
    sp.Equality: lambda a, b: a == b,
    sp.Unequality: lambda a, b: a != b,
}


class Translator:
    """Translate SymPy expressions over a fixed symbol-to-SX mapping."""

    def __init__(self, mapping: Mapping[sp.Symbol, ca.SX]) -> None:
        self.mapping = dict(mapping)
        self.memo: dict[sp.Basic, ca.SX] = {}

    def __call__(self, expr: sp.Basic) -> ca.SX:
        if isinstance(expr, sp.MatrixBase):
            rows = [[self(expr[i, j]) for j in range(expr.cols)] for i in range(expr.rows)]
            return ca.vertcat(*[ca.horzcat(*r) for r in rows]) if expr.rows and expr.cols else ca.SX(expr.rows, expr.cols)
        hit = self.memo.get(expr)
        if hit is None:
            hit = self.memo[expr] = self.node(expr)
        return hit

    def node(self, e: sp.Basic) -> ca.SX:
        """Translate one node, its arguments through the memo (the rule a subclass overrides)."""
        if e.is_Symbol:
            if e not in self.mapping:
                raise CodegenError(f"codegen: free symbol {e} is not among the declared inputs")
            return self.mapping[e]
        if e.is_Number or e is sp.pi or e is sp.E:
            if e in (sp.nan, sp.zoo, sp.oo, -sp.oo) or not e.is_real:
                raise CodegenError(f"codegen: expected a finite real number, got {e}")
            return ca.SX(float(e))
        if isinstance(e, sp.Add):
            return reduce(lambda a, b: a + b, (self(a) for a in e.args))
        if isinstance(e, sp.Mul):
            return reduce(lambda a, b: a * b, (self(a) for a in e.args))
        if isinstance(e, sp.Pow):
            base, ex = e.args
            b = self(base)
            if ex == sp.Rational(1, 2):
                return ca.sqrt(b)
            if ex == -1:
                return 1 / b
            if ex.is_Integer and 0 < int(ex) <= 4:
                return reduce(lambda a, c: a * c, [b] * int(ex))
            if ex.is_Integer:
                return ca.constpow(b, float(ex))
            return ca.power(b, self(ex)) if not ex.is_Number else ca.power(b, float(ex))
        func = e.func
        if func in _UNARY:
            return _UNARY[func](self(e.args[0]))
        if func is sp.atan2:
            return ca.atan2(self(e.args[0]), self(e.args[1]))
        if func is sp.Max:
            return reduce(ca.fmax, (self(a) for a in e.args))
        if func is sp.Min:
            return reduce(ca.fmin, (self(a) for a in e.args))
        if func is LogSumExp:
            s = float(e.args[0])
            scaled = [s * self(a) for a in e.args[1:]]
            m = reduce(ca.fmax, scaled)
            return (m + ca.log(reduce(lambda a, b: a + b, (ca.exp(v - m) for v in scaled)))) / s
        if func is SoftWeight:
            k, s = int(e.args[0]), float(e.args[1])
            scaled = [s * self(a) for a in e.args[2:]]
            m = reduce(ca.fmax, scaled)
            shifted = [ca.exp(v - m) for v in scaled]
            return shifted[k] / reduce(lambda a, b: a + b, shifted)
        if func is sp.Heaviside:
            arg = self(e.args[0])
            h0 = float(e.args[1]) if len(e.args) > 1 else 0.5
            return ca.if_else(arg > 0, 1.0, ca.if_else(arg == 0, h0, 0.0))
        if isinstance(e, sp.Piecewise):
            out = None
            for value, cond in reversed(e.args):
                v = self(value)
                if cond is sp.true:
                    out = v
                elif out is None:
                    # No catch-all branch: SymPy leaves such a Piecewise undefined there.
                    raise CodegenError(f"codegen: Piecewise without a final True branch: {e}")
                else:
                    out = ca.if_else(self._condition(cond), v, out)
            return out
        if func is sp.DiracDelta:
            # derive() removes them when every objective is C¹ (symbolic.kinks): this one is not.
            raise CodegenError(
                f"codegen: no translation for {e}: expected objectives with continuous first partials (C¹), "
                "whose derivatives are taken almost everywhere; check_smoothness refuses this region"
            )
        raise CodegenError(f"codegen: no CasADi translation for {func.__name__} (in {e})")

    def _condition(self, c: sp.Basic) -> ca.SX:
        if c is sp.true:
            return ca.SX(1)
        if c is sp.false:
            return ca.SX(0)
        if type(c) in _RELATIONS:
            return _RELATIONS[type(c)](self(c.lhs), self(c.rhs))
        if isinstance(c, sp.And):
            return reduce(ca.logic_and, (self._condition(a) for a in c.args))
        if isinstance(c, sp.Or):
            return reduce(ca.logic_or, (self._condition(a) for a in c.args))
        if isinstance(c, sp.Not):
            return ca.logic_not(self._condition(c.args[0]))
        raise CodegenError(f"codegen: no CasADi translation for the condition {c}")


def to_casadi(expr: sp.Basic, mapping: Mapping[sp.Symbol, ca.SX]) -> ca.SX:
    """Translate one SymPy expression or matrix to CasADi SX."""
    return Translator(mapping)(expr)


_CONST, _TIME, _OTHER = 0, 1, 2


class TimeHoisting(Translator):
    """A :class:`Translator` that replaces each largest subexpression of ``t`` alone by an input.

    A robot's terms on a moving region evaluate its path (x_d(t), R(t) and their
    derivatives: ``sin``, ``cos``, ...) again for every robot at the same t.  Here every
    largest subexpression that depends on ``t`` and on ``constants`` only (the gains,
    which are numbers in the graph) becomes a symbol of :attr:`tau`, and the
    t-only parts of a sum or product are gathered into one; :attr:`terms` are their
    expressions, in the order of :attr:`tau`, for a function of t that computes them
    once per time (``ss_time`` of the compiled driver).

    Parameters
    ----------
    mapping
        As :class:`Translator` (with ``t`` mapped to the robot function's t input).
    t
        The time symbol.
    constants
        Symbols that are numbers in the graph.
    """

    def __init__(self, mapping: Mapping[sp.Symbol, ca.SX], t: sp.Symbol, constants: set[sp.Symbol]) -> None:
        super().__init__(mapping)
        self.t = t
        self.constants = set(constants)
        self.terms: list[sp.Expr] = []
        self.tau: list[ca.SX] = []
        self._index: dict[sp.Expr, int] = {}
        self._kinds: dict[sp.Basic, int] = {}

    def _kind(self, e: sp.Basic) -> int:
        hit = self._kinds.get(e)
        if hit is None:
            if e.is_Symbol:
                hit = _TIME if e == self.t else _CONST if e in self.constants else _OTHER
            elif e.is_Number or e is sp.pi or e is sp.E or isinstance(e, sp.logic.boolalg.BooleanAtom):
                hit = _CONST
            elif not e.args:
                hit = _OTHER  # an atom of unknown kind: left where it is
            else:
                hit = max(self._kind(a) for a in e.args)
            self._kinds[e] = hit
        return hit

    def _hoist(self, e: sp.Expr) -> ca.SX:
        k = self._index.get(e)
        if k is None:
            k = self._index[e] = len(self.terms)
            self.terms.append(e)
            self.tau.append(ca.SX.sym(f"tau_{k}"))
        return self.tau[k]

    def node(self, e: sp.Basic) -> ca.SX:
        if isinstance(e, sp.Expr) and not e.is_Symbol and self._kind(e) == _TIME:
            return self._hoist(e)
        if isinstance(e, (sp.Add, sp.Mul)):
            ours = [a for a in e.args if self._kind(a) != _OTHER]
            if any(self._kind(a) == _TIME for a in ours) and len(ours) > 1:
                rest = [self(a) for a in e.args if self._kind(a) == _OTHER]
                op = (lambda a, b: a + b) if isinstance(e, sp.Add) else (lambda a, b: a * b)
                return reduce(op, rest, self._hoist(e.func(*ours)))
        return super().node(e)
